"""Issue 30.3 and 30.5: a signal at every stage of a run, import time included, ends it with
130 (SIGINT) or 143 (SIGTERM), one line on stderr, no traceback, no crash, no folder."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest
from test_integrity import ball, read_until, start_bake

CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}


def finish(p: subprocess.Popen, sig) -> str:
    """The rest of the child's stderr; it must have ended with the signal's code, cleanly."""
    rest = p.stderr.read()
    code = p.wait(timeout=120)
    assert code == CODES[sig], (code, rest[-2000:])
    assert "Traceback" not in rest and "Fatal Python error" not in rest, rest[-2000:]
    assert {"aobake: interrupted", "aobake: terminated"} & set(rest.splitlines()), rest[-2000:]
    return rest


@pytest.mark.parametrize("sig, delay", [(signal.SIGINT, 0.0), (signal.SIGINT, 0.15), (signal.SIGINT, 0.4),
                                        (signal.SIGTERM, 0.0), (signal.SIGTERM, 0.3)])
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
