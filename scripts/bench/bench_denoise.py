"""--denoise against the undenoised bake and against Intel Open Image Denoise, at equal rays.

    .venv/bin/python -m scripts.bench.bench_denoise [--quick] [--out build/bench_denoise]

Scenes: the shared Stanford bunny at 256² against an 8192-ray reference over every traced
texel (cached under build/), and a floor under a thin disk whose floor texels have an exact F
(1 - the view factor of a parallel disk). For 16, 64 and 256 rays per texel, the undenoised
bake, aobake's surface denoiser and, when pyoidn is importable (pip install pyoidn, or
PYTHONPATH=FOLDER for a folder it was installed into with pip --target), OIDN's RTLightmap filter
and its RT filter (albedo 1, normal = B) on the gutter-filled F image. Per row: F RMSE, p99
absolute error, contact bias (mean signed error over the texels darkest 2% by the reference;
> 0 = lightened), the seam metric (mean |F_i - F_j| over texel pairs of different UV charts
less than one texel spacing apart in 3-D, minus the same for the reference: what the map adds
across seams), the claimed error (rms stderr) and seconds. Writes OUT/denoise.json.

Then, time to equal error (--equal-error, on by default; --resolution may be repeated): on the
bunny, fixed Sobol with --target-rays (256) sets the RMSE to reach; --denoise bakes (the default
sampler: the lattice, aobake.lattice) over a ladder
of ray counts, interleaved with the fixed ones in each round (the machine is shared), give the
RMSE and the seconds (trace + filter) of each count; the count where the denoised RMSE crosses the
target is interpolated (log-log), and its seconds over fixed Sobol's is the ratio. Wall and CPU
seconds are both reported, with the load average. The ladder's bakes find the filter's design
(aobake.denoise_design: neighbours and kernels, which depend only on the atlas) in memory; the
ratio is also given with the seconds a first bake of the atlas adds to build it, and those a
new process adds to read it from the atlas cache. A fixed lattice of --target-rays (the default
sampler's fixed count) gives a second, lower, RMSE to reach and time to compare with.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from aobake import denoise_design
from aobake.config import BakeSettings
from aobake.denoise import denoise_maps
from aobake.dilate import dilate
from aobake.exchange.meshfile import read_mesh
from aobake.maps import reduce_to_maps
from aobake.pipeline import atlas_cache, trace_points, unwrap_options
from aobake.progress import NULL_PROGRESS
from aobake.raster import rasterize
from aobake.unwrap import make_atlas
from scripts.bench import _bench
from tests.helpers.scenes import disk_scene, exact_floor_F


def prepare(name: str, resolution: int, ref_samples: int, cache: str, points: int = 0):
    """(mesh, atlas, texels, eval index into texels, reference F at those texels); a mesh's
    reference F is kept in the folder `cache`. points > 0: the reference covers that many
    texels (a seeded random subset), not all of them."""
    settings = BakeSettings(resolution=resolution)
    if name == "disk":
        mesh, exact = disk_scene(), exact_floor_F
        atlas = make_atlas(mesh, "xatlas", resolution, NULL_PROGRESS, unwrap_options(settings), atlas_cache(settings))
        texels = rasterize(mesh, atlas, resolution)
        idx = np.flatnonzero((np.abs(texels.position[:, 2]) < 1e-9) & (texels.geo_normal[:, 2] > 0.99))
        return mesh, atlas, texels, idx, exact(texels.position[idx])
    mesh = read_mesh([os.path.join(_bench.MESHES, name)])
    atlas = make_atlas(mesh, "auto", resolution, NULL_PROGRESS, unwrap_options(settings), atlas_cache(settings))
    texels = rasterize(mesh, atlas, resolution)
    idx = np.arange(len(texels))
    which = "all"
    if 0 < points < len(texels):
        idx, which = np.sort(np.random.default_rng(0).choice(len(texels), points, replace=False)), f"{points}"
    path = os.path.join(cache, f"reference_{which}_{os.path.splitext(name)[0]}_{resolution}_{ref_samples}.npz")
    if os.path.exists(path) and np.array_equal(np.load(path)["pixel"], texels.pixel[idx]):
        F = np.load(path)["F"]
    else:
        print(f"reference: {name} {resolution}², {len(idx)} texels x {ref_samples} rays ...", flush=True)
        sums, _, _ = trace_points(mesh, texels.subset(idx), BakeSettings(samples=ref_samples, seed=987654321,
                                                                         sampler="sobol"))
        F = sums.clear / sums.total
        os.makedirs(os.path.dirname(path), exist_ok=True)
        np.savez(path, pixel=texels.pixel[idx], F=F)
    return mesh, atlas, texels, idx, F


def seam_pairs(atlas, texels, idx):
    """(i, j) pairs (indices into idx) of different UV charts within one texel spacing in 3-D
    (the median distance between neighbouring texels of the whole map), normals within 25°."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    f = atlas.faces
    n = len(atlas.uv)
    g = coo_matrix((np.ones(2 * len(f)), (np.r_[f[:, 0], f[:, 1]], np.r_[f[:, 1], f[:, 2]])), shape=(n, n))
    _, vlabel = connected_components(g, directed=False)
    chart = vlabel[f[texels.face[idx], 0]]
    pos = texels.position[idx]
    tree = cKDTree(pos)
    every = texels.position[:: max(1, len(texels) // 20000)]  # the texel spacing of the whole map
    h = float(np.median(cKDTree(texels.position).query(every, k=5)[0][:, 1:]))
    pairs = tree.query_pairs(1.0 * h, output_type="ndarray")
    nrm = texels.normal[idx]
    alike = np.einsum("nd,nd->n", nrm[pairs[:, 0]], nrm[pairs[:, 1]]) > 0.9
    keep = (chart[pairs[:, 0]] != chart[pairs[:, 1]]) & alike
    return pairs[keep]


def oidn(maps, filter_type):
    import pyoidn

    filled = dilate(maps, 16)
    color = np.repeat(filled.F[..., None], 3, axis=-1).astype(np.float32)
    if filter_type == "RT":
        out = pyoidn.denoise(color, albedo=np.ones_like(color), normal=filled.B.astype(np.float32),
                             filter_type="RT", hdr=False)
    else:
        out = pyoidn.denoise(color, filter_type="RTLightmap", hdr=False)
    return np.clip(np.asarray(out)[..., 0], 0, 1)


def variants(maps, texels, sums, mesh, have_oidn):
    """(label, Maps, seconds of the filter) for the undenoised map and each denoiser."""
    yield "none", maps, 0.0
    t = time.perf_counter()
    out = denoise_maps(maps, texels, sums, mesh)[0]
    yield "aobake --denoise", out, time.perf_counter() - t
    if have_oidn:
        for ft in ("RTLightmap", "RT"):
            t = time.perf_counter()
            F = oidn(maps, ft).astype(np.float32)
            yield f"oidn {ft}", maps.__class__(F, maps.B, maps.stderr, maps.coverage), time.perf_counter() - t


def timed_bake(mesh, texels, resolution: int, samples: int, seed: int, denoise: bool, sampler: str = "auto"):
    """(F at every texel, wall seconds, CPU seconds) of trace + reduce (+ the filter): what
    pipeline.compute_rt_maps runs."""
    t, c = time.perf_counter(), time.process_time()
    settings = BakeSettings(resolution=resolution, samples=samples, seed=seed, quiet=True, sampler=sampler)
    sums, _, _ = trace_points(mesh, texels, settings)
    maps = reduce_to_maps(texels.texel, sums, resolution)
    if denoise:
        maps = denoise_maps(maps, texels, sums, mesh)[0]
    return maps.F.ravel()[texels.texel], time.perf_counter() - t, time.process_time() - c


def crossing(rays, rmse, seconds, target):
    """(rays, seconds) where the RMSE curve (decreasing in rays) meets target: log-log between
    the two ladder points around it; None when the ladder never reaches it."""
    for i in range(1, len(rays)):
        if rmse[i] <= target < rmse[i - 1]:
            x = np.log(rmse[i - 1] / target) / np.log(rmse[i - 1] / rmse[i])
            n = float(np.exp(np.log(rays[i - 1]) + x * np.log(rays[i] / rays[i - 1])))
            share = (n - rays[i - 1]) / (rays[i] - rays[i - 1])
            return n, float(seconds[i - 1] + share * (seconds[i] - seconds[i - 1]))
    if rmse[0] <= target:
        return float(rays[0]), float(seconds[0])
    return None


def equal_error(resolution: int, ladder, target_rays: int, rounds: int, args) -> dict:
    """Time to the RMSE of fixed Sobol with target_rays, fixed against --denoise (module docstring)."""
    points = args.eval_points if resolution >= args.eval_points_from else 0
    mesh, _, texels, idx, ref = prepare(args.mesh, resolution, args.reference_samples, args.reference_cache, points)
    rmse = lambda F: float(np.sqrt(np.mean((F[idx] - ref) ** 2)))  # noqa: E731
    timed_bake(mesh, texels, resolution, 16, 0, True)  # warm: imports, first-call costs
    extra = design_seconds(texels, resolution, mesh)  # what a first bake of this atlas adds
    fixed, lattice, den = [], [], {n: [] for n in ladder}
    for r in range(rounds):
        F, wall, cpu = timed_bake(mesh, texels, resolution, target_rays, r, False, "sobol")
        fixed.append((rmse(F), wall, cpu))
        F, wall, cpu = timed_bake(mesh, texels, resolution, target_rays, r, False)
        lattice.append((rmse(F), wall, cpu))
        for n in ladder:
            F, wall, cpu = timed_bake(mesh, texels, resolution, n, r, True)
            den[n].append((rmse(F), wall, cpu))
    target = float(np.mean([f[0] for f in fixed]))
    med = lambda runs, i: float(np.median([x[i] for x in runs]))  # noqa: E731
    out = {"mesh": args.mesh, "resolution": resolution, "texels": len(texels), "eval_texels": len(idx),
           "target_rays": target_rays, "target_rmse": target,
           "fixed_wall": med(fixed, 1), "fixed_cpu": med(fixed, 2),
           "lattice_rmse": float(np.mean([f[0] for f in lattice])), "lattice_wall": med(lattice, 1),
           "lattice_cpu": med(lattice, 2),
           "ladder": {n: {"rmse": float(np.mean([d[0] for d in den[n]])), "wall": med(den[n], 1),
                          "cpu": med(den[n], 2)} for n in ladder}}
    curve = [out["ladder"][n]["rmse"] for n in ladder]
    for i, clock in enumerate(("wall", "cpu")):
        hit = crossing(ladder, curve, [out["ladder"][n][clock] for n in ladder], target)
        out[f"rays_{clock}"] = None if hit is None else hit[0]
        out[f"ratio_{clock}"] = None if hit is None else hit[1] / out[f"fixed_{clock}"]
        for how, seconds in extra.items():
            out[f"design_{how}_{clock}"] = seconds[i]
            out[f"ratio_{how}_{clock}"] = None if hit is None else (hit[1] + seconds[i]) / out[f"fixed_{clock}"]
        # against the default fixed count (the lattice) at its own, lower, error
        hit = crossing(ladder, curve, [out["ladder"][n][clock] for n in ladder], out["lattice_rmse"])
        out[f"lattice_rays_{clock}"] = None if hit is None else hit[0]
        out[f"lattice_ratio_{clock}"] = None if hit is None else hit[1] / out[f"lattice_{clock}"]
    return out


def design_seconds(texels, resolution: int, mesh) -> dict[str, tuple[float, float]]:
    """{"built": (wall, CPU), ["rebuilt": ...,] "cache": ...}: what the denoiser's design
    (aobake.denoise_design) adds to a bake, over finding it in memory (as the ladder's bakes
    do), when a first bake of the atlas builds it (writing it to the cache, or for a large one
    only a marker), when a second build stores a large one, and when a new process reads it back
    from the atlas cache."""
    import tempfile

    from aobake.cache import Cache

    settings = BakeSettings(resolution=resolution, samples=4, seed=0, quiet=True)
    sums, _, _ = trace_points(mesh, texels, settings)
    maps = reduce_to_maps(texels.texel, sums, resolution)

    def clock(cache) -> tuple[float, float]:
        t, c = time.perf_counter(), time.process_time()
        denoise_maps(maps, texels, sums, mesh, cache)
        return time.perf_counter() - t, time.process_time() - c

    kept = clock(None)
    out = {}
    with tempfile.TemporaryDirectory() as folder:
        stored = lambda: os.path.isdir(os.path.join(folder, "denoise"))  # noqa: E731
        for label in ("built", "rebuilt", "cache"):
            if (label == "rebuilt" and stored()) or (label == "cache" and not stored()):
                continue  # rebuilt: a large design is stored from its second build (denoise_design.keep)
            denoise_design.forget()
            out[label] = tuple(x - k for x, k in zip(clock(Cache(folder)), kept))
    return out  # type: ignore[return-value]


def print_equal_error(e: dict) -> None:
    print(f"\n{e['mesh']} {e['resolution']}² ({e['texels']} texels, RMSE over {e['eval_texels']}): fixed Sobol "
          f"{e['target_rays']} rays, RMSE "
          f"{e['target_rmse']:.5f}, {e['fixed_wall']:.2f} s wall, {e['fixed_cpu']:.2f} s CPU")
    print("| --denoise rays | F RMSE | wall s | CPU s |\n|---|---|---|---|")
    for n, d in e["ladder"].items():
        print(f"| {n} | {d['rmse']:.5f} | {d['wall']:.2f} | {d['cpu']:.2f} |")
    for clock in ("wall", "cpu"):
        ratio = e[f"ratio_{clock}"]
        if ratio is None:
            print(f"time to equal error ({clock}): not reached on the ladder", flush=True)
            continue
        cache = (f"{e[f'ratio_cache_{clock}']:.2f}x read from the atlas cache (+{e[f'design_cache_{clock}']:.2f} s)"
                 if f"ratio_cache_{clock}" in e else "too large for the atlas cache")
        if f"ratio_rebuilt_{clock}" in e:
            cache += f" (stored by a second build: {e[f'ratio_rebuilt_{clock}']:.2f}x)"
        print(f"time to equal error ({clock}): {e[f'rays_{clock}']:.0f} rays + filter, {ratio:.2f}x fixed Sobol's "
              f"with the design in memory, {cache}, {e[f'ratio_built_{clock}']:.2f}x built "
              f"(+{e[f'design_built_{clock}']:.2f} s)", flush=True)
    print(f"fixed lattice (the default sampler) {e['target_rays']} rays: RMSE {e['lattice_rmse']:.5f}, "
          f"{e['lattice_wall']:.2f} s wall, {e['lattice_cpu']:.2f} s CPU")
    for clock in ("wall", "cpu"):
        ratio = e[f"lattice_ratio_{clock}"]
        print(f"time to the fixed lattice's error ({clock}): " + ("not reached on the ladder" if ratio is None else
              f"{e[f'lattice_rays_{clock}']:.0f} rays + filter, {ratio:.2f}x its time with the design in memory"))


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="64 rays only")
    ap.add_argument("--resolution", type=int, action="append", help="repeatable (default 256; the "
                    "equal-error section 256 and 512)")
    ap.add_argument("--no-table", action="store_true", help="only the time-to-equal-error section")
    ap.add_argument("--no-equal-error", action="store_true", help="only the equal-rays table")
    ap.add_argument("--ladder", default="64,80,96,128,160,192", help="--denoise ray counts tried")
    ap.add_argument("--target-rays", type=int, default=256, help="fixed Sobol's rays that set the RMSE to reach")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds (seeds) of the equal-error runs")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--mesh", default="stanford-bunny.obj", help="a shared mesh, beside the disk scene")
    ap.add_argument("--reference-samples", type=int, default=8192)
    ap.add_argument("--eval-points", type=int, default=16384, help="equal-error section: texels (a seeded "
                    "random subset) the reference covers at resolutions from --eval-points-from")
    ap.add_argument("--eval-points-from", type=int, default=1024, help="resolution from which the "
                    "reference covers --eval-points texels, not all (1024²: 0.6 M texels x 8192 rays)")
    ap.add_argument("--reference-cache", default=_bench.out_path("bench"), help="folder of the meshes' references")
    ap.add_argument("--out", default=_bench.out_path("bench_denoise"))
    args = _bench.parse(ap, {"quick": True, "resolution": [32], "mesh": "spot.obj", "reference_samples": 256,
                                "ladder": "16,32"})
    _bench.require(os.path.join(_bench.MESHES, args.mesh))
    try:
        import pyoidn  # noqa: F401
        have_oidn = True
    except ImportError:
        have_oidn = False
        print("pyoidn not importable (pip install pyoidn): OIDN rows skipped")
    counts = [64] if args.quick else [16, 64, 256]
    rows: list[dict] = []
    print(f"load average {os.getloadavg()[0]:.2f}")
    if not args.no_table:
        table(args, counts, have_oidn, rows)
    equal = []
    if not args.no_equal_error:
        ladder = [int(x) for x in args.ladder.split(",")]
        for res in args.resolution or ([256] if args.quick else [256, 512]):
            equal.append(equal_error(res, ladder, args.target_rays, 1 if args.quick else args.rounds, args))
            print_equal_error(equal[-1])
    print(f"load average {os.getloadavg()[0]:.2f}")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "denoise.json"), "w") as f:
        json.dump({"load_average": os.getloadavg(), "rows": rows, "equal_error": equal}, f, indent=1)


