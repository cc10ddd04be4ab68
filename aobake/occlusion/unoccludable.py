"""What a scene does not need traced: faces that nothing can occlude.  [pure]

A connected part that is convex (every one of its vertices lies on or behind every one of its
faces' planes) cannot occlude itself: every ray leaving one of its faces into the open
half-space stays in front of that face's plane, where none of the part is. If, in addition,
every other part is farther than the maximum ray distance, the part's F is exactly 1 and its B
the shading normal, with no rays at all. The same argument over the whole mesh: when every
vertex lies on or behind every face's plane, no face occludes any other, however many parts.
"""

from __future__ import annotations

import numpy as np

from ..mesh import Mesh
from ..topology import face_components

MAX_PAIR_TESTS = 50_000_000  # vertices x faces per part; larger parts are traced, not tested


def is_convex_part(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> bool:
    """Every vertex on or behind every face plane (tolerance 1e-9 of the part's size)."""
    if len(vertices) * len(faces) > MAX_PAIR_TESTS:
        return False
    tol = 1e-9 * float(np.ptp(vertices, axis=0).max())
    anchor = vertices[faces[:, 0]]
    few = vertices[:: max(1, len(vertices) // 64)]  # most meshes fail on a few vertices: test those first
    if (normals @ few.T - np.einsum("fd,fd->f", normals, anchor)[:, None] > tol).any():
        return False
    step = max(1, MAX_PAIR_TESTS // 20 // max(len(vertices), 1))
    for s in range(0, len(faces), step):
        n = normals[s:s + step]
        d = n @ vertices.T - np.einsum("fd,fd->f", n, anchor[s:s + step])[:, None]  # (faces, vertices)
        if (d > tol).any():
            return False
    return True


def unoccludable_faces(mesh: Mesh, max_distance: float) -> np.ndarray:
    """(F,) bool: faces of convex parts with no other part within `max_distance`."""
    n_faces = len(mesh.faces)
    if is_convex_part(mesh.vertices, mesh.faces, mesh.face_normals()):
        return np.ones(n_faces, dtype=bool)
    if np.isinf(max_distance):  # no other part is out of an unbounded ray's reach: nothing more to skip
        return np.zeros(n_faces, dtype=bool)
    labels = face_components(mesh)
    order = np.argsort(labels, kind="stable")
    starts = np.flatnonzero(np.r_[True, labels[order][1:] != labels[order][:-1]])
    tri = mesh.vertices[mesh.faces[order]]
    lo = np.minimum.reduceat(tri.min(axis=1), starts)  # (parts, 3) bounding boxes
    hi = np.maximum.reduceat(tri.max(axis=1), starts)
    normals = mesh.face_normals()
    out = np.zeros(len(mesh.faces), dtype=bool)
    for i, (a, b) in enumerate(zip(starts, np.r_[starts[1:], len(order)])):
        if len(starts) > 1:
            # box-to-box distance is a lower bound of the parts' distance: a safe test
            gap = np.maximum(0.0, np.maximum(lo - hi[i], lo[i] - hi))
            gap[i] = np.inf
            if np.linalg.norm(gap, axis=1).min() <= max_distance:
                continue
        sel = order[a:b]
        used, local = np.unique(mesh.faces[sel], return_inverse=True)
        if is_convex_part(mesh.vertices[used], local.reshape(-1, 3), normals[sel]):
            out[sel] = True
    return out
