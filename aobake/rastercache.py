"""Rasterizations kept in the atlas cache: a re-bake of a layout reads its texel points back.

Which texels a layout covers, and where on the surface, depends only on the mesh, the atlas and
the raster's arguments (aobake.raster), so the points' pixels, faces and barycentrics (40 bytes
a texel) are stored under a key of all of them, and a re-bake computes only their surface
attributes from the mesh again. The bunny at 1024²: 0.98 s to rasterize, 0.2 s read back.
"""

from __future__ import annotations

import numpy as np

from .atlas import Atlas
from .cache import content_key
from .mesh import Mesh
from .progress import NULL_PROGRESS
from .raster import raster_points
from .surface import Texels, surface_points

RASTER_FORMAT = 1  # bump when aobake.raster's rules change (coverage, overlaps, wraps): stored ones are then not read


def cached_rasterize(mesh: Mesh, atlas: Atlas, resolution: int, supersample: int = 1, progress=NULL_PROGRESS,
                     tile: int | None = None, only: np.ndarray | None = None, cache=None) -> Texels:
    """raster.rasterize's Texels, its points read from `cache` (an aobake.cache.Cache, or None:
    rasterized) when a bake of the same layout stored them, else rasterized and stored."""
    key = raster_key(mesh, atlas, resolution, supersample, tile, only) if cache is not None else None
    found = stored_points(cache.load("raster", key), mesh, resolution * supersample) if key else None
    if found is None:
        found = raster_points(mesh, atlas, resolution, supersample, progress, tile, only)
        if key and len(found[0]):
            cache.store("raster", key, dict(zip(("pixel", "face", "bary"), found)))
    pixel, face, bary = found
    return surface_points(mesh, pixel, face, bary, resolution, supersample)


def raster_key(mesh: Mesh, atlas: Atlas, resolution: int, supersample: int, tile, only) -> str:
    """The cache key of a rasterization: the mesh's content key, the atlas's UVs and faces, the
    face mask and the arguments, under RASTER_FORMAT."""
    arrays = {"geometry": np.frombuffer(bytes.fromhex(mesh.geometry_key), np.uint8), "uv": atlas.uv,
              "atlas_faces": atlas.faces, "only": np.zeros(0, bool) if only is None else np.asarray(only, bool)}
    return content_key("raster", arrays, {"resolution": int(resolution), "supersample": int(supersample),
                                          "tile": tile or 0, "format": RASTER_FORMAT})


def stored_points(a: dict | None, mesh: Mesh, fine: int) -> tuple | None:
    """(pixel (n,) int64 ascending, face (n,) int64 of `mesh`, bary (n, 3) float64) of a stored
    rasterization on a fine x fine grid, or None when absent or inconsistent with the mesh and
    grid: an entry is checked, never trusted."""
    if a is None or set(a) != {"pixel", "face", "bary"}:
        return None
    pixel, face, bary = a["pixel"], a["face"], a["bary"]
    n = len(pixel)
    ok = (pixel.dtype == face.dtype == np.int64 and bary.dtype == np.float64 and pixel.shape == face.shape == (n,)
          and bary.shape == (n, 3) and n > 0 and 0 <= int(pixel.min()) and int(pixel.max()) < fine * fine
          and 0 <= int(face.min()) and int(face.max()) < len(mesh.faces) and bool(np.isfinite(bary).all())
          and bool((np.diff(pixel) >= 0).all()))
    return (pixel, face, bary) if ok else None
