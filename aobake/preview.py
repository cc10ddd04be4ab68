"""Pictures of a bake: the model rendered with its baked F, from a few views.

Rendered by ray casting through Embree (no GL needed), so previews work on any machine.
"""

from __future__ import annotations

import numpy as np

from .images import write_png8
from .maps import Maps
from .mesh import Mesh
from .unwrap import Atlas

VIEWS = ((0.0, 20.0), (60.0, 25.0), (-120.0, 35.0))  # (azimuth, elevation) in degrees, +y up


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample (R, R[, c]) `image` at (n, 2) OBJ-convention uv (v = 0 bottom row), clamped."""
    res = image.shape[0]
    x = np.clip(uv[:, 0] * res - 0.5, 0, res - 1)
    y = np.clip((1.0 - uv[:, 1]) * res - 0.5, 0, res - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, res - 1), np.minimum(y0 + 1, res - 1)
    fx, fy = x - x0, y - y0
    if image.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def camera_rays(center, radius, azimuth, elevation, size: int):
    """Pinhole camera on a sphere around the scene, looking at its centre, +y up.

    Returns origins (size*size, 3) and unit directions (size*size, 3), float64, row-major from the top.
    """
    az, el = np.radians(azimuth), np.radians(elevation)
    forward = -np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    fov = np.radians(35.0)
    eye = center - forward * (radius * 1.1 / np.sin(fov / 2))
    s = (np.arange(size) + 0.5) / size * 2 - 1
    px, py = np.meshgrid(s, -s)
    t = np.tan(fov / 2)
    d = forward + (px.ravel()[:, None] * t) * right + (py.ravel()[:, None] * t) * up
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(eye, d.shape).copy(), d


def render_F(mesh: Mesh, atlas: Atlas, maps: Maps, size: int = 384, views=VIEWS) -> np.ndarray:
    """(size, size * len(views), 3) float image: the model shaded by F alone, gray background."""
    from .trace import OcclusionScene

    scene = OcclusionScene(mesh)
    panels = []
    for az, el in views:
        o, d = camera_rays(scene.center, scene.radius, az, el, size)
        hit = scene.scene.run((o - scene.center).astype(np.float32), d.astype(np.float32), output=1)
        prim = np.asarray(hit["primID"])
        img = np.full((size * size, 3), 0.18)
        ok = prim >= 0
        u, v = np.asarray(hit["u"])[ok], np.asarray(hit["v"])[ok]
        bary = np.column_stack([1 - u - v, u, v])
        uv = np.einsum("nk,nkd->nd", bary, atlas.uv[atlas.faces[prim[ok]]])
        img[ok] = bilinear(maps.F, uv)[:, None]
        panels.append(img.reshape(size, size, 3))
    return np.concatenate(panels, axis=1)


def write_preview(path: str, mesh: Mesh, atlas: Atlas, maps: Maps, size: int = 384) -> str:
    write_png8(path, render_F(mesh, atlas, maps, size) ** (1 / 2.2))
    return path
