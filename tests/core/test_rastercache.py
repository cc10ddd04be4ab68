"""aobake.rastercache: a layout's texel points kept in the atlas cache and read back."""

from __future__ import annotations

import numpy as np
import pytest

from aobake import rastercache
from aobake.atlas import Atlas
from aobake.cache import Cache
from aobake.mesh import from_arrays
from aobake.raster import rasterize
from aobake.scenes import icosphere


def sphere_with_uvs():
    """An icosphere with spherical UVs (seams and all: what matters is that they are the mesh's)."""
    v, f = icosphere([0, 0, 0], 1.0, 2)
    u = 0.5 + np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi)
    uv = np.column_stack([u, 0.5 + np.arcsin(np.clip(v[:, 2], -1, 1)) / np.pi])
    mesh = from_arrays(v, f, uv=uv)
    return mesh, Atlas(np.arange(len(mesh.vertices)), mesh.faces, mesh.uv, "mesh")


def counted_points(monkeypatch) -> list:
    calls: list = []
    real = rastercache.raster_points
    monkeypatch.setattr(rastercache, "raster_points", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    return calls


def same_texels(a, b) -> None:
    for name in ("pixel", "face", "bary", "position", "normal", "geo_normal"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_a_second_rasterization_of_a_layout_is_read_back(tmp_path, monkeypatch):
    mesh, atlas = sphere_with_uvs()
    calls = counted_points(monkeypatch)
    cache = Cache(str(tmp_path))
    first = rastercache.cached_rasterize(mesh, atlas, 32, cache=cache)
    again = rastercache.cached_rasterize(mesh, atlas, 32, cache=cache)
    assert calls == [32]
    same_texels(first, again)
    same_texels(first, rasterize(mesh, atlas, 32))  # what the cache holds is the rasterization itself
    rastercache.cached_rasterize(mesh, atlas, 64, cache=cache)  # another grid, another key
    rastercache.cached_rasterize(mesh, atlas, 32, supersample=2, cache=cache)
    assert calls == [32, 64, 32]


@pytest.mark.parametrize("damage", ["face", "pixel", "bary", "keys"])
def test_a_stored_rasterization_is_checked_not_trusted(tmp_path, monkeypatch, damage):
    mesh, atlas = sphere_with_uvs()
    cache = Cache(str(tmp_path))
    first = rastercache.cached_rasterize(mesh, atlas, 32, cache=cache)
    key = rastercache.raster_key(mesh, atlas, 32, 1, None, None)
    entry = cache.load("raster", key)
    if damage == "face":
        entry["face"][0] = len(mesh.faces)
    elif damage == "pixel":
        entry["pixel"] = entry["pixel"][::-1].copy()
    elif damage == "bary":
        entry["bary"][3, 1] = np.nan
    else:
        entry["extra"] = entry["face"]
    cache.store("raster", key, entry)
    calls = counted_points(monkeypatch)
    same_texels(first, rastercache.cached_rasterize(mesh, atlas, 32, cache=cache))
    assert calls == [32]


def test_another_mesh_on_the_same_uvs_is_another_key():
    mesh, atlas = sphere_with_uvs()
    moved = from_arrays(mesh.vertices * 2.0, mesh.faces, uv=mesh.uv)
    only = np.zeros(len(mesh.faces), bool)
    only[:10] = True
    key = rastercache.raster_key
    keys = {key(mesh, atlas, 32, 1, None, None), key(moved, atlas, 32, 1, None, None),
            key(mesh, atlas, 32, 1, 1002, None), key(mesh, atlas, 32, 1, None, only)}
    assert len(keys) == 4
