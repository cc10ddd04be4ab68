"""Texture sets on UDIM tiles: a material whose own UVs lie on tiles 1001 and 1002 bakes its set
one tile after another (NAME_SET_F.1001.png, ...: a UDIM bake's names), beside a material on one
tile; every tile's F matches a disk's analytic F, and the manifest lists the set's tiles."""

import logging
import math
import os

import numpy as np
import pygltflib
import pytest

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.errors import InputError
from aobake.exchange.images import read_image
from tests.helpers.scenes import gltf_validator_available, validate_glbs
from tests.helpers.uvscenes import (
    baked_set_preview,
    disk_F,
    disk_part,
    square_part,
    write_material_gltf,
    write_material_obj,
)

R = 64
SAMPLES = 256
SIDE = 2.0  # the tiled material's squares: 2 x 2, each filling its tile
DISKS = {1001: (3.0, 0.5, 0.5), 1002: (8.0, 0.3, 0.5)}  # tile: the square's x0, the disk's height and radius
SEGMENTS = 256  # the disks' faces (disk_part)


def tile_square(number):
    """The tiled material's square of tile `number` (u + 1 on tile 1002) and the disk over its centre,
    whose UVs (no area) sit inside the same tile."""
    x0, h, a = DISKS[number]
    shift = number - 1001
    v, f, uv = disk_part(x0 + SIDE / 2, SIDE / 2, a, h, SEGMENTS)
    return [square_part(x0, 0.0, SIDE, lambda x, y: ((x - x0) / SIDE + shift, y / SIDE)),
            (v, f, uv + [shift + 0.5, 0.5])]


def materials():
    """'small': a unit square far from everything (F = 1) on tile 1001; 'tiled': a square on each
    of tiles 1001 and 1002, each under its own disk."""
    return {"small": [square_part(-20.0, 0.0, 1.0)], "tiled": tile_square(1001) + tile_square(1002)}


def settings(**kw):
    return BakeSettings(**{"resolution": R, "samples": SAMPLES, "padding": 0, "quiet": True, "use_cache": False,
                           **kw})


