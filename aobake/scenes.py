"""Procedural scenes with known answers (tests, benchmarks) and the built-in demo scene.  [pure]"""

from __future__ import annotations

import numpy as np

from .mesh import Mesh, from_arrays


def quad(corner, edge_u, edge_v, n: int = 1):
    """(vertices, faces, uv) of an n x n grid on the parallelogram corner + s*edge_u + t*edge_v.

    Faces wind counter-clockwise seen from the side edge_u x edge_v points to.
    """
    grid_s, grid_t = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    s, t = grid_s.ravel(), grid_t.ravel()
    v = np.asarray(corner, float) + s[:, None] * np.asarray(edge_u, float) + t[:, None] * np.asarray(edge_v, float)
    i = np.arange(n)[None, :] + (n + 1) * np.arange(n)[:, None]
    i = i.ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + n + 2], 1), np.stack([i, i + n + 2, i + n + 1], 1)])
    return v, faces, np.column_stack([s, t])


def box(lo, hi, inward: bool = False):
    """(vertices, faces) of an axis-aligned box, normals outward (or inward)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return corners, (faces[:, ::-1] if inward else faces)


def icosphere(center, radius: float, subdivisions: int = 3):
    """(vertices, faces) of a sphere, outward normals."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices) + np.asarray(center, float), np.asarray(s.faces)


def combine(*parts) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate (vertices, faces[, ...]) parts into one (vertices, faces)."""
    vs, fs, offset = [], [], 0
    for p in parts:
        vs.append(p[0])
        fs.append(p[1] + offset)
        offset += len(p[0])
    return np.concatenate(vs), np.concatenate(fs)


def demo_scene() -> Mesh:
    """Objects standing on a ground plane: a sphere, a box, an arch and a pillar close to a wall,
    so there are contact shadows, a crevice, an overhang and open convex parts."""
    import trimesh

    parts = [
        quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], n=8),  # ground, facing +y
        icosphere([-1.2, 0.8, 0.6], 0.8, 4),
        box([0.4, 0.0, 0.2], [1.6, 1.2, 1.4]),
        box([-2.8, 0.0, -2.6], [2.8, 2.0, -2.2]),  # back wall
        box([-0.6, 0.0, -2.1], [-0.2, 1.6, -1.7]),  # pillar close to the wall
    ]
    arch = trimesh.creation.annulus(r_min=0.55, r_max=0.9, height=0.5)
    arch.apply_translation([1.4, 0.0, -1.0])  # a ring standing on its edge, half sunk: an arch
    parts.append((np.asarray(arch.vertices), np.asarray(arch.faces)))
    v, f = combine(*parts)
    return from_arrays(v, f, name="demo")
