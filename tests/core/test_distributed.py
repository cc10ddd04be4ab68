"""Scale-out on Dask: a LocalCluster of 2 worker processes bakes a batch, traces tiled bakes
that equal the untiled ones bit for bit, and survives a worker killed mid-bake."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

distributed = pytest.importorskip("distributed")

from aobake import cluster  # noqa: E402
from aobake import distributed as ad  # noqa: E402
from aobake.batch import bake_folder, run_batch  # noqa: E402
from aobake.cli import main  # noqa: E402
from aobake.config import BakeSettings  # noqa: E402
from aobake.exchange.bakedir import write_bake  # noqa: E402
from aobake.exchange.configfile import load_config  # noqa: E402
from aobake.mesh import from_arrays  # noqa: E402
from aobake.scenes import combine, demo_scene, icosphere  # noqa: E402
from tests.helpers.scenes import disk, floor, make_assets, mtimes, write_mesh, write_target  # noqa: E402

MAP_FILES = ("ao_exr", "stderr_exr", "F_png", "B_png")


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """One LocalCluster for the module (start-up costs seconds). The workers inherit the
    per-session atlas cache of conftest, set before they are spawned."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AOBAKE_CACHE", str(tmp_path_factory.getbasetemp() / "aobake-cache"))
        with cluster.connect(cluster="local:2") as c:
            c.wait_for_workers(2, timeout=60)
            yield c


def file_bytes(path: str) -> bytes:
    """A file's bytes; in an EXR, the capDate header value (the write time, to the second,
    which OpenImageIO stamps on every EXR) is blanked, so equal pixels mean equal bytes."""
    data = bytearray(open(path, "rb").read())
    tag = b"capDate\x00string\x00"
    at = data.find(tag)
    if path.endswith(".exr") and at >= 0:
        start = at + len(tag) + 4
        size = int.from_bytes(data[start - 4:start], "little")
        data[start:start + size] = b"0" * size
    return bytes(data)


def assert_same_bake(a, b) -> None:
    """Maps and written map files identical, bit for bit."""
    for field in ("F", "B", "stderr", "coverage"):
        assert np.array_equal(getattr(a.bake.maps, field), getattr(b.bake.maps, field)), field
    for key in MAP_FILES:
        assert file_bytes(a.files[key]) == file_bytes(b.files[key]), key


def scene_with_a_free_ball() -> object:
    """The demo scene and a ball far from it: with a short max distance, nothing can occlude the
    ball, so the skip of pipeline.trace_points gives it F = 1 without rays."""
    demo = demo_scene()
    v, f = combine((demo.vertices, demo.faces), icosphere([0, 12, 0], 0.7, 2))
    return from_arrays(v, f, name="demo+ball")


