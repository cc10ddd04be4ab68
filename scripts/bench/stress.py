"""Long stress checks that are not in `make test`: a 1M-triangle mesh (time and memory).

    .venv/bin/python -m scripts.bench.stress [--triangles 1000000] [--resolution 1024] [--samples 64]

Builds a displaced, finely subdivided sphere over a floor (about --triangles faces), bakes it
through aobake.pipeline.bake, and prints seconds per stage and the peak resident memory.
"""

from __future__ import annotations

import json
import resource
import tempfile
import time

import numpy as np

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.mesh import from_arrays
from aobake.scenes import combine, quad
from scripts.bench import _bench


def bumpy_sphere(triangles: int):
    """(vertices, faces) of a UV sphere with about `triangles` faces and a bumpy radius."""
    n = int(np.sqrt(triangles / 2))
    th, ph = np.meshgrid(np.linspace(1e-3, np.pi - 1e-3, n), np.linspace(0, 2 * np.pi, n, endpoint=False))
    r = 1 + 0.08 * np.sin(9 * th) * np.cos(7 * ph)
    v = np.stack([r * np.sin(th) * np.cos(ph), r * np.cos(th) + 1.3, r * np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    b = (((i + 1) % n) * n + j).ravel()
    faces = np.concatenate([np.stack([a, a + 1, b], 1), np.stack([b, a + 1, b + 1], 1)])
    return v, faces


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=64)
    args = _bench.parse(ap, {"triangles": 20_000, "resolution": 64, "samples": 8})
    t0 = time.perf_counter()
    floor = quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], 4)[:2]
    mesh = from_arrays(*combine(bumpy_sphere(args.triangles), floor), name="stress-sphere")
    build = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as out:
        settings = BakeSettings(resolution=args.resolution, samples=args.samples, quiet=True, use_cache=False)
        result = bake_folder([], out, settings, mesh=mesh)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB
    report = {"triangles": int(len(mesh.faces)), "mesh_build_seconds": build, "seconds": result.manifest["seconds"],
              "rays": result.manifest["counts"]["rays"], "peak_rss_gib": peak,
              "F_mean": result.manifest["F"]["mean"]}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
