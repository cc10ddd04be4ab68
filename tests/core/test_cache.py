"""Atlas cache: reused when everything that decides it is equal, rebuilt when anything changed
or the entry is damaged."""

import logging

import numpy as np
import pytest

from aobake.cache import Cache
from aobake.mesh import from_arrays
from aobake.progress import NULL_PROGRESS
from aobake.scenes import combine, icosphere, quad
from aobake.unwrap import UnwrapOptions, atlas_key, make_atlas


@pytest.fixture
def mesh():
    return from_arrays(*combine(quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 3)[:2], icosphere([0.5, 0.5, 0.6], 0.3, 2)))


def unwrap(mesh, cache, options=None, resolution=128):
    return make_atlas(mesh, "xatlas", resolution, NULL_PROGRESS, options or UnwrapOptions(), cache)


def test_second_unwrap_reuses_the_atlas(mesh, tmp_path, monkeypatch):
    cache = Cache(str(tmp_path))
    first = unwrap(mesh, cache)
    assert len(list(tmp_path.rglob("*.npz"))) == 1
    import aobake.unwrap as unwrap_module

    def no_xatlas(*a, **k):
        raise AssertionError("xatlas ran although the cache holds this atlas")

    monkeypatch.setattr(unwrap_module, "xatlas_atlas", no_xatlas)
    second = unwrap(mesh, cache)
    for a, b in ((first.vmapping, second.vmapping), (first.faces, second.faces), (first.uv, second.uv)):
        assert np.array_equal(a, b)


def test_changed_mesh_never_reuses_a_stale_atlas(mesh, tmp_path):
    cache = Cache(str(tmp_path))
    unwrap(mesh, cache)
    shifted = mesh.vertices.copy()
    shifted[mesh.vertices[:, 0] > 0.5, 2] += 1e-3
    moved = from_arrays(shifted, mesh.faces, normals=mesh.normals)
    assert atlas_key(moved, 128, UnwrapOptions()) != atlas_key(mesh, 128, UnwrapOptions())
    unwrap(moved, cache)
    assert len(list(tmp_path.rglob("*.npz"))) == 2


@pytest.mark.parametrize("change", [dict(padding=4), dict(piece_faces=64), dict(max_iterations=2),
                                    dict(brute_force=True)])
def test_changed_option_never_reuses_a_stale_atlas(mesh, tmp_path, change):
    cache = Cache(str(tmp_path))
    unwrap(mesh, cache)
    unwrap(mesh, cache, UnwrapOptions(**change))
    assert len(list(tmp_path.rglob("*.npz"))) == 2
    unwrap(mesh, cache, resolution=256)
    assert len(list(tmp_path.rglob("*.npz"))) == 3


@pytest.mark.parametrize("damage", ["truncate", "garbage", "other_key", "wrong_faces", "collapsed", "one_chart_flat"])
def test_damaged_entry_is_detected_and_rebuilt(mesh, tmp_path, damage, caplog):
    cache = Cache(str(tmp_path))
    good = unwrap(mesh, cache)
    (path,) = tmp_path.rglob("*.npz")
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:100])
    elif damage == "garbage":
        path.write_bytes(b"not a zip file at all")
    elif damage == "other_key":
        data = dict(np.load(path))
        data["__key__"] = np.array("0" * 64)
        np.savez(open(path, "wb"), **data)
    elif damage == "wrong_faces":
        data = dict(np.load(path))
        data["faces"] = data["faces"][::-1].copy()
        np.savez(open(path, "wb"), **data)
    else:  # issue 30.15: collapsed UVs in the entry were trusted, and every rebake then failed
        data = dict(np.load(path))
        if damage == "collapsed":
            data["uv"] = np.full_like(data["uv"], 0.5)
        else:  # the quad's 18 faces (of 338) flattened onto a line
            data["uv"][data["faces"][:18].ravel(), 1] = 0.25
        np.savez(open(path, "wb"), **data)
    with caplog.at_level(logging.WARNING, logger="aobake"):
        again = unwrap(mesh, cache)
    assert "rebuilding" in caplog.text
    assert np.array_equal(again.vmapping[again.faces], mesh.faces)
    assert np.array_equal(again.uv, good.uv)  # xatlas is deterministic: the rebuilt atlas is the same
