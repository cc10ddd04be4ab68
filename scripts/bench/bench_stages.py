"""Seconds per stage, cold and with a warm atlas cache, and the xatlas option table.

    .venv/bin/python -m scripts.bench.bench_stages [--quick] [--out build/bench_stages]

Part 1 (unwrap options): for each shared mesh at 1024², unwrap time, chart count, xatlas's own
utilization (chart texels / atlas texels, padding excluded), the stricter UV-area fraction
(chart UV area / unit square) and texel-density spread (area-weighted p95/p5 of texels per unit
length over faces) for several `piece_faces` settings and brute-force packing.
Part 2 (stages): seconds per stage (load, unwrap, raster, trace, dilate, write) at 512² and
1024², 256 samples, cold (empty cache) and warm (second bake, same cache).
Prints tables (markdown) and writes JSON with the machine and versions.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time

import numpy as np

from aobake.atlas import uv_double_areas
from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.exchange.meshfile import read_mesh
from aobake.unwrap import UnwrapOptions, xatlas_atlas
from scripts.bench import _bench

MESH_DIR = _bench.MESHES
MESHES = ["spot.obj", "stanford-bunny.obj", "fandisk.obj", "teapot.obj", "CornellBox-Original.obj"]
UNWRAP_SETTINGS = [("one piece", UnwrapOptions(piece_faces=1 << 30)), ("16384", UnwrapOptions(piece_faces=16384)),
                   ("4096 (default)", UnwrapOptions()), ("1024", UnwrapOptions(piece_faces=1024)),
                   ("4096 + brute force", UnwrapOptions(brute_force=True))]


def density_spread(mesh, atlas, resolution: int) -> float:
    """Area-weighted p95 / p5 of texels per unit length over faces (1 = uniform density)."""
    tri = mesh.vertices[mesh.faces]
    area3 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    density = np.sqrt(uv_double_areas(atlas.uv, atlas.faces) / np.maximum(area3, 1e-300)) * resolution
    order = np.argsort(density)
    cdf = np.cumsum(area3[order]) / area3.sum()
    p5, p95 = density[order][np.searchsorted(cdf, [0.05, 0.95])]
    return float(p95 / max(p5, 1e-300))


def unwrap_table(meshes, resolution: int, quick: bool):
    rows = []
    for name in meshes:
        mesh = read_mesh([os.path.join(MESH_DIR, name)])
        for label, options in UNWRAP_SETTINGS:
            if quick and label in ("one piece", "4096 + brute force") and len(mesh.faces) > 20000:
                continue
            t0 = time.perf_counter()
            atlas = xatlas_atlas(mesh, resolution, options=options)
            seconds = time.perf_counter() - t0
            rows.append({"mesh": name, "setting": label, "faces": int(len(mesh.faces)), "seconds": seconds,
                         "utilization": atlas.utilization(), "texel_utilization": atlas.stats["texel_utilization"],
                         "charts": atlas.stats["charts"], "density_p95_p5": density_spread(mesh, atlas, resolution)})
            r = rows[-1]
            print(f"| {name} | {label} | {r['seconds']:.2f} | {r['charts']} | {r['texel_utilization']:.3f} | "
                  f"{r['utilization']:.3f} | {r['density_p95_p5']:.2f} |", flush=True)
    return rows


def stage_table(meshes, resolutions, samples: int, out: str):
    rows = []
    for name in meshes:
        for res in resolutions:
            cache = tempfile.mkdtemp(prefix="aobake-bench-cache-")
            try:
                for state in ("cold", "warm"):
                    settings = BakeSettings(resolution=res, samples=samples, quiet=True, cache_dir=cache)
                    t0 = time.perf_counter()
                    result = bake_folder([os.path.join(MESH_DIR, name)], out, settings)
                    wall = time.perf_counter() - t0
                    sec = result.manifest["seconds"]
                    rows.append({"mesh": name, "resolution": res, "cache": state, "wall": wall, **sec})
                    print(f"| {name} | {res} | {state} | " + " | ".join(f"{sec[k]:.2f}" for k in
                          ("load", "unwrap", "raster", "trace", "dilate", "write"))
                          + f" | {wall:.2f} | {wall / sec['trace']:.2f} |", flush=True)
            finally:
                shutil.rmtree(cache, ignore_errors=True)
    return rows


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer meshes and settings")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--out", default=_bench.out_path("bench_stages"))
    args = _bench.parse(ap, {"quick": True, "samples": 8})
    meshes = ["spot.obj"] if args.smoke else ["spot.obj", "stanford-bunny.obj"] if args.quick else MESHES
    _bench.require(*(os.path.join(MESH_DIR, m) for m in meshes))
    unwrap_resolution, resolutions = (128, (64,)) if args.smoke else (1024, (512, 1024))
    print(f"machine: {_bench.describe_machine()}")
    print("\n| mesh | piece faces | unwrap s | charts | xatlas utilization (texels) | UV area used | "
          "density p95/p5 |\n|---|---|---|---|---|---|---|")
    unwrap_rows = unwrap_table(meshes, unwrap_resolution, args.quick)
    print(f"\n{args.samples} samples per texel\n")
    print("| mesh | res | atlas cache | load | unwrap | raster | trace | dilate | write | wall | wall/trace |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    stage_rows = stage_table(meshes, resolutions, args.samples, os.path.join(args.out, "bakes"))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "bench_stages.json"), "w") as f:
        json.dump({"machine": _bench.machine(), "samples": args.samples, "unwrap": unwrap_rows, "stages": stage_rows},
                  f, indent=2)


if __name__ == "__main__":
    main()
