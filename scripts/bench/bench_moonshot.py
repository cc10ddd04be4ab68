"""The moonshot: the bunny at 1024² to F RMSE 0.005, and how long that bake takes, stage by stage.

    .venv/bin/python -m scripts.bench.bench_moonshot [MESH] [--resolution 1024] [--samples 256 384]
        [--target 0.005] [--reference-samples 8192] [--reference-texels 4096] [--denoise-samples ...]

Each count of --samples is a whole bake as a user runs it (pipeline.bake, then the bake folder
written: exchange.bakedir.write_bake), timed stage by stage from its manifest: load, unwrap,
raster, tangents, trace, dilate, write. The atlas cache is a fresh folder: a first bake of
--cold-samples rays unwraps cold (xatlas, then stored) in a process that has not yet imported the
backends (a fresh `aobake bake`), and is not on the error curve; the later ones find the cache warm.
The error is F's RMSE over a fixed random subset of the bake's texel points (--reference-texels,
seeded) against a Sobol reference of --reference-samples rays per point under another seed
(traced once, kept under build/).
The figures at the target are read off log-log lines through the warm bakes' (rays, RMSE),
(trace seconds, RMSE), (wall, RMSE) and (CPU, RMSE) pairs, between the two counts around it.
--denoise-samples adds bakes with --denoise at those counts (the filter timed as its own stage).
Beside each bake's wall time, its CPU seconds (every thread, and worker processes): on a shared
machine the wall time is the load's, and CPU / cores is what a quiet machine would take where the
work is parallel. Prints a markdown table of the stages and writes OUT/moonshot.json.
"""

from __future__ import annotations

import json
import os
import resource
import tempfile
import time

import numpy as np

from aobake.config import BakeSettings
from aobake.exchange.bakedir import write_bake
from aobake.pipeline import bake
from aobake.trace import trace
from scripts.bench import _bench

REFERENCE_SEED = 987654321  # not the bakes' seed: a shared Sobol prefix would hide the error
STAGES = ("load", "unwrap", "raster", "tangents", "trace", "denoise", "dilate", "write")


def reference_F(result, idx: np.ndarray, samples: int, cache_dir: str) -> np.ndarray:
    """(len(idx),) F of the bake's points idx with `samples` rays each, kept in cache_dir."""
    texels = result.texels
    stem = f"moonshot_ref_{result.name}_{result.settings.resolution}_{samples}_{len(idx)}.npz"
    path = os.path.join(cache_dir, stem)
    if os.path.exists(path):
        data = np.load(path)
        if np.array_equal(data["idx"], idx) and np.array_equal(data["pixel"], texels.pixel[idx]):
            return data["F"]
    print(f"reference: {len(idx)} points x {samples} rays ...", flush=True)
    settings = BakeSettings(samples=samples, seed=REFERENCE_SEED, sampler="sobol")
    sums, _ = trace(result.mesh, texels.subset(idx), settings)
    F = sums.clear / sums.total
    os.makedirs(cache_dir, exist_ok=True)
    np.savez(path, idx=idx, pixel=texels.pixel[idx], F=F)
    return F


