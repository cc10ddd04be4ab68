"""Interpolation error at segment mid-points against the number of keyframes K, per animation.

    .venv/bin/python -m scripts.bench.bench_anim [--resolution 128] [--samples 64] [--k 3,5,9,17] [--out FILE]

Bakes each shared animation (AnimatedMorphCube, AnimatedMorphSphere, Fox Survey/Walk/Run) with
`aobake.anim.bake.bake_keyframes(..., check_error=True)` (written by anim.keyfile.write_keyframe_bake)
for every K and reports, over the
segments, the mean and worst F MAE, the mean F p99, the mean B median angle, the noise floor
(mean standard error of F at the mid-points) and the seconds spent. Prints a table and writes
JSON with the machine, versions and settings.
"""

from __future__ import annotations

import json
import os
import tempfile
import time

import numpy as np

from aobake.anim.bake import bake_keyframes
from aobake.anim.keyfile import write_keyframe_bake
from aobake.anim.sources import open_source
from aobake.config import BakeSettings
from scripts.bench import _bench

ASSETS = _bench.ANIMATED
ANIMATIONS = [("AnimatedMorphCube.gltf", None), ("AnimatedMorphSphere.gltf", None),
              ("Fox.glb", "Survey"), ("Fox.glb", "Walk"), ("Fox.glb", "Run")]


def measure(path: str, animation, k: int, settings: BakeSettings, loop: bool) -> dict:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        r = write_keyframe_bake(out, bake_keyframes(
            open_source([path], animation), settings, keyframes=k, check_error=True, loop=loop))
        seconds = time.perf_counter() - t0
    seg = r.bake.segments
    return {"K": k, "segments": len(seg), "poses_baked": r.manifest["counts"]["poses_baked"],
            "F_mae_mean": float(np.mean([s["F_mae"] for s in seg])), "F_mae_max": max(s["F_mae"] for s in seg),
            "F_p99_mean": float(np.mean([s["F_p99"] for s in seg])),
            "B_median_deg_mean": float(np.mean([s["B_median_deg"] for s in seg])),
            "noise": float(np.mean([s["noise"] for s in seg])), "seconds": round(seconds, 2),
            "seconds_per_pose": round(seconds / max(1, r.manifest["counts"]["poses_baked"]), 3)}


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--k", default="3,5,9,17", help="comma-separated keyframe counts")
    ap.add_argument("--loop", action="store_true", help="treat every animation as looping")
    ap.add_argument("--out", default=_bench.out_path("bench_anim.json"))
    args = _bench.parse(ap, {"resolution": 32, "samples": 8, "k": "3"})
    settings = BakeSettings(resolution=args.resolution, samples=args.samples, padding=2, quiet=True)
    ks = [int(x) for x in args.k.split(",")]
    rows = []
    print(f"{'animation':<28} {'K':>3} {'poses':>5} {'F MAE':>8} {'max':>8} {'F p99':>7} {'B med°':>7} "
          f"{'noise':>7} {'s':>6}")
    for name, animation in ANIMATIONS[:1] if args.smoke else ANIMATIONS:
        path = os.path.join(ASSETS, name)
        if not os.path.isfile(path):
            print(f"{name}: not found under {ASSETS}, skipped")
            continue
        label = name.split(".")[0] + (f" {animation}" if animation else "")
        for k in ks:
            row = dict(measure(path, animation, k, settings, args.loop), animation=label)
            rows.append(row)
            print(f"{label:<28} {k:>3} {row['poses_baked']:>5} {row['F_mae_mean']:8.5f} {row['F_mae_max']:8.5f} "
                  f"{row['F_p99_mean']:7.4f} {row['B_median_deg_mean']:7.3f} {row['noise']:7.4f} "
                  f"{row['seconds']:6.2f}", flush=True)
    report = {"machine": _bench.machine(), "settings": settings.to_dict(), "loop": args.loop, "rows": rows}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
