"""Issue 26.5: --pack-into orm puts F into R of each glTF material's metallicRoughness texture."""

import json
import os

import numpy as np
import OpenImageIO as oiio
import pytest
from click.testing import CliRunner

from aobake.batch import bake_folder
from aobake.cli import main
from aobake.errors import ConfigError
from aobake.exchange.configfile import load_config
from aobake.exchange.gltfasset import read_asset
from aobake.exchange.gltfpack import sample_F
from tests.helpers.gltf_roundtrip import sample_bilinear, settings, sha, table_cup
from tests.helpers.scenes import gltf_validator_available, validate_glbs

RES = 128


def write_png(path, pixels: np.ndarray) -> None:
    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(w, h, c, "uint8")) and out.write_image(np.ascontiguousarray(pixels))
    out.close()


def read_u8(path) -> np.ndarray:
    inp = oiio.ImageInput.open(str(path))
    try:
        return np.asarray(inp.read_image(0, 0, 0, inp.spec().nchannels, "uint8"))
    finally:
        inp.close()


def textured_asset(folder, size: int = RES, tex_coord: int = 1):
    """table_cup as .gltf + .bin, its 'wood' material given a metallicRoughness texture (random
    8-bit RGB, `size` squared, an external mr.png) on TEXCOORD_`tex_coord`; 'glaze' has none."""
    src = table_cup(folder / "tc.gltf", how="bin")
    mr = np.random.default_rng(7).integers(0, 256, size=(size, size, 3), dtype=np.uint8)
    write_png(folder / "mr.png", mr)
    doc = json.loads(src.read_text())
    doc["images"].append({"uri": "mr.png"})
    doc["textures"].append({"source": len(doc["images"]) - 1, "sampler": 0})
    pbr = doc["materials"][0]["pbrMetallicRoughness"]
    pbr["metallicRoughnessTexture"] = {"index": len(doc["textures"]) - 1, "texCoord": tex_coord}
    pbr["metallicFactor"] = 0.8
    src.write_text(json.dumps(doc))
    return src, mr


def embedded(out, image_index: int) -> bytes:
    view = out.doc["bufferViews"][out.doc["images"][image_index]["bufferView"]]
    start = view.get("byteOffset", 0)
    return bytes(out.buffers[0][start:start + view["byteLength"]])


def test_orm_holds_F_in_R_and_the_inputs_G_B(tmp_path):
    """R of wood's new ORM image is F at the same texels (the image has the bake's size), G and B
    are mr.png's bytes; glaze (no metallicRoughness texture) gets R = F, G = B = 1 so its factors
    keep their meaning; both slots name the new image; the input is never written; 0 errors."""
    src, mr = textured_asset(tmp_path)
    inputs = [src, src.with_suffix(".bin"), tmp_path / "mr.png", tmp_path / "tc.gltf.tex.png"]
    before = [sha(p) for p in inputs]
    res = bake_folder([str(src)], str(tmp_path / "out"), settings(uv_set=1, uv="keep", pack_into="orm",
                                                                   resolution=RES))
    out = read_asset(res.files["glb"])
    F8 = np.round(res.bake.maps.F.astype(np.float64) * 255)
    wood, glaze = out.doc["materials"]
    for material, file, g_b in ((wood, "tc_ORM_2.png", mr[..., 1:]), (glaze, "tc_ORM.png", 255)):
        texture = material["occlusionTexture"]["index"]
        assert material["pbrMetallicRoughness"]["metallicRoughnessTexture"]["index"] == texture
        assert material["occlusionTexture"]["texCoord"] == 1
        assert material["pbrMetallicRoughness"]["metallicRoughnessTexture"].get("texCoord", 0) == 1
        image = out.doc["textures"][texture]["source"]
        assert out.doc["images"][image]["name"] == file
        beside = tmp_path / "out" / file
        assert beside.read_bytes() == embedded(out, image)
        pixels = read_u8(beside)
        assert np.array_equal(pixels[..., 0], F8), np.abs(pixels[..., 0] - F8).max()
        assert np.all(pixels[..., 1:3] == g_b)
    assert wood["pbrMetallicRoughness"]["metallicFactor"] == 0.8
    assert glaze["pbrMetallicRoughness"]["roughnessFactor"] == pytest.approx(0.7)
    assert [sha(p) for p in inputs] == before
    assert {e["file"] for e in res.manifest["gltf_asset"]["orm"]} == {"tc_ORM.png", "tc_ORM_2.png"}
    if gltf_validator_available():
        report = validate_glbs([res.files["glb"]])[0]
        assert report["errors"] == 0, report["messages"][:5]


