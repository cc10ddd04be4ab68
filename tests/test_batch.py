"""Batch builds: only what changed is baked; failures are rows, not crashes."""

import os

import trimesh
from click.testing import CliRunner

from aobake.batch import run_batch
from aobake.cli import main
from aobake.exchange.configfile import load_config
from aobake.scenes import box, combine, icosphere, quad

SMALL = "[defaults]\nresolution = 32\nsamples = 16\npadding = 2\n"


def make_assets(tmp_path, bad: bool = False):
    meshes = tmp_path / "meshes"
    meshes.mkdir(exist_ok=True)
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 1), process=False).export(meshes / "ball.obj")
    trimesh.Trimesh(*box([0, 0, 0], [1, 2, 1]), process=False).export(meshes / "crate.ply")
    floor = quad([-2, -2, 0], [4, 0, 0], [0, 4, 0], 2)[:2]
    trimesh.Trimesh(*combine(floor, icosphere([0, 0, 1], 0.5, 1)), process=False).export(meshes / "scene.obj")
    (meshes / "broken.obj").write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    text = SMALL + "".join(f'[[asset]]\ninputs = ["meshes/{n}"]\n' for n in ("ball.obj", "crate.ply", "scene.obj"))
    if bad:
        text += '[[asset]]\ninputs = ["meshes/broken.obj"]\n'
    cfg = tmp_path / "assets.toml"
    cfg.write_text(text)
    return cfg


def mtimes(folder):
    return {os.path.join(d, f): os.stat(os.path.join(d, f)).st_mtime_ns
            for d, _, files in os.walk(folder) for f in files}


def test_second_build_bakes_nothing_and_touches_nothing(tmp_path):
    cfg = make_assets(tmp_path)
    build = str(tmp_path / "build")
    rows = run_batch(load_config(cfg), build, echo=lambda m: None)
    assert [r.status for r in rows] == ["baked"] * 3
    before = mtimes(build)
    rows = run_batch(load_config(cfg), build, echo=lambda m: None)
    assert [r.status for r in rows] == ["up to date"] * 3
    assert mtimes(build) == before


def test_one_changed_setting_rebakes_that_asset_alone(tmp_path):
    cfg = make_assets(tmp_path)
    build = str(tmp_path / "build")
    run_batch(load_config(cfg), build, echo=lambda m: None)
    cfg.write_text(cfg.read_text().replace('inputs = ["meshes/crate.ply"]\n',
                                           'inputs = ["meshes/crate.ply"]\nsamples = 32\n'))
    rows = run_batch(load_config(cfg), build, echo=lambda m: None)
    assert [r.status for r in rows] == ["up to date", "baked", "up to date"]
    assert rows[1].reason == "setting changed: samples 16 -> 32"


def test_changed_input_bytes_rebake_and_dry_run_says_why(tmp_path):
    cfg = make_assets(tmp_path)
    build = str(tmp_path / "build")
    run_batch(load_config(cfg), build, echo=lambda m: None)
    ball = tmp_path / "meshes" / "ball.obj"
    ball.write_text(ball.read_text().replace("v ", "v  ", 1))  # same geometry, other bytes
    messages = []
    rows = run_batch(load_config(cfg), build, dry_run=True, echo=messages.append)
    assert [r.status for r in rows] == ["would bake", "up to date", "up to date"]
    assert "input changed" in rows[0].reason and "ball.obj" in messages[0]
    rows = run_batch(load_config(cfg), build, echo=lambda m: None)
    assert [r.status for r in rows] == ["baked", "up to date", "up to date"]


def test_forced_rebake_keeps_unchanged_files_untouched(tmp_path):
    """Same bytes, same file: a forced rebake rewrites only the manifest (it holds timings).

    Regression: OpenImageIO stamped each EXR with its write time to the second, so a rebake in
    another second rewrote every EXR (and this test failed now and then under load). The
    rebake here is more than a second later on purpose."""
    import time

    cfg = make_assets(tmp_path)
    build = str(tmp_path / "build")
    run_batch(load_config(cfg), build, echo=lambda m: None)
    before = mtimes(build)
    time.sleep(1.1)
    run_batch(load_config(cfg), build, force=True, echo=lambda m: None)
    after = mtimes(build)
    changed = {os.path.basename(p) for p in after if after[p] != before.get(p)}
    assert changed == {"ball_manifest.json", "crate_manifest.json", "scene_manifest.json"}


