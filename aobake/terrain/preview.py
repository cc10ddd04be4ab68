"""Pictures of a terrain bake: the surface shaded by its per-vertex F from a few views (ray cast
through the Embree adapter, so no GL is needed), one row per estimator."""

from __future__ import annotations

import numpy as np

from ._deps import camera_rays, first_hits, occlusion_scene, write_png8

VIEWS = ((35.0, 30.0), (150.0, 45.0), (-90.0, 65.0))  # (azimuth, elevation) degrees, +y up
BACKGROUND = 0.25


def render_vertex_F(mesh, F: np.ndarray, size: int = 320, views=VIEWS) -> np.ndarray:
    """(size, size * len(views), 3) float image: the mesh shaded by F (interpolated over each
    triangle from its vertices), gray background."""
    scene = occlusion_scene(mesh)
    F = np.asarray(F, dtype=np.float64)
    panels = []
    for az, el in views:
        o, d = camera_rays(scene.center, scene.radius, az, el, size)
        prim, u, v = first_hits(scene, o - scene.center, d)
        img = np.full(size * size, BACKGROUND)
        ok = prim >= 0
        corners = mesh.faces[prim[ok]]
        img[ok] = (1 - u[ok] - v[ok]) * F[corners[:, 0]] + u[ok] * F[corners[:, 1]] + v[ok] * F[corners[:, 2]]
        panels.append(np.repeat(img.reshape(size, size, 1), 3, axis=2))
    return np.concatenate(panels, axis=1)


def write_terrain_preview(path: str, result, size: int = 320) -> str:
    """PATH.png: one row of views per estimator baked (RT above density with --ao both)."""
    rows = [render_vertex_F(result.mesh, result.ao[m].F, size) for m in ("rt", "density") if m in result.ao]
    write_png8(path, np.clip(np.concatenate(rows, axis=0), 0, 1) ** (1 / 2.2))
    return path
