"""End-to-end bakes of procedural scenes: outputs, conventions, determinism, CLI."""

import json
import os

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from aobake.batch import bake_folder
from aobake.cli import main
from aobake.config import BakeSettings
from aobake.exchange.images import read_image
from aobake.mesh import from_arrays
from aobake.scenes import combine, icosphere, quad

SMALL = dict(resolution=64, samples=64, quiet=True)


def floor_with_wall_at_v0():
    """A floor quad whose own UVs are (x, y) in [0, 1]², facing +z, and a wall along y = 0 (the
    v = 0 edge): F is lowest next to v = 0, which the OBJ convention puts at the image's bottom."""
    fv, ff, fuv = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], n=4)
    wall = quad([-1, 0, 0], [0, 0, 2], [3, 0, 0], n=2)  # plane y = 0, facing +y
    v, f = combine((fv, ff), wall[:2])
    uv = np.concatenate([fuv, np.full((len(wall[0]), 2), 0.5)])
    return from_arrays(v, f, uv=uv)


def write_mesh(tmp_path, v, f, name="scene.obj"):
    path = tmp_path / name
    trimesh.Trimesh(v, f, process=False).export(path)
    return str(path)


def test_outputs_and_uv_convention(tmp_path):
    mesh = floor_with_wall_at_v0()
    fv, ff, fuv = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], n=4)
    out = str(tmp_path / "out")
    result = bake_folder([], out, BakeSettings(uv="keep", name="floor", **SMALL), mesh=from_arrays(fv, ff, uv=fuv))
    assert result.bake.atlas.source == "mesh"  # valid UVs are kept
    res = bake_folder([], out, BakeSettings(uv="xatlas", name="scene", **SMALL), mesh=mesh)
    files = res.files
    for key in ("ao_exr", "F_png", "B_png", "stderr_exr", "obj", "glb", "manifest"):
        assert os.path.isfile(files[key]), key
    pixels, names = read_image(files["ao_exr"])
    assert names[:4] == ("R", "G", "B", "A") and pixels.shape == (64, 64, 5)
    covered = pixels[..., 4] > 0
    np.testing.assert_allclose(np.linalg.norm(pixels[covered][:, :3], axis=1), 1, atol=1e-5)
    assert not any(".tmp-" in n for n in os.listdir(out))
    manifest = json.load(open(files["manifest"]))
    assert manifest["counts"]["rays"] == manifest["counts"]["points"] * 64
    assert set(manifest["seconds"]) >= {"load", "unwrap", "raster", "trace", "dilate", "write"}


def test_obj_vt_points_at_the_texel_that_holds_its_f(tmp_path):
    """Read the OBJ back, sample NAME_F.png at each vertex's vt with v = 0 at the bottom row,
    and compare with F traced at the vertex itself: the conventions of bake and file agree."""
    mesh = floor_with_wall_at_v0()
    out = str(tmp_path / "out")
    res = bake_folder([], out, BakeSettings(resolution=128, samples=256, uv="xatlas", name="s", quiet=True,
                                     padding=4), mesh=mesh)
    F_img, _ = read_image(res.files["F_png"])
    obj = trimesh.load(res.files["obj"], process=False, force="mesh")
    uv = obj.visual.uv
    col = np.clip((uv[:, 0] * 128).astype(int), 0, 127)
    row = np.clip(((1 - uv[:, 1]) * 128).astype(int), 0, 127)
    F_at_vt = F_img[row, col, 0]
    near_wall = obj.vertices[:, 1] < 0.3
    on_floor = np.abs(obj.vertices[:, 2]) < 1e-9
    far = obj.vertices[:, 1] > 0.7
    assert F_at_vt[on_floor & near_wall].mean() < F_at_vt[on_floor & far].mean() - 0.1


