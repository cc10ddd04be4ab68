"""Issue 30.3 and 30.5: a signal at every stage of a run, import time included, ends it with
130 (SIGINT) or 143 (SIGTERM), one line on stderr, no traceback, no crash, no folder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from aobake.cli import signals
from tests.helpers.processes import assert_prompt_exit, ball, read_until, start_bake
from tests.helpers.scenes import REPO

CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}


def finish(p: subprocess.Popen, sig) -> str:
    """The rest of the child's stderr; it must have ended with the signal's code, cleanly."""
    rest = p.stderr.read()
    code = p.wait(timeout=120)
    assert code == CODES[sig], (code, rest[-2000:])
    assert "Traceback" not in rest and "Fatal Python error" not in rest, rest[-2000:]
    # (forced progress lines may leave a partial line before it)
    assert any(line.endswith(("aobake: interrupted", "aobake: terminated")) for line in rest.splitlines()), rest[-2000:]
    return rest


SLOW = pytest.mark.slow  # variants whose path a kept neighbour covers: make test-all


@pytest.mark.parametrize("sig, delay", [pytest.param(signal.SIGINT, 0.0, marks=SLOW), (signal.SIGINT, 0.15),
                                        pytest.param(signal.SIGINT, 0.4, marks=SLOW),
                                        pytest.param(signal.SIGTERM, 0.0, marks=SLOW), (signal.SIGTERM, 0.3)])
def test_signal_during_the_denoiser_exits_cleanly(tmp_path, sig, delay):
    """Ctrl-C or SIGTERM during --denoise segfaulted (rc -11, 4 of 6 delays): scipy's cKDTree
    query threads (workers=-1) ran on after the interrupt cut its join short, and wrote into
    freed arrays. The neighbour search runs on the denoiser's own joined threads now."""
    mesh = ball(tmp_path, subdivisions=4)
    out = tmp_path / "out"
    p = start_bake(mesh, out, "-r", "384", "-s", "8", "--denoise", "--uv", "xatlas")
    read_until(p, "denoise: started")
    time.sleep(delay)
    p.send_signal(sig)
    finish(p, sig)
    assert not out.exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_as_the_mesh_loads_is_not_lost(tmp_path, sig):
    """trimesh's optional imports catch BaseException: a Ctrl-C during `import trimesh` (1.0-1.5 s
    after start, as the first mesh loads) was swallowed and the bake ran to its end, rc 0.
    trimesh loads first now, with the signals deferred, and one that came meanwhile is raised."""
    mesh = ball(tmp_path, subdivisions=3)
    out = tmp_path / "out"
    p = start_bake(mesh, out, "-r", "256", "-s", "4096")
    read_until(p, "load: started")
    assert_prompt_exit(p, sig, CODES[sig], within=5.0)
    assert not out.exists()


@pytest.mark.parametrize("sig, delay", [(signal.SIGINT, 0.05), pytest.param(signal.SIGINT, 0.1, marks=SLOW),
                                        (signal.SIGINT, 0.3), pytest.param(signal.SIGINT, 0.6, marks=SLOW),
                                        (signal.SIGINT, 1.0), pytest.param(signal.SIGINT, 1.5, marks=SLOW),
                                        (signal.SIGTERM, 0.05), pytest.param(signal.SIGTERM, 0.3, marks=SLOW)])
def test_signal_at_import_time_ends_the_run(tmp_path, sig, delay):
    """A Ctrl-C while aobake.cli loads printed a traceback from inside click or numpy (or was lost
    inside trimesh), a SIGTERM killed it with -15: each is recorded until the modules are loaded,
    then ends the run. The clock starts once Python itself is up (its site import is not ours);
    the first few ms, while runpy finds the package, come before aobake's first line."""
    mesh = ball(tmp_path, subdivisions=3)
    out = tmp_path / "out"
    code = ("import runpy, sys; sys.stderr.write('up\\n'); sys.stderr.flush(); "
            "sys.argv = ['aobake'] + sys.argv[1:]; runpy.run_module('aobake.cli', run_name='__main__')")
    # a ground under the ball: a convex mesh alone needs no rays and is done before the last delay
    p = subprocess.Popen([sys.executable, "-c", code, "bake", mesh, "-o", out, "-r", "256", "-s", "4096",
                          "--ground-height", "-1.2", "--no-cache"], env=dict(os.environ, PYTHONPATH=str(REPO)),
                         stderr=subprocess.PIPE, text=True)
    read_until(p, "up\n")
    time.sleep(delay)
    p.send_signal(sig)
    finish(p, sig)
    assert not out.exists()


def test_preload_raises_a_signal_a_module_swallowed(tmp_path, monkeypatch):
    """signals.preload: a module whose import catches BaseException (as trimesh's optional imports
    do) swallows the KeyboardInterrupt of a Ctrl-C; the deferred signal is raised after it."""
    (tmp_path / "swallows_ctrl_c.py").write_text(textwrap.dedent("""
        import os, signal, time
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs here
        except BaseException:
            pass
        """))
    monkeypatch.syspath_prepend(str(tmp_path))
    code = ("import sys; from aobake.cli import signals; signals.honour()\n"
            "try:\n    signals.preload(['swallows_ctrl_c'])\nexcept KeyboardInterrupt:\n    sys.exit(130)\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(tmp_path)]))
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 130, r.stderr
    assert signals.PENDING == []


STAGES = ["load: started", "unwrap: started", "raster: started", "trace: started", "denoise: started",
          "dilate: started"]


# SIGINT at every stage, SIGTERM at the trace in make test; SIGTERM at the other stages in
# make test-all (the same handler: 4-5 s each on this machine)
@pytest.mark.parametrize("stage, sig", [(stage, signal.SIGINT) for stage in STAGES]
                         + [pytest.param(stage, signal.SIGTERM, marks=[] if stage == "trace: started" else SLOW)
                            for stage in STAGES])
def test_signal_at_every_stage_ends_the_run(tmp_path, stage, sig):
    """The stages in the order progress reports them: a signal right as each starts ends the run
    with 130 or 143, one line, and leaves no folder."""
    mesh = ball(tmp_path, subdivisions=4)
    out = tmp_path / "out"
    p = start_bake(mesh, out, "-r", "256", "-s", "64", "--denoise", "--uv", "xatlas")
    read_until(p, stage)
    p.send_signal(sig)
    finish(p, sig)
    assert not out.exists()
