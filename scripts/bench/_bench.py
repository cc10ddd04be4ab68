"""What every benchmark shares: where the repository, the shared assets and build/ are, the
--smoke flag, and the machine block of a report.

Every benchmark runs as a module from the repository root, so it measures the tree it sits in
(`python -m` puts the working folder first on sys.path, ahead of any installed aobake):

    .venv/bin/python -m scripts.bench.NAME [--smoke] ...

`--smoke` runs the benchmark at toy sizes (well under a minute) to show it still runs against the
library; its figures mean nothing and it writes under build/bench-smoke/. `make bench-smoke` runs
every benchmark so.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

ROOT = str(Path(__file__).resolve().parents[2])
BUILD = os.path.join(ROOT, "build")
SMOKE_BUILD = os.path.join(BUILD, "bench-smoke")
ASSETS = os.path.join(os.path.dirname(ROOT), "shared", "assets")
MESHES = os.path.join(ASSETS, "meshes")
ENVMAPS = os.path.join(ASSETS, "envmaps")
ANIMATED = os.path.join(ASSETS, "animated")
BUNNY = os.path.join(MESHES, "stanford-bunny.obj")
# Blender's Python module lives in a venv of its own, never a dependency of aobake
BPY_PYTHON = os.environ.get("AOBAKE_BPY_PYTHON", "")


def parser(doc: str | None) -> argparse.ArgumentParser:
    """An argument parser described by the first line of a benchmark's docstring, with --smoke."""
    ap = argparse.ArgumentParser(description=(doc or "").splitlines()[0])
    ap.add_argument("--smoke", action="store_true",
                    help="toy sizes, well under a minute: checks the script runs, its figures mean nothing")
    return ap


def parse(ap: argparse.ArgumentParser, smoke: Mapping[str, Any], argv: list[str] | None = None) -> argparse.Namespace:
    """Parse the command line; under --smoke, the values in `smoke` replace the parsed ones (each
    key is an option's dest, so a typo fails here rather than silently running full size), and an
    output path left at its default under build/ moves to build/bench-smoke/."""
    args = ap.parse_args(argv)
    if args.smoke:
        for key, value in vars(args).items():
            if isinstance(value, str) and value == ap.get_default(key) and value.startswith(BUILD + os.sep):
                setattr(args, key, SMOKE_BUILD + value[len(BUILD):])
        for key, value in smoke.items():
            if not hasattr(args, key):
                raise KeyError(f"smoke setting {key!r} is not an option of this benchmark")
            setattr(args, key, value)
    return args


def out_path(*parts: str) -> str:
    """A path under build/ at the root: a default output (`parse` moves it for a smoke run)."""
    return os.path.join(BUILD, *parts)


def require(*paths: str) -> None:
    """Exit 0 with one line when a shared asset is absent: a benchmark of real meshes skips cleanly."""
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        print(f"{os.path.normpath(missing[0])}: shared asset missing (../shared/assets), skipped")
        sys.exit(0)


def require_gl() -> None:
    """Exit 0 with one line when headless GL (EGL) cannot start: the GL benchmarks skip cleanly."""
    from aobake.errors import BackendUnavailable
    from aobake.gl.context import get_context

    try:
        get_context()
    except BackendUnavailable as exc:
        print(f"headless GL unavailable ({exc}), skipped")
        sys.exit(0)


def bpy_importable(python: str) -> bool:
    """Whether the interpreter `python` (a path; "" for none) can import bpy."""
    if not python or not os.path.exists(python):
        return False
    return subprocess.run([python, "-c", "import bpy"], capture_output=True).returncode == 0


def machine() -> dict:
    """The machine a figure was measured on: platform, processor, cores, Python, load average,
    and the versions of aobake and its backends."""
    from aobake.exchange.manifest import versions

    return {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "load_average_1min": round(os.getloadavg()[0], 2),
            "versions": versions()}


def describe_machine() -> str:
    """One line of `machine()` for people."""
    m = machine()
    return (f"{m['platform']}, {m['cpus']} cores, Python {m['python']}, load average {m['load_average_1min']:.2f} "
            "(other work on the machine inflates wall times)")


def write_report(path: str, report: dict) -> None:
    """A benchmark's JSON, with the machine block first."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump({"machine": machine(), **report}, f, indent=2)
        f.write("\n")
