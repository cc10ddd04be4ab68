"""Integrity and security (issue 15): a bake folder is all or nothing, no file is written outside
its folder, nothing hostile ends in a traceback or a hang. One test per case of the issue; the
integrity catalogue of docs/guarantees.md names them."""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from aobake.cli import main
from aobake.errors import InputError, OutputError
from aobake.exchange.atomic import remove_stale, transaction
from aobake.exchange.bakeread import verify_checksums
from aobake.exchange.buildfolder import asset_lock
from aobake.exchange.configfile import load_config
from aobake.exchange.images import png_chunks, read_image, write_exr, write_png16
from tests.helpers.gltf_builder import GltfBuilder
from tests.helpers.processes import assert_prompt_exit, ball, read_until, start_bake
from tests.helpers.scenes import REPO, moving_sphere_glb, sphere_over_floor

TINY = ["-r", "16", "-s", "4", "--padding", "1", "-q", "--no-cache"]


def run(args, **kw):
    r = CliRunner().invoke(main, [str(a) for a in args], **kw)
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exc_info
    return r


def cli(args, limit_bytes: int | None = None, **kw):
    """`aobake ARGS` in a subprocess (signals, file-size limits); returns the CompletedProcess."""
    code = "import sys; from aobake.cli import main; sys.argv = ['aobake'] + sys.argv[1:]; main()"
    if limit_bytes is not None:
        code = (f"import resource; resource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, {limit_bytes})); "
                + code)
    env = kw.pop("env", dict(os.environ, PYTHONPATH=str(REPO)))
    kw.setdefault("timeout", 180)
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env,
                          **kw)


def one_line_error(stderr: str) -> bool:
    lines = stderr.strip().splitlines()
    return len(lines) == 1 and "Traceback" not in stderr


