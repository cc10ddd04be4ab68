"""Points whose rays only part of the mesh can meet: a ground's, an open face's.  [pure]

Faces that all lie in one plane (a ground under a model) cannot block a ray that leaves a
point of that plane: the ray never comes back to it. The points of the plane holding the most
of them can then be traced against the faces off it alone (aobake.trace.trace), with the same
result bit for bit: on the floor under a disk (scripts/bench/bench_blender.py) Embree takes
about a sixth less time for a floor ray, and the whole trace 1.05x less CPU. A face with the
mesh's whole bounding box on or behind its plane (the top of the highest object) has nothing in
front of it: its points trace against no triangles at all (the disk's top: 1.03-1.05x more).

Only points whose shading normal is their face's qualify (NORMAL_COS: within 4.5e-7 rad): a
cosine-weighted ray then rises at least 2^-12 (sampling: z = sqrt(1 - u0), u0 <= 1 - 2^-24), and
a horizon ray (uniform weighting) sinks at most 4.5e-7 x its length, across the scene's diameter
a tenth of the origin's lift (surface.OFFSET_REL of the radius).
"""

from __future__ import annotations

import numpy as np

NORMAL_COS = 1.0 - 1e-13  # shading normal . face normal at or above this: the face's normal
FLAT_REL = 1e-9  # vertices this close to a plane (times the mesh's size) lie in it
MIN_SHARE = 0.25  # a second Embree scene pays when this share of the points is on the plane
CANDIDATES = 8  # planes tried: those of evenly spaced facing points (a plane with MIN_SHARE is missed 10% of the time)
SAMPLE = 2048  # points that choose the plane


def scene_split(mesh, face: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, list] | None:
    """(which (n,) int64, [parts, ...]) for points on faces `face` (n,) with unit shading normals
    `normal` (n, 3): which scene each point traces in, 0 the whole mesh's and k the one of
    OcclusionScene parts [(vertices, faces)] number k - 1: the faces off the plane of most
    points (when MIN_SHARE of them lie in it), then none for the points of open faces. None when
    no point is either. A sample of SAMPLE points decides first, so that a mesh with neither
    costs next to nothing (a plane or open faces that hold few points are then not split off)."""
    if not len(face):
        return None
    fn, (lo, hi) = mesh.face_normals(), mesh.bounds
    tol = FLAT_REL * float((hi - lo).max())
    some = np.arange(0, len(face), max(1, len(face) // SAMPLE))
    plane = _plane(mesh, face[some], _facing(fn, face[some], normal[some]), tol)
    if plane is None and not _open(mesh, face[some], tol).any():
        return None
    facing = _facing(fn, face, normal)
    which, scenes = np.zeros(len(face), dtype=np.int64), []
    if plane is not None:  # its points: faces in it, normals its own (either way)
        near, n = plane
        on = facing & near[mesh.faces[face]].all(axis=1) & (np.abs(fn[face] @ n) >= NORMAL_COS)
        off = ~near[mesh.faces].all(axis=1)
        if on.mean() >= MIN_SHARE and off.any():
            scenes.append([(mesh.vertices, mesh.faces[off])])
            which[on] = len(scenes)
    clear = facing & _open(mesh, face, tol)
    if clear.any():
        scenes.append([])
        which[clear] = len(scenes)
    return (which, scenes) if scenes else None


def _open(mesh, face: np.ndarray, tol: float) -> np.ndarray:
    """(n,) bool: faces `face` (n,) with the mesh's bounding box on or behind their plane (within tol)."""
    n, (lo, hi) = mesh.face_normals()[face], mesh.bounds
    # how far the box reaches in front of the plane: at its farthest corner
    return np.maximum(n * lo, n * hi).sum(axis=1) - np.einsum("nd,nd->n", n, mesh.vertices[mesh.faces[face, 0]]) <= tol


def _facing(fn: np.ndarray, face: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(n,) bool: points whose shading normal (n, 3) is their face's normal (NORMAL_COS)."""
    return np.einsum("nd,nd->n", np.asarray(normal, dtype=np.float64), fn[face]) >= NORMAL_COS


def _plane(mesh, face: np.ndarray, facing: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray] | None:
    """((V,) bool the vertices in it, (3,) its normal) of the plane that holds the most facing
    points of a sample (faces `face` (m,)), trying the planes of CANDIDATES of them; None when
    it holds under MIN_SHARE."""
    idx = np.flatnonzero(facing)
    fn, pn = mesh.face_normals(), mesh.face_normals()[face]
    best, most = None, MIN_SHARE * len(face)
    for f in np.unique(face[idx[:: max(1, len(idx) // CANDIDATES)]]):
        same = facing & (pn @ fn[f] >= NORMAL_COS)  # a cheap bound first: most candidates fail it
        if same.sum() < most:
            continue
        near = np.abs((mesh.vertices - mesh.vertices[mesh.faces[f, 0]]) @ fn[f]) <= tol
        on = same & near[mesh.faces[face]].all(axis=1)
        if on.sum() >= most:
            best, most = (near, fn[f]), on.sum()
    return best
