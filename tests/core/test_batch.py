"""Batch builds: only what changed is baked; failures are rows, not crashes."""

import contextlib
import hashlib
import json
import os
import signal

import trimesh
from click.testing import CliRunner

from aobake.batch import process_asset, run_batch
from aobake.cli import main
from aobake.exchange.configfile import load_config
from aobake.progress import Progress
from aobake.scenes import box, icosphere
from tests.helpers.scenes import BATCH_DEFAULTS as SMALL
from tests.helpers.scenes import make_assets, mtimes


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


def one_asset(tmp_path, name="rock"):
    """A config of one asset named `name` (a 1-subdivision ball, resolution 32)."""
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 1), process=False).export(tmp_path / "ball.obj")
    cfg = tmp_path / "one.toml"
    cfg.write_text(SMALL + f'[[asset]]\nname = "{name}"\ninputs = ["ball.obj"]\n')
    return cfg


@contextlib.contextmanager
def time_limit(seconds: int):
    """Raise TimeoutError in the main thread after `seconds`: a FIFO open would block forever."""
    def expire(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_a_fifo_manifest_in_build_is_a_failed_row_not_a_hang(tmp_path):
    """batch opened BUILD/NAME/NAME_manifest.json with no regular-file check: a FIFO there hung
    batch and --dry-run, a link to /dev/zero read until the OOM killer. Now the asset is a
    failed row naming the file, at once."""
    cfg = one_asset(tmp_path)
    build = tmp_path / "build"
    (build / "rock").mkdir(parents=True)
    os.mkfifo(build / "rock" / "rock_manifest.json")
    for dry_run in (True, False):
        with time_limit(20):
            rows = run_batch(load_config(cfg), str(build), dry_run=dry_run, echo=lambda m: None)
        assert rows[0].status == "failed"
        assert "rock_manifest.json" in rows[0].reason and "FIFO" in rows[0].reason


def test_a_manifest_link_in_build_is_refused(tmp_path):
    """A manifest that is a link (to /dev/zero, or to any file outside BUILD) is never read."""
    cfg = one_asset(tmp_path)
    build = tmp_path / "build"
    (build / "rock").mkdir(parents=True)
    (tmp_path / "elsewhere.json").write_text("{}")
    (build / "rock" / "rock_manifest.json").symlink_to(tmp_path / "elsewhere.json")
    rows = run_batch(load_config(cfg), str(build), dry_run=True, echo=lambda m: None)
    assert rows[0].status == "failed" and "link" in rows[0].reason


def test_a_planted_asset_folder_link_does_not_redirect_the_bake(tmp_path):
    """BUILD/rock -> ../victim put all 11 outputs outside BUILD. Now the asset fails, and the
    folder the link names stays empty."""
    cfg = one_asset(tmp_path)
    build = tmp_path / "build"
    build.mkdir()
    victim = tmp_path / "victim"
    victim.mkdir()
    (build / "rock").symlink_to("../victim")
    rows = run_batch(load_config(cfg), str(build), echo=lambda m: None)
    assert rows[0].status == "failed" and "link" in rows[0].reason
    assert os.listdir(victim) == []


def test_a_dangling_lock_link_creates_no_file_outside_build(tmp_path):
    """A dangling BUILD/.rock.lock link made aobake create the file it names (O_CREAT follows
    links). Now the lock is opened with O_NOFOLLOW and the asset fails."""
    cfg = one_asset(tmp_path)
    build = tmp_path / "build"
    build.mkdir()
    target = tmp_path / "created-outside"
    (build / ".rock.lock").symlink_to(target)
    for dry_run in (True, False):
        rows = run_batch(load_config(cfg), str(build), dry_run=dry_run, echo=lambda m: None)
        assert rows[0].status == "failed" and ".rock.lock" in rows[0].reason
        assert not os.path.lexists(target)


def test_special_files_in_an_asset_folder_are_refused(tmp_path):
    """A FIFO or a link anywhere in BUILD/NAME (a map, a stray file) fails the asset before
    anything reads or writes there."""
    cfg = one_asset(tmp_path)
    build = tmp_path / "build"
    (build / "rock").mkdir(parents=True)
    os.mkfifo(build / "rock" / "rock_ao.exr")
    with time_limit(20):
        rows = run_batch(load_config(cfg), str(build), echo=lambda m: None)
    assert rows[0].status == "failed" and "rock_ao.exr" in rows[0].reason and "FIFO" in rows[0].reason


def test_a_file_named_by_many_assets_is_hashed_once(tmp_path, monkeypatch):
    """A 50 MB config (890k assets) spent 30% of its --dry-run re-hashing the same input file for
    every asset. Now each file is read once per batch, under any spelling of its path, and read
    again once its bytes change."""
    import aobake.batch as batch

    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 1), process=False).export(tmp_path / "ball.obj")
    cfg = tmp_path / "many.toml"
    cfg.write_text(SMALL + "".join(f'[[asset]]\nname = "a{i}"\ninputs = ["{p}"]\nsamples = {16 + i}\n'
                                   for i, p in enumerate(["ball.obj", "./ball.obj", str(tmp_path / "ball.obj")] * 4)))
    reads = []
    real = batch.sha256_file
    monkeypatch.setattr(batch, "sha256_file", lambda path: reads.append(path) or real(path))
    rows = run_batch(load_config(cfg), str(tmp_path / "build"), dry_run=True, echo=lambda m: None)
    assert [r.status for r in rows] == ["would bake"] * 12
    assert len(reads) == 1
    with open(tmp_path / "ball.obj", "a") as f:
        f.write("# changed\n")
    run_batch(load_config(cfg), str(tmp_path / "build"), dry_run=True, echo=lambda m: None)
    assert len(reads) == 2


