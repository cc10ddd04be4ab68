"""High-to-low bakes of real pairs: time, misses against the cage, error against a self-bake of
the source, and the cost of the projection rays against the AO rays.

Pairs:
* bunny: the Stanford bunny (69k faces) onto a decimated bunny (fast-simplification's quadric
  decimation to 5000 faces, `pip install fast-simplification`; the pair is skipped without it);
* sphere: a displaced sphere (icosphere of 82k faces, radius 1 + 0.04 (sin 5x sin 4y sin 3z) +
  0.02 sin 17x) onto an icosphere of 1280 faces.

For each pair: the target's atlas is an xatlas unwrap; the projection bake runs at RES² with
SAMPLES rays at three cage distances (0.5, 1 and 2 % of the target's bounding-box diagonal:
misses) and the middle one is measured against

* the self-bake of the source (its own atlas, RES², SAMPLES rays, another seed), looked up at
  each target texel's source point (nearest texel of the source's map): what a viewer of the
  high-poly's own map would see there, including that map's texel resampling;
* a high-sample reference (4096 rays, another seed) at the very same source points: the
  projection bake's noise alone.

    .venv/bin/python -m scripts.bench.bench_projection [--res 512] [--samples 256] [--out build/bench/projection.json]
"""

from __future__ import annotations

import os
import time
from functools import partial

import numpy as np

from aobake.config import BakeSettings
from aobake.exchange.meshfile import read_mesh
from aobake.highlow import projection_stage
from aobake.pipeline import bake, prepare
from aobake.trace import trace
from scripts.bench import _bench


def write_obj(path: str, vertices, faces) -> str:
    import trimesh

    trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False).export(path)
    return path


def bunny_pair(folder: str):
    try:
        import fast_simplification  # noqa: F401
    except ImportError:
        print("bunny pair skipped: pip install fast-simplification")
        return None
    import trimesh

    high = _bench.BUNNY
    m = trimesh.load(high, force="mesh")
    low = m.simplify_quadric_decimation(face_count=5000)
    return high, write_obj(os.path.join(folder, "bunny_low.obj"), low.vertices, low.faces)


def sphere_pair(folder: str, subdivisions: int = 6):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(s.vertices)
    x, y, z = v.T
    r = 1 + 0.04 * np.sin(5 * x) * np.sin(4 * y) * np.sin(3 * z) + 0.02 * np.sin(17 * x)
    high = write_obj(os.path.join(folder, "sphere_high.obj"), v * r[:, None], s.faces)
    lo = trimesh.creation.icosphere(subdivisions=3)
    low = write_obj(os.path.join(folder, "sphere_low.obj"), lo.vertices, lo.faces)
    return high, low


def source_map_lookup(src_result, points) -> np.ndarray:
    """F of the source's self-bake at source points (face, bary): nearest texel of its atlas."""
    atlas, R = src_result.atlas, src_result.maps.resolution
    uv = np.einsum("nk,nkd->nd", points.bary, atlas.uv[atlas.faces[points.face]])
    col = np.clip((uv[:, 0] * R).astype(int), 0, R - 1)
    row = np.clip(((1 - uv[:, 1]) * R).astype(int), 0, R - 1)
    return src_result.maps.F[row, col]


