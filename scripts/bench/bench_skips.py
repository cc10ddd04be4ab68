"""What skipping saves, measured: uncovered texels, unoccludable parts, the bent normal, and
per-vertex against texture bakes.

    .venv/bin/python -m scripts.bench.bench_skips [--samples 128] [--out build/bench]

1. Texels outside charts are never traced: rays of the bake against rays for every texel.
2. A convex part with nothing within max distance gets F = 1 with no rays: trace seconds with
   the skip (pipeline.trace_points) against tracing every point (trace.trace).
3. --no-bent-normal: trace seconds with and without the direction sums.
4. Per-vertex against texture bakes: F RMSE at random surface points (reference: 8192 rays
   there) of barycentric-interpolated vertex F and of the bilinear texture lookup, with the
   cost of each bake, for a dense mesh (bunny) and a coarse one (spot).
"""

from __future__ import annotations

import json
import os
import tempfile
import time

import numpy as np

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.embreescene import forget_scenes
from aobake.exchange.meshfile import read_mesh
from aobake.mesh import from_arrays
from aobake.pipeline import trace_points
from aobake.preview.views import sample_map
from aobake.scenes import combine, icosphere, quad
from aobake.surface import surface_points as surface_points
from aobake.trace import trace
from scripts.bench import _bench

MESH_DIR = _bench.MESHES


def timed(fn):
    """(fn(), its seconds), from no kept Embree scene: each timed bake builds its own, as a new
    process does, so the first of a pair is not the only one to pay for it."""
    forget_scenes()
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def uncovered_texels(name: str, samples: int, res: int) -> dict:
    with tempfile.TemporaryDirectory() as out:
        settings = BakeSettings(resolution=res, samples=samples, quiet=True)
        r = bake_folder([os.path.join(MESH_DIR, name)], out, settings)
    covered = r.manifest["counts"]["texels_covered"]
    return {"texels": res * res, "covered": covered, "rays": r.manifest["counts"]["rays"],
            "rays_if_every_texel": res * res * samples, "saved_fraction": 1 - covered / (res * res)}


def unoccludable_parts(samples: int, res: int) -> dict:
    sphere = icosphere([0, 0, 0], 1.0, 4)
    floor = quad([-3, -3, -2.0], [6, 0, 0], [0, 6, 0], 8)[:2]  # 1 unit below the sphere
    mesh = from_arrays(*combine(sphere, floor))
    settings = BakeSettings(resolution=res, samples=samples, max_distance=0.5)
    with tempfile.TemporaryDirectory() as out:
        r = bake_folder([], out, settings.replace(quiet=True), mesh=mesh)
    texels = r.bake.texels
    (_, stats, skipped), with_skip = timed(lambda: trace_points(mesh, texels, settings))
    (_, full_stats), without = timed(lambda: trace(mesh, texels, settings))
    return {"points": len(texels), "skipped": skipped, "rays_with_skip": stats.rays, "rays_without": full_stats.rays,
            "seconds_with_skip": with_skip, "seconds_without": without}


def bent_normal_cost(name: str, samples: int, res: int) -> dict:
    mesh = read_mesh([os.path.join(MESH_DIR, name)])
    with tempfile.TemporaryDirectory() as out:
        texels = bake_folder([], out, BakeSettings(resolution=res, samples=8, quiet=True), mesh=mesh).bake.texels
    s = BakeSettings(resolution=res, samples=samples)
    _, with_b = timed(lambda: trace(mesh, texels, s))
    _, without_b = timed(lambda: trace(mesh, texels, s.replace(bent_normal=False)))
    return {"seconds_with_B": with_b, "seconds_without_B": without_b, "saved_fraction": 1 - without_b / with_b}


def per_vertex_vs_texture(name: str, samples: int, resolution: int, ref_samples: int) -> dict:
    mesh = read_mesh([os.path.join(MESH_DIR, name)])
    rng = np.random.default_rng(7)
    face = rng.integers(0, len(mesh.faces), 2000)
    bary = rng.dirichlet([1, 1, 1], 2000)
    pts = surface_points(mesh, np.arange(2000, dtype=np.int64) + (1 << 40), face, bary, 1, 1)
    ref, _ = trace(mesh, pts, BakeSettings(samples=ref_samples, seed=4242))
    F_ref = ref.clear / ref.total
    with tempfile.TemporaryDirectory() as out:
        vert, t_vert = timed(lambda: bake_folder([], out, BakeSettings(per_vertex=True, samples=samples, quiet=True),
                                          mesh=mesh))
        tex, t_tex = timed(lambda: bake_folder([], out, BakeSettings(resolution=resolution, samples=samples, quiet=True,
                                                              name="tex"), mesh=mesh))
    F_vert = np.einsum("nk,nk->n", bary, vert.bake.F[mesh.faces[face]])
    uv = np.einsum("nk,nkd->nd", bary, tex.bake.atlas.uv[tex.bake.atlas.faces[face]])
    F_tex = sample_map(tex.bake.maps.F, uv)
    return {"mesh": name, "triangles": int(len(mesh.faces)), "samples": samples, "resolution": resolution,
            "per_vertex": {"seconds": t_vert, "rays": vert.manifest["counts"]["rays"],
                           "F_rmse": float(np.sqrt(np.mean((F_vert - F_ref) ** 2)))},
            "texture": {"seconds": t_tex, "rays": tex.manifest["counts"]["rays"],
                        "F_rmse": float(np.sqrt(np.mean((F_tex - F_ref) ** 2)))}}


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--reference-samples", type=int, default=8192)
    ap.add_argument("--meshes", default="stanford-bunny.obj,spot.obj", help="shared meshes; the first is the main one")
    ap.add_argument("--out", default=_bench.out_path("bench"))
    args = _bench.parse(ap, {"samples": 8, "resolution": 32, "reference_samples": 256, "meshes": "spot.obj"})
    meshes = args.meshes.split(",")
    _bench.require(*(os.path.join(MESH_DIR, m) for m in meshes))
    res = args.resolution
    report = {"uncovered_texels": uncovered_texels(meshes[0], args.samples, res),
              "unoccludable_parts": unoccludable_parts(args.samples, res),
              "bent_normal": bent_normal_cost(meshes[0], args.samples, res),
              "per_vertex_vs_texture": [per_vertex_vs_texture(m, args.samples, res, args.reference_samples)
                                        for m in meshes]}
    print(json.dumps(report, indent=1))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "skips.json"), "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
