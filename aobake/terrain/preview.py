"""Pictures of a terrain bake: the surface shaded by its per-vertex F times a key light from a few
views (ray cast through the Embree adapter, so no GL is needed), a labelled row per estimator,
as the bake's contact sheet shows F: no display encoding, so a gray value is at most F."""

from __future__ import annotations

import numpy as np

from ._deps import KEY_AMBIENT, camera_rays, first_hits, grid, occlusion_scene, write_png8

VIEWS = ((35.0, 30.0), (150.0, 45.0), (-90.0, 65.0))  # (azimuth, elevation) degrees, +y up
BACKGROUND = 0.32  # the contact sheet's gray behind the views
ROW_LABELS = {"rt": "rt: ray traced\nF x key light", "density": "density: sampled from the density\nF x key light"}


def render_vertex_F(mesh, F: np.ndarray, size: int = 320, views=VIEWS) -> list[np.ndarray]:
    """(size, size, 3) float panels, one per view: the mesh shaded by F x (KEY_AMBIENT + (1 -
    KEY_AMBIENT) max(0, n . l)) with F and the normal n interpolated over each triangle from its
    vertices and turned to the eye, l towards the view's key light; gray background."""
    scene = occlusion_scene(mesh)
    F = np.asarray(F, dtype=np.float64)
    panels = []
    for az, el in views:
        o, d, light = camera_rays(scene.center, scene.radius, az, el, size)
        prim, u, v = first_hits(scene, o - scene.center, d)
        img = np.full(size * size, BACKGROUND)
        ok = prim >= 0
        c = mesh.faces[prim[ok]]
        w = np.stack([1 - u[ok] - v[ok], u[ok], v[ok]], axis=1)  # (n, 3) barycentrics
        f = np.einsum("nk,nk->n", w, F[c])
        n = np.einsum("nk,nkd->nd", w, mesh.normals[c])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        n *= np.where(np.einsum("nd,nd->n", n, d[ok]) > 0, -1.0, 1.0)[:, None]  # two-sided: face the eye
        img[ok] = f * (KEY_AMBIENT + (1 - KEY_AMBIENT) * np.maximum(n @ light, 0.0))
        panels.append(np.repeat(img.reshape(size, size, 1), 3, axis=2))
    return panels


def terrain_picture(result, size: int = 320) -> np.ndarray:
    """(h, w, 3) labelled grid: a column per view, a row per estimator baked (RT above density)."""
    methods = [m for m in ("rt", "density") if m in result.ao]
    cells = [render_vertex_F(result.mesh, result.ao[m].F, size) for m in methods]
    return grid(cells, [ROW_LABELS[m] for m in methods], [f"az {az:g}, el {el:g}" for az, el in VIEWS])


def write_terrain_preview(path: str, result, size: int = 320) -> str:
    """PATH.png: terrain_picture, 8-bit, values as they are (no gamma: F = 0.9 stays 0.9)."""
    write_png8(path, np.clip(terrain_picture(result, size), 0, 1))
    return path