def tree(folder: Path) -> dict:
    """{relative path: bytes} of every file under `folder`."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def temporaries(folder: Path) -> list:
    return [p for p in folder.rglob("*") if ".tmp-" in p.name]


# --- confinement ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def keyframes(tmp_path_factory):
    """A small keyframe bake (a sphere rising over a floor): its folder and NAME_keyframes.json."""
    root = tmp_path_factory.mktemp("keys")
    glb = moving_sphere_glb(root / "bob.glb")
    out = root / "bake"
    r = run(["bake-anim", glb, "-o", out, "-k", "2", "-r", "16", "-s", "4", "--padding", "1", "-q"])
    assert r.exit_code == 0, r.output
    return out, out / "bob_keyframes.json"


def hostile_copy(tmp_path, keyframes, **changes) -> Path:
    """The keyframe bake copied to tmp_path/keys with its manifest changed."""
    folder, manifest = keyframes
    dest = tmp_path / "keys"
    dest.mkdir()
    for f in folder.iterdir():
        (dest / f.name).write_bytes(f.read_bytes())
    doc = json.loads(manifest.read_text())
    for key, value in changes.items():
        if key == "files":
            doc["keyframes"][0]["files"]["ao_exr"] = value
        else:
            doc[key] = value
    path = dest / manifest.name
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("name", ["../../../X", "/tmp/aobake-abs-X", "anim\u0000", "a/b", ".."])
def test_interpolate_refuses_a_hostile_keyframe_name(tmp_path, keyframes, name):
    """interpolate --fps built frame paths from the manifest's `name`: '../../../X' wrote above -o,
    an absolute name anywhere, and a trailing NUL made OpenImageIO write to the path cut there
    (a text file became an EXR). Keyframe manifests travel with assets: the name is refused."""
    manifest = hostile_copy(tmp_path, keyframes, name=name)
    victim = tmp_path / "keys" / "anim"  # what the NUL-cut name would overwrite
    victim.write_text("precious")
    before = tree(tmp_path)
    r = run(["interpolate", manifest, "--fps", "2", "-o", tmp_path / "frames"])
    assert r.exit_code == 2 and "name" in r.output, r.output
    assert tree(tmp_path) == before and not Path("/tmp/aobake-abs-X_f0000_ao.exr").exists()


@pytest.mark.parametrize("entry", ["../../etc/passwd", "/etc/passwd", "x\u0000.exr"])
def test_keyframe_files_must_lie_inside_the_manifests_folder(tmp_path, keyframes, entry):
    manifest = hostile_copy(tmp_path, keyframes, files=entry)
    r = run(["interpolate", manifest, "--time", "0.5", "-o", tmp_path / "x.exr"])
    assert r.exit_code == 2 and "keyframe file" in r.output and not (tmp_path / "x.exr").exists()


@pytest.mark.parametrize("name", ["../..", "a/b", "x" * 240, "bad\u0000"])
def test_name_flag_cannot_leave_the_output_folder(tmp_path, name):
    """`--name ../..` wrote outside -o (config names were checked, the flag not), and a --name of
    240 characters failed only after the whole bake had run. Both are refused before any work."""
    mesh = ball(tmp_path)
    before = tree(tmp_path)
    r = run(["bake", mesh, "-o", tmp_path / "out", "--name", name, *TINY])
    assert r.exit_code == 2 and "name" in r.output and tree(tmp_path) == before


def test_a_long_input_stem_fails_before_the_bake(tmp_path):
    mesh = ball(tmp_path, "y" * 251)
    r = run(["bake", mesh, "-o", tmp_path / "out", *TINY])
    assert r.exit_code == 2 and "251 bytes" in r.output and not (tmp_path / "out").exists()


# --- all or nothing -----------------------------------------------------------------------------

@pytest.mark.slow  # test_stress.py checks a full disk leaves no partial output in make test
def test_full_disk_leaves_the_previous_complete_set(tmp_path):
    """A full disk during the writes (a file-size limit: the kernel cuts the write short and says
    EFBIG, as ENOSPC would) left a truncated PNG under its final name (spot_B.png at 61,440 of
    91,832 bytes with `ulimit -f 60`): OpenImageIO's PNG writer does not notice a short write.
    Now every file is checked before anything is renamed: at every limit a rebake either fails
    with one line and leaves the first bake's files byte for byte, or completes."""
    mesh = ball(tmp_path, subdivisions=3)
    out = tmp_path / "out"
    first = cli(["bake", mesh, "-o", out, "-r", "64", "-s", "4", "-q", "--no-cache"])
    assert first.returncode == 0, first.stderr
    before = tree(out)
    sizes = sorted(len(b) for b in before.values())
    manifest = json.loads((out / "ball_manifest.json").read_text())
    assert verify_checksums(str(out), manifest) is None
    for limit in sorted({sizes[0] // 2, sizes[len(sizes) // 2] - 1, sizes[-2] - 1, sizes[-1] - 1}):
        r = cli(["bake", mesh, "-o", out, "-r", "64", "-s", "8", "-q", "--no-cache"], limit_bytes=max(limit, 1))
        assert r.returncode == 2 and one_line_error(r.stderr), (limit, r.stderr)
        assert tree(out) == before, limit
    fresh = tmp_path / "fresh"
    r = cli(["bake", mesh, "-o", fresh, "-r", "64", "-s", "4", "-q", "--no-cache"], limit_bytes=sizes[-1] - 1)
    assert r.returncode == 2 and not fresh.exists()  # nothing: not even the new folder


def test_png_writer_notices_a_short_write(tmp_path):
    """The PNG check itself: a PNG cut anywhere is refused by its chunk walk (lengths, CRCs, IEND)."""
    path = tmp_path / "f.png"
    write_png16(str(path), np.random.default_rng(0).random((64, 64, 3)))
    data = path.read_bytes()
    assert png_chunks(str(path)) == [b"IHDR", b"IDAT", b"IEND"]
    for cut in (len(data) - 1, len(data) - 12, len(data) // 2, 40):
        path.write_bytes(data[:cut])
        with pytest.raises(OutputError):
            png_chunks(str(path))


def test_data_pngs_are_untagged_linear(tmp_path):
    """16-bit PNGs hold linear data (F, 0.5 + 0.5 B): no sRGB, gAMA or cHRM chunk tells a viewer
    to decode them as colour (OpenImageIO's writer added all three), and the values round-trip."""
    values = np.linspace(0, 1, 64 * 48 * 3).reshape(48, 64, 3)
    for shape, arr in (("rgb", values), ("gray", values[..., 0])):
        path = tmp_path / f"{shape}.png"
        write_png16(str(path), arr)
        assert png_chunks(str(path)) == [b"IHDR", b"IDAT", b"IEND"]
        back, _ = read_image(str(path))
        codes = np.round(arr.astype(np.float32) * np.float32(65535)).astype(int)  # the writer's float32 rounding
        assert np.array_equal(np.round(back.astype(np.float64) * 65535).astype(int).reshape(arr.shape), codes)


def test_failed_rebake_then_the_old_config_is_up_to_date_only_with_its_own_files(tmp_path):
    """batch called mixed outputs "up to date": a rebake with other settings that failed (full
    disk, Ctrl-C, kill) left some new files beside the old manifest, whose key matched, and the
    old config then skipped the asset. Now a failed rebake leaves the old set whole, and batch
    trusts a manifest only when every file it lists has the recorded size and sha256."""
    mesh = ball(tmp_path)
    old = tmp_path / "old.toml"
    old.write_text(f'resolution = 32\nsamples = 4\npadding = 1\ninputs = ["{mesh.name}"]\n')
    new = tmp_path / "new.toml"
    new.write_text(f'resolution = 32\nsamples = 16\npadding = 1\ninputs = ["{mesh.name}"]\n')
    build = tmp_path / "build"
    assert cli(["batch", old, "-o", build, "-q"]).returncode == 0
    before = tree(build / "ball")
    r = cli(["batch", new, "-o", build, "-q"], limit_bytes=2000)
    assert r.returncode == 1 and "failed" in r.stdout and "Traceback" not in r.stderr
    assert tree(build / "ball") == before
    r = cli(["batch", old, "-o", build])
    assert "up to date" in r.stdout, r.stdout + r.stderr
    # a mixed set (one map from another bake, same size or not) is not up to date
    png = build / "ball" / "ball_F.png"
    png.write_bytes(png.read_bytes()[:-1] + b"\x00")
    r = cli(["batch", old, "-o", build])
    assert "baked" in r.stdout and "output changed: ball_F.png" in r.stderr, r.stdout + r.stderr
    assert verify_checksums(str(build / "ball"), json.loads((build / "ball" / "ball_manifest.json").read_text())) \
        is None


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    """SIGTERM and kill -9 left .tmp- files of 20-33 MB that later runs never removed. Temporary
    names carry the writer's pid; the next run removes those whose process is gone, not those of
    a live one."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "out"
    out.mkdir()
    stale = out / f"ball_F.tmp-{dead.pid}-0123abcd.png"
    live = out / f"ball_B.tmp-{os.getppid()}-0123abcd.png"
    for p in (stale, live):
        p.write_bytes(b"x" * 1000)
    r = run(["bake", ball(tmp_path), "-o", out, *TINY])
    assert r.exit_code == 0 and not stale.exists() and live.exists()
    assert remove_stale(str(out)) == []


def test_a_failed_bake_leaves_no_new_folder(tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    r = run(["bake", bad, "-o", tmp_path / "a" / "b", *TINY])
    assert r.exit_code == 2 and not (tmp_path / "a").exists()


def test_transaction_renames_all_or_nothing(tmp_path):
    (tmp_path / "x.txt").write_text("old x")
    with pytest.raises(RuntimeError), transaction() as tx:
        Path(tx.path(str(tmp_path / "x.txt"))).write_text("new x")
        Path(tx.path(str(tmp_path / "y.txt"))).write_text("new y")
        raise RuntimeError("a later write fails")
    assert tree(tmp_path) == {"x.txt": b"old x"}


def wait_for(predicate, timeout: float = 120.0, step: float = 0.005) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return False


@pytest.mark.parametrize("sig, code", [pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow),  # the same path
                                       (signal.SIGINT, 130)])
def test_signal_during_the_writes_leaves_nothing(tmp_path, sig, code):
    """Ctrl-C during the writes left 5 of the 8 outputs, renamed into place 3.4 s later; SIGTERM
    left .tmp- files. Now the signal is honoured once the writes in flight return (0.7 s measured
    at 1024² on an idle machine; the bound allows for a loaded CI machine), every temporary is
    removed, and a fresh folder disappears."""
    mesh = ball(tmp_path, subdivisions=4)
    out = tmp_path / "out"
    p = start_bake(mesh, out, "-r", "1024", "-s", "1", "-q", progress=False)
    assert wait_for(lambda: out.is_dir() and any(".tmp-" in n for n in os.listdir(out))), p.stderr.read()
    assert_prompt_exit(p, sig, code, within=3.0)
    assert not out.exists(), os.listdir(out)


def test_sigterm_during_the_trace_exits_143_with_nothing(tmp_path):
    """SIGTERM (what timeout and batch systems send) during the trace: exit 143 within a second."""
    mesh = tmp_path / "scene.obj"
    m = sphere_over_floor(half=50.0)
    trimesh.Trimesh(m.vertices, m.faces, process=False).export(mesh)
    out = tmp_path / "out"
    p = start_bake(mesh, out, "-r", "256", "-s", "4096")
    read_until(p, "rays/s")
    assert_prompt_exit(p, signal.SIGTERM, 143)
    assert not out.exists()


def test_ctrl_c_during_the_unwrap_does_not_wait_for_xatlas(tmp_path):
    """Ctrl-C during the unwrap waited for xatlas to return (117 s on 2M triangles): xatlas holds
    the GIL throughout. It runs in a forked child now, killed on the interrupt."""
    mesh = ball(tmp_path, subdivisions=5)  # 20k triangles in one piece: several seconds of xatlas
    out = tmp_path / "out"
    p = start_bake(mesh, out, "-r", "64", "-s", "4", "--uv", "xatlas", "--atlas-piece-faces", "100000")
    read_until(p, "unwrapping")
    time.sleep(0.5)
    assert_prompt_exit(p, signal.SIGINT, 130)
    assert not out.exists()


def test_concurrent_batches_take_turns(tmp_path):
    """Two batches with different settings for one asset left a manifest from one run beside maps
    from the other. A lock per asset (flock on BUILD/.NAME.lock) makes the second wait."""
    mesh = ball(tmp_path)
    cfg = tmp_path / "a.toml"
    cfg.write_text(f'resolution = 16\nsamples = 4\npadding = 1\ninputs = ["{mesh.name}"]\n')
    build = tmp_path / "build"
    asset = load_config(str(cfg))[0]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    with asset_lock(str(build), asset, echo=lambda m: None):
        p = subprocess.Popen([sys.executable, "-m", "aobake.cli", "batch", cfg, "-o", build], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        read_until(p, "waiting")  # it reached the lock (not a fixed sleep: start-up time varies with load)
        time.sleep(0.5)
        assert p.poll() is None and not (build / "ball").exists()
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0 and "baked" in out
    assert verify_checksums(str(build / "ball"), json.loads((build / "ball" / "ball_manifest.json").read_text())) \
        is None


# --- partial output on failure --------------------------------------------------------------

def test_interpolate_writes_no_frame_before_it_finds_a_missing_keyframe(tmp_path, keyframes):
    manifest = hostile_copy(tmp_path, keyframes)
    doc = json.loads(manifest.read_text())
    os.remove(tmp_path / "keys" / doc["keyframes"][-1]["files"]["ao_exr"])
    r = run(["interpolate", manifest, "--fps", "4", "-o", tmp_path / "frames"])
    assert r.exit_code == 2 and "no such file" in r.output and not (tmp_path / "frames").exists()


@pytest.mark.parametrize("args", [["--fps", "inf"], ["--fps", "nan"], ["--fps", "1e12"], ["--time", "nan"]])
def test_interpolate_refuses_unbounded_frame_requests(tmp_path, keyframes, args):
    """`--fps inf`, NaN and huge frame counts were tracebacks (one asked numpy for 14.6 TiB)."""
    r = run(["interpolate", keyframes[1], *args, "-o", tmp_path / "frames"])
    assert r.exit_code == 2 and not (tmp_path / "frames").exists(), r.output


@pytest.mark.parametrize("change", [dict(start=float("nan")), dict(end=1e12), dict(times="nan")])
def test_interpolate_refuses_hostile_periods_and_times(tmp_path, keyframes, change):
    """A NaN start, an end of 1e12, a NaN keyframe time (which passed the "increasing" check)."""
    if "times" in change:
        path = hostile_copy(tmp_path, keyframes)
        doc = json.loads(path.read_text())
        doc["keyframes"][1]["time"] = float("nan")
        path.write_text(json.dumps(doc))
    else:
        path = hostile_copy(tmp_path, keyframes, **change)
    r = run(["interpolate", path, "--fps", "24", "-o", tmp_path / "frames"])
    assert r.exit_code == 2 and one_line_error(r.output) and not (tmp_path / "frames").exists(), r.output


def test_shade_and_preview_refuse_an_absurd_exposure(tmp_path):
    """`--exposure 2000` wrote lit.exr and then crashed (2^2000 overflows a float)."""
    out = tmp_path / "bake"
    assert run(["bake", ball(tmp_path), "-o", out, *TINY]).exit_code == 0
    env = tmp_path / "env.exr"
    write_exr(str(env), np.ones((32, 64, 3), np.float32), ("R", "G", "B"))
    before = tree(tmp_path)
    r = run(["shade", out / "ball_ao.exr", "--env", env, "-o", tmp_path / "lit.exr", "--png", tmp_path / "lit.png",
             "--exposure", "2000"])
    assert r.exit_code == 2 and "exposure" in r.output and tree(tmp_path) == before
    r = run(["preview", out, "-o", tmp_path / "sheet.png", "--exposure", "2000"])
    assert r.exit_code == 2 and "exposure" in r.output and tree(tmp_path) == before


def test_compare_writes_nothing_when_one_output_cannot_be_written(tmp_path):
    out = tmp_path / "bake"
    assert run(["bake", ball(tmp_path), "-o", out, *TINY]).exit_code == 0
    ao = out / "ball_ao.exr"
    r = run(["compare", ao, ao, "--json", tmp_path / "r.json", "--heatmap", tmp_path / "no" / "such" / "h.png"])
    assert r.exit_code == 2 and not (tmp_path / "r.json").exists() and not temporaries(tmp_path)


# --- tracebacks ---------------------------------------------------------------------------------

@pytest.mark.parametrize("text, says", [
    ("asset = [1, 2]\n", "array of tables"),
    (b"\xff\xfename = 1\n", "not UTF-8"),
    ("a = " + "[" * 3000 + "]" * 3000 + "\n", "nested too deeply"),
    ('[[asset]]\nname = "a\\u0000b"\ninputs = ["m.obj"]\n', "NUL"),
    ('max_distance = -inf\ninputs = ["m.obj"]\n', "max_distance"),
])
def test_hostile_configs_are_one_line_errors(tmp_path, text, says):
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(text if isinstance(text, bytes) else text.encode())
    r = run(["batch", cfg, "-o", tmp_path / "build"])
    assert r.exit_code == 2 and says in r.output and one_line_error(r.output), r.output


@pytest.mark.slow  # 3000 assets' dry run: a scale check, run by make test-all
def test_many_assets_are_checked_in_linear_time(tmp_path):
    """A 50 MB config (890k assets) printed nothing for over 120 s: the duplicate-name check was
    quadratic. 40k assets take a few seconds now; quadratic, they took minutes."""
    cfg = tmp_path / "many.toml"
    cfg.write_text("".join(f'[[asset]]\nname = "a{i}"\nscene = "demo"\n' for i in range(40000))
                   + '[[asset]]\nname = "a7"\nscene = "demo"\n')
    t0 = time.perf_counter()
    r = run(["batch", cfg, "-o", tmp_path / "build", "--dry-run"])
    assert r.exit_code == 2 and "two assets are named 'a7'" in r.output
    assert time.perf_counter() - t0 < 60


def animated(tmp_path) -> tuple[dict, Path]:
    """A skinned square moved by a node animation, as .gltf JSON (mutated by the tests) + .bin."""
    b = GltfBuilder()
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    joint = b.node(root=False, translation=[0, 0, 0])
    mesh = b.mesh(square, [[0, 1, 2], [0, 2, 3]], normals=np.tile([0, 0, 1.0], (4, 1)),
                  joints=np.zeros((4, 4), np.uint8), skin_weights=np.tile([1.0, 0, 0, 0], (4, 1)))
    skin = b.skin([joint], [np.eye(4)])
    root = b.node(mesh=mesh, skin=skin, children=[joint])
    b.animation([(joint, "translation", [0.0, 1.0], [[0, 0, 0], [0, 0, 1]], "LINEAR")], name="lift")
    assert root == 1
    path = b.write(tmp_path / "anim.gltf", "bin")
    return json.loads(path.read_text()), path


@pytest.mark.parametrize("case", ["node", "accessor", "sampler", "child", "joint", "accessor_type", "inf_time",
                                  "cycle", "huge_count"])
def test_malformed_gltf_is_one_line(tmp_path, case):
    """Seven malformed glTFs were tracebacks in bake-anim (node, accessor, sampler, child or joint
    index out of range; an unknown accessor type; an infinite key time); a cyclic node graph and
    an accessor that declares 2^40 values join them."""
    doc, path = animated(tmp_path)
    if case == "node":
        doc["scenes"][0]["nodes"].append(99)
    elif case == "accessor":
        doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = 99
    elif case == "sampler":
        doc["animations"][0]["channels"][0]["sampler"] = 5
    elif case == "child":
        doc["nodes"][1]["children"] = [42]
    elif case == "joint":
        doc["skins"][0]["joints"] = [77]
    elif case == "accessor_type":
        doc["accessors"][0]["type"] = "VEC7"
    elif case == "inf_time":
        times = doc["animations"][0]["samplers"][0]["input"]
        view = doc["bufferViews"][doc["accessors"][times]["bufferView"]]
        blob = bytearray(path.with_suffix(".bin").read_bytes())
        struct.pack_into("<f", blob, view.get("byteOffset", 0) + 4, math.inf)
        path.with_suffix(".bin").write_bytes(bytes(blob))
    elif case == "cycle":
        doc["nodes"][0]["children"] = [1]
    elif case == "huge_count":
        doc["accessors"][0]["count"] = 1 << 40
        doc["accessors"][0].pop("bufferView", None)
    path.write_text(json.dumps(doc))
    r = run(["bake-anim", path, "-o", tmp_path / "out", "-k", "2", "-r", "16", "-s", "4", "--padding", "1", "-q"])
    assert r.exit_code == 2 and one_line_error(r.output) and str(path) in r.output, r.output
    assert not (tmp_path / "out").exists()


def test_an_exr_declaring_a_huge_size_is_refused_before_reading(tmp_path):
    """A 3 MB EXR that declared 32768 x 16384 made the reader allocate for it: refused now, from
    the header alone."""
    path = tmp_path / "big.exr"
    write_exr(str(path), np.zeros((16, 16, 3), np.float32), ("R", "G", "B"))
    data = bytearray(path.read_bytes())
    for attr in (b"dataWindow\x00box2i\x00", b"displayWindow\x00box2i\x00"):
        at = data.index(attr) + len(attr) + 4
        struct.pack_into("<iiii", data, at, 0, 0, 32767, 16383)
    path.write_bytes(bytes(data) + bytes(3 << 20))  # 3 MB: past OpenImageIO's own size-to-claim check
    with pytest.raises(InputError, match="declares 32768 x 16384"):
        read_image(str(path))


def test_special_files_are_refused_before_opening(tmp_path):
    """A FIFO named x.obj hung the loader; a link x.obj -> /dev/zero read until memory ran out."""
    fifo = tmp_path / "x.obj"
    os.mkfifo(fifo)
    zero = tmp_path / "z.obj"
    zero.symlink_to("/dev/zero")
    for path, kind in ((fifo, "FIFO"), (zero, "device")):
        r = cli(["bake", path, "-o", tmp_path / "out", *TINY], timeout=60)
        assert r.returncode == 2 and kind in r.stderr and one_line_error(r.stderr)
        cfg = tmp_path / "c.toml"
        cfg.write_text(f'inputs = ["{path.name}"]\n')
        r = cli(["batch", cfg, "-o", tmp_path / "build"], timeout=60)
        assert r.returncode == 1 and kind in r.stdout
    r = cli(["batch", fifo, "-o", tmp_path / "build"], timeout=60)
    assert r.returncode == 2 and "FIFO" in r.stderr


def test_a_local_batch_turns_any_exception_into_a_failed_row(tmp_path):
    """A local batch caught only aobake's own errors: one asset that ran out of memory aborted the
    whole batch with a traceback and no summary. Now it is a failed row and the others bake (a
    real MemoryError: an address-space limit below what the first asset allocates)."""
    mesh = ball(tmp_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[[asset]]\nname = "huge"\nresolution = 8192\ninputs = ["{mesh.name}"]\n'
                   f'[[asset]]\nname = "small"\nresolution = 16\nsamples = 4\ninputs = ["{mesh.name}"]\n')
    if os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") < 16 << 30:
        pytest.skip("the 8192² asset must pass the physical-memory check (16 GiB) to reach its allocation")
    code = ("import resource; resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30)); import sys; "
            "from aobake.cli import main; sys.argv = ['aobake'] + sys.argv[1:]; main()")
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-c", code, "batch", str(cfg), "-o", str(tmp_path / "build"), "-q"],
                       capture_output=True, text=True, env=env, timeout=180)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    rows = {line.split()[0]: line for line in r.stdout.splitlines()[1:-1]}
    assert "failed" in rows["huge"] and "MemoryError" in rows["huge"] and "baked" in rows["small"], r.stdout


# --- scale-out ------------------------------------------------------------------------------

@pytest.mark.parametrize("address", ["foo://", "", "tls://", "tcp://host", "tcp://h:99999", "tcp://a b:1"])
def test_bad_scheduler_addresses_are_one_line(tmp_path, address):
    pytest.importorskip("distributed")
    cfg = tmp_path / "c.toml"
    cfg.write_text('scene = "demo"\n')
    t0 = time.perf_counter()
    r = run(["batch", cfg, "-o", tmp_path / "b", "--scheduler", address])
    assert r.exit_code == 2 and "--scheduler" in r.output and one_line_error(r.output)
    assert time.perf_counter() - t0 < 5 and not (tmp_path / "b").exists()


@pytest.mark.slow  # waits out a connect timeout
def test_an_unreachable_scheduler_fails_in_bounded_time(tmp_path):
    pytest.importorskip("distributed")
    cfg = tmp_path / "c.toml"
    cfg.write_text('scene = "demo"\n')
    t0 = time.perf_counter()
    r = cli(["batch", cfg, "-o", tmp_path / "b", "--scheduler", "tcp://127.0.0.1:9"], timeout=120,
            env=dict(os.environ, PYTHONPATH=str(REPO), AOBAKE_CONNECT_TIMEOUT="3"))
    assert r.returncode == 2 and "cannot connect within 3 s" in r.stderr and one_line_error(r.stderr), r.stderr
    assert time.perf_counter() - t0 < 3 + 15  # the timeout plus start-up (imports), never a hang


def listening_ports() -> list[int]:
    """TCP ports this process and its children listen on."""
    import psutil

    me = psutil.Process()
    ports = []
    for proc in [me] + me.children(recursive=True):
        try:
            ports += [c.laddr.port for c in proc.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN]
        except psutil.Error:
            continue
    return ports


def test_local_cluster_ports_admit_no_one_else():
    """`--cluster local:N` listened on 127.0.0.1 without authentication (another local process
    connected and ran code in a worker) and a dashboard listened on :8787. Now every port of the
    cluster speaks TLS with a temporary certificate only this process holds, and there is no HTTP
    listener: a scan finds no port that accepts a plain Dask client, a TLS client without the
    certificate, or an HTTP request."""
    dd = pytest.importorskip("distributed")
    pytest.importorskip("cryptography")
    pytest.importorskip("psutil")
    import socket
    import ssl

    from aobake.cluster import connect

    before = set(listening_ports())
    with connect(cluster="local:2") as client:
        assert client.scheduler.address.startswith("tls://127.0.0.1:")
        assert client.submit(sum, [1, 2], pure=False).result() == 3  # the cluster itself works
        ports = sorted(set(listening_ports()) - before)
        assert len(ports) >= 3 and 8787 not in ports  # scheduler, nannies, workers; no dashboard
        for port in ports:
            with pytest.raises((OSError, TimeoutError)):  # a plain tcp:// client gets no further than its handshake
                dd.Client(f"tcp://127.0.0.1:{port}", timeout="3s").close()
            ctx = ssl.create_default_context()
            ctx.check_hostname, ctx.verify_mode = False, ssl.CERT_NONE
            with socket.create_connection(("127.0.0.1", port), timeout=3) as raw:
                try:
                    with ctx.wrap_socket(raw) as tls:  # no client certificate: refused by the server
                        tls.sendall(b"GET / HTTP/1.0\r\n\r\n")
                        reply = tls.recv(64)
                except (ssl.SSLError, OSError):
                    reply = b""
            assert not reply.startswith(b"HTTP"), port
            with socket.create_connection(("127.0.0.1", port), timeout=3) as raw:
                raw.sendall(b"GET / HTTP/1.0\r\n\r\n")
                try:
                    reply = raw.recv(64)
                except OSError:
                    reply = b""
            assert not reply.startswith(b"HTTP"), port


@pytest.mark.slow  # starts a TLS Dask scheduler and worker
def test_tls_scheduler_with_certificate_options(tmp_path):
    """`tls://` crashed. A TLS scheduler works with --tls-ca/--tls-cert/--tls-key, and without the
    certificate the connection fails with one line."""
    dd = pytest.importorskip("distributed")
    pytest.importorskip("cryptography")
    import logging

    security = dd.Security.temporary()
    pem = tmp_path / "cluster.pem"  # the temporary CA signs its own certificate: one file is all three
    pem.write_text(security.tls_ca_file)
    key = tmp_path / "key.pem"
    key.write_text(security.tls_client_key)
    cert = tmp_path / "cert.pem"
    cert.write_text(security.tls_client_cert)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'resolution = 16\nsamples = 4\npadding = 1\ninputs = ["{ball(tmp_path).name}"]\n')
    with dd.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, protocol="tls://", host="127.0.0.1",
                         security=security, dashboard_address=None, silence_logs=logging.CRITICAL) as cluster:
        address = cluster.scheduler_address
        r = cli(["batch", cfg, "-o", tmp_path / "build", "--scheduler", address, "--tls-ca", pem, "--tls-cert", cert,
                 "--tls-key", key])
        assert r.returncode == 0 and "baked" in r.stdout, r.stdout + r.stderr
        r = cli(["batch", cfg, "-o", tmp_path / "build2", "--scheduler", address], timeout=120)
        assert r.returncode == 2 and one_line_error(r.stderr) and "--scheduler" in r.stderr, r.stderr


def test_two_writers_of_one_folder_take_turns_at_the_renames(tmp_path):
    """Two bakes of one NAME into one folder (a plain `aobake bake`, which takes no asset lock)
    must leave one complete set, not a mix: a transaction's renames wait for the folder's lock."""
    import fcntl
    import threading

    from aobake.exchange.atomic import folder_locks

    out = tmp_path / "out"
    out.mkdir()
    done = threading.Event()

    def commit():
        with transaction() as tx:
            with open(tx.path(str(out / "a.txt")), "w") as f:
                f.write("second")
        done.set()

    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)  # another writer is renaming
    writer = threading.Thread(target=commit)
    writer.start()
    assert not done.wait(0.5) and not (out / "a.txt").exists()  # waiting for the folder
    os.close(fd)
    assert done.wait(30) and (out / "a.txt").read_text() == "second"
    writer.join()
    with folder_locks([str(out), str(tmp_path / "missing")]):  # a folder that cannot be opened is skipped
        pass
