"""Ray-traced against shadow-map bakes of the shared meshes: agreement, timings, float16 drift.

    .venv/bin/python -m scripts.bench.rt_vs_gl [MESH ...] [--resolution 512] [--samples 1024]
        [--lights 512] [--shadow-resolution 2048] [--drift-lights 1024] [--json OUT]

For each mesh: one atlas and one set of texels, then the RT bake (Embree) and the GL bake
(llvmpipe or a GPU) of the very same points, compared by aobake.compare over the texels both
cover. With --drift-lights N, also the GL bake with N lights into float16 and float32 targets
(compared with each other). Prints a table; writes JSON with machine, versions and settings.
Atlases are cached in build/rt_vs_gl (xatlas takes ~20 s on the bunny).
"""

from __future__ import annotations

import os
import time

import numpy as np

from aobake.atlas import Atlas
from aobake.compare import compare_maps
from aobake.config import BakeSettings
from aobake.exchange.meshfile import read_mesh
from aobake.gl.bake import compute_gl_maps
from aobake.pipeline import compute_rt_maps
from aobake.raster import rasterize
from aobake.unwrap import make_atlas
from scripts.bench import _bench

MESHES = _bench.MESHES
DEFAULT = ["spot", "stanford-bunny", "fandisk", "teapot"]
CACHE = _bench.out_path("rt_vs_gl")


def atlas_for(mesh, name: str, resolution: int) -> Atlas:
    """make_atlas, cached on disk per mesh file content and resolution."""
    from aobake.exchange.manifest import sha256_file

    key = f"{name}-{resolution}-{sha256_file(mesh.sources[0])[:12]}.npz"
    path = os.path.join(CACHE, key)
    if os.path.exists(path):
        z = np.load(path)
        return Atlas(z["vmapping"], z["faces"], z["uv"], str(z["source"]))
    atlas = make_atlas(mesh, "auto", resolution)
    os.makedirs(CACHE, exist_ok=True)
    np.savez(path, vmapping=atlas.vmapping, faces=atlas.faces, uv=atlas.uv, source=atlas.source)
    return atlas


def run_mesh(name: str, args) -> dict:
    path = name if os.path.exists(name) else os.path.join(MESHES, f"{name}.obj")
    mesh = read_mesh([path])
    atlas = atlas_for(mesh, os.path.splitext(os.path.basename(path))[0], args.resolution)
    texels = rasterize(mesh, atlas, args.resolution)
    settings = BakeSettings(resolution=args.resolution, samples=args.samples, lights=args.lights,
                            shadow_resolution=args.shadow_resolution, pcf=args.pcf, weighting=args.weighting)
    t0 = time.perf_counter()
    rt, rt_info = compute_rt_maps(mesh, texels, settings)
    rt_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    gl, gl_info = compute_gl_maps(mesh, texels, settings)
    gl_seconds = time.perf_counter() - t0
    row = {"mesh": name, "triangles": int(len(mesh.faces)), "points": int(len(texels)),
           "rt_seconds": round(rt_seconds, 2), "gl_seconds": round(gl_seconds, 2),
           "gl_ms_per_light": round(1e3 * gl_info["seconds_per_light"], 2), "renderer": gl_info["renderer"],
           "rt_vs_gl": compare_maps(rt, gl, ("rt", "gl"))}
    if args.drift_lights:
        drift = {}
        for accum in ("float32", "float16"):
            s = settings.replace(lights=args.drift_lights, accum=accum)
            drift[accum], _ = compute_gl_maps(mesh, texels, s)
        row["float16_vs_float32"] = compare_maps(drift["float16"], drift["float32"], ("float16", "float32"))
        row["float32_vs_rt"] = compare_maps(drift["float32"], rt, ("float32", "rt"))
        row["float16_vs_rt"] = compare_maps(drift["float16"], rt, ("float16", "rt"))
    return row


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("meshes", nargs="*", default=DEFAULT)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--lights", type=int, default=512)
    ap.add_argument("--shadow-resolution", type=int, default=2048)
    ap.add_argument("--pcf", type=int, default=0)
    ap.add_argument("--weighting", default="cosine")
    ap.add_argument("--drift-lights", type=int, default=0)
    ap.add_argument("--json", default=_bench.out_path("rt_vs_gl.json"))
    args = _bench.parse(ap, {"meshes": ["spot"], "resolution": 64, "samples": 16, "lights": 16,
                             "shadow_resolution": 256, "drift_lights": 8})
    _bench.require(*(m if os.path.exists(m) else os.path.join(MESHES, f"{m}.obj") for m in args.meshes))
    _bench.require_gl()
    rows = [run_mesh(m, args) for m in args.meshes]
    print(f"RT {args.samples} samples vs GL {args.lights} lights (shadow {args.shadow_resolution}², "
          f"pcf {args.pcf}) at {args.resolution}², {args.weighting}")
    print(f"{'mesh':16s} {'tris':>7s} {'points':>8s} {'F MAE':>7s} {'F p99':>7s} {'bias':>8s} {'B med':>6s} "
          f"{'RT s':>6s} {'GL s':>6s} {'ms/light':>8s}")
    for r in rows:
        c = r["rt_vs_gl"]
        print(f"{r['mesh']:16s} {r['triangles']:7d} {r['points']:8d} {c['F']['mae']:7.4f} {c['F']['p99']:7.4f} "
              f"{c['F']['bias']:+8.4f} {c['B']['median_deg']:6.2f} {r['rt_seconds']:6.1f} {r['gl_seconds']:6.1f} "
              f"{r['gl_ms_per_light']:8.1f}")
        if "float16_vs_float32" in r:
            d = r["float16_vs_float32"]["F"]
            print(f"  {args.drift_lights} lights: float16 - float32 F MAE {d['mae']:.2e} max {d['max']:.2e} "
                  f"bias {d['bias']:+.2e}; vs RT: float32 MAE {r['float32_vs_rt']['F']['mae']:.4f}, "
                  f"float16 MAE {r['float16_vs_rt']['F']['mae']:.4f}")
    _bench.write_report(args.json, {"settings": vars(args), "rows": rows})
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
