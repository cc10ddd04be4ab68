"""Adaptive sampling (--target-error) against fixed Sobol: rays, trace time and honesty.

    .venv/bin/python python -m scripts.bench.bench_adaptive [--quick] [--repeats 4] [--json build/bench_adaptive.json]

Cases (256², as the issue sets them): the demo scene at --max-distance 0.856 with p99 <= 0.01;
the unbounded Stanford bunny with p99 <= 0.01 and with RMSE <= 0.01. For each:

1. a reference of REF rays per point (another seed; cached in --cache), and every metric
   against it over all the bake's points (points skipped as unoccludable have exact F);
2. fixed Sobol at powers of two, and the count n* at which its metric reaches the target
   (log-log interpolation): the rays fixed Sobol needs;
3. the adaptive bake (stopping qmc, --samples 4096 the most): rays per traced point (fixed
   Sobol's --samples counts the same points), achieved metric
   over the target (honest within 0.8-1.25x), the manifest's predicted and estimated error, and
   the rays fixed Sobol needs for the *achieved* error (the equal-error ratio);
4. trace time (trace_points: the stage's own seconds) of the adaptive bake and of fixed Sobol
   at n*, interleaved `--repeats` times, each first in turn (the second of a pair ran faster
   here); the ratio is the median of the pairs' ratios (and their mean; the machine is shared).

--fixed-sampler lattice compares with the fixed counts a bake without --target-error now traces
(aobake.lattice); the adaptive bake is Sobol either way.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from aobake.adaptive import adaptive_report
from aobake.config import MAX_SAMPLES, BakeSettings
from aobake.exchange.meshfile import read_mesh
from aobake.pipeline import prepare, trace_points
from aobake.scenes import demo_scene
from scripts.bench import _bench

CASES = (("demo", 0.856, "p99"), ("bunny", math.inf, "p99"), ("bunny", math.inf, "rmse"))
TARGET = 0.01


def metric(err: np.ndarray, kind: str) -> float:
    return float(np.sqrt(np.mean(err ** 2)) if kind == "rmse" else np.quantile(np.abs(err), 0.99))


def rays_for(counts, values, target: float) -> float:
    """Rays at which fixed Sobol's metric reaches `target` (log-log between the counts around it;
    extrapolated from the last two beyond them)."""
    n, v = np.log(np.asarray(counts, float)), np.log(np.asarray(values, float))
    i = int(np.clip(np.searchsorted(-v, -math.log(target)), 1, len(v) - 1))
    slope = (v[i] - v[i - 1]) / (n[i] - n[i - 1])
    return float(math.exp(n[i - 1] + (math.log(target) - v[i - 1]) / slope))


def scene(name: str):
    return demo_scene() if name == "demo" else read_mesh([_bench.BUNNY])


def reference(name, mesh, texels, settings, rays: int, cache: str) -> np.ndarray:
    path = os.path.join(cache, f"ref_{name}_{settings.resolution}_{settings.max_distance}_{rays}.npy")
    if os.path.exists(path):
        return np.load(path)
    sums, _, _ = trace_points(mesh, texels, settings.replace(samples=rays, seed=987654321, sampler="sobol"))
    F = sums.clear / sums.total
    os.makedirs(cache, exist_ok=True)
    np.save(path, F)
    return F


def timed(mesh, texels, settings):
    t = time.perf_counter()
    sums, stats, _ = trace_points(mesh, texels, settings)
    return sums, stats, time.perf_counter() - t


def run_case(name, max_distance, kind, args) -> dict:
    mesh = scene(name)
    base = BakeSettings(resolution=args.resolution, max_distance=max_distance, quiet=True, sampler=args.fixed_sampler)
    _, texels = prepare(mesh, base)
    ref = reference(name, mesh, texels, base, args.ref, args.cache)
    counts = (64, 128, 256, 512, 1024) if kind == "p99" else (32, 64, 128, 256)
    values = []
    for n in counts:
        sums, _, _ = trace_points(mesh, texels, base.replace(samples=n))
        values.append(metric(sums.clear / sums.total - ref, kind))
    # toy sizes (--smoke) can extrapolate below 1 ray, or past what --samples takes
    fixed = min(max(rays_for(counts, values, TARGET), 1.0), float(MAX_SAMPLES))
    adaptive = base.replace(samples=4096, target_error=TARGET, target_metric=kind, sampler="sobol")
    fixed_settings = base.replace(samples=max(1, int(round(fixed))))
    pairs = []
    for i in range(args.repeats):  # interleaved, in turns first: each pair sees the same load
        if i % 2:
            f_sums, f_stats, t_f = timed(mesh, texels, fixed_settings)
        sums, stats, t_a = timed(mesh, texels, adaptive)
        if not i % 2:
            f_sums, f_stats, t_f = timed(mesh, texels, fixed_settings)
        pairs.append((t_a, t_f))
    achieved = metric(sums.clear / sums.total - ref, kind)
    report = adaptive_report(sums, adaptive, stats.rays, stats.predicted_error, stats.estimated_error)
    traced = f_stats.rays / fixed_settings.samples  # points traced (not skipped, not in contact)
    rays = stats.rays / traced  # per traced point, as fixed Sobol's --samples counts them
    equal = max(rays_for(counts, values, achieved), 1.0)
    ratios = [a / f for a, f in pairs]
    out = {"case": f"{name} {kind}", "max_distance": max_distance, "points": len(texels),
           "fixed_metric_by_count": dict(zip(map(str, counts), [round(v, 5) for v in values])),
           "fixed_rays_needed": round(fixed, 1), "fixed_metric_at_needed": round(
               metric(f_sums.clear / f_sums.total - ref, kind), 5),
           "adaptive_rays_per_point": round(rays, 1), "ray_ratio": round(rays / fixed, 3),
           "achieved": round(achieved, 5), "achieved_over_target": round(achieved / TARGET, 3),
           "predicted": report.get("predicted_error"), "estimated": report.get("estimated_error"),
           "fixed_rays_at_achieved": round(equal, 1), "equal_error_ray_ratio": round(rays / equal, 3),
           "trace_seconds": [[round(a, 3), round(f, 3)] for a, f in pairs],
           "time_ratio": round(float(np.median(ratios)), 3), "time_ratio_mean": round(float(np.mean(ratios)), 3)}
    print(f"{out['case']:11s} fixed {fixed:6.1f} rays | adaptive {rays:6.1f} rays = {out['ray_ratio']:.3f}x, "
          f"time {out['time_ratio']:.3f}x (mean {out['time_ratio_mean']:.3f}x) | achieved {achieved:.4f} "
          f"({out['achieved_over_target']:.2f}x target; "
          f"predicted {out['predicted']}, estimated {out['estimated']}) | equal-error rays "
          f"{out['equal_error_ray_ratio']:.3f}x", flush=True)
    return out


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="a 4096-ray reference and two timing pairs")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--ref", type=int, default=8192, help="reference rays per point")
    ap.add_argument("--cases", default="0,1,2", help="indices into CASES")
    ap.add_argument("--fixed-sampler", default="sobol", choices=("sobol", "lattice"),
                    help="the fixed counts' point set (sobol, as the issue sets it; lattice, the default sampler's)")
    ap.add_argument("--cache", default=_bench.out_path("bench_adaptive"))
    ap.add_argument("--json", default=_bench.out_path("bench_adaptive.json"))
    args = _bench.parse(ap, {"quick": True, "resolution": 32, "repeats": 1, "ref": 256, "cases": "0"})
    if args.quick:
        args.ref, args.repeats = min(args.ref, 4096), 2
    print(_bench.describe_machine(), flush=True)
    rows = [run_case(*CASES[int(i)], args) for i in args.cases.split(",")]
    _bench.write_report(args.json, {"target": TARGET, "resolution": args.resolution, "reference_rays": args.ref,
                                    "cases": rows, "load_average_end": round(os.getloadavg()[0], 2)})


if __name__ == "__main__":
    main()
