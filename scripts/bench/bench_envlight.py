"""The approximation's error: F x env(B, level(F)) against the Monte Carlo reference integral.

    .venv/bin/python -m scripts.bench.bench_envlight [--resolution 128] [--samples 256]
        [--reference-samples 1024] [--reference-texels 8000] [--json build/bench/envlight.json]

Scenes: a unit sphere alone (F = 1: the cone model is exact, so only the chain's own error and
the reference's noise remain), the sphere 0.1 above a 6 x 6 floor (procedural) and the shared
spot (../shared/assets/meshes/spot.obj). Environments: ../shared/assets/envmaps/studio_small_03_1k.hdr
and venice_sunset_1k.hdr. For each pair: bake, shade every texel with aobake's prefiltered chain
(cosine caps, env.latlong.mip_level) and, for comparison, with a plain area-weighted 2 x 2 box chain
looked up at the textbook level log2(sqrt(omega / omega_texel)) (what glGenerateMipmap and the
footprint formula give), then the reference (1/pi) int V L cos over the same texels
(reference_radiance: MIS of cosine and luminance rays through Embree). Relative errors
are of luminance per texel, over texels brighter than 1 % of the mean reference, also split by F.
Prints a table and writes JSON with the machine, versions and settings.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.env.chain import EnvChain, box_chain, error_report, lookup, prefilter, shade
from aobake.env.envfile import load_env
from aobake.env.latlong import HEMISPHERE_WIDTH, LOD_BIAS, cone_solid_angle, direction_to_uv, texel_footprint_level
from aobake.env.reference import view_reference
from aobake.exchange.bakeread import from_result
from aobake.exchange.meshfile import read_mesh
from aobake.mesh import from_arrays
from aobake.scenes import combine, icosphere, quad
from scripts.bench import _bench

ASSETS = _bench.ASSETS
ENVS = ("studio_small_03_1k.hdr", "venice_sunset_1k.hdr")
F_BINS = ((0.9, 1.01), (0.5, 0.9), (0.0, 0.5))


def sphere_over_floor():
    v, f = combine(quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], n=4), icosphere([0, 1.1, 0], 1.0, 3))
    return from_arrays(v, f, name="sphere_floor")


def sphere_alone():
    """Convex: F = 1 and B = n everywhere, where the cone model is exact; what remains is the
    chain's own error (interpolation, the pole rows) and the reference's noise."""
    return from_arrays(*icosphere([0, 0, 0], 1.0, 3), name="sphere")


def box_lookup(env: np.ndarray, maps, weighting: str) -> np.ndarray:
    """(R, R, 3) F x box-chain(B, texel-footprint level): the naive lat-long mip chain."""
    levels = tuple(lvl.astype(np.float32) for lvl in box_chain(env))
    chain = EnvChain(levels, env)
    omega = cone_solid_angle(maps.F, weighting).reshape(-1)
    level = texel_footprint_level(omega, env.shape[1])
    env_r = lookup(chain, direction_to_uv(maps.B.reshape(-1, 3)), np.nan_to_num(level, neginf=0.0))
    return (maps.F.reshape(-1, 1) * env_r).reshape(maps.F.shape + (3,)).astype(np.float32)


def by_F(approx, ref, mask, F) -> dict:
    out = {}
    for lo, hi in F_BINS:
        sel = mask & (F >= lo) & (F < hi)
        out[f"F {lo:g}-{min(hi, 1):g}"] = error_report(approx, ref.radiance, sel, ref.stderr)
    return out


def run_pair(result, name: str, env_name: str, args) -> dict:
    env = load_env(os.path.join(ASSETS, "envmaps", env_name))
    t = time.perf_counter()
    chain = prefilter(env)
    prefilter_s = time.perf_counter() - t
    t = time.perf_counter()
    lit = shade(result.maps, chain)
    shade_s = time.perf_counter() - t
    t = time.perf_counter()
    ref = view_reference(from_result(result, name), env, args.reference_samples,
                                args.reference_texels or None, args.threads)
    reference_s = time.perf_counter() - t
    mask = ref.mask & result.maps.coverage
    naive = box_lookup(env, result.maps, "cosine")
    return {
        "scene": name, "env": env_name, "texels": int(mask.sum()),
        "seconds": {"prefilter": round(prefilter_s, 3), "shade": round(shade_s, 3), "reference": round(reference_s, 3)},
        "reference_rays": int(ref.samples * mask.sum() * result.texels.supersample**2),
        "aobake": error_report(lit, ref.radiance, mask, ref.stderr),
        "aobake_by_F": by_F(lit, ref, mask, result.maps.F),
        "box_chain_footprint_level": error_report(naive, ref.radiance, mask, ref.stderr),
    }


def row(r: dict) -> str:
    a, b = r["aobake"], r["box_chain_footprint_level"]
    return (f"{r['scene']:13s} {r['env']:24s} {r['texels']:6d}  {a['rel_mean']:7.4f} {a['rel_median']:7.4f} "
            f"{a['rel_p95']:7.4f} {a['nmae']:7.4f} {a['rel_bias']:+8.4f}  {a['reference_rel_stderr_mean']:7.4f}  "
            f"{b['rel_mean']:7.4f} {b['rel_p95']:7.4f}  {r['seconds']['prefilter']:5.2f} "
            f"{r['seconds']['reference']:6.1f}")


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--reference-samples", type=int, default=1024)
    ap.add_argument("--reference-texels", type=int, default=8000, help="0 = every covered texel")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", default=_bench.out_path("bench", "envlight.json"))
    ap.add_argument("--envs", default=",".join(ENVS), help="shared lat-long environments")
    args = _bench.parse(ap, {"resolution": 32, "samples": 8, "reference_samples": 16, "reference_texels": 200,
                             "envs": ENVS[1]})
    envs = args.envs.split(",")
    _bench.require(*(os.path.join(ASSETS, "envmaps", e) for e in envs))
    scenes = [("sphere_alone", sphere_alone), ("sphere_floor", sphere_over_floor)]
    spot = os.path.join(ASSETS, "meshes", "spot.obj")
    if os.path.isfile(spot):
        scenes.append(("spot", lambda: read_mesh([spot])))
    out_root = os.path.join(os.path.dirname(args.json) or ".", "envlight")
    results = []
    print(f"{'scene':13s} {'env':24s} {'texels':>6s}  {'mean':>7s} {'median':>7s} {'p95':>7s} {'nmae':>7s} "
          f"{'bias':>8s}  {'ref.noise':>7s}  {'box mean':>7s} {'box p95':>7s}  {'pre s':>5s} {'ref s':>6s}")
    for name, make in scenes:
        settings = BakeSettings(resolution=args.resolution, samples=args.samples, quiet=True, threads=args.threads,
                                name=name)
        result = bake_folder([], os.path.join(out_root, name), settings, mesh=make())
        for env_name in envs:
            results.append(run_pair(result.bake, name, env_name, args))
            print(row(results[-1]), flush=True)
    report = {
        "what": "relative error of luminance, F x env(B, level(F)) against (1/pi) int V L cos (Monte Carlo, MIS)",
        "machine": _bench.machine(),
        "settings": {"bake": {"resolution": args.resolution, "samples": args.samples, "weighting": "cosine"},
                     "reference_samples": args.reference_samples, "reference_texels": args.reference_texels,
                     "hemisphere_width": HEMISPHERE_WIDTH, "lod_bias": LOD_BIAS},
        "results": results,
    }
    os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
    with open(args.json, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
