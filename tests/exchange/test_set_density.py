"""Texture sets at their own resolution by texel density, for OBJ and glTF inputs: two squares
with their own [0, 1] UVs, one of 4x the world area, the bigger under a disk of known F."""

import logging
import math
import os

import numpy as np
import pygltflib
import pytest
from click.testing import CliRunner

from aobake.batch import bake_folder
from aobake.cli import main
from aobake.config import BakeSettings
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
H = A = 0.5  # the disk over the big square's centre: height and radius (F = 1/2 under its centre)
BIG = 2.0  # the big square's side: 4x the small one's area, so half its density at one resolution


def materials():
    """'small': a unit square far from everything (F = 1); 'big': a 2 x 2 square whose centre
    (4, 1) lies under the disk (in the same material, with no UV area)."""
    return {"small": [square_part(-20.0, 0.0, 1.0)],
            "big": [square_part(3.0, 0.0, BIG), disk_part(3.0 + BIG / 2, BIG / 2, A, H)]}


def settings(**kw):
    return BakeSettings(**{"resolution": R, "samples": SAMPLES, "padding": 0, "quiet": True, "use_cache": False,
                           **kw})


def texel_F(path):
    """(r, r) F of a set's NAME_SET_F.png and the (r, r, 2) UV of its texel centres (OBJ's v up)."""
    F = read_image(str(path))[0][..., 0].astype(np.float64)
    r = len(F)
    c = (np.arange(r) + 0.5) / r
    u, v = np.meshgrid(c, 1 - c)
    return F, np.stack([u, v], axis=-1)