def cpu_seconds() -> float:
    """CPU seconds of this process (every thread) and its finished children so far."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def one_bake(mesh_path: str, settings: BakeSettings, outdir: str):
    """(the TextureBake, stage seconds, wall seconds, CPU seconds) of a bake written to outdir."""
    t0, c0 = time.perf_counter(), cpu_seconds()
    written = write_bake(outdir, bake([mesh_path], settings))
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    return written.bake, dict(written.manifest.get("seconds", {})), wall, cpu  # --denoise: its own stage


def loglog_at(xs, ys, target: float) -> float:
    """x where y reaches target on the log-log line through the two (x, y) pairs around it (or the
    last two, extrapolated)."""
    pts = sorted(zip(xs, ys))
    pairs = list(zip(pts, pts[1:]))
    around = [(a, b) for a, b in pairs if (a[1] - target) * (b[1] - target) <= 0]
    (x0, y0), (x1, y1) = around[0] if around else pairs[-1]
    slope = (np.log(y1) - np.log(y0)) / (np.log(x1) - np.log(x0))
    return float(x0 * (target / y0) ** (1.0 / slope))


def table(rows, target: float) -> str:
    head = "| rays/texel | denoise | F RMSE | " + " | ".join(STAGES) + " | wall | CPU |"
    lines = [head, "|" + "---|" * (len(STAGES) + 5)]
    for r in rows:
        cells = [f"{r['seconds'][s]:.2f}" if s in r["seconds"] else "–" for s in STAGES]
        mark = " **≤ target**" if r["F_rmse"] <= target else ""
        cold = " (cold start)" if r["cache"] == "cold" else ""
        lines.append(f"| {r['samples']}{cold} | {'yes' if r['denoise'] else 'no'} | {r['F_rmse']:.4f}{mark} | "
                     + " | ".join(cells) + f" | {r['wall']:.2f} | {r['cpu']:.2f} |")
    return "\n".join(lines)


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("mesh", nargs="?", default=_bench.BUNNY)
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--samples", type=int, nargs="+", default=[256, 384])
    ap.add_argument("--cold-samples", type=int, default=16, help="rays of the cold-start bake (0: none)")
    ap.add_argument("--denoise-samples", type=int, nargs="*", default=[])
    ap.add_argument("--target", type=float, default=0.005)
    ap.add_argument("--reference-samples", type=int, default=8192)
    ap.add_argument("--reference-texels", type=int, default=4096)
    ap.add_argument("--threads", type=int, default=0, help="0: every core")
    ap.add_argument("--sampler", default="auto", help="the bakes' point set (auto: the lattice for fixed counts)")
    ap.add_argument("--out", default=_bench.out_path("bench_moonshot"))
    args = _bench.parse(ap, {"mesh": os.path.join(_bench.MESHES, "spot.obj"), "resolution": 64,
                             "samples": [8, 16, 32], "reference_samples": 256, "reference_texels": 256,
                             "target": 0.05})
    _bench.require(args.mesh)
    print(f"load average {os.getloadavg()[0]:.2f}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = BakeSettings(resolution=args.resolution, threads=args.threads, quiet=True, sampler=args.sampler,
                            cache_dir=os.path.join(tmp, "cache"))
        runs = [(args.cold_samples, False)] if args.cold_samples else []
        runs += [(n, False) for n in args.samples] + [(n, True) for n in args.denoise_samples]
        F_ref = idx = None
        for i, (n, denoise) in enumerate(runs):
            settings = base.replace(samples=n, denoise=denoise)
            result, seconds, wall, cpu = one_bake(args.mesh, settings, os.path.join(tmp, f"bake{i}"))
            if F_ref is None:
                size = min(args.reference_texels, len(result.texels))
                idx = np.sort(np.random.default_rng(12345).choice(len(result.texels), size=size, replace=False))
                F_ref = reference_F(result, idx, args.reference_samples, os.path.join(_bench.BUILD, "reference"))
            assert result.maps is not None and idx is not None
            F = result.maps.F.ravel()[result.texels.texel[idx]]
            rows.append({"samples": n, "denoise": denoise, "cache": "cold" if i == 0 else "warm",
                         "F_rmse": float(np.sqrt(np.mean((F - F_ref) ** 2))), "rays": result.info.get("rays"),
                         "texels": len(result.texels), "seconds": seconds, "wall": wall, "cpu": cpu,
                         "load_average": os.getloadavg()[0]})
            print(json.dumps(rows[-1]), flush=True)
    plain = [r for r in rows if not r["denoise"] and r["cache"] == "warm"]
    summary = {"target": args.target, "resolution": args.resolution, "reference_samples": args.reference_samples,
               "reference_texels": int(len(idx)) if idx is not None else 0, "machine": _bench.machine()}
    if len(plain) >= 2:
        err = [r["F_rmse"] for r in plain]
        summary["rays_per_texel_at_target"] = loglog_at([r["samples"] for r in plain], err, args.target)
        summary["trace_seconds_at_target"] = loglog_at([r["seconds"]["trace"] for r in plain], err, args.target)
        summary["wall_seconds_at_target_warm"] = loglog_at([r["wall"] for r in plain], err, args.target)
        summary["cpu_seconds_at_target_warm"] = loglog_at([r["cpu"] for r in plain], err, args.target)
        summary["unwrap_cold"] = rows[0]["seconds"].get("unwrap") if rows[0]["cache"] == "cold" else None
        summary["unwrap_warm"] = float(np.median([r["seconds"].get("unwrap", 0.0) for r in plain]))
    print(table(rows, args.target))
    print(json.dumps({k: v for k, v in summary.items() if k != "machine"}, indent=1))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "moonshot.json"), "w") as f:
        json.dump({"rows": rows, "summary": summary}, f, indent=1)


if __name__ == "__main__":
    main()