def test_plain_commands_do_not_import_dask(tmp_path):
    mesh = tmp_path / "ball.obj"
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 1), process=False).export(mesh)
    cfg = tmp_path / "one.toml"
    cfg.write_text(f'resolution = 16\nsamples = 4\ninputs = ["{mesh}"]\n')
    code = (
        "import sys\nfrom aobake.cli import main\n"
        f"for args in (['bake', {str(mesh)!r}, '-o', {str(tmp_path / 'o')!r}, '-r', '16', '-s', '4', '-q'],\n"
        f"             ['batch', {str(cfg)!r}, '-o', {str(tmp_path / 'b')!r}, '-q']):\n"
        "    try:\n        main(args)\n    except SystemExit as e:\n        assert not e.code, e.code\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n"
    )
    env = dict(os.environ, AOBAKE_CACHE=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("args, message", [
    (["--tiles", "4"], "--scheduler ADDRESS or --cluster local:N too"),
    (["--cluster", "local:2"], "give --tiles N too"),
    (["--tiles", "4", "--cluster", "remote:2"], "expected local:N"),
    (["--tiles", "4", "--cluster", "local:0"], "expected local:N"),
    (["--tiles", "4", "--cluster", "local:2", "--scheduler", "tcp://x:1"], "not both"),
])
def test_bad_cluster_options_are_usage_errors(tmp_path, args, message):
    r = CliRunner().invoke(main, ["bake", str(tmp_path / "m.obj"), "-o", str(tmp_path / "o")] + args)
    assert r.exit_code == 2 and message in r.output, r.output


def test_batch_of_three_assets_on_workers(client, tmp_path):
    """Each asset is baked by a worker as a local batch would; a broken one is a failed row;
    the second build finds every asset up to date on the workers and touches no file."""
    cfg = make_assets(tmp_path, bad=True)
    assets = load_config(cfg)
    build = str(tmp_path / "build")
    rows = ad.run_batch(client, assets, build, echo=lambda m: None)
    assert [r.status for r in rows] == ["baked"] * 3 + ["failed"]
    assert "non-finite" in rows[3].reason
    local = str(tmp_path / "local")
    run_batch(assets[:3], local, echo=lambda m: None)
    for a in assets[:3]:
        for name in ("ao.exr", "stderr.exr", "F.png", "B.png"):
            f = f"{a.name}/{a.name}_{name}"
            assert file_bytes(os.path.join(build, f)) == file_bytes(os.path.join(local, f)), f
    before = mtimes(build)
    rows = ad.run_batch(client, assets[:3], build, echo=lambda m: None)
    assert [r.status for r in rows] == ["up to date"] * 3
    assert mtimes(build) == before


@pytest.mark.parametrize("settings", [
    dict(resolution=64, samples=32, supersample=2),
    dict(resolution=96, samples=64, target_error=0.04, min_samples=8, max_distance=3.0),
], ids=["fixed-supersampled", "adaptive-with-skip"])
def test_tiled_bake_equals_untiled_bit_for_bit(client, tmp_path, settings):
    s = BakeSettings(quiet=True, name="t", seed=7, **settings)
    mesh = scene_with_a_free_ball()
    untiled = bake_folder([], str(tmp_path / "untiled"), s, mesh=mesh)
    tiled = write_bake(str(tmp_path / "tiled"), ad.bake_tiled(client, [], s, 7, mesh=mesh))
    assert_same_bake(untiled, tiled)
    for key in ("rays", "points_skipped_unoccludable"):
        assert tiled.manifest["trace"][key] == untiled.manifest["trace"][key], key
    if "max_distance" in settings:
        assert tiled.manifest["trace"]["points_skipped_unoccludable"] > 0
        assert tiled.manifest["trace"]["adaptive"] == untiled.manifest["trace"]["adaptive"]
    info = tiled.manifest["distributed"]
    assert info["tiles"] == 7 and 1 <= info["workers"] <= 2


@pytest.mark.parametrize("low_occludes", [False, True], ids=["source", "source+target"])
def test_tiled_projection_equals_untiled_bit_for_bit(client, tmp_path, low_occludes):
    """High-to-low: the tiles trace the projected source points (in the target's texels) against
    what occludes (the source, or source and target), exactly as the untiled bake does."""
    high = write_mesh(tmp_path / "high.obj", *combine(floor(-0.05, 3.0), disk(0.8, 1.0, 64)))
    low = write_target(tmp_path / "low.obj")
    s = BakeSettings(quiet=True, name="p", resolution=32, samples=32, uv="keep", sources=(high,),
                     cage_distance=0.1, low_occludes=low_occludes)
    untiled = bake_folder([low], str(tmp_path / "untiled"), s)
    tiled = write_bake(str(tmp_path / "tiled"), ad.bake_tiled(client, [low], s, 5))
    assert_same_bake(untiled, tiled)
    assert tiled.manifest["projection"]["texels_missed"] == untiled.manifest["projection"]["texels_missed"] == 0


def test_scene_built_once_per_worker_not_per_tile(client, tmp_path):
    demo = demo_scene()
    mesh = from_arrays(demo.vertices * 1.5, demo.faces, name="fresh")  # geometry no other test traces
    s = BakeSettings(resolution=48, samples=16, quiet=True, name="s", padding=2)
    result = write_bake(str(tmp_path / "out"), ad.bake_tiled(client, [], s, 8, mesh=mesh))
    info = result.manifest["distributed"]
    assert 2 <= info["tiles"] <= 8  # up to 8: the cuts move to band starts (distributed.tile_bounds)
    assert info["scenes_built"] == info["workers"]
    key = ad.mesh_key(mesh)
    builds = client.run(lambda k: __import__("aobake.embreescene").embreescene.SCENE_BUILDS[k], key)
    assert sorted(builds.values()) in ([0, 1], [1, 1]) and sum(builds.values()) == info["workers"]


def test_cli_tiled_bake_and_batch_through_a_scheduler(client, tmp_path):
    mesh = tmp_path / "scene.obj"
    demo = demo_scene()
    trimesh.Trimesh(demo.vertices, demo.faces, process=False).export(mesh)
    common = [str(mesh), "-r", "48", "-s", "16", "--padding", "2", "-q"]
    r = CliRunner().invoke(main, ["bake", *common, "-o", str(tmp_path / "plain")])
    assert r.exit_code == 0, r.output
    address = client.scheduler.address  # tls://: the local cluster's temporary certificate, written out
    sec = client.security
    tls = []
    for flag, pem in (("--tls-ca", sec.tls_ca_file), ("--tls-cert", sec.tls_client_cert),
                      ("--tls-key", sec.tls_client_key)):
        (tmp_path / flag[2:]).write_text(pem)
        tls += [flag, str(tmp_path / flag[2:])]
    r = CliRunner().invoke(main, ["bake", *common, "-o", str(tmp_path / "tiled"), "--tiles", "3",
                                  "--scheduler", address, *tls])
    assert r.exit_code == 0, r.output
    for name in ("scene_ao.exr", "scene_stderr.exr", "scene_F.png"):
        assert file_bytes(str(tmp_path / "plain" / name)) == file_bytes(str(tmp_path / "tiled" / name)), name
    manifest = json.load(open(tmp_path / "tiled" / "scene_manifest.json"))
    assert manifest["distributed"]["tiles"] == 3
    cfg = make_assets(tmp_path)
    r = CliRunner().invoke(main, ["batch", str(cfg), "-o", str(tmp_path / "build"), "--scheduler", address, "-q", *tls])
    assert r.exit_code == 0, r.output
    assert r.output.strip().splitlines()[-1] == "3 baked"


def test_local_workers_keep_glibcs_dynamic_mmap_threshold(client):
    """Regression: Dask's nannies set MALLOC_TRIM_THRESHOLD_, which turns off glibc's dynamic
    mmap threshold, and the same trace ran 10-25 % slower in a worker than in the client."""
    assert set(client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_")).values()) == {None}


def executing_tiles(client) -> dict[str, list[str]]:
    """Tile tasks each worker is running right now."""
    return client.run(lambda dask_worker: [str(ts.key) for ts in dask_worker.state.executing
                                           if str(ts.key).startswith("aobake-tile-")])


def test_worker_killed_mid_bake_reruns_its_tile_and_stays_exact(client, tmp_path):
    """SIGKILL a worker while it traces a tile: the scheduler reruns the tile on a live worker,
    the scattered mesh and points survive on the other worker, and the maps are still exact."""
    s = BakeSettings(resolution=160, samples=96, quiet=True, name="k")
    mesh = demo_scene()
    untiled = bake_folder([], str(tmp_path / "untiled"), s, mesh=mesh)
    outcome = {}

    def run():
        try:
            outcome["result"] = write_bake(str(tmp_path / "tiled"), ad.bake_tiled(client, [], s, 6, mesh=mesh))
        except BaseException as exc:  # re-raised below, in the test's thread
            outcome["error"] = exc

    pids = client.run(os.getpid)
    thread = threading.Thread(target=run)
    thread.start()
    victim, running, deadline = None, [], time.monotonic() + 60
    while victim is None and thread.is_alive() and time.monotonic() < deadline:
        for address, keys in executing_tiles(client).items():
            if keys:
                victim, running = address, keys
                break
        else:
            time.sleep(0.02)
    assert victim is not None, "no tile was seen running"
    os.kill(pids[victim], signal.SIGKILL)
    thread.join(timeout=120)
    assert not thread.is_alive()
    if "error" in outcome:
        raise outcome["error"]
    tiled = outcome["result"]
    assert_same_bake(untiled, tiled)
    ran_on = {r["key"]: r["worker"] for r in tiled.manifest["distributed"]["tile_records"]}
    assert all(ran_on[k] != victim for k in running)  # the killed worker's tile was traced again
    assert victim not in client.scheduler_info(n_workers=-1)["workers"]
    client.wait_for_workers(2, timeout=60)  # the nanny restarts it, for whatever runs next


def _hold_port(port: int):
    """A listening socket on 127.0.0.1:`port`, or None when another process holds it already
    (either way the port is taken while the test runs)."""
    import socket

    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
        s.listen()
        return s
    except OSError:
        s.close()
        return None


def test_local_cluster_never_binds_8787_and_warns_nothing():
    """`--cluster local:N` bound the scheduler's HTTP server on 127.0.0.1:8787 until it was
    closed (/sitemap.json answered 200), and with 8787 taken Dask printed a 4-line UserWarning
    under -q. Now it starts on a free loopback port, closed at once: no warning either way."""
    import warnings

    held = _hold_port(8787)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with cluster.connect(cluster="local:1") as c:
                assert c.submit(sum, [1, 2], pure=False).result() == 3
                assert c.cluster.scheduler.http_server.port != 8787
        assert not [w for w in caught if "already in use" in str(w.message)]
    finally:
        if held is not None:
            held.close()


def test_the_guides_farm_scheduler_serves_no_http(tmp_path):
    """The farm command of docs/guides/scale-out.md (`dask scheduler ... --no-dashboard`) served
    plain HTTP on 0.0.0.0:8787 without authentication: task keys in the logs, the workers, identity. With
    `--preload aobake.distributed` (the guide says so) its HTTP listener closes as it starts."""
    import socket
    import urllib.request

    with socket.socket() as s:  # a free port for the scheduler's HTTP server
        s.bind(("127.0.0.1", 0))
        http_port = s.getsockname()[1]
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    proc = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                             "--dashboard-address", f"127.0.0.1:{http_port}", "--preload", "aobake.distributed"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if "Scheduler at" in line:
                break
        else:
            pytest.fail("the scheduler did not start")
        time.sleep(0.5)  # past the preload
        with pytest.raises(OSError):
            urllib.request.urlopen(f"http://127.0.0.1:{http_port}/json/identity.json", timeout=3)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_tls_without_certificates_is_a_config_error():
    """`--scheduler tls://...` without certificates said "TypeError: TLS expects a ssl_context"
    after the connection attempt. Now it names the missing options, before connecting."""
    import dask

    from aobake.errors import ConfigError

    with dask.config.set({"distributed.comm.tls.ca-file": None, "distributed.comm.tls.client.cert": None}):
        with pytest.raises(ConfigError, match="--tls-ca and --tls-cert"):
            with cluster.connect(scheduler="tls://127.0.0.1:9"):
                pass