def check_tile(path, number):
    """F of one tile against the disk's: the mean error over the inner texels and the 2 x 2 at the
    centre within 4 sigma (Bernoulli rays: sigma <= 1/2 / sqrt(SAMPLES))."""
    F = read_image(str(path))[0][..., 0].astype(np.float64)
    assert F.shape == (R, R)
    x0, h, a = DISKS[number]
    c = (np.arange(R) + 0.5) / R
    u, v = np.meshgrid(c, 1 - c)  # row 0 is the top: v = 1
    exact = disk_F(np.hypot(x0 + SIDE * u - (x0 + SIDE / 2), SIDE * v - SIDE / 2), h, a)
    inner = np.zeros(F.shape, bool)
    inner[1:-1, 1:-1] = True
    sigma = 0.5 / math.sqrt(SAMPLES)
    assert abs((F - exact)[inner].mean()) < 4 * sigma / math.sqrt(inner.sum()) + 1e-3, number
    centre = np.s_[R // 2 - 1:R // 2 + 1, R // 2 - 1:R // 2 + 1]
    assert abs(F[centre].mean() - exact[centre].mean()) < 4 * sigma / 2, number
    assert abs(exact[centre].mean() - (1 - a * a / (h * h + a * a))) < 0.01  # the on-axis F, near the centre


@pytest.mark.parametrize("mode", ["material", "auto"])
def test_a_set_on_udim_tiles_bakes_each_tile(tmp_path, mode):
    src = write_material_obj(tmp_path / "pair.obj", materials())
    out = tmp_path / "out"
    result = bake_folder([src], str(out), settings(texture_sets=mode))
    sets = {e["name"]: e for e in result.manifest["texture_sets"]}
    assert list(sets) == ["small", "tiled"]
    # the tiled set's UV area is its two tiles (2 of 8 world units²): 32 texels per unit at -r 64,
    # which the small square (1 of 1) reaches at R / 2
    assert (sets["tiled"]["resolution"], sets["small"]["resolution"]) == (R, R // 2)
    assert sets["tiled"]["udim"] == {"tiles": [1001, 1002], "faces": {"1001": 2 + SEGMENTS, "1002": 2 + SEGMENTS}}
    assert "udim" not in sets["small"] and "udim" not in result.manifest
    assert sets["tiled"]["texels_covered"] == 2 * R * R
    assert result.manifest["counts"]["texels_covered"] == 2 * R * R + (R // 2) ** 2
    assert result.manifest["counts"]["rays"] == SAMPLES * (2 * R * R + (R // 2) ** 2)
    assert [u["tile"] for u in sets["tiled"]["uv"]] == [1001, 1002]
    baked = [t for r in result.bake.sets.values() for t in (r.tiles.values() if r.tiles else [r])]
    assert len(baked) == 3  # each tile once: a tiled set's own sums are not counted beside its tiles
    assert abs(result.manifest["seconds"]["trace"] - sum(t.seconds["trace"] for t in baked)) <= 1e-4
    names = set(os.listdir(out))
    for number in DISKS:
        for kind in ("F.{}.png", "ao.{}.exr", "B.{}.png", "stderr.{}.exr", "latlong.{}.exr"):
            assert f"pair_tiled_{kind.format(number)}" in names
        assert result.files[f"tiled.F_png.{number}"] == str(out / f"pair_tiled_F.{number}.png")
        check_tile(out / f"pair_tiled_F.{number}.png", number)
    assert "pair_tiled_F.png" not in names and "pair_small_F.png" in names and "pair_F.1001.png" not in names
    small = read_image(str(out / "pair_small_F.png"))[0][..., 0]
    assert small.min() > 1 - 1e-3  # the disks are 22 units away: less than 1e-5 of the hemisphere
    mtl = (out / "pair.mtl").read_text()  # as a UDIM bake's OBJ: the material shows its first tile
    assert "map_Ka pair_tiled_F.1001.png" in mtl and "map_Ka pair_small_F.png" in mtl
    gltf = pygltflib.GLTF2().load(result.files["glb"])  # glTF has no tiles: the tiled material has no AO
    assert [(m.name, m.occlusionTexture is not None) for m in gltf.materials] == [("small", True), ("tiled", False)]


def test_a_gltf_set_on_tiles_leaves_its_material_out_of_the_glb(tmp_path, caplog):
    src = write_material_gltf(tmp_path / "pair.glb", materials(), name="pair")
    out = tmp_path / "out"
    with caplog.at_level(logging.WARNING, logger="aobake"):
        result = bake_folder([src], str(out), settings(samples=64, texture_sets="material"))
    warned = [r.getMessage() for r in caplog.records if "UDIM tiles" in r.getMessage()]
    assert warned and "tiled (1001, 1002)" in warned[0] and "pair_tiled_F.<UDIM>.png" in warned[0]
    assert {f"pair_tiled_F.{n}.png" for n in DISKS} <= set(os.listdir(out))
    gltf = pygltflib.GLTF2().load(result.files["glb"])
    small, tiled = gltf.materials
    assert tiled.occlusionTexture is None  # glTF cannot point at tiles
    image = gltf.images[gltf.textures[small.occlusionTexture.index].source]
    view = gltf.bufferViews[image.bufferView]
    blob = gltf.binary_blob()
    assert blob[view.byteOffset:view.byteOffset + view.byteLength] == (out / "pair_small_F.png").read_bytes()
    if gltf_validator_available():
        report = validate_glbs([result.files["glb"]])[0]
        assert report["errors"] == 0, report


def test_a_tile_with_no_texel_fails_with_no_output(tmp_path):
    """Tile 1002 holds only a disk with no UV area: once tile 1001 is baked, the bake of 1002
    covers no texel and fails; nothing of the folder is written. --strict-uv refuses the tiles
    (UVs outside [0, 1]) before any work."""
    empty = {"small": [square_part(-20.0, 0.0, 1.0)], "tiled": [tile_square(1001)[0], tile_square(1002)[1]]}
    src = write_material_obj(tmp_path / "empty.obj", empty)
    with pytest.raises(InputError, match="covers no texel"):
        bake_folder([src], str(tmp_path / "out"), settings(samples=4, texture_sets="material"))
    assert not (tmp_path / "out").exists()
    src = write_material_obj(tmp_path / "pair.obj", materials())
    with pytest.raises(InputError, match=r"material tiled's UVs: texture coordinates leave \[0, 1\]"):
        bake_folder([src], str(tmp_path / "strict"), settings(samples=4, texture_sets="material", strict_uv=True))
    assert not (tmp_path / "strict").exists()


def test_preview_and_compare_read_a_tiled_set(tmp_path):
    """`aobake preview` shows each of a tiled set's tiles in its own slot of the one mosaic (small,
    then tiles 1001 and 1002, row by row from the bottom), each face's UVs in its own tile's slot;
    `compare` reads the set's tiles as NAME_SET_ao.<UDIM>.exr."""
    from click.testing import CliRunner

    from aobake.cli import main

    src, out, inputs = baked_set_preview(tmp_path, materials(), settings(samples=16))
    ao = {k: read_image(str(out / f"pair_{k}.exr"))[0][..., 3] for k in ("small_ao", "tiled_ao.1001", "tiled_ao.1002")}
    F = inputs.maps.F
    assert F.shape == (2 * R, 2 * R)
    np.testing.assert_array_equal(F[R:, :R], np.repeat(np.repeat(ao["small_ao"], 2, axis=0), 2, axis=1))
    np.testing.assert_array_equal(F[R:, R:], ao["tiled_ao.1001"])
    np.testing.assert_array_equal(F[:R, :R], ao["tiled_ao.1002"])
    corners = inputs.atlas.uv[inputs.atlas.faces]
    x = inputs.mesh.vertices[inputs.atlas.vmapping[inputs.atlas.faces]][..., 0].mean(axis=1)
    on_1001, on_1002 = (x > 2.9) & (x < 5.1), x > 7.9  # the squares and their disks
    assert (corners[on_1001][..., 0] >= 0.5).all() and (corners[on_1001][..., 1] <= 0.5).all()
    assert (corners[on_1002][..., 0] <= 0.5).all() and (corners[on_1002][..., 1] >= 0.5).all()
    again = tmp_path / "again"
    bake_folder([src], str(again), settings(samples=16))
    run = CliRunner().invoke(main, ["compare", str(out / "pair_tiled_ao.<UDIM>.exr"),
                                    str(again / "pair_tiled_ao.<UDIM>.exr")])
    assert run.exit_code == 0 and "MAE 0.0000" in run.output, run.output