def test_convex_object_is_open_everywhere_including_chart_borders(tmp_path):
    """Traced (a far-away second part keeps the unoccludable-part skip off): every covered
    texel of a convex object, chart borders included, is exactly 1."""
    far = (np.array([[1e3, 0, 0], [1e3 + 1, 0, 0], [1e3, 1, 0]]), np.array([[0, 1, 2]]))
    mesh = from_arrays(*combine(icosphere([0, 0, 0], 1.0, 2), far))
    res = bake_folder([], str(tmp_path), BakeSettings(**SMALL), mesh=mesh)
    assert res.manifest["trace"]["points_skipped_unoccludable"] == 0
    F = res.bake.maps.F[res.bake.maps.coverage]
    assert F.size > 500 and np.all(F == 1.0)


def test_unoccludable_parts_are_not_traced(tmp_path):
    sphere = icosphere([0, 0, 0], 1.0, 2)
    alone = bake_folder([], str(tmp_path / "a"), BakeSettings(**SMALL), mesh=from_arrays(*sphere))
    assert alone.manifest["counts"]["rays"] == 0
    assert np.all(alone.bake.maps.F[alone.bake.maps.coverage] == 1) and np.all(alone.bake.maps.stderr == 0)
    cov = alone.bake.maps.coverage
    n = alone.bake.texels.normal
    np.testing.assert_allclose(alone.bake.maps.B[cov], (n / np.linalg.norm(n, axis=1, keepdims=True))[
        np.searchsorted(np.flatnonzero(cov.ravel()), alone.bake.texels.texel)], atol=1e-6)
    # a floor 0.5 below: the sphere is traced when the floor is within max distance, not beyond
    floor = quad([-3, -3, -1.5], [6, 0, 0], [0, 6, 0], 2)[:2]
    mesh = from_arrays(*combine(sphere, floor))
    near = bake_folder([], str(tmp_path / "b"), BakeSettings(max_distance=1.0, **SMALL), mesh=mesh)
    far = bake_folder([], str(tmp_path / "c"), BakeSettings(max_distance=0.4, **SMALL), mesh=mesh)
    assert near.manifest["trace"]["points_skipped_unoccludable"] == 0
    # beyond 0.4 neither sees the other, and both are convex (a plane is): nothing to trace
    assert far.manifest["trace"]["points_skipped_unoccludable"] == len(far.bake.texels)
    assert far.manifest["counts"]["rays"] == 0



def test_same_seed_same_maps_any_thread_count(tmp_path):
    mesh = floor_with_wall_at_v0()
    one = bake_folder([], str(tmp_path / "a"), BakeSettings(threads=1, **SMALL), mesh=mesh).bake.maps
    two = bake_folder([], str(tmp_path / "b"), BakeSettings(threads=2, **SMALL), mesh=mesh).bake.maps
    for a, b in ((one.F, two.F), (one.B, two.B), (one.stderr, two.stderr)):
        assert np.array_equal(a, b)


def test_gutter_is_filled_within_padding(tmp_path):
    mesh = floor_with_wall_at_v0()
    maps = bake_folder([], str(tmp_path), BakeSettings(padding=3, **SMALL), mesh=mesh).bake.maps
    from scipy.ndimage import distance_transform_cdt

    d = distance_transform_cdt(~maps.coverage, metric="chessboard")
    gutter = (d > 0) & (d <= 3)
    assert gutter.any() and np.all(maps.F[gutter] > 0)
    np.testing.assert_allclose(np.linalg.norm(maps.B[gutter], axis=-1), 1, atol=1e-5)
    assert np.all(maps.F[d > 3] == 0)


def test_supersample_averages_points(tmp_path):
    mesh = floor_with_wall_at_v0()
    res = bake_folder([], str(tmp_path), BakeSettings(supersample=2, **SMALL), mesh=mesh)
    assert len(res.bake.texels) > res.bake.maps.coverage.sum() * 2  # more points than texels
    assert res.manifest["counts"]["rays"] == len(res.bake.texels) * 64


# --- CLI ---------------------------------------------------------------------------------------

def test_cli_bake_writes_files(tmp_path):
    mesh = floor_with_wall_at_v0()
    path = write_mesh(tmp_path, mesh.vertices, mesh.faces)
    out = tmp_path / "o"
    r = CliRunner().invoke(main, ["bake", path, "-o", str(out), "-r", "32", "-s", "16", "-q"])
    assert r.exit_code == 0, r.output
    assert {"scene_ao.exr", "scene_F.png", "scene.glb", "scene_manifest.json"} <= set(os.listdir(out))


