"""Child processes of the command line for the integrity tests: a bake started, its stderr read
up to a stage, a signal sent and the prompt exit checked; and the small ball mesh they bake."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import trimesh

from aobake.scenes import icosphere
from tests.helpers.scenes import REPO


def ball(folder: Path, name: str = "ball", subdivisions: int = 2) -> Path:
    path = folder / f"{name}.obj"
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, subdivisions), process=False).export(path)
    return path


def start_bake(mesh, out, *args, progress: bool = True) -> subprocess.Popen:
    """`aobake bake MESH -o OUT ARGS --no-cache` in a child process, stderr piped as text (with
    progress lines forced on, so a test can tell which stage it has reached)."""
    env = dict(os.environ, PYTHONPATH=str(REPO), **({"AOBAKE_PROGRESS": "1"} if progress else {}))
    return subprocess.Popen([sys.executable, "-m", "aobake.cli", "bake", mesh, "-o", out, *args, "--no-cache"],
                            env=env, stderr=subprocess.PIPE, text=True)


def read_until(p: subprocess.Popen, marker: str) -> None:
    """Read the child's stderr until `marker` appears; the child must still be running then."""
    seen = ""
    while marker not in seen:
        seen += p.stderr.read(1)
        assert p.poll() is None, seen


def assert_prompt_exit(p, sig, code, within: float = 1.0):
    """Send `sig`: the clean-up is done and the one line out `within` seconds, the exit follows."""
    t0 = time.monotonic()
    p.send_signal(sig)
    rest = ""
    while "aobake: " not in rest.rpartition("\n")[2] and p.poll() is None:
        rest += p.stderr.read(1)
    assert time.monotonic() - t0 < within, rest
    assert p.wait(timeout=30) == code and time.monotonic() - t0 < within + 5.0
