"""What every benchmark script shares: the repo on sys.path, the shared assets, a machine block.

Scripts run as `.venv/bin/python scripts/NAME.py` import this first (`import _bench`), which
puts the repository root ahead of any installed aobake, so a script measures the tree it sits in.
"""

from __future__ import annotations

import json
import os
import platform
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

ASSETS = os.path.join(ROOT, "..", "shared", "assets")
MESHES = os.path.join(ASSETS, "meshes")
ENVMAPS = os.path.join(ASSETS, "envmaps")
ANIMATED = os.path.join(ASSETS, "animated")
BUNNY = os.path.join(MESHES, "stanford-bunny.obj")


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