def test_F_is_resampled_to_a_texture_of_another_size(tmp_path):
    """A 96² metallicRoughness texture under a 128² bake: R is F sampled bilinearly at its texel
    centres (an independent bilinear lookup agrees within 8-bit rounding away from the border)."""
    src, mr = textured_asset(tmp_path, size=96)
    res = bake_folder([str(src)], str(tmp_path / "out"), settings(uv_set=1, uv="keep", pack_into="orm",
                                                                   resolution=RES))
    pixels = read_u8(tmp_path / "out" / "tc_ORM_2.png")
    assert pixels.shape == (96, 96, 3) and np.array_equal(pixels[..., 1:], mr[..., 1:])
    centres = (np.stack(np.meshgrid(np.arange(96), np.arange(96)), axis=-1).reshape(-1, 2) + 0.5) / 96
    reference, _ = sample_bilinear(res.bake.maps.F.astype(np.float64), centres)
    inner = (centres > 1 / 96).all(axis=1) & (centres < 1 - 1 / 96).all(axis=1)
    got = pixels[..., 0].reshape(-1) / 255
    assert np.abs(got - reference)[inner].max() <= 0.5 / 255 + 1e-9


def test_sample_F_is_F_itself_at_its_own_size():
    F = np.random.default_rng(1).random((16, 16))
    assert np.array_equal(sample_F(F, 16, 16), F)
    assert np.allclose(sample_F(np.full((16, 16), 0.25), 7, 5), 0.25)


def test_a_texture_on_another_set_is_refused_before_the_bake(tmp_path):
    """wood's texture is on TEXCOORD_0 and the bake on TEXCOORD_1: F's texels are not its texels.
    Refused with one line naming the material and the sets, exit 2, no output folder."""
    src, _ = textured_asset(tmp_path, tex_coord=0)
    r = CliRunner().invoke(main, ["bake", str(src), "-o", str(tmp_path / "out"), "--uv-set", "1", "--uv", "keep",
                                  "--pack-into", "orm", "-r", "32", "-s", "4"])
    assert r.exit_code == 2, r.output
    assert "material 0 (wood)" in r.output and "TEXCOORD_0" in r.output and "TEXCOORD_1" in r.output
    assert not os.path.exists(tmp_path / "out")


def test_orm_needs_a_gltf_input(tmp_path):
    from aobake.pipeline import bake
    from aobake.scenes import demo_scene

    with pytest.raises(ConfigError, match="glTF/GLB input"):
        bake([], settings(pack_into="orm", resolution=32, samples=4), mesh=demo_scene())


def test_a_batch_config_takes_orm_as_it_is(tmp_path):
    """pack_into = "orm" in a config is the per-material packing, not a file beside the config:
    a batch writes the asset's ORM images as `bake --pack-into orm` does."""
    src, mr = textured_asset(tmp_path)
    cfg = tmp_path / "a.toml"
    cfg.write_text(f'[[asset]]\ninputs = ["{src.name}"]\npack_into = "orm"\nuv_set = 1\nuv = "keep"\n'
                   'resolution = 64\nsamples = 8\npadding = 2\n')
    assert load_config(str(cfg))[0].settings.pack_into == "orm"
    r = CliRunner().invoke(main, ["batch", str(cfg), "-o", str(tmp_path / "build"), "-q"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    pixels = read_u8(tmp_path / "build" / "tc" / "tc_ORM_2.png")
    assert np.array_equal(pixels[..., 1:], mr[..., 1:])


def test_an_embedded_texture_packs_too(tmp_path):
    """glaze's metallicRoughness texture is an image in the binary buffer (8², shared with its base
    colour): its new image keeps that image's G and B, and that image stays as it was."""
    src = table_cup(tmp_path / "tc.glb")
    before = sha(src)
    res = bake_folder([str(src)], str(tmp_path / "out0"), settings(uv_set=1, uv="keep", resolution=32))
    doc = json.loads(json.dumps(read_asset(str(src)).doc))
    doc["materials"][1]["pbrMetallicRoughness"]["metallicRoughnessTexture"] = {"index": 1, "texCoord": 1}
    asset = read_asset(str(src))
    from aobake.exchange.gltfasset import GltfAsset
    from aobake.exchange.gltfpack import packed_images, stored_pixels

    edited = GltfAsset(asset.path, doc, asset.buffers, asset.pieces)
    images = {p.name: p for p in packed_images(edited, res.bake.maps.F, "tc")}
    assert set(images) == {"tc_ORM.png", "tc_ORM_1.png"} and images["tc_ORM_1.png"].materials == (1,)
    (tmp_path / "orm1.png").write_bytes(images["tc_ORM_1.png"].png)
    pixels, stored = read_u8(tmp_path / "orm1.png"), stored_pixels(edited, 1)
    assert pixels.shape == stored.shape == (8, 8, 3) and np.array_equal(pixels[..., 1:], stored[..., 1:])
    assert np.array_equal(pixels[..., 0], np.round(sample_F(res.bake.maps.F, 8, 8) * 255))
    assert sha(src) == before
