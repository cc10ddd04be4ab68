"""Points whose rays only part of the mesh can meet: a flat part's, an open face's.  [pure]

A connected part whose faces all lie in one plane (a ground under a model) cannot block a ray
that leaves a point of it into the open half-space in front: the ray never comes back to the
plane. Its points can then be traced against the rest of the mesh alone (aobake.trace.trace),
with the same result bit for bit: on the floor under a disk (scripts/bench/bench_blender.py)
Embree takes about a sixth less time for a floor ray, and the whole trace 1.05x less CPU. A
face with the whole mesh behind its plane (the top of the highest object) likewise has nothing
to meet: its points trace against no triangles at all (the disk's top, 1.03-1.05x more).

Only points whose shading normal is the plane's qualify (NORMAL_COS: within 4.5e-7 rad): a
cosine-weighted ray then rises at least 2^-12 (sampling: z = sqrt(1 - u0), u0 <= 1 - 2^-24), and
a horizon ray (uniform weighting) sinks at most 4.5e-7 x its length, across the scene's diameter
a tenth of the origin's lift (surface.OFFSET_REL of the radius).
"""

from __future__ import annotations

import numpy as np

from .topology import face_components, face_cross

NORMAL_COS = 1.0 - 1e-13  # shading normal . plane normal at or above this: the plane's normal
FLAT_REL = 1e-9  # vertices this close to the plane (times the part's size) lie in it
MIN_SHARE = 0.25  # a second Embree scene pays when this share of the points is on the plane


def largest_flat_part(mesh) -> tuple[np.ndarray, np.ndarray] | None:
    """(faces (k,) int64, unit normal (3,) float64) of the flat connected part of largest area,
    or None when there is none or it is the whole mesh (nothing else to trace against)."""
    labels = face_components(mesh)
    parts = int(labels.max(initial=0)) + 1
    if parts < 2:
        return None
    normals = mesh.face_normals()
    tri = mesh.vertices[mesh.faces]  # (F, 3, 3)
    first = np.full(parts, len(labels))
    np.minimum.at(first, labels, np.arange(len(labels)))  # each part's first face: its plane
    n, anchor = normals[first[labels]], tri[first[labels], 0]
    lo = np.full((parts, 3), np.inf)
    hi = np.full((parts, 3), -np.inf)
    np.minimum.at(lo, labels, tri.min(axis=1))
    np.maximum.at(hi, labels, tri.max(axis=1))
    size = (hi - lo).max(axis=1)[labels]
    height = np.abs(np.einsum("fkd,fd->fk", tri - anchor[:, None], n)).max(axis=1)
    ok = (np.einsum("fd,fd->f", normals, n) >= NORMAL_COS) & (height <= FLAT_REL * size)
    flat = np.bincount(labels, weights=~ok, minlength=parts) == 0
    area = np.bincount(labels, weights=np.linalg.norm(face_cross(mesh.vertices, mesh.faces), axis=1), minlength=parts)
    if not flat.any():
        return None
    best = int(np.argmax(np.where(flat, area, -1.0)))
    return np.flatnonzero(labels == best), normals[first[best]]


def open_faces(mesh) -> np.ndarray:
    """(F,) bool: faces with all of the mesh's bounding box on or behind their plane (FLAT_REL),
    so nothing lies in front of them (the top of the highest object): a ray leaving one of their
    points into the half-space in front meets nothing."""
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    n = mesh.face_normals()
    ahead = (corners @ n.T).max(axis=0) - np.einsum("fd,fd->f", n, mesh.vertices[mesh.faces[:, 0]])
    return ahead <= FLAT_REL * float((hi - lo).max())


def scene_split(mesh, face: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, list] | None:
    """(which (n,) int64, [parts, ...]) for points on faces `face` (n,) with unit shading normals
    `normal` (n, 3) that face their face's way: which scene each traces in, 0 the whole mesh's
    and k the one of OcclusionScene parts [(vertices, faces)] number k - 1. The points of the
    mesh's largest flat part, where a quarter of the points or more lie (MIN_SHARE: a scene of
    their own pays), get the faces off that part; points of open_faces get no faces at all.
    None when no point is either."""
    if not len(face):
        return None
    which, scenes = np.zeros(len(face), dtype=np.int64), []
    facing = np.einsum("nd,nd->n", np.asarray(normal, dtype=np.float64), mesh.face_normals()[face]) >= NORMAL_COS
    flat = largest_flat_part(mesh)
    if flat is not None:
        off = np.ones(len(mesh.faces), dtype=bool)
        off[flat[0]] = False
        on = ~off[face] & facing
        if on.mean() >= MIN_SHARE:
            scenes.append([(mesh.vertices, mesh.faces[off])])
            which[on] = len(scenes)
    clear = open_faces(mesh)[face] & facing
    if clear.any():
        scenes.append([])
        which[clear] = len(scenes)
    return (which, scenes) if scenes else None
