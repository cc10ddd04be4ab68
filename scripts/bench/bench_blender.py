"""Time to equal error against Blender Cycles' AO bake, on an analytic atlas.  [needs bpy]

    .venv/bin/python -m scripts.bench.bench_blender [--bpy BPY_VENV/bin/python] [--resolution 256]

Runs only where Blender's Python module is installed in a venv of its own (never a dependency:
`python3 -m venv BPY_VENV && BPY_VENV/bin/pip install bpy`, then pass --bpy or set
AOBAKE_BPY_PYTHON=BPY_VENV/bin/python); without it, says so and exits 0 (--smoke then
runs aobake's side alone). The scene is disk_scene of tests/helpers/scenes.py (a floor under a thin disk),
whose floor texels have an exact F. aobake unwraps it (xatlas) and writes the OBJ with its atlas
UVs; Blender imports that OBJ and bakes AO into the same atlas (scripts/bench/_blender_ao.py, 2 threads, as aobake).
For each sample count, both errors are measured over the floor texels both cover against the
exact F; the figure is aobake's trace seconds to reach Blender's RMSE at its largest count
(interpolated log-log between aobake's runs), against Blender's bake seconds there. Cycles jitters
its samples over each texel's footprint (an area average) and aobake samples the texel's point:
on this smooth floor the two differ by under 1e-4.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time

import numpy as np

from aobake.config import BakeSettings
from aobake.exchange.obj import write_obj
from aobake.pipeline import compute_rt_maps, unwrap_options
from aobake.progress import NULL_PROGRESS
from aobake.raster import center_coverage_count, rasterize
from aobake.unwrap import make_atlas
from scripts.bench import _bench
from tests.helpers.scenes import disk_scene, exact_floor_F

BLENDER_SIDE = os.path.join(os.path.dirname(__file__), "_blender_ao.py")


def interpolate_seconds(points, target):
    """Seconds at which RMSE reaches target on a log-log line through (seconds, rmse) points."""
    pts = sorted(points)
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if e0 >= target >= e1:
            f = (np.log(e0) - np.log(target)) / (np.log(e0) - np.log(e1))
            return float(np.exp(np.log(t0) + f * (np.log(t1) - np.log(t0))))
    (t0, e0), (t1, e1) = pts[-2:]
    slope = (np.log(e1) - np.log(e0)) / (np.log(t1) - np.log(t0))
    return float(t1 * (target / e1) ** (1 / slope))


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--bpy", default=_bench.BPY_PYTHON,
                    help="a Python with bpy importable (default: $AOBAKE_BPY_PYTHON)")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--blender-samples", type=int, nargs="+", default=[16, 64, 256])
    ap.add_argument("--aobake-samples", type=int, nargs="+", default=[8, 16, 32, 64, 128, 256])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=_bench.out_path("bench_blender"))
    args = _bench.parse(ap, {"resolution": 32, "blender_samples": [4], "aobake_samples": [4, 8]})
    have_bpy = _bench.bpy_importable(args.bpy)
    if not have_bpy:
        print(f"bpy not importable from {args.bpy or '(no --bpy, no $AOBAKE_BPY_PYTHON)'}: Blender comparison skipped"
              + ("; the smoke run bakes aobake's side alone" if args.smoke else ""))
        if not args.smoke:
            return
    R = args.resolution
    mesh = disk_scene()
    settings = BakeSettings(resolution=R, quiet=True, threads=args.threads, padding=0)
    atlas = make_atlas(mesh, "xatlas", R, NULL_PROGRESS, unwrap_options(settings), None)
    texels = rasterize(mesh, atlas, R)
    floor = (np.abs(texels.position[:, 2]) < 1e-9) & (texels.geo_normal[:, 2] > 0.99)
    # texels whose centre lies inside a triangle: Blender bakes texel centres, aobake's coverage
    # is conservative (every texel a triangle touches)
    floor &= (center_coverage_count(atlas.uv, atlas.faces, R) > 0).ravel()[texels.texel]
    tex, exact = texels.texel[floor], exact_floor_F(texels.position[floor])
    rows = []
    print(f"load average {os.getloadavg()[0]:.2f}; {R}², {floor.sum()} floor texels, {args.threads} threads")
    def time_aobake(n):
        """(best seconds of 3, F RMSE, CPU seconds of that run) of aobake's trace stage at n rays."""
        best = None
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            maps, _ = compute_rt_maps(mesh, texels, settings.replace(samples=n))
            seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
            best = (seconds, cpu) if best is None else min(best, (seconds, cpu))
        e = maps.F.ravel()[tex] - exact
        return best[0], float(np.sqrt(np.mean(e ** 2))), best[1]

    for n in args.aobake_samples:
        seconds, rmse, cpu = time_aobake(n)
        rows.append({"who": "aobake", "samples": n, "seconds": seconds, "F_rmse": rmse, "cpu_seconds": cpu})
        print(rows[-1], flush=True)
    if not have_bpy:
        return
    with tempfile.TemporaryDirectory() as tmp:
        obj = os.path.join(tmp, "disk.obj")
        write_obj(obj, mesh.vertices[atlas.vmapping], mesh.normals[atlas.vmapping], atlas.uv, atlas.faces)
        for n in args.blender_samples:
            out = os.path.join(tmp, f"ao_{n}.npy")
            run = subprocess.run([args.bpy, BLENDER_SIDE, obj, out, str(R), str(n), str(args.threads)],
                                 capture_output=True, text=True)
            if run.returncode != 0:
                print(run.stdout[-2000:], run.stderr[-2000:])
                raise SystemExit("Blender bake failed")
            seconds, cpu = (float([ln for ln in run.stdout.splitlines() if ln.startswith(key)][-1].split()[1])
                            for key in ("SECONDS ", "CPU_SECONDS "))
            F = np.load(out).ravel()[tex]
            baked = F >= 0
            e = F[baked] - exact[baked]
            rows.append({"who": "blender", "samples": n, "seconds": seconds, "cpu_seconds": cpu,
                         "F_rmse": float(np.sqrt(np.mean(e ** 2))),
                         "F_mean_error": float(e.mean()), "texels_compared": int(baked.sum())})
            print(rows[-1], flush=True)
    top = max((r for r in rows if r["who"] == "blender"), key=lambda r: r["samples"])
    ao = [(r["seconds"], r["F_rmse"]) for r in rows if r["who"] == "aobake"]
    t_equal = interpolate_seconds(ao, top["F_rmse"])
    # this machine's speed drifts over minutes: aobake's two largest counts timed again right
    # after Blender's longest bake give a pair measured close together
    again = [time_aobake(n)[:2] for n in sorted(args.aobake_samples)[-2:]]
    t_adjacent = interpolate_seconds(again, top["F_rmse"])
    # CPU seconds (every thread of each process) drift less than wall seconds on a shared machine;
    # a side that spins idle threads would pay for them here, so the wall figure stays the headline
    cpu_equal = interpolate_seconds([(r["cpu_seconds"], r["F_rmse"]) for r in rows if r["who"] == "aobake"],
                                    top["F_rmse"])
    summary = {"blender_samples": top["samples"], "blender_rmse": top["F_rmse"], "blender_seconds": top["seconds"],
               "aobake_seconds_at_equal_rmse": t_equal, "speedup": top["seconds"] / t_equal,
               "aobake_seconds_at_equal_rmse_right_after": t_adjacent,
               "speedup_right_after": top["seconds"] / t_adjacent,
               "blender_cpu_seconds": top["cpu_seconds"], "aobake_cpu_seconds_at_equal_rmse": cpu_equal,
               "cpu_speedup": top["cpu_seconds"] / cpu_equal, "load_average": os.getloadavg()}
    print(json.dumps(summary, indent=1))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "blender.json"), "w") as f:
        json.dump({"rows": rows, "summary": summary}, f, indent=1)


if __name__ == "__main__":
    main()