def test_corrupt_mesh_is_one_failed_row_and_exit_code_1(tmp_path):
    cfg = make_assets(tmp_path, bad=True)
    build = tmp_path / "build"
    r = CliRunner().invoke(main, ["batch", str(cfg), "-o", str(build), "-q"])
    assert r.exit_code == 1, r.output
    lines = r.output.strip().splitlines()
    assert sum(" baked " in line for line in lines) == 3
    (failed,) = [line for line in lines if "failed" in line and "broken" in line]
    assert "non-finite" in failed
    assert "3 baked, 1 failed" in lines[-1]
    assert not (build / "broken").exists() or not os.listdir(build / "broken")


def test_bake_config_flag_and_command_line_override(tmp_path):
    cfg = tmp_path / "one.toml"
    mesh = tmp_path / "m.obj"
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 1), process=False).export(mesh)
    cfg.write_text('resolution = 32\nsamples = 8\ninputs = ["m.obj"]\nname = "ball"\n')
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", "--config", str(cfg), "-o", str(out), "-s", "4", "-q"])
    assert r.exit_code == 0, r.output
    import json

    manifest = json.load(open(out / "ball_manifest.json"))
    assert manifest["settings"]["resolution"] == 32 and manifest["settings"]["samples"] == 4


def test_dry_run_names_the_setting_when_the_same_file_is_spelled_another_way(tmp_path):
    """Regression (issue 16): with only `samples` changed and the same mesh named through a
    symlinked folder, `--dry-run` said "input changed"; the old manifest's input is the same file
    with the same bytes, so the reason is the setting."""
    cfg = make_assets(tmp_path)
    build = str(tmp_path / "build")
    run_batch(load_config(cfg), build, echo=lambda m: None)
    (tmp_path / "linked").symlink_to(tmp_path / "meshes", target_is_directory=True)
    cfg.write_text(cfg.read_text().replace('inputs = ["meshes/ball.obj"]\n',
                                           'inputs = ["linked/ball.obj"]\nsamples = 32\n'))
    rows = run_batch(load_config(cfg), build, dry_run=True, echo=lambda m: None)
    assert [r.status for r in rows] == ["would bake", "up to date", "up to date"]
    assert rows[0].reason == "setting changed: samples 16 -> 32"


def test_a_batch_config_packs_into_a_texture_beside_it(tmp_path):
    """Issue 29: `pack_into = "orm.png"` in an [[asset]] was an unknown key; it is a path, read
    relative to the config like the meshes, and the asset's NAME_ORM.png keeps the G and B
    channels of that texture exactly (8-bit v is 16-bit v * 257)."""
    import numpy as np
    import OpenImageIO as oiio

    from aobake.exchange.images import read_image

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    verts = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    mesh = trimesh.Trimesh(verts, [[0, 1, 2], [0, 2, 3]], process=False,
                           visual=trimesh.visual.TextureVisuals(uv=[[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]]))
    mesh.export(meshes / "tile.obj")
    tex = np.random.default_rng(5).integers(0, 256, size=(16, 16, 3), dtype=np.uint8)
    out = oiio.ImageOutput.create(str(tmp_path / "orm.png"))
    assert out.open(str(tmp_path / "orm.png"), oiio.ImageSpec(16, 16, 3, "uint8")) and out.write_image(tex)
    out.close()
    cfg = tmp_path / "assets.toml"
    cfg.write_text(SMALL + '[[asset]]\ninputs = ["meshes/tile.obj"]\nuv = "keep"\npack_into = "orm.png"\n')
    assert load_config(str(cfg))[0].settings.pack_into == str(tmp_path / "orm.png")
    r = CliRunner().invoke(main, ["batch", str(cfg), "-o", str(tmp_path / "build"), "-q"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    packed, _ = read_image(str(tmp_path / "build" / "tile" / "tile_ORM.png"))
    assert np.array_equal(np.round(packed[..., 1:] * 65535), tex[..., 1:].astype(np.float64) * 257)