@pytest.mark.parametrize("args, message", [
    (["missing.obj"], "no such file"),
    (["{bad}"], "non-finite"),
    (["{ok}", "-r", "0"], "-r must be"),
    (["{ok}", "-s", "0"], "-s must be"),
    (["{ok}", "-r", "1000000"], "-r must be"),
    (["{ok}", "--uv", "keep"], "--uv keep"),
])
def test_cli_bad_input_one_line_exit_2_no_output(tmp_path, args, message):
    ok = write_mesh(tmp_path, *icosphere([0, 0, 0], 1, 1), name="ok.obj")
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    args = [a.format(ok=ok, bad=bad) for a in args]
    out = tmp_path / "o"
    r = CliRunner().invoke(main, ["bake", *args, "-o", str(out), "-q"])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.output.strip().splitlines() if line]
    assert len(lines) == 1 and message in lines[0]
    assert not out.exists() or not os.listdir(out)


def test_cli_version_and_help():
    runner = CliRunner()
    r = runner.invoke(main, ["--version"])
    assert r.exit_code == 0 and "aobake" in r.output
    for command in main.commands:
        r = runner.invoke(main, [command, "--help"])
        assert r.exit_code == 0 and "Usage" in r.output, command


def test_glb_carries_uvs_and_occlusion_texture(tmp_path):
    mesh = floor_with_wall_at_v0()
    res = bake_folder([], str(tmp_path), BakeSettings(**SMALL), mesh=mesh)
    scene = trimesh.load(res.files["glb"])
    geom = next(iter(scene.geometry.values()))
    assert geom.visual.uv is not None and len(geom.visual.uv) == len(res.bake.atlas.uv)
    # glTF's UV origin is the top-left: v_gltf = 1 - v_obj (trimesh flips it back on load)
    np.testing.assert_allclose(geom.visual.uv, res.bake.atlas.uv, atol=1e-6)
    assert geom.visual.material.occlusionTexture is not None


def test_demo_command_bakes_the_scene_and_writes_its_preview(tmp_path):
    """`aobake demo` (what `make demo` runs, smaller): every output of a bake named demo and the
    preview picture; the scene has open and occluded texels, so its mean F lies strictly inside (0, 1)."""
    out = tmp_path / "demo"
    args = ["demo", "-o", str(out), "--resolution", "64", "--samples", "16", "-q", "--no-terrain"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    for name in ("demo_ao.exr", "demo_F.png", "demo_B.png", "demo.glb", "demo.obj", "demo_manifest.json",
                 "demo_preview.png"):
        assert (out / name).is_file(), name
    manifest = json.loads((out / "demo_manifest.json").read_text())
    assert manifest["settings"]["name"] == "demo" and 0.0 < manifest["F"]["mean"] < 1.0


def test_obj_material_shows_F_as_it_is(tmp_path):
    """Issue 16: the OBJ's material used NAME_F.png (linear F) as its diffuse map; Blender reads
    map_Kd as sRGB colour, so F = 0.5 showed as albedo 0.21. The MTL now names NAME_F_preview.png,
    F sRGB-encoded: decoding it as a viewer does gives F back to 8-bit precision."""
    res = bake_folder([], str(tmp_path), BakeSettings(**SMALL), mesh=floor_with_wall_at_v0())
    with open(res.files["mtl"]) as f:
        assert f"map_Kd {res.bake.name}_F_preview.png" in f.read()
    pixels, _ = read_image(res.files["F_preview_png"])
    encoded = pixels[..., 0].astype(np.float64)
    decoded = np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)
    F = res.bake.maps.F.astype(np.float64)
    # 8-bit rounding moves the code by at most half a step, 0.5 / 255; the decoding's slope
    # d(linear)/d(code) = 2.4 / 1.055 * ((code + 0.055) / 1.055)^1.4 is largest at code 1: 2.275
    assert np.abs(decoded - F).max() <= 0.5 / 255 * 2.275 + 1e-6
    assert res.manifest["files"]["F_preview_png"] == f"{res.bake.name}_F_preview.png"