def table(args, counts, have_oidn, rows) -> None:
    """The equal-rays table (module docstring), one resolution."""
    resolution = (args.resolution or [256])[0]
    print("| scene | rays | method | seed | F RMSE | p99 | contact bias | seam excess | claimed rms | seconds |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in (args.mesh, "disk"):
        mesh, atlas, texels, idx, ref = prepare(name, resolution, args.reference_samples, args.reference_cache)
        dark = ref <= np.quantile(ref, 0.02)
        pairs = seam_pairs(atlas, texels, idx)
        ref_seam = np.abs(ref[pairs[:, 0]] - ref[pairs[:, 1]]).mean() if len(pairs) else 0.0
        for n in counts:
            for seed in range(args.seeds):
                settings = BakeSettings(resolution=resolution, samples=n, seed=seed, quiet=True)
                t0 = time.perf_counter()
                sums, stats, _ = trace_points(mesh, texels, settings)
                maps = reduce_to_maps(texels.texel, sums, resolution)
                trace_s = time.perf_counter() - t0
                for label, out, extra in variants(maps, texels, sums, mesh, have_oidn):
                    seconds = trace_s + extra
                    F = out.F.ravel()[texels.texel[idx]]
                    e = F - ref
                    seam = (np.abs(F[pairs[:, 0]] - F[pairs[:, 1]]).mean() - ref_seam) if len(pairs) else 0.0
                    claimed = float(np.sqrt(np.mean(out.stderr.ravel()[texels.texel[idx]] ** 2)))
                    r = {"scene": name, "rays": n, "method": label, "seed": seed,
                         "F_rmse": float(np.sqrt(np.mean(e ** 2))),
                         "F_p99": float(np.quantile(np.abs(e), 0.99)), "contact_bias": float(e[dark].mean()),
                         "seam_excess": float(seam), "claimed_rms": claimed, "seconds": seconds}
                    rows.append(r)
                    print(f"| {name} | {n} | {label} | {seed} | {r['F_rmse']:.4f} | {r['F_p99']:.4f} | "
                          f"{r['contact_bias']:+.4f} | {r['seam_excess']:+.4f} | {claimed:.4f} | {seconds:.2f} |",
                          flush=True)


if __name__ == "__main__":
    main()
