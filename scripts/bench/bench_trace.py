"""Trace-stage throughput against pure embreex on the same rays, and seconds per stage.

    .venv/bin/python -m scripts.bench.bench_trace [MESH] [--resolution 1024] [--samples 256] [--repeats 3]

Bakes MESH (default: the shared Stanford bunny) through aobake.pipeline.bake, then replays the
exact rays of the trace stage through `EmbreeScene.run(..., query='OCCLUDED')` alone, with the
same chunking and thread count, timing only the run() calls (the BVH is built before). Two
references: embreex's default scene (robust, watertight triangle test: what plain embreex gives)
and a scene with aobake's own flags (trace.ROBUST_OCCLUSION), so the share of the trace stage
spent outside Embree shows on its own. Every figure is the best of --repeats interleaved rounds in this process
(the trace stage: the bake's own, then pipeline.compute_rt_maps again on the same texels, as the
bake's trace stage runs it), and the share is also given as the median of the rounds' ratios.
Prints a table and writes JSON.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.pipeline import compute_rt_maps
from aobake.sampling import hemisphere_directions
from aobake.surface import ray_origins
from aobake.trace import RAYS_PER_CHUNK, ROBUST_OCCLUSION, OcclusionScene
from scripts.bench import _bench

DEFAULT_MESH = _bench.BUNNY


class Replay:
    """The trace stage's rays (same chunks, same threads) in an embreex scene of the mesh with or
    without the robust flag, BVH built; run() returns the wall seconds of the scene.run() calls.
    The rays are made GROUP chunks at a time, outside the timing (all of a 2048² bake's would
    not fit in memory)."""

    GROUP = 16  # chunks of 2^18 rays: 100 MB of rays at a time

    def __init__(self, result, settings, robust: bool):
        self.scene = OcclusionScene(result.mesh, robust=robust)
        self.result, self.settings = result, settings
        texels = result.texels
        self.origins = ray_origins(result.mesh, texels, self.scene.center, self.scene.radius, self.scene.scale)
        per_chunk = max(1, RAYS_PER_CHUNK // settings.samples)
        self.chunks = [slice(s, min(s + per_chunk, len(texels))) for s in range(0, len(texels), per_chunk)]
        self.scene.unoccluded(*self.batch(self.chunks[0]), settings.max_distance)  # commit the BVH untimed
        self.threads = settings.threads or os.cpu_count()
        self.rays = len(texels) * settings.samples

    def batch(self, c: slice):
        """(origins, directions) (n, 3) float32 of the texels in c, as the trace stage makes them."""
        t, s = self.result.texels, self.settings
        d = hemisphere_directions(t.normal[c], t.pixel[c], s.samples, s.point_set, s.weighting, s.seed)
        return np.repeat(self.origins[c], s.samples, axis=0), np.ascontiguousarray(d.reshape(-1, 3))

    def run(self) -> float:
        seconds = 0.0
        with ThreadPoolExecutor(self.threads) as pool:
            for g in range(0, len(self.chunks), self.GROUP):
                batches = [self.batch(c) for c in self.chunks[g:g + self.GROUP]]
                t0 = time.perf_counter()
                list(pool.map(lambda b: self.scene.scene.run(b[0], b[1], query="OCCLUDED"), batches))
                seconds += time.perf_counter() - t0
        return seconds


def trace_stage_seconds(result, settings) -> float:
    """Wall seconds of the bake's trace stage run again on its texels (pipeline.compute_rt_maps)."""
    t0 = time.perf_counter()
    compute_rt_maps(result.mesh, result.texels, settings)
    return time.perf_counter() - t0


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("mesh", nargs="?", default=DEFAULT_MESH)
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5, help="interleaved rounds of each (default 5)")
    ap.add_argument("--out", default=_bench.out_path("bench_trace"))
    args = _bench.parse(ap, {"mesh": os.path.join(_bench.MESHES, "spot.obj"), "resolution": 64, "samples": 8,
                             "repeats": 2})
    _bench.require(args.mesh)
    settings = BakeSettings(resolution=args.resolution, samples=args.samples, quiet=True)
    result = bake_folder([args.mesh], args.out, settings)
    m = result.manifest
    robust, same = Replay(result.bake, settings, robust=True), Replay(result.bake, settings, robust=ROBUST_OCCLUSION)
    rays = robust.rays
    # interleaved rounds: a machine that slows down for a while slows all three alike
    trace_runs, robust_runs, same_runs = [m["seconds"]["trace"]], [robust.run()], [same.run()]
    for _ in range(args.repeats - 1):
        trace_runs.append(trace_stage_seconds(result.bake, settings))
        robust_runs.append(robust.run())
        same_runs.append(same.run())
    trace_s, embree_s, same_s = min(trace_runs), min(robust_runs), min(same_runs)
    round_share = float(np.median(np.asarray(robust_runs) / np.asarray(trace_runs)))
    report = {
        "machine": _bench.machine(), "mesh": os.path.basename(args.mesh), "triangles": m["counts"]["triangles"],
        "resolution": args.resolution, "samples": args.samples, "texels": m["counts"]["texels_covered"],
        "rays": rays, "seconds": m["seconds"], "trace_seconds_runs": trace_runs, "trace_seconds": trace_s,
        "trace_mrays_per_s": rays / trace_s / 1e6,
        "pure_embree_seconds": embree_s, "pure_embree_mrays_per_s": rays / embree_s / 1e6,
        "trace_share_in_embree": embree_s / trace_s, "pure_embree_seconds_runs": robust_runs,
        "trace_share_in_embree_median_of_rounds": round_share, "aobake_flags_embree_seconds_runs": same_runs,
        "aobake_flags_embree_seconds": same_s, "aobake_flags_embree_mrays_per_s": rays / same_s / 1e6,
        "trace_share_in_embree_same_flags": same_s / trace_s, "robust_occlusion": ROBUST_OCCLUSION,
    }
    print(f"{report['mesh']} ({report['triangles']} tris) {args.resolution}² x {args.samples}: "
          f"{report['texels']} texels, {rays / 1e6:.1f} M rays")
    print("stage seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in m["seconds"].items()))
    print(f"trace stage  {trace_s:7.2f} s  {report['trace_mrays_per_s']:6.2f} Mrays/s  (best of "
          + ", ".join(f"{t:.2f}" for t in trace_runs) + ")")
    print(f"pure embreex {embree_s:7.2f} s  {report['pure_embree_mrays_per_s']:6.2f} Mrays/s  default scene "
          f"(robust): the trace stage runs at {100 * report['trace_share_in_embree']:.0f}% of its rate "
          f"(best against best; median of the rounds' ratios {100 * round_share:.0f}%)")
    print(f"pure embreex {same_s:7.2f} s  {report['aobake_flags_embree_mrays_per_s']:6.2f} Mrays/s  aobake's flags "
          f"(robust={ROBUST_OCCLUSION}): ray queries are {100 * report['trace_share_in_embree_same_flags']:.0f}% "
          f"of the trace stage")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "bench_trace.json"), "w") as f:
        json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
