"""Per-vertex bakes: F and B stored on the mesh's vertices, no atlas, no texels.

The lecture's rule: with good tessellation per-vertex values are enough. Each vertex's value is
the area-weighted average over its surroundings: every face contributes, for each of its
corners, the point at the centroid of that corner's barycentric dual cell (the quad corner,
edge mid-points and face centroid; barycentrics (11/18, 7/36, 7/36)), weighted by a third of
the face's area.
"""

from __future__ import annotations

import numpy as np

from .maps import PointSums, unit
from .mesh import Mesh
from .surface import Texels, surface_points

DUAL_CELL_CENTROID = np.array([11 / 18, 7 / 36, 7 / 36])


def vertex_points(mesh: Mesh) -> tuple[Texels, np.ndarray, np.ndarray]:
    """Surface points for a per-vertex bake.

    Returns texels (3F points; pixel = point index, the sample key), owner (3F,) int64 vertex
    each point belongs to, weight (3F,) float64 (a third of its face's area).
    """
    n_faces = len(mesh.faces)
    face = np.repeat(np.arange(n_faces), 3)
    corner = np.tile(np.arange(3), n_faces)
    bary = np.empty((3 * n_faces, 3))
    for k in range(3):  # corner k gets the big weight, the others share the rest
        sel = corner == k
        bary[sel] = np.roll(DUAL_CELL_CENTROID, k)
    tri = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    texels = surface_points(mesh, np.arange(3 * n_faces, dtype=np.int64), face, bary, 1, 1)
    return texels, mesh.faces.reshape(-1), np.repeat(area / 3.0, 3)


def reduce_to_vertices(owner: np.ndarray, weight: np.ndarray, sums: PointSums, n_vertices: int):
    """Area-weighted per-vertex F (V,), unit B (V, 3) and standard error (V,)."""
    w_total = np.bincount(owner, weights=weight, minlength=n_vertices)
    F_point = sums.clear / np.maximum(sums.total, 1)
    F = np.bincount(owner, weights=weight * F_point, minlength=n_vertices) / np.maximum(w_total, 1e-300)
    direction = np.stack([np.bincount(owner, weights=weight * sums.direction[:, d] / np.maximum(sums.total, 1),
                                      minlength=n_vertices) for d in range(3)], axis=-1)
    normal = np.stack([np.bincount(owner, weights=weight * sums.normal[:, d], minlength=n_vertices)
                       for d in range(3)], axis=-1)
    B = unit(np.where(np.linalg.norm(direction, axis=1, keepdims=True) > 0, direction, normal))
    # standard error of the weighted mean of independent point estimates
    var_point = F_point * (1 - F_point) / np.maximum(sums.total - 1, 1)
    var = np.bincount(owner, weights=weight**2 * var_point, minlength=n_vertices) / np.maximum(w_total, 1e-300) ** 2
    return F.astype(np.float32), B.astype(np.float32), np.sqrt(var).astype(np.float32)
