"""What culling by max distance saves: a small baked part in a large scene of occluders.

    .venv/bin/python -m scripts.bench.bench_culling [--copies 6] [--resolution 256] [--samples 64]
                                              [--max-distance 0.1] [--out build/bench]

The scene: copies x copies Stanford bunnies (69k triangles each) on a grid, as occluder-only
geometry (aobake.occluders), and the shared spot (5.9k triangles), scaled to a fifth of a bunny,
baked among them next to one bunny. With max distance D, occluder triangles farther than D
(plus the largest lift of a ray origin) from every baked triangle cannot be reached and never
enter the BVH. Two bakes of the same texels and rays:

  culled  trace(..., occluders=...): the exact-distance cull, then the BVH of what is left;
  full    every occluder triangle in the BVH (OcclusionScene with all parts).

Seconds are wall seconds: the cull alone, the whole bake (cull, scene set-up, trace; Embree
builds its BVH on the first query, inside the trace) and the trace stage. The two bakes' sums
are compared: they must be equal, ray for ray.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from aobake.config import BakeSettings
from aobake.exchange.meshfile import read_mesh
from aobake.mesh import Mesh
from aobake.occlusion.occluders import occluders_from, occluding_sets
from aobake.pipeline import prepare
from aobake.surface import OFFSET_REL
from aobake.trace import OcclusionScene, trace
from scripts.bench import _bench


def placed(mesh: Mesh, size: float, at) -> Mesh:
    """`mesh` scaled so its bounding box's largest side is `size`, its box centre moved to `at`
    and its lowest point to at[1]."""
    lo, hi = mesh.bounds
    s = size / float((hi - lo).max())
    v = (mesh.vertices - (lo + hi) / 2) * s
    v[:, 1] -= v[:, 1].min()
    return Mesh(v + np.asarray(at, float), mesh.faces, mesh.normals, None, mesh.sources)


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--copies", type=int, default=6, help="bunnies per side of the grid")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--max-distance", type=float, default=0.1, help="in bunny sizes (each bunny is 1 unit)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--out", default=_bench.out_path("bench"))
    args = _bench.parse(ap, {"copies": 2, "resolution": 32, "samples": 8})
    _bench.require(_bench.BUNNY, os.path.join(_bench.MESHES, "spot.obj"))

    bunny = read_mesh([_bench.BUNNY])
    spot = read_mesh([os.path.join(_bench.MESHES, "spot.obj")])
    bunnies = [placed(bunny, 1.0, (2.0 * i, 0.0, 2.0 * j)) for i in range(args.copies) for j in range(args.copies)]
    part = placed(spot, 0.2, (0.5, 0.0, 0.0))  # against the first bunny's side, 0.2 units tall
    occ = occluders_from(bunnies)
    settings = BakeSettings(resolution=args.resolution, samples=args.samples, max_distance=args.max_distance,
                            threads=args.threads, use_cache=False, quiet=True)
    _, texels = prepare(part, settings)
    rows = {}

    t0 = time.perf_counter()
    (oset,) = occluding_sets(part, occ, settings.max_distance, OFFSET_REL * part.radius)
    cull_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    culled, stats = trace(part, texels, settings, occluders=occ)
    rows["culled"] = {"triangles_in_bvh": int(len(part.faces) + len(oset.occluder_faces)),
                      "cull_seconds": round(cull_seconds, 3),
                      "bake_seconds": round(time.perf_counter() - t0, 3),  # cull again, build, trace
                      "trace_seconds": round(stats.seconds, 3)}
    t0 = time.perf_counter()
    scene = OcclusionScene(part, [(part.vertices, part.faces), (occ.vertices, occ.faces)])
    full, full_stats = trace(part, texels, settings, scene=scene)
    rows["full"] = {"triangles_in_bvh": int(len(part.faces) + len(occ.faces)), "cull_seconds": 0.0,
                    "bake_seconds": round(time.perf_counter() - t0, 3), "trace_seconds": round(full_stats.seconds, 3)}
    same = bool(np.array_equal(culled.clear, full.clear) and np.array_equal(culled.direction, full.direction))
    report = {
        "scene": {"occluder_triangles": int(len(occ.faces)), "baked_triangles": int(len(part.faces)),
                  "culled": int(oset.culled), "kept": int(len(oset.occluder_faces)),
                  "max_distance": args.max_distance, "points": int(len(texels)), "rays": int(stats.rays)},
        "rows": rows, "equal_sums": same,
        "speedup_bake": round(rows["full"]["bake_seconds"] / rows["culled"]["bake_seconds"], 2),
    }
    print(f"{report['scene']['occluder_triangles']:,} occluder triangles, {len(part.faces):,} baked; "
          f"max distance {args.max_distance}: {oset.culled:,} culled, {len(oset.occluder_faces):,} kept; "
          f"{len(texels):,} points x {args.samples} rays")
    print(f"{'':8} {'in BVH':>10} {'cull s':>8} {'bake s':>8} {'trace s':>8}")
    for name, r in rows.items():
        print(f"{name:8} {r['triangles_in_bvh']:>10,} {r['cull_seconds']:>8.2f} {r['bake_seconds']:>8.2f} "
              f"{r['trace_seconds']:>8.2f}")
    print(f"sums equal: {same}; bake (cull + build + trace) {report['speedup_bake']}x faster culled")
    print(_bench.describe_machine())
    _bench.write_report(os.path.join(args.out, "culling.json"), report)
    if not same:
        sys.exit("culled and full bakes differ")


if __name__ == "__main__":
    main()