class SwapAtDilate(Progress):
    """A real (silent) Progress that re-points the link `link` to `target` when the dilate stage
    starts: after the mesh was read, before the manifest is written."""

    def __init__(self, link, target):
        super().__init__(enabled=False)
        self.link, self.target = link, target

    def start(self, label, total, unit="rays"):
        if label == "dilate" and os.readlink(self.link) != str(self.target):
            tmp = str(self.link) + ".new"
            os.symlink(self.target, tmp)
            os.replace(tmp, self.link)
        super().start(label, total, unit)


def test_an_input_swapped_during_the_bake_writes_no_set_with_a_wrong_sha256(tmp_path):
    """After a symlink swap 1.5 s into a batch, the maps came from the old file and the manifest's
    sha256 from the new one. Now the inputs are hashed again after the bake: a change fails the
    asset and writes nothing, and a set that is written names the sha256 of the bytes baked."""
    cfg = one_asset(tmp_path)
    old, new = tmp_path / "old.obj", tmp_path / "new.obj"
    os.replace(tmp_path / "ball.obj", old)
    trimesh.Trimesh(*box([0, 0, 0], [1, 2, 1]), process=False).export(new)
    (tmp_path / "ball.obj").symlink_to(old)
    build = tmp_path / "build"
    asset = load_config(cfg)[0]
    row = process_asset(asset, str(build), progress=SwapAtDilate(tmp_path / "ball.obj", new), echo=lambda m: None)
    assert row.status == "failed" and "changed" in row.reason and "ball.obj" in row.reason
    assert not (build / "rock" / "rock_manifest.json").exists()
    row = process_asset(asset, str(build), echo=lambda m: None)  # the link now stays on new.obj
    assert row.status == "baked"
    manifest = json.loads((build / "rock" / "rock_manifest.json").read_text())
    assert manifest["inputs"][0]["sha256"] == hashlib.sha256(new.read_bytes()).hexdigest()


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


def test_a_batch_keeps_no_scene_or_parse_of_an_asset_it_has_baked(tmp_path):
    """An Embree scene (embreescene.shared_scene) and an OBJ parse (objasset.read_obj_input) serve
    one asset's re-reads; kept past it, a batch of large assets would hold the last ones' (a
    scene of a million triangles is hundreds of MB) while baking the next."""
    from aobake import embreescene
    from aobake.exchange import objasset

    rows = run_batch(load_config(one_asset(tmp_path)), str(tmp_path / "build"), echo=lambda m: None)
    assert [r.status for r in rows] == ["baked"]
    assert not embreescene._SCENES and not objasset._parsed
