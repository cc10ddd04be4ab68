"""The hemisphere point sets at equal rays: F RMSE and B's angle error, lattice against Sobol.

    .venv/bin/python -m scripts.bench.bench_samplers [--scene NAME ...] [--rays 32,64,110,128,256]
        [--seeds 3] [--points 8000] [--reference-samples 8192]

Per scene (the shared meshes, the demo scene at --max-distance 0.856, the floor under a thin
disk whose F is exact), a seeded random subset of --points texel points at 256², traced at each
count of --rays with each --sampler (default sobol and lattice: see aobake.lattice) under
--seeds seeds. F's RMSE is against a Sobol reference of --reference-samples rays under another
seed (kept under build/; the disk's floor is exact), B's error is the mean angle (degrees) to the
reference's bent normal over the points with any clear ray. Prints a markdown table and writes
OUT/samplers.json.
"""

from __future__ import annotations

import json
import os

import numpy as np

from aobake.config import BakeSettings
from aobake.exchange.meshfile import read_mesh
from aobake.pipeline import atlas_cache, trace_points, unwrap_options
from aobake.progress import NULL_PROGRESS
from aobake.raster import rasterize
from aobake.scenes import demo_scene
from aobake.unwrap import make_atlas
from scripts.bench import _bench
from tests.helpers.scenes import disk_scene, exact_floor_F

REFERENCE_SEED = 987654321  # not the bakes' seeds: a shared prefix would hide the error
SCENES = ("stanford-bunny.obj", "disk", "CornellBox-Original.obj", "teapot.obj", "spot.obj", "fandisk.obj", "demo")


def scene_points(name: str, resolution: int, points: int):
    """(mesh, texel points subset, max_distance, exact F or None) of a scene."""
    max_distance, exact = float("inf"), None
    if name == "demo":
        mesh, max_distance = demo_scene(), 0.856
    elif name == "disk":
        mesh = disk_scene()
    else:
        mesh = read_mesh([os.path.join(_bench.MESHES, name)])
    settings = BakeSettings(resolution=resolution, max_distance=max_distance)
    how = "auto" if name not in ("demo", "disk") else "xatlas"
    texels = rasterize(mesh, make_atlas(mesh, how, resolution, NULL_PROGRESS, unwrap_options(settings),
                                        atlas_cache(settings)), resolution)
    if name == "disk":  # the floor's texels, whose F is exact
        floor = np.flatnonzero((np.abs(texels.position[:, 2]) < 1e-9) & (texels.geo_normal[:, 2] > 0.99))
        texels = texels.subset(floor)
    idx = np.sort(np.random.default_rng(0).choice(len(texels), min(points, len(texels)), replace=False))
    sub = texels.subset(idx)
    if name == "disk":
        exact = exact_floor_F(sub.position)
    return mesh, sub, max_distance, exact


def reference(name, mesh, sub, max_distance, samples: int, resolution: int, cache: str):
    """(F (n,), unit B (n, 3), NaN where no ray was clear) of the points, kept in `cache`."""
    path = os.path.join(cache, f"samplers_ref_{os.path.splitext(name)[0]}_{resolution}_{len(sub)}_{samples}.npz")
    if os.path.exists(path):
        data = np.load(path)
        if np.array_equal(data["pixel"], sub.pixel):
            return data["F"], data["B"]
    print(f"reference: {name}, {len(sub)} points x {samples} rays ...", flush=True)
    sums, _, _ = trace_points(mesh, sub, BakeSettings(samples=samples, seed=REFERENCE_SEED, sampler="sobol",
                                                       max_distance=max_distance, quiet=True))
    length = np.linalg.norm(sums.direction, axis=1, keepdims=True)
    B = np.where(length > 0, sums.direction / np.maximum(length, 1e-300), np.nan)
    os.makedirs(cache, exist_ok=True)
    np.savez(path, pixel=sub.pixel, F=sums.clear / sums.total, B=B)
    return sums.clear / sums.total, B


def errors(mesh, sub, max_distance, F_ref, B_ref, sampler: str, rays: int, seed: int) -> tuple[float, float]:
    """(F RMSE, B mean angle error in degrees) of one trace of the points."""
    settings = BakeSettings(samples=rays, seed=seed, sampler=sampler, max_distance=max_distance, quiet=True)
    sums, _, _ = trace_points(mesh, sub, settings)
    F = sums.clear / sums.total
    length = np.linalg.norm(sums.direction, axis=1, keepdims=True)
    B = sums.direction / np.maximum(length, 1e-300)
    ok = (sums.clear > 0) & np.isfinite(B_ref).all(axis=1)
    angle = np.degrees(np.arccos(np.clip(np.einsum("nd,nd->n", B[ok], B_ref[ok]), -1.0, 1.0)))
    return float(np.sqrt(np.mean((F - F_ref) ** 2))), float(angle.mean()) if ok.any() else float("nan")


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--scene", action="append", help=f"repeatable (default: {', '.join(SCENES)})")
    ap.add_argument("--rays", default="32,64,110,128,256")
    ap.add_argument("--sampler", action="append", help="repeatable (default sobol and lattice)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--points", type=int, default=8000)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--reference-samples", type=int, default=8192)
    ap.add_argument("--reference-cache", default=_bench.out_path("bench"))
    ap.add_argument("--out", default=_bench.out_path("bench_samplers"))
    args = _bench.parse(ap, {"scene": ["spot.obj", "disk"], "rays": "16,24", "seeds": 1, "points": 500,
                             "resolution": 64, "reference_samples": 256})
    scenes = args.scene or list(SCENES)
    _bench.require(*[os.path.join(_bench.MESHES, s) for s in scenes if s.endswith(".obj")])
    samplers = args.sampler or ["sobol", "lattice"]
    counts = [int(x) for x in args.rays.split(",")]
    rows = []
    print(f"load average {os.getloadavg()[0]:.2f}")
    print("| scene | sampler | " + " | ".join(f"{n} rays: F RMSE, B°" for n in counts) + " |")
    print("|---|---|" + "---|" * len(counts))
    for name in scenes:
        mesh, sub, max_distance, exact = scene_points(name, args.resolution, args.points)
        F_ref, B_ref = reference(name, mesh, sub, max_distance, args.reference_samples, args.resolution,
                                 args.reference_cache)
        if exact is not None:
            F_ref = exact
        for sampler in samplers:
            cells = []
            for n in counts:
                e = np.array([errors(mesh, sub, max_distance, F_ref, B_ref, sampler, n, s) for s in range(args.seeds)])
                rows.append({"scene": name, "sampler": sampler, "rays": n, "F_rmse": float(e[:, 0].mean()),
                             "B_degrees": float(np.nanmean(e[:, 1]))})
                cells.append(f"{rows[-1]['F_rmse']:.5f}, {rows[-1]['B_degrees']:.2f}")
            print(f"| {name} | {sampler} | " + " | ".join(cells) + " |", flush=True)
    print(f"load average {os.getloadavg()[0]:.2f}")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "samplers.json"), "w") as f:
        json.dump({"load_average": os.getloadavg(), "points": args.points, "seeds": args.seeds, "rows": rows}, f,
                  indent=1)


if __name__ == "__main__":
    main()
