"""Trace-stage throughput against pure embreex on the same rays, and seconds per stage.

    .venv/bin/python scripts/bench_trace.py [MESH] [--sizes 256 512 1024 2048] [--samples 256] [--repeats 3]

For each size, bakes MESH (default: the shared Stanford bunny) through aobake.pipeline.bake,
then replays the exact rays of the trace stage through `EmbreeScene.run(..., query='OCCLUDED')`
alone, with the same chunking and thread count, timing only the run() calls. Both are repeated
and the best of each kept (a shared machine's noise only ever adds time); the ratio is taken
within one run. The Embree scene build and the skip test start in the background when the
mesh is loaded (aobake.prefetch) and overlap the unwrap and raster stages; their own time is
printed beside the trace stage's. Prints a table with the load average and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from aobake.config import BakeSettings  # noqa: E402
from aobake.manifest import versions  # noqa: E402
from aobake.pipeline import bake  # noqa: E402
from aobake.sampling import hemisphere_directions  # noqa: E402
from aobake.trace import RAYS_PER_CHUNK, OcclusionScene, ray_origins  # noqa: E402

DEFAULT_MESH = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "assets", "meshes", "stanford-bunny.obj")


def pure_embree_seconds(result, settings, repeats: int = 1) -> tuple[float, int]:
    """Wall seconds of scene.run() alone over the trace stage's rays, same chunks and threads."""
    scene = OcclusionScene(result.mesh)
    texels = result.texels
    origins = ray_origins(scene, result.mesh, texels)
    per_chunk = max(1, RAYS_PER_CHUNK // settings.samples)
    batches = []
    for s in range(0, len(texels), per_chunk):
        c = slice(s, min(s + per_chunk, len(texels)))
        d = hemisphere_directions(texels.normal[c], texels.pixel[c], settings.samples, settings.sampler,
                                  settings.weighting, settings.seed).reshape(-1, 3)
        batches.append((np.repeat(origins[c], settings.samples, axis=0), np.ascontiguousarray(d)))
    scene.unoccluded(*batches[0], settings.max_distance)  # commit the BVH outside the timing
    threads = settings.threads or os.cpu_count()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(lambda b: scene.scene.run(b[0], b[1], query="OCCLUDED"), batches))
        best = min(best, time.perf_counter() - t0)
    return best, sum(len(b[0]) for b in batches)


def one_size(mesh_path: str, resolution: int, samples: int, repeats: int, out: str) -> dict:
    from aobake import prefetch

    settings = BakeSettings(resolution=resolution, samples=samples, quiet=True)
    trace_s, prefetch_s, result = float("inf"), None, None
    for _ in range(repeats):
        result = bake([mesh_path], out, settings)
        if result.manifest["seconds"]["trace"] < trace_s:
            trace_s = result.manifest["seconds"]["trace"]
            prefetch_s = prefetch.last_seconds()
    m = result.manifest
    embree_s, rays = pure_embree_seconds(result, settings, repeats)
    return {"mesh": os.path.basename(mesh_path), "triangles": m["counts"]["triangles"],
            "resolution": resolution, "samples": samples, "texels": m["counts"]["texels_covered"],
            "rays": rays, "seconds": m["seconds"], "trace_seconds": trace_s,
            "trace_mrays_per_s": rays / trace_s / 1e6, "prefetch_seconds": prefetch_s,
            "pure_embree_seconds": embree_s, "pure_embree_mrays_per_s": rays / embree_s / 1e6,
            "trace_share_in_embree": embree_s / trace_s, "load_average": os.getloadavg()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mesh", nargs="?", default=DEFAULT_MESH)
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024, 2048])
    ap.add_argument("--resolution", type=int, help="one size (same as --sizes N)")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="build/bench_trace")
    args = ap.parse_args()
    sizes = [args.resolution] if args.resolution else args.sizes
    rows = []
    print(f"machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}; "
          f"load average at start {os.getloadavg()[0]:.2f}")
    print("| mesh | size | texels | M rays | trace s | trace Mrays/s | pure embreex Mrays/s | efficiency | "
          "scene+skip s (overlapped) | load |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for size in sizes:
        r = one_size(args.mesh, size, args.samples, args.repeats, args.out)
        rows.append(r)
        pre = f"{r['prefetch_seconds']:.3f}" if r["prefetch_seconds"] is not None else "-"
        print(f"| {r['mesh']} | {size}² | {r['texels']} | {r['rays'] / 1e6:.1f} | {r['trace_seconds']:.3f} | "
              f"{r['trace_mrays_per_s']:.2f} | {r['pure_embree_mrays_per_s']:.2f} | "
              f"{100 * r['trace_share_in_embree']:.0f}% | {pre} | {r['load_average'][0]:.2f} |", flush=True)
    report = {"machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                          "processor": platform.processor()}, "versions": versions(), "rows": rows}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "bench_trace.json"), "w") as f:
        json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