def run_pair(name: str, high: str, low: str, res: int, samples: int, ref_samples: int) -> dict:
    base = BakeSettings(resolution=res, samples=samples, quiet=True, uv="xatlas")
    target = read_mesh([low])
    diag = float(np.linalg.norm(np.ptp(target.vertices, axis=0)))
    out: dict = {"source": os.path.basename(high), "target": os.path.basename(low),
                 "source_triangles": int(len(read_mesh([high]).faces)), "target_triangles": int(len(target.faces)),
                 "resolution": res, "samples": samples, "cages": []}
    results = {}
    for rel in (0.005, 0.01, 0.02):
        s = base.replace(sources=(high,), cage_distance=rel * diag)
        t0 = time.perf_counter()
        r = bake([low], s)
        wall = time.perf_counter() - t0
        p = r.extra["projection"]
        row = {"cage_rel_diagonal": rel, "cage_distance": round(rel * diag, 6), "wall_seconds": round(wall, 2),
               "seconds": {k: round(v, 3) for k, v in r.seconds.items()},
               "texels": p["texels"], "texels_missed": p["texels_missed"],
               "miss_fraction": round(p["miss_fraction"], 5),
               "projection_rays": p["rays"], "projection_embree_seconds": p["embree_seconds"],
               "ao_rays": r.info["rays"], "ao_embree_seconds": r.info["embree_seconds"],
               "cost_per_ray_vs_ao_ray": p.get("cost_per_ray_vs_ao_ray"), "cost_vs_ao_rays": p.get("cost_vs_ao_rays"),
               "height": p["height"]}
        out["cages"].append(row)
        results[rel] = r
        print(f"{name} cage {rel:.3f} diag: {row['texels_missed']} of {row['texels']} texels missed; "
              f"projection {r.seconds.get('projection', 0):.2f} s, trace {r.seconds.get('trace', 0):.2f} s; "
              f"INTERSECT per ray / OCCLUDED per ray {row['cost_per_ray_vs_ao_ray']}", flush=True)
    # error of the middle cage's bake
    s = base.replace(sources=(high,), cage_distance=0.01 * diag)
    r = results[0.01]
    source = read_mesh([high])
    t0 = time.perf_counter()
    self_bake = bake([high], base.replace(seed=1))
    self_seconds = time.perf_counter() - t0
    atlas, texels = prepare(target, s)
    projected = projection_stage([low], target, texels, s)
    pts, index = projected.projection.texels, projected.projection.index
    F_map = r.maps.F.reshape(-1)[pts.texel]  # the projected bake per source point (supersample 1)
    hit_texels = ~r.misses.reshape(-1)[pts.texel].astype(bool)
    ref_self = source_map_lookup(self_bake, pts)
    sums, _ = trace(source, pts, base.replace(samples=ref_samples, seed=2))
    ref_hi = sums.clear / sums.total
    d_self = (F_map - ref_self)[hit_texels]
    d_hi = (F_map - ref_hi)[hit_texels]
    out["error"] = {
        "cage_rel_diagonal": 0.01, "points": int(hit_texels.sum()),
        "vs_self_bake_of_source": {"F_mae": float(np.abs(d_self).mean()),
                                   "F_rmse": float(np.sqrt((d_self ** 2).mean())),
                                   "F_p99": float(np.quantile(np.abs(d_self), 0.99)), "F_bias": float(d_self.mean()),
                                   "self_bake_seconds": round(self_seconds, 2)},
        "vs_4096_ray_reference_at_the_points": {"F_mae": float(np.abs(d_hi).mean()),
                                                "F_rmse": float(np.sqrt((d_hi ** 2).mean())),
                                                "F_p99": float(np.quantile(np.abs(d_hi), 0.99)),
                                                "F_bias": float(d_hi.mean())},
        "self_bake_vs_reference": {"F_mae": float(np.abs(ref_self - ref_hi)[hit_texels].mean())},
    }
    del index
    e = out["error"]
    print(f"{name}: F MAE vs self-bake {e['vs_self_bake_of_source']['F_mae']:.4f} "
          f"(p99 {e['vs_self_bake_of_source']['F_p99']:.4f}), vs 4096-ray reference "
          f"{e['vs_4096_ray_reference_at_the_points']['F_mae']:.4f}; self-bake vs reference "
          f"{e['self_bake_vs_reference']['F_mae']:.4f}", flush=True)
    return out


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--reference-samples", type=int, default=4096)
    ap.add_argument("--sphere-subdivisions", type=int, default=6, help="of the sphere pair's source icosphere")
    ap.add_argument("--out", default=_bench.out_path("bench", "projection.json"))
    ap.add_argument("--pairs", default="sphere,bunny")
    args = _bench.parse(ap, {"res": 32, "samples": 8, "reference_samples": 64, "sphere_subdivisions": 4,
                             "pairs": "sphere"})
    folder = os.path.join(os.path.dirname(args.out), "projection")
    os.makedirs(folder, exist_ok=True)
    print(_bench.describe_machine())
    report = {"pairs": {}}
    for name in args.pairs.split(","):
        make = {"bunny": bunny_pair, "sphere": partial(sphere_pair, subdivisions=args.sphere_subdivisions)}[name]
        pair = make(folder)
        if pair is not None:
            report["pairs"][name] = run_pair(name, *pair, args.res, args.samples, args.reference_samples)
    _bench.write_report(args.out, report)
    print(args.out)


if __name__ == "__main__":
    main()
