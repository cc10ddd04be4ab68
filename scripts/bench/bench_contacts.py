"""Resting contacts: two ways of keeping ray origins off the far side of nearby geometry, measured.

    .venv/bin/python -m scripts.bench.bench_contacts [--resolution 256] [--samples 128] [--out build/bench]

Methods, on the same texels, rays and seed:
  none   the origins of surface.ray_origins as they were (smooth-surface lift + 1e-5 radius), traced.
  check  aobake's: each lift checked by one ray in the clearance scene (aobake.clearance),
         falling back to smaller lifts; points no lift clears are in contact (F = 0).
  fill   the production lightmapper's way: trace from ray_origins' origins, mark a texel invalid
         when at least 10 % of its first hits (a 16-ray INTERSECT probe along its own cosine
         directions) are back faces, and fill invalid texels from the mean F of valid
         8-neighbours on the chart, up to 8 rings.

Scenes: an icosphere (2 subdivisions) on one vertex on a single-sided floor, the same on a
closed slab, a box on the floor, a sphere sunk 5 % into it, and the demo scene. The measure is
the analytic bound of tests/occlusion/test_contacts.py: above an infinite plane F <= (1 + n_up) / 2, plus
2 h / (W - rho) for the floor's rim; a texel violates it when its k of N clear rays exceed the
binomial 1e-9 quantile of that bound. Reported: violating object texels, their mean excess, and
the seconds the method adds to the trace (its set-up; the rays are the same).
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.stats import binom

from aobake.config import BakeSettings
from aobake.maps import PointSums, reduce_to_maps
from aobake.mesh import from_arrays
from aobake.occlusion.clearance import cleared_origins
from aobake.progress import Progress
from aobake.raster import rasterize
from aobake.sampling import hemisphere_directions
from aobake.scenes import box, combine, demo_scene, icosphere, quad
from aobake.surface import ray_origins
from aobake.trace import OcclusionScene, _TraceState, trace
from aobake.unwrap import make_atlas
from scripts.bench import _bench

HALF = 5.0
PROBE = 16
INVALID_BACKFACE = 0.10
FILL_RINGS = 8


def scenes():
    floor = quad([-HALF, -HALF, 0], [2 * HALF, 0, 0], [0, 2 * HALF, 0], n=2)[:2]
    v, f = icosphere([0, 0, 0], 1.0, 2)
    resting = (v - [0, 0, v[:, 2].min()], f)
    slab = box([-HALF, -HALF, -0.5], [HALF, HALF, 0.0])
    yield "icosphere on a floor", from_arrays(*combine(floor, resting)), 2, HALF, 8
    yield "icosphere on a slab", from_arrays(*combine(slab, resting)), 2, HALF, 12
    yield "box on a floor", from_arrays(*combine(floor, box([-0.5, -0.5, 0], [0.5, 0.5, 1]))), 2, HALF, 8
    yield "sphere sunk 5 %", from_arrays(*combine(floor, icosphere([0, 0, 0.95], 1.0, 3))), 2, HALF, 8
    yield "demo", demo_scene(), 1, 3.0, 128


def violations(F, texels, samples, up, half, floor_faces):
    """(count, mean excess) of object texels above the plane brighter than its bound allows; object
    faces lying on the plane and facing it (a box's bottom) are in contact: their bound is 0."""
    p, n = texels.position, texels.normal
    on_plane = (np.abs(p[:, up]) < 1e-9) & (texels.geo_normal[:, up] < -0.999)
    obj = (texels.face >= floor_faces) & ((p[:, up] > 0) | on_plane)
    lateral = [d for d in range(3) if d != up]
    rho = np.abs(p[:, lateral]).max(axis=1)
    bound = (1 + n[:, up]) / 2 + 2 * np.maximum(p[:, up], 0) / np.maximum(half - rho, 1e-9)
    bound[on_plane] = 0.0
    limit = binom.isf(1e-9, samples, np.clip(bound, 0, 1)) / samples
    over = obj & (F > limit)
    return int(over.sum()), float((F[over] - np.minimum(bound[over], 1)).mean()) if over.any() else 0.0


def traced_from(scene, texels, settings, origins):
    state = _TraceState(scene, texels, settings, origins)
    with ThreadPoolExecutor(max_workers=state.threads) as pool:
        progress = Progress(enabled=False)
        progress.start("trace", len(texels) * settings.samples)
        state.run_round(pool, np.arange(len(texels)), settings.samples, progress)
    return state


def backface_invalid(scene, texels, settings, origins):
    """(n,) bool: points whose PROBE rays first hit back faces at least INVALID_BACKFACE of the time."""
    dirs = hemisphere_directions(texels.normal, texels.pixel, PROBE, settings.point_set, settings.weighting,
                                 settings.seed).reshape(-1, 3)
    o = np.repeat(origins, PROBE, axis=0)
    hits = scene.first_hits(o, dirs)
    back = (hits.face >= 0) & (np.einsum("nd,nd->n", hits.geo_normal, dirs) > 0)
    return back.reshape(-1, PROBE).mean(axis=1) >= INVALID_BACKFACE


def fill(F_map, coverage, invalid_map):
    """Invalid covered texels take the mean of valid covered 8-neighbours, ring by ring."""
    F = F_map.copy()
    valid = coverage & ~invalid_map
    todo = coverage & invalid_map
    for _ in range(FILL_RINGS):
        if not todo.any():
            break
        total = np.zeros_like(F, dtype=np.float64)
        count = np.zeros_like(F, dtype=np.float64)
        pv, pf = np.pad(valid, 1), np.pad(F * valid, 1)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy or dx:
                    sl = (slice(1 + dy, pv.shape[0] - 1 + dy), slice(1 + dx, pv.shape[1] - 1 + dx))
                    total += pf[sl]
                    count += pv[sl]
        ready = todo & (count > 0)
        F[ready] = total[ready] / count[ready]
        valid |= ready
        todo &= ~ready
    return F


def main():
    ap = _bench.parser(__doc__)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--out", default=_bench.out_path("bench"))
    args = _bench.parse(ap, {"resolution": 32, "samples": 8})
    settings = BakeSettings(resolution=args.resolution, samples=args.samples, quiet=True)
    rows = []
    for name, mesh, up, half, floor_faces in scenes():
        atlas = make_atlas(mesh, "xatlas", args.resolution)
        texels = rasterize(mesh, atlas, args.resolution)
        scene = OcclusionScene(mesh)
        R = args.resolution
        row = {"scene": name, "texels": len(texels)}
        t0 = time.perf_counter()
        origins = ray_origins(mesh, texels, scene.center, scene.radius, scene.scale)
        state = traced_from(scene, texels, settings, origins)
        base_seconds = time.perf_counter() - t0
        maps = reduce_to_maps(texels.texel, PointSums(state.clear, state.total, state.direction, texels.normal), R)
        row["none"] = violations(maps.F.ravel()[texels.texel], texels, args.samples, up, half, floor_faces)
        t0 = time.perf_counter()
        invalid = backface_invalid(scene, texels, settings, origins)
        inv_map = np.zeros(R * R, bool)
        inv_map[texels.texel[invalid]] = True
        filled = fill(maps.F, maps.coverage, inv_map.reshape(R, R))
        row["fill"] = violations(filled.ravel()[texels.texel], texels, args.samples, up, half, floor_faces)
        row["fill_seconds"] = round(time.perf_counter() - t0, 3)
        row["fill_invalid"] = int(invalid.sum())
        t0 = time.perf_counter()
        ray_origins(mesh, texels, scene.center, scene.radius, scene.scale)
        t1 = time.perf_counter()
        cleared_origins(mesh, texels, scene.clearance(mesh))  # builds the clearance scene
        row["check_seconds"] = round((time.perf_counter() - t1) - (t1 - t0), 3)
        sums, stats = trace(mesh, texels, settings, scene=scene)
        checked = reduce_to_maps(texels.texel, sums, R)
        row["check"] = violations(checked.F.ravel()[texels.texel], texels, args.samples, up, half, floor_faces)
        row["check_contact"] = stats.contact_points
        row["trace_seconds"] = round(base_seconds, 3)
        rows.append(row)
        print(f"{name:22s} texels {len(texels):6d} | violations none {row['none'][0]:4d} (excess {row['none'][1]:.3f}) "
              f"| fill {row['fill'][0]:4d} ({row['fill'][1]:.3f}; {row['fill_invalid']} invalid, "
              f"+{row['fill_seconds']:.2f} s) | check {row['check'][0]:4d} ({row['check'][1]:.3f}; "
              f"{row['check_contact']} in contact, +{row['check_seconds']:.2f} s) | trace {base_seconds:.2f} s",
              flush=True)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "contacts.json"), "w") as f:
        json.dump({"resolution": args.resolution, "samples": args.samples, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
