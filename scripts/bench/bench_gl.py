"""GL bake speed (ms per light) and the RT time at equal error, on one mesh.

    .venv/bin/python -m scripts.bench.bench_gl [MESH] [--resolution 1024] [--lights 512]
        [--shadow 1024 2048] [--reference-samples 4096] [--samples 64 128 256 512 1024]

One atlas and one set of texels (cached atlas, see scripts/bench/rt_vs_gl.py). The GL bake runs at each
shadow-map size and reports ms per light, its parts and the total; an RT bake with
--reference-samples is the reference; RT bakes at --samples give error against time, and the
RT time at the GL bake's error is read off the (log-log) curve. Prints a table; writes JSON
with the machine, versions and the renderer.
"""

from __future__ import annotations

import os
import time

import numpy as np

from aobake.config import BakeSettings
from aobake.exchange.meshfile import read_mesh
from aobake.gl.bake import compute_gl_maps
from aobake.pipeline import compute_rt_maps
from aobake.raster import rasterize
from scripts.bench import _bench
from scripts.bench.rt_vs_gl import MESHES, atlas_for


def mae(a, b) -> float:
    both = a.coverage & b.coverage
    return float(np.abs(a.F[both].astype(np.float64) - b.F[both]).mean())


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("mesh", nargs="?", default="stanford-bunny")
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--lights", type=int, default=512)
    ap.add_argument("--shadow", type=int, nargs="+", default=[1024, 2048])
    ap.add_argument("--reference-samples", type=int, default=4096)
    ap.add_argument("--samples", type=int, nargs="+", default=[64, 128, 256, 512, 1024])
    ap.add_argument("--json", default=_bench.out_path("bench_gl.json"))
    args = _bench.parse(ap, {"mesh": "spot", "resolution": 64, "lights": 16, "shadow": [256],
                             "reference_samples": 128, "samples": [8, 16]})
    path = args.mesh if os.path.exists(args.mesh) else os.path.join(MESHES, f"{args.mesh}.obj")
    _bench.require(path)
    _bench.require_gl()
    mesh = read_mesh([path])
    atlas = atlas_for(mesh, os.path.splitext(os.path.basename(path))[0], args.resolution)
    texels = rasterize(mesh, atlas, args.resolution)
    base = BakeSettings(resolution=args.resolution, lights=args.lights)
    gl = []
    for size in args.shadow:
        t0, c0 = time.perf_counter(), time.process_time()
        maps, info = compute_gl_maps(mesh, texels, base.replace(shadow_resolution=size))
        gl.append({"shadow_resolution": size, "seconds": time.perf_counter() - t0,
                   "cpu_seconds": time.process_time() - c0, "info": info, "maps": maps})
    ref_seconds = time.perf_counter()
    ref, _ = compute_rt_maps(mesh, texels, base.replace(samples=args.reference_samples, seed=7))
    ref_seconds = time.perf_counter() - ref_seconds
    rt = []
    for n in args.samples:
        t0, c0 = time.perf_counter(), time.process_time()
        maps, _ = compute_rt_maps(mesh, texels, base.replace(samples=n))
        rt.append({"samples": n, "seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
                   "mae": mae(maps, ref)})
    print(f"{args.mesh}: {len(mesh.faces)} triangles, {len(texels)} points at {args.resolution}², "
          f"{args.lights} lights, {gl[0]['info']['renderer']}")
    print(f"reference: RT {args.reference_samples} samples, {ref_seconds:.1f} s")
    print(f"load average {os.getloadavg()[0]:.2f} (other work on the machine inflates wall times, less CPU times)")
    print(f"{'':14s} {'seconds':>8s} {'CPU s':>7s} {'ms/light':>8s} {'F MAE vs ref':>13s} "
          f"{'RT s, CPU s at equal MAE':>25s}")
    log_e = np.log([r["mae"] for r in rt])[::-1]
    for g in gl:
        g["mae"] = mae(g["maps"], ref)
        # RT error falls with time: interpolate log time against log error (clamped to the range run)
        for key in ("seconds", "cpu_seconds"):
            log_t = np.log([r[key] for r in rt])[::-1]
            g[f"rt_{key}_at_equal_mae"] = float(np.exp(np.interp(np.log(g["mae"]), log_e, log_t)))
        print(f"GL shadow {g['shadow_resolution']:<4d} {g['seconds']:8.1f} {g['cpu_seconds']:7.1f} "
              f"{1e3 * g['info']['seconds_per_light']:8.1f} {g['mae']:13.4f} "
              f"{g['rt_seconds_at_equal_mae']:12.1f}, {g['rt_cpu_seconds_at_equal_mae']:6.1f}")
        del g["maps"]
    for r in rt:
        print(f"RT {r['samples']:<5d}      {r['seconds']:8.1f} {r['cpu_seconds']:7.1f} {'':8s} {r['mae']:13.4f}")
    out = {"machine": _bench.machine(),
           "settings": vars(args), "points": int(len(texels)), "reference_seconds": ref_seconds,
           "gl": gl, "rt": rt}
    _bench.write_report(args.json, out)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
