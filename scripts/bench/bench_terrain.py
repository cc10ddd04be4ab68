"""Terrain AO, measured: the density estimator against ray tracing, time and error, on volumes
with exact answers and on the presets; the effect of the sample pattern and soft decision;
block size and Dask.

    .venv/bin/python -m scripts.bench.bench_terrain [--quick] [--out build/bench] [--only exact,presets,variants,blocks]

1. exact: a hemispherical pit of radius 0.5 in flat ground (F = 1/2 at its bottom and on its
   whole spherical wall), open ground (F = 1), a planet (F = 1), each given as a density function
   (a preset) and as a sampled volume (the .npy path), at two lattice resolutions. RT and
   density AO with the same --samples.
2. presets: density AO against RT (the mesh's reference) on noise terrains: MAE, p99, bias,
   B angle, over all vertices and over the interior (the density function goes on beyond the
   polygonised box, the mesh does not, so border vertices differ by construction), seconds.
3. variants: one change at a time to the density estimator's defaults, on the pit volume (its
   wall) and on a 3-octave noise terrain (against RT): soft decision, ray combination, width,
   steps, lift, the plane normalisation instead of the clearance cap, and a fixed direction set
   for every vertex (as on a GPU) with the smooth and the hard decision, where banding shows as
   roughness (mean |F_i - F_j| over mesh edges).
4. blocks: seconds by block size (the mesh is the same for every size), and the blocks as Dask
   tasks on a LocalCluster of 2 workers against the same bake on one process.
Seconds are wall seconds on a shared 2-core machine: compare rows, not machines.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import replace
from typing import Any

import numpy as np

from aobake.terrain import DensityAOSettings, Grid, Pit, Planet, TerrainSettings, bake_terrain, preset
from aobake.terrain.bake import compare_vertex_ao
from scripts.bench import _bench


def grid_of(fn, bounds, shape) -> Grid:
    b = np.asarray(bounds, dtype=np.float64)
    axes = [np.linspace(b[0, a], b[1, a], shape[a]) for a in range(3)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return Grid.from_array(fn(p.reshape(-1, 3)).reshape(p.shape[:3]), b)


PIT = Pit(radius=0.5)
PIT_BOUNDS = [[-1.0, -0.75, -1.0], [1.0, 0.25, 1.0]]


def pit_stats(result, F) -> dict:
    v = result.mesh.vertices
    bottom = int(np.argmin(np.linalg.norm(v - PIT.bottom, axis=1)))
    wall = v[:, 1] < -0.1
    ground = np.linalg.norm(v[:, [0, 2]], axis=1) > PIT.radius + 2 * result.lattice.cell
    return {"bottom": float(F[bottom]), "wall_mean_err": float(F[wall].mean() - 0.5),
            "wall_max_abs_err": float(np.abs(F[wall] - 0.5).max()), "ground_min": float(F[ground].min())}


def exact_scenes(cells: list[int], samples: int) -> list[dict]:
    rows = []
    for n in cells:  # n cells across the 2-unit box: r = n / 4 cells
        scenes = [
            ("pit", "function", PIT, PIT_BOUNDS),
            ("pit", "volume", grid_of(PIT, PIT_BOUNDS, (n + 1, n // 2 + 1, n + 1)), None),
            ("flat", "volume", grid_of(lambda p: -p[:, 1], PIT_BOUNDS, (n + 1, n // 2 + 1, n + 1)), None),
            ("planet", "function", Planet(radius=0.8), [[-1, -1, -1], [1, 1, 1]]),
            ("planet", "volume", grid_of(Planet(radius=0.8), [[-1, -1, -1], [1, 1, 1]], (n + 1,) * 3), None),
        ]
        for scene, kind, density, bounds in scenes:
            t = time.perf_counter()
            r = bake_terrain(density, TerrainSettings(ao="both", samples=samples, resolution=n), bounds=bounds)
            row = {"scene": scene, "input": kind, "cells": n, "vertices": r.counts["vertices"],
                   "wall_seconds": round(time.perf_counter() - t, 2)}
            for method, ao in r.ao.items():
                stats = pit_stats(r, ao.F) if scene == "pit" else {"min": float(ao.F.min()), "mean": float(ao.F.mean())}
                row[method] = {**stats, "seconds": round(ao.seconds, 2), **ao.work}
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def interior(result, margin: float) -> np.ndarray:
    v = result.mesh.vertices
    lo, hi = result.lattice.bounds
    return np.all((v[:, [0, 2]] > lo[[0, 2]] + margin) & (v[:, [0, 2]] < hi[[0, 2]] - margin), axis=1)


def subset(ao, mask):
    return replace(ao, F=ao.F[mask], B=ao.B[mask])


def presets(resolution: int, samples: int, count: int = 4) -> list[dict]:
    """The first `count` of the preset scenes, RT against density AO."""
    rows = []
    scenes = (("noise, 8 octaves", preset("noise")), ("noise, 3 octaves", preset("noise", octaves=3)),
              ("noise, 8 octaves, warp 0.5", preset("noise", warp=0.5, seed=1)),
              ("planet + 4 octaves", preset("planet", octaves=4, seed=2)))
    for label, density in scenes[:count]:
        r = bake_terrain(density, TerrainSettings(ao="both", samples=samples, resolution=resolution))
        inner = interior(r, 0.5) if "planet" not in label else np.ones(len(r.keys), bool)
        c_in = compare_vertex_ao(subset(r.ao["rt"], inner), subset(r.ao["density"], inner))
        row = {"scene": label, "vertices": r.counts["vertices"], "all": r.comparison, "interior": c_in,
               "rt_F_mean": float(r.ao["rt"].F.mean()), "density_F_mean": float(r.ao["density"].F.mean())}
        rows.append(row)
        print(json.dumps({"scene": label, "F_mae": r.comparison["F_mae"], "interior_F_mae": c_in["F_mae"],
                          "interior_bias": c_in["F_bias"], "seconds": r.comparison["seconds"]}), flush=True)
    return rows


VARIANTS = [
    ("defaults (smooth, min, width 1.5 spacing, 24 steps, refine 3)", {}),
    ("soft = inside (one-sided)", {"soft": "inside"}),
    ("soft = hard", {"soft": "hard"}),
    ("combine = product (no refinement)", {"combine": "product"}),
    ("refine = 0", {"refine": 0}),
    ("refine = 0, steps = 64", {"refine": 0, "steps": 64}),
    ("width_per_step = 0.5", {"width_per_step": 0.5}),
    ("width_per_step = 3", {"width_per_step": 3.0}),
    ("steps = 16", {"steps": 16}),
    ("steps = 48", {"steps": 48}),
    ("lift = 0.5 cell", {"lift": 0.5}),
    ("no clearance cap, plane normalisation", {"clearance": False, "normalise": True}),
    ("no clearance cap, no normalisation", {"clearance": False, "normalise": False}),
    ("no jitter", {"jitter": False}),
    ("one direction set for all vertices, smooth", {"rotate": False, "jitter": False}),
    ("one direction set for all vertices, hard", {"rotate": False, "jitter": False, "soft": "hard"}),
]


def roughness(mesh, F) -> float:
    f = mesh.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return float(np.abs(F[e[:, 0]].astype(np.float64) - F[e[:, 1]]).mean())


def variants(pit_cells: int, noise_resolution: int, samples: int,
             count: int = len(VARIANTS)) -> tuple[list[dict], dict]:
    """The first `count` of VARIANTS of the density estimator, on the pit and on 3-octave noise."""
    pit = grid_of(PIT, PIT_BOUNDS, (pit_cells + 1, pit_cells // 2 + 1, pit_cells + 1))
    noise = preset("noise", octaves=3)
    ref = bake_terrain(noise, TerrainSettings(ao="rt", samples=4 * samples, resolution=noise_resolution))
    inner = interior(ref, 0.5)
    rows = []
    for label, change in VARIANTS[:count]:
        ds = replace(DensityAOSettings(), **change)
        s_pit = TerrainSettings(ao="density", samples=samples, density=ds)
        t = time.perf_counter()
        rp = bake_terrain(pit, s_pit)
        tp = time.perf_counter() - t
        rn = bake_terrain(noise, replace(s_pit, resolution=noise_resolution))
        c = compare_vertex_ao(subset(ref.ao["rt"], inner), subset(rn.ao["density"], inner))
        row = {"variant": label, "settings": change, "pit": pit_stats(rp, rp.ao["density"].F),
               "pit_seconds": round(tp, 2),
               "noise3": {k: c[k] for k in ("F_mae", "F_p99", "F_bias")},
               "noise3_roughness": roughness(rn.mesh, rn.ao["density"].F),
               "noise3_seconds": round(rn.ao["density"].seconds, 2)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows, {"rt_roughness": roughness(ref.mesh, ref.ao["rt"].F), "rt_samples": 4 * samples}


def blocks(resolution: int, samples: int, dask: bool) -> dict:
    density = preset("noise")
    out = {"by_block": []}
    first = None
    for block in (8, 16, 32, 64):
        t = time.perf_counter()
        r = bake_terrain(density, TerrainSettings(ao="density", samples=samples, resolution=resolution, block=block))
        seconds = time.perf_counter() - t
        first = first or r
        same = np.array_equal(r.keys, first.keys) and np.allclose(r.ao["density"].F, first.ao["density"].F, atol=1e-6)
        out["by_block"].append({"block": block, "blocks": r.counts["blocks"], "seconds": round(seconds, 2),
                                "sample_seconds": round(r.seconds["blocks_sample"], 2),
                                "polygonise_seconds": round(r.seconds["blocks_polygonise"], 2),
                                "density_ao_seconds": round(r.seconds["blocks_density_ao"], 2),
                                "same_as_block_8": bool(same)})
        print(json.dumps(out["by_block"][-1]), flush=True)
    if dask:
        from aobake.cluster import connect

        settings = TerrainSettings(ao="density", samples=samples, resolution=resolution, block=32)
        t = time.perf_counter()
        local = bake_terrain(density, settings)
        t_local = time.perf_counter() - t
        with connect(cluster="local:2") as client:
            client.wait_for_workers(2, timeout=60)
            t = time.perf_counter()
            remote = bake_terrain(density, settings, client=client)
            t_dask = time.perf_counter() - t
        out["dask"] = {"workers": 2, "local_seconds": round(t_local, 2), "dask_seconds": round(t_dask, 2),
                       "same": bool(np.array_equal(local.keys, remote.keys)
                                    and np.allclose(local.ao["density"].F, remote.ao["density"].F, atol=1e-6)),
                       "load_average": os.getloadavg()}
        print(json.dumps(out["dask"]), flush=True)
    return out


def markdown(report: dict) -> str:
    lines = []
    if "exact" in report:
        lines += ["| scene | input | cells across | vertices | RT | RT s | density | density s |", "|" + "---|" * 8]
        def fmt(r, m):
            s = r[m]
            if r["scene"] == "pit":
                return (f"bottom {s['bottom']:.3f}, wall {s['wall_mean_err']:+.3f} "
                        f"(max {s['wall_max_abs_err']:.3f}), ground min {s['ground_min']:.3f}")
            return f"min {s['min']:.4f}, mean {s['mean']:.4f}"

        for r in report["exact"]:
            lines.append(f"| {r['scene']} | {r['input']} | {r['cells']} | {r['vertices']} | {fmt(r, 'rt')} | "
                         f"{r['rt']['seconds']} | {fmt(r, 'density')} | {r['density']['seconds']} |")
        lines.append("")
    if "presets" in report:
        lines += ["| preset | vertices | F MAE (all) | F MAE / p99 / bias (interior) | B median | RT s | density s |",
                  "|" + "---|" * 7]
        for r in report["presets"]:
            a, i = r["all"], r["interior"]
            lines.append(f"| {r['scene']} | {r['vertices']} | {a['F_mae']:.4f} | {i['F_mae']:.4f} / {i['F_p99']:.3f} / "
                         f"{i['F_bias']:+.4f} | {a.get('B_angle_median_deg', float('nan')):.2f} deg | "
                         f"{a['seconds']['rt']} | {a['seconds']['density']} |")
        lines.append("")
    if "variants" in report:
        rt_rough = report["variants_reference"]["rt_roughness"]
        lines += [f"| variant | pit bottom | pit wall mean err / max | noise3 MAE / p99 / bias | roughness "
                  f"(RT {rt_rough:.4f}) | s (pit + noise3) |", "|" + "---|" * 6]
        for r in report["variants"]:
            p, n = r["pit"], r["noise3"]
            lines.append(f"| {r['variant']} | {p['bottom']:.3f} | {p['wall_mean_err']:+.3f} / "
                         f"{p['wall_max_abs_err']:.3f} | {n['F_mae']:.4f} / {n['F_p99']:.3f} / {n['F_bias']:+.4f} | "
                         f"{r['noise3_roughness']:.4f} | "
                         f"{r['pit_seconds']} + {r['noise3_seconds']} |")
        lines.append("")
    if "blocks" in report:
        lines += ["| block | blocks | seconds | sample | polygonise | density AO | same mesh and F |", "|" + "---|" * 7]
        for r in report["blocks"]["by_block"]:
            lines.append(f"| {r['block']} | {r['blocks']} | {r['seconds']} | {r['sample_seconds']} | "
                         f"{r['polygonise_seconds']} | {r['density_ao_seconds']} | {r['same_as_block_8']} |")
        if "dask" in report["blocks"]:
            d = report["blocks"]["dask"]
            lines.append(f"\nDask, {d['workers']} local workers: {d['dask_seconds']} s against {d['local_seconds']} s "
                         f"in one process (same result: {d['same']}; load {d['load_average']})")
    return "\n".join(lines) + "\n"


# lattice sizes: cells across the exact scenes, the presets' resolution, (pit cells, noise
# resolution) of the variants, the block comparison's resolution
SIZES: dict[str, dict[str, Any]] = {
    "full": {"exact": [32, 64], "presets": 64, "variants": (64, 48), "blocks": 96},
    "quick": {"exact": [32], "presets": 48, "variants": (32, 32), "blocks": 48},
    "smoke": {"exact": [16], "presets": 16, "variants": (16, 16), "blocks": 16},
}


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller lattices and fewer rays (a few minutes)")
    ap.add_argument("--out", default=_bench.out_path("bench"))
    ap.add_argument("--only", default="exact,presets,variants,blocks")
    ap.add_argument("--samples", type=int, default=None)
    ap.add_argument("--no-dask", action="store_true")
    args = _bench.parse(ap, {"samples": 8, "no_dask": True})
    only = set(args.only.split(","))
    samples = args.samples or (32 if args.quick else 64)
    sizes = SIZES["smoke" if args.smoke else "quick" if args.quick else "full"]
    report = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "load": os.getloadavg()},
              "samples": samples, "quick": args.quick}
    if "exact" in only:
        report["exact"] = exact_scenes(sizes["exact"], samples)
    if "presets" in only:
        report["presets"] = presets(sizes["presets"], samples, 1 if args.smoke else 4)
    if "variants" in only:
        pit_cells, noise_resolution = sizes["variants"]
        report["variants"], report["variants_reference"] = variants(pit_cells, noise_resolution, samples,
                                                                    2 if args.smoke else len(VARIANTS))
    if "blocks" in only:
        report["blocks"] = blocks(sizes["blocks"], samples, dask=not args.no_dask)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "terrain.json"), "w") as f:
        json.dump(report, f, indent=2)
    table = markdown(report)
    with open(os.path.join(args.out, "terrain.md"), "w") as f:
        f.write(table)
    print(table)


if __name__ == "__main__":
    main()