def check_maps(out, name):
    """F of each set against the analytic one: 1 on the small square; under the disk, the mean
    error and the 2 x 2 texels at the centre within 4 sigma of their means."""
    small, _ = texel_F(out / f"{name}_small_F.png")
    assert small.shape == (R // 2, R // 2)
    assert small.min() > 1 - 1e-3  # the disk is 17 units away: less than 1e-5 of the hemisphere
    big, uv = texel_F(out / f"{name}_big_F.png")
    assert big.shape == (R, R)
    x, y = 3.0 + BIG * uv[..., 0], BIG * uv[..., 1]
    exact = disk_F(np.hypot(x - 4.0, y - 1.0), H, A)
    inner = np.zeros(big.shape, bool)
    inner[1:-1, 1:-1] = True
    sigma = 0.5 / math.sqrt(SAMPLES)
    assert abs((big - exact)[inner].mean()) < 4 * sigma / math.sqrt(inner.sum()) + 1e-3
    centre = big[R // 2 - 1:R // 2 + 1, R // 2 - 1:R // 2 + 1].mean()
    assert abs(centre - exact[R // 2 - 1:R // 2 + 1, R // 2 - 1:R // 2 + 1].mean()) < 4 * sigma / 2
    assert abs(centre - 0.5) < 4 * sigma / 2 + 1e-3


def test_obj_materials_bake_a_set_each_by_density(tmp_path):
    src = write_material_obj(tmp_path / "pair.obj", materials())
    out = tmp_path / "out"
    result = bake_folder([src], str(out), settings())
    sets = {e["name"]: e for e in result.manifest["texture_sets"]}
    assert list(sets) == ["small", "big"] and sets["small"]["material"] == "small"
    # no --texel-density: the big square needs most (32 texels per unit at -r 64) and gets R;
    # the small one reaches those 32 at R / 2 and is not made larger
    assert (sets["big"]["resolution"], sets["small"]["resolution"]) == (R, R // 2)
    assert sets["big"]["texels_per_unit"] == pytest.approx(R / BIG)
    assert sets["small"]["texels_per_unit"] == pytest.approx(R / 2)
    assert sets["big"]["world_area"] == pytest.approx(BIG * BIG)  # the disk has no UV area: not counted
    assert result.manifest["settings"]["resolution"] == R
    # the manifest's counts are every set's: 32² + 64² texels covered (padding 0, squares filling [0, 1]²)
    assert [e["texels_covered"] for e in sets.values()] == [(R // 2) ** 2, R * R]
    assert result.manifest["counts"]["texels_covered"] == (R // 2) ** 2 + R * R
    assert result.manifest["counts"]["rays"] == SAMPLES * ((R // 2) ** 2 + R * R)
    check_maps(out, "pair")
    # NAME.mtl: each input material keeps its Kd and points map_Ka at its own set's F
    mtl = (out / "pair.mtl").read_text()
    blocks = {b.split("\n", 1)[0]: b for b in mtl.split("newmtl ")[1:]}
    assert "map_Ka pair_small_F.png" in blocks["small"] and "Kd 0.8 0.8 0.8" in blocks["small"]
    assert "map_Ka pair_big_F.png" in blocks["big"]
    assert not os.path.exists(out / "pair_F.png")
    # NAME.glb: one primitive per set over the mesh's own UVs, its material at its own set's F
    gltf = pygltflib.GLTF2().load(result.files["glb"])
    blob = gltf.binary_blob()
    (mesh,) = gltf.meshes
    assert [gltf.materials[p.material].name for p in mesh.primitives] == ["small", "big"]
    for prim, label in zip(mesh.primitives, ("small", "big")):
        texture = gltf.materials[prim.material].occlusionTexture
        assert texture.texCoord == 0
        view = gltf.bufferViews[gltf.images[gltf.textures[texture.index].source].bufferView]
        assert blob[view.byteOffset:view.byteOffset + view.byteLength] == (out / f"pair_{label}_F.png").read_bytes()
        # the primitive holds its set's faces: 2 for the small square, 2 + the disk's for the big one
        assert gltf.accessors[prim.indices].count == 3 * sets[label]["faces"]
    if gltf_validator_available():
        report = validate_glbs([result.files["glb"]])[0]
        assert report["errors"] == 0, report


def test_gltf_sets_of_two_sizes_round_trip(tmp_path):
    src = write_material_gltf(tmp_path / "pair.glb", materials())
    out = tmp_path / "out"
    result = bake_folder([src], str(out), settings())
    sets = {e["name"]: e for e in result.manifest["texture_sets"]}
    assert (sets["big"]["resolution"], sets["small"]["resolution"]) == (R, R // 2)
    assert (sets["small"]["material"], sets["big"]["material"]) == (0, 1)
    check_maps(out, "pair")
    gltf = pygltflib.GLTF2().load(result.files["glb"])
    blob = gltf.binary_blob()
    for material, label in zip(gltf.materials, ("small", "big")):
        image = gltf.images[gltf.textures[material.occlusionTexture.index].source]
        view = gltf.bufferViews[image.bufferView]
        assert blob[view.byteOffset:view.byteOffset + view.byteLength] == (out / f"pair_{label}_F.png").read_bytes()
    if gltf_validator_available():
        report = validate_glbs([result.files["glb"]])[0]
        assert report["errors"] == 0, report


def test_named_density_and_a_warning_when_r_cannot_reach_it(tmp_path, caplog):
    src = write_material_obj(tmp_path / "pair.obj", materials())
    # big=8: 8 texels per unit over its 2 units are 16 texels, which -r 64 / 4 reaches (not below 32
    # in any case: 32); small: the asset's 100 needs -r 100 > 64: R and a warning with the numbers
    s = settings(samples=4, texel_density=("100", "b*=8"))
    with caplog.at_level(logging.WARNING, logger="aobake"):
        result = bake_folder([src], str(tmp_path / "out"), s)
    sets = {e["name"]: e for e in result.manifest["texture_sets"]}
    assert (sets["big"]["resolution"], sets["small"]["resolution"]) == (32, R)
    assert sets["big"]["target_texels_per_unit"] == 8 and sets["small"]["target_texels_per_unit"] == 100
    assert sets["small"]["texels_per_unit"] == pytest.approx(R)
    warned = [r.getMessage() for r in caplog.records if "texture set small" in r.getMessage()]
    assert warned and "64 texels per scene unit at -r 64, less than the 100 asked for (it needs -r 100" in warned[0]
    # big=16: 32 texels over its 2 units, so R / 2; small has no entry and no asset D: the density
    # the neediest set reaches at R (big's 32 per unit), which R / 2 gives it
    manifest = bake_folder([src], str(tmp_path / "again"), settings(samples=4, texel_density=("big=16",))).manifest
    sets = {e["name"]: e for e in manifest["texture_sets"]}
    assert (sets["big"]["resolution"], sets["small"]["resolution"]) == (32, 32)
    assert sets["small"]["target_texels_per_unit"] == pytest.approx(R / BIG)
    # an entry for the set's file-safe name is found behind an asset D too ("Big part" -> Big_part)
    named = {"small": materials()["small"], "Big part": materials()["big"]}
    src = write_material_obj(tmp_path / "named.obj", named)
    s = settings(samples=4, texel_density=("40", "Big_part=16"))
    manifest = bake_folder([src], str(tmp_path / "named"), s).manifest
    sets = {e["name"]: e for e in manifest["texture_sets"]}
    assert (sets["Big_part"]["target_texels_per_unit"], sets["small"]["target_texels_per_unit"]) == (16, 40)
    assert (sets["Big_part"]["resolution"], sets["small"]["resolution"]) == (32, 64)


def test_preview_and_compare_read_sets_of_two_sizes(tmp_path):
    """`aobake preview` shows the sets as one bake: one mosaic of both maps (the small set's texels
    repeated to the big one's size), each face's UVs on its own set's slot; `compare` reads a set's map."""
    src, out, inputs = baked_set_preview(tmp_path, materials(), settings(samples=16))
    small = read_image(str(out / "pair_small_ao.exr"))[0][..., 3]
    big = read_image(str(out / "pair_big_ao.exr"))[0][..., 3]
    F = inputs.maps.F
    assert F.shape == (2 * R, 2 * R)  # 2 x 2 slots of the big set's size, the first row at the bottom
    np.testing.assert_array_equal(F[R:, :R], np.repeat(np.repeat(small, 2, axis=0), 2, axis=1))
    np.testing.assert_array_equal(F[R:, R:], big)
    # every face's UVs lie in its set's slot: the small square's in u, v < 1/2, the big one's u > 1/2
    corners = inputs.atlas.uv[inputs.atlas.faces]
    x = inputs.mesh.vertices[inputs.atlas.vmapping[inputs.atlas.faces]][..., 0].mean(axis=1)
    baked = np.ptp(corners, axis=1).max(axis=1) > 0  # the disk's faces have no UV area
    assert (corners[(x < -10) & baked] <= 0.5).all() and (corners[(x > 0) & baked][..., 0] >= 0.5).all()
    sheet = tmp_path / "sheet.png"
    r = CliRunner().invoke(main, ["preview", str(out), "-o", str(sheet), "--size", "64", "-q"])
    assert r.exit_code == 0, r.output
    assert read_image(str(sheet))[0].shape[1] > 64 * 4
    again = tmp_path / "again"
    bake_folder([src], str(again), settings(samples=16))
    r = CliRunner().invoke(main, ["compare", str(out / "pair_small_ao.exr"), str(again / "pair_small_ao.exr")])
    assert r.exit_code == 0 and "MAE 0.0000" in r.output, r.output  # the same seed: the same F


def test_a_materials_mirrored_island_keeps_its_set_but_a_stack_does_not(tmp_path):
    """'big' fills [0, 1]^2 with two unit squares and mirrors a third, half-size one onto an
    eighth of it: those texels are shared (baked by the mean, counted) and the texture sets stay;
    --strict-uv refuses them. A material stacked wholly on itself (every texel covered twice) is
    unwrapped under --uv auto and baked by the mean under --uv keep."""
    mirrored = {"small": [square_part(-20.0, 0.0, 1.0)],
                "big": [square_part(3.0, 0.0, 1.0, lambda x, y: ((x - 3.0) / 2, y)),
                        square_part(5.0, 0.0, 1.0, lambda x, y: (0.5 + (x - 5.0) / 2, y)),
                        square_part(7.0, 0.0, 0.5, lambda x, y: (1.0 - (x - 7.0) / 2, y))]}
    src = write_material_obj(tmp_path / "mirror.obj", mirrored)
    manifest = bake_folder([src], str(tmp_path / "out"), settings(samples=4)).manifest
    sets = {e["name"]: e for e in manifest["texture_sets"]}
    assert (R // 4 - 2) * (R // 2 - 2) <= sets["big"]["uv"]["overlapping_texels"] <= (R // 4 + 2) * (R // 2 + 2)
    assert sets["big"]["uv_area"] == pytest.approx(1.0, rel=0.02)  # 1.125 of UV area, an eighth of it twice
    assert sets["small"]["uv"]["overlapping_texels"] == 0
    assert "uv" not in manifest  # was the first set's ('small': none shared) as if the whole bake's
    strict = bake_folder([src], str(tmp_path / "strict"), settings(samples=4, strict_uv=True)).manifest
    assert "texture_sets" not in strict and strict["atlas"]["source"] == "xatlas"
    stacked = {"small": [square_part(-20.0, 0.0, 1.0)],
               "big": [square_part(3.0, 0.0, 1.0), square_part(5.0, 0.0, 1.0)]}
    src = write_material_obj(tmp_path / "stack.obj", stacked)
    auto = bake_folder([src], str(tmp_path / "auto"), settings(samples=4)).manifest
    assert "texture_sets" not in auto and auto["atlas"]["source"] == "xatlas"
    keep = bake_folder([src], str(tmp_path / "keep"), settings(samples=4, uv="keep")).manifest
    assert [e["name"] for e in keep["texture_sets"]] == ["small", "big"]


def test_a_baked_set_keeps_its_point_count_not_its_points(tmp_path):
    """Sets bake one after another: once baked, a set holds its maps and the count of its points,
    not the points themselves (a slice would have kept views of the whole arrays alive, so every
    set baked so far stayed in memory: 4.1 GB peak for 6 x 2048²)."""
    from aobake.pipeline import bake

    src = write_material_obj(tmp_path / "pair.obj", materials())
    result = bake([src], settings(samples=16))
    assert set(result.sets) == {"small", "big"}
    for part in result.sets.values():
        assert len(part.texels) == 0 and part.texels.position.base is None
        assert part.n_points == part.maps.coverage.sum() > 0  # one point per covered texel: padding 0, no overlap
    assert result.extra["counts"]["points"] == sum(p.n_points for p in result.sets.values())
