"""Run time against error: samplers, sample counts, adaptive sampling, the GL bake, a DIY baseline.

    .venv/bin/python -m scripts.bench.bench_time_error [--quick] [--out build/bench]

Scenes: the shared stanford-bunny and spot, and a procedural floor under a sphere whose floor
texels have an analytic answer (F = 1 - r^2 d / D^3 for a floor point at distance D from the
centre of a sphere of radius r at height d; B from the cap integrals, see analytic_floor).
For the shared meshes the reference is a 16384-ray bake (Sobol, another seed) of a fixed random
subset of texels, cached under build/. Each configuration times the trace stage alone (the mesh,
atlas and texels are shared) and measures F RMSE and p99 absolute error, the contact bias
(mean signed F error over the evaluated texels darkest 2% by the reference; > 0 = lightened),
the seam excess (mean |F_i - F_j| over evaluated pairs of different UV charts within a texel
spacing in 3-D, less the reference's) and B median angle. Adaptive rows: 'sobol+adaptive' is
the QMC stopping rule (the default, aobake.adaptive), 'sobol+adaptive-binomial' the binomial
one; 'lattice+denoise' is a fixed lattice count then --denoise, timed together.
Writes OUT/time_error.json, prints a markdown table, and plots OUT/time_error.png (log-log
error against seconds, one curve per configuration) when matplotlib is installed.
"""

from __future__ import annotations

import json
import os
import platform
import time

import numpy as np

from aobake.config import BakeSettings
from aobake.errors import BackendUnavailable
from aobake.exchange.meshfile import read_mesh
from aobake.maps import unit
from aobake.mesh import from_arrays
from aobake.pipeline import atlas_cache, trace_points, unwrap_options
from aobake.progress import NULL_PROGRESS
from aobake.raster import rasterize
from aobake.scenes import combine, icosphere, quad
from aobake.trace import trace
from aobake.unwrap import make_atlas
from scripts.bench import _bench
from scripts.bench.bench_denoise import seam_pairs

MESH_DIR = _bench.MESHES
SPHERE_R, SPHERE_D = 1.0, 1.5


def analytic_scene():
    floor = quad([-4, -4, 0], [8, 0, 0], [0, 8, 0], n=16)[:2]
    return from_arrays(*combine(floor, icosphere([0, 0, SPHERE_D], SPHERE_R, 5)))


def analytic_floor(points: np.ndarray):
    """Exact cosine-weighted F (n,) and B (n, 3) at floor points (z = 0, normal +z).

    The sphere's cap (half-angle a, sin a = r/D, centre direction c) lies above the horizon for
    d > r. With the lobe cos(theta)/pi: occluded = sin^2(a) c_z; open direction integral
    (0, 0, 2 pi/3) - [A z + (C - A) c_z c], A = pi (2/3 - cos a + cos^3 a / 3), C = 2 pi (1 - cos^3 a)/3.
    """
    c = np.array([0.0, 0.0, SPHERE_D]) - points
    D = np.linalg.norm(c, axis=1)
    c = c / D[:, None]
    s2 = (SPHERE_R / D) ** 2
    F = 1.0 - s2 * c[:, 2]
    ca = np.sqrt(1 - s2)
    A = np.pi * (2 / 3 - ca + ca**3 / 3)
    C = 2 * np.pi * (1 - ca**3) / 3
    z = np.array([0.0, 0.0, 1.0])
    B = (2 * np.pi / 3) * z - (A[:, None] * z + ((C - A) * c[:, 2])[:, None] * c)
    return F, unit(B)


def prepare(name: str, resolution: int, ref):
    """(label, mesh, atlas, texels, eval index, reference F, reference B) for one scene; `ref`
    holds the shared meshes' reference: its samples, its texels and the folder it is kept in."""
    if name == "analytic":
        mesh = analytic_scene()
    else:
        mesh = read_mesh([os.path.join(MESH_DIR, name)])
    settings = BakeSettings(resolution=resolution)
    atlas = make_atlas(mesh, "auto", resolution, NULL_PROGRESS, unwrap_options(settings), atlas_cache(settings))
    texels = rasterize(mesh, atlas, resolution)
    if name == "analytic":
        on_floor = (np.abs(texels.position[:, 2]) < 1e-12) & (texels.geo_normal[:, 2] > 0.999)
        idx = np.flatnonzero(on_floor)
        F_ref, B_ref = analytic_floor(texels.position[idx])
        return name, mesh, atlas, texels, idx, F_ref, B_ref
    size = min(ref.reference_texels, len(texels))
    idx = np.sort(np.random.default_rng(12345).choice(len(texels), size=size, replace=False))
    F_ref, B_ref = reference(name, resolution, mesh, texels, idx, ref)
    return name, mesh, atlas, texels, idx, F_ref, B_ref


def reference(name, resolution, mesh, texels, idx, ref):
    stem = os.path.splitext(name)[0]
    path = os.path.join(ref.reference_cache, f"reference_{stem}_{resolution}_{ref.reference_samples}.npz")
    if os.path.exists(path):
        data = np.load(path)
        if np.array_equal(data["idx"], idx) and np.array_equal(data["pixel"], texels.pixel[idx]):
            return data["F"], data["B"]
    print(f"reference: {name} {resolution}², {len(idx)} texels x {ref.reference_samples} rays ...", flush=True)
    sums, _ = trace(mesh, texels.subset(idx), BakeSettings(samples=ref.reference_samples, seed=987654321,
                                                                 sampler="sobol"))
    F, B = sums.clear / sums.total, unit(sums.direction)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    np.savez(path, idx=idx, pixel=texels.pixel[idx], F=F, B=B)
    return F, B


def errors(F, B, F_ref, B_ref) -> dict:
    dF = np.abs(F - F_ref)
    both = (F > 0.05) & (F_ref > 0.05)
    ang = np.degrees(np.arccos(np.clip(np.einsum("nd,nd->n", unit(B[both]), B_ref[both]), -1, 1)))
    return {"F_rmse": float(np.sqrt(np.mean(dF**2))), "F_p99": float(np.quantile(dF, 0.99)),
            "B_median_deg": float(np.median(ang)) if ang.size else None}


def run_rt(scene, resolution, label, settings):
    name, mesh, atlas, texels, idx, F_ref, B_ref = scene
    t0 = time.perf_counter()
    sums, stats, _ = trace_points(mesh, texels, settings)
    seconds = time.perf_counter() - t0
    F = sums.clear[idx] / sums.total[idx]
    B = sums.direction[idx]
    F_map = np.zeros(resolution * resolution)
    F_map[texels.texel] = sums.clear / sums.total
    return {"scene": name, "resolution": resolution, "config": label, "seconds": seconds, "rays": stats.rays,
            "samples": settings.samples, **errors(F, B, F_ref, B_ref), "contact_bias": contact_bias(F, F_ref),
            "seam_excess": seam_excess(scene, F_map)}


def run_denoised(scene, resolution, samples):
    """A fixed count (the default sampler: the lattice), then --denoise (aobake.denoise) on the whole map;
    timed together."""
    from aobake.denoise import denoise_maps
    from aobake.maps import reduce_to_maps

    name, mesh, atlas, texels, idx, F_ref, B_ref = scene
    settings = BakeSettings(resolution=resolution, samples=samples)
    t0 = time.perf_counter()
    sums, stats, _ = trace_points(mesh, texels, settings)
    maps, _ = denoise_maps(reduce_to_maps(texels.texel, sums, resolution), texels, sums, mesh)
    seconds = time.perf_counter() - t0
    F = maps.F.ravel()[texels.texel[idx]]
    B = maps.B.reshape(-1, 3)[texels.texel[idx]]
    return {"scene": name, "resolution": resolution, "config": "lattice+denoise", "seconds": seconds,
            "rays": stats.rays, "samples": samples, **errors(F, B, F_ref, B_ref),
            "contact_bias": contact_bias(F, F_ref), "seam_excess": seam_excess(scene, maps.F)}


def contact_bias(F, F_ref) -> float:
    """Mean signed error over the texels darkest 2% by the reference (> 0: contacts lightened)."""
    dark = F_ref <= np.quantile(F_ref, 0.02)
    return float((F - F_ref)[dark].mean())


_SEAMS: dict = {}


def seam_excess(scene, F_map) -> float | None:
    """Mean |F_i - F_j| over pairs of evaluated texels of different UV charts within one texel
    spacing in 3-D, minus the reference's: what a map adds across UV seams. None: no pairs."""
    name, mesh, atlas, texels, idx, F_ref, B_ref = scene
    key = (name, texels.resolution)
    if key not in _SEAMS:
        pairs = seam_pairs(atlas, texels, idx)
        _SEAMS[key] = (pairs, np.abs(F_ref[pairs[:, 0]] - F_ref[pairs[:, 1]]).mean() if len(pairs) else None)
    pairs, ref = _SEAMS[key]
    if ref is None:
        return None
    F = F_map.ravel()[texels.texel[idx]]
    return float(np.abs(F[pairs[:, 0]] - F[pairs[:, 1]]).mean() - ref)


def run_gl(scene, resolution, lights):
    from aobake.gl.bake import compute_gl_maps

    name, mesh, _, texels, idx, F_ref, B_ref = scene
    settings = BakeSettings(resolution=resolution, lights=lights, method="gl", quiet=True)
    t0 = time.perf_counter()
    maps, info = compute_gl_maps(mesh, texels, settings)
    seconds = time.perf_counter() - t0
    F = maps.F.ravel()[texels.texel[idx]]
    B = maps.B.reshape(-1, 3)[texels.texel[idx]]
    return {"scene": name, "resolution": resolution, "config": "gl", "seconds": seconds, "rays": 0,
            "samples": lights, **errors(F, B, F_ref, B_ref)}


def run_diy(scene, resolution, samples):
    """What a user would write: trimesh's ray interface, one query per batch, random directions."""
    import trimesh

    name, mesh, atlas, texels, idx, F_ref, B_ref = scene
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    clear = np.zeros(len(texels))
    direction = np.zeros((len(texels), 3))
    batch = max(1, (1 << 18) // samples)
    for s in range(0, len(texels), batch):
        n = texels.normal[s:s + batch]
        u = rng.random((len(n), samples, 2))
        r, phi = np.sqrt(u[..., 0]), 2 * np.pi * u[..., 1]
        local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u[..., 0])], -1)
        t = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        b = np.cross(n, t)
        d = local[..., :1] * t[:, None] + local[..., 1:2] * b[:, None] + local[..., 2:] * n[:, None]
        o = np.repeat(texels.position[s:s + batch] + 1e-4 * n, samples, axis=0)
        hit = tm.ray.intersects_any(o, d.reshape(-1, 3)).reshape(len(n), samples)
        clear[s:s + batch] = (~hit).sum(1)
        direction[s:s + batch] = ((~hit)[..., None] * d).sum(1)
    seconds = time.perf_counter() - t0
    return {"scene": name, "resolution": resolution, "config": "diy-trimesh-random", "seconds": seconds,
            "rays": len(texels) * samples, "samples": samples,
            **errors(clear[idx] / samples, direction[idx], F_ref, B_ref)}


def time_to_error(rows, scene, resolution, config, target=0.01):
    """(seconds, how) at which F RMSE reaches `target`: interpolated in log-log between runs, or
    extrapolated from the last two runs' slope when no run reached it ('extrapolated')."""
    pts = sorted((r["seconds"], r["F_rmse"]) for r in rows
                 if r["scene"] == scene and r["resolution"] == resolution and r["config"] == config)
    if not pts:
        return None, None
    if pts[0][1] <= target:
        return pts[0][0], "measured"
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if e0 > target >= e1:
            f = (np.log(e0) - np.log(target)) / (np.log(e0) - np.log(e1))
            return float(np.exp(np.log(t0) + f * (np.log(t1) - np.log(t0)))), "interpolated"
    if len(pts) >= 2 and pts[-1][1] < pts[-2][1]:
        (t0, e0), (t1, e1) = pts[-2:]
        slope = (np.log(e1) - np.log(e0)) / (np.log(t1) - np.log(t0))
        return float(t1 * (target / e1) ** (1 / slope)), "extrapolated"
    return None, None


COLORS = {"random": "tab:green", "stratified": "tab:brown", "sobol": "tab:red", "lattice": "tab:cyan",
          "sobol+adaptive": "tab:purple",
          "sobol+adaptive-binomial": "tab:pink", "lattice+denoise": "tab:olive",
          "gl": "tab:orange", "diy-trimesh-random": "tab:blue"}


def plot(rows, path):
    """Log-log F RMSE against trace seconds: a column per scene, a row per resolution."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no plot (pip install matplotlib)")
        return
    scenes = sorted({r["scene"] for r in rows})
    resolutions = sorted({r["resolution"] for r in rows})
    fig, axes = plt.subplots(len(resolutions), len(scenes), figsize=(4.2 * len(scenes), 3.4 * len(resolutions)),
                             squeeze=False)
    for i, res in enumerate(resolutions):
        for j, scene in enumerate(scenes):
            ax = axes[i][j]
            for config, color in COLORS.items():
                pts = sorted((r["seconds"], r["F_rmse"]) for r in rows
                             if r["scene"] == scene and r["resolution"] == res and r["config"] == config)
                if pts:
                    ax.loglog(*zip(*pts), marker="o", ms=3, color=color, label=config)
            ax.axhline(0.01, color="gray", lw=0.6, ls="--")
            ax.set_title(f"{scene} {res}²", fontsize=9)
            ax.set_xlabel("trace seconds", fontsize=8)
            ax.set_ylabel("F RMSE", fontsize=8)
            ax.grid(True, which="both", lw=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"aobake time vs error, {platform.machine()}, {os.cpu_count()} cores", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


# scenes, resolutions, sample counts, adaptive targets and GL light counts of a run
SIZES = {"full": (["analytic", "stanford-bunny.obj", "spot.obj"], [512, 1024], [16, 64, 256, 1024],
                  [0.04, 0.02, 0.01, 0.005], [64, 256, 1024]),
         "quick": (["analytic", "stanford-bunny.obj"], [512], [16, 64, 256], [0.04, 0.02, 0.01], [64, 256]),
         "smoke": (["analytic", "spot.obj"], [32], [4, 8, 16], [0.1], [8])}


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="512² only, fewer counts: under 5 minutes")
    ap.add_argument("--out", default=_bench.out_path("bench"))
    ap.add_argument("--no-gl", action="store_true")
    ap.add_argument("--plot-only", metavar="JSON", help="redraw the plot of an earlier run's time_error.json")
    ap.add_argument("--reference-samples", type=int, default=16384)
    ap.add_argument("--reference-texels", type=int, default=3000)
    ap.add_argument("--reference-cache", default=_bench.out_path("bench"), help="folder of the meshes' references")
    args = _bench.parse(ap, {"reference_samples": 256, "reference_texels": 200})
    if args.plot_only:
        with open(args.plot_only) as f:
            plot(json.load(f)["rows"], os.path.join(args.out, "time_error.png"))
        return
    scenes, resolutions, counts, targets, lights = SIZES["smoke" if args.smoke else "quick" if args.quick else "full"]
    _bench.require(*(os.path.join(MESH_DIR, s) for s in scenes if s != "analytic"))
    header = {"machine": _bench.machine(),
              "settings": {"scenes": scenes, "resolutions": resolutions, "samples": counts,
                           "adaptive_targets": targets, "gl_lights": lights,
                           "reference_samples": args.reference_samples, "reference_texels": args.reference_texels}}
    print(json.dumps(header))
    print("| scene | res | config | samples | seconds | Mrays | F RMSE | F p99 | contact bias | seam excess | "
          "B median ° |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []

    def show(r):
        rows.append(r)
        b = f"{r['B_median_deg']:.2f}" if r["B_median_deg"] is not None else "-"
        cb = f"{r['contact_bias']:+.4f}" if r.get("contact_bias") is not None else "-"
        se = f"{r['seam_excess']:+.4f}" if r.get("seam_excess") is not None else "-"
        print(f"| {r['scene']} | {r['resolution']} | {r['config']} | {r['samples']} | {r['seconds']:.2f} | "
              f"{r['rays'] / 1e6:.1f} | {r['F_rmse']:.4f} | {r['F_p99']:.4f} | {cb} | {se} | {b} |", flush=True)

    for name in scenes:
        for res in resolutions:
            scene = prepare(name, res, args)
            for sampler in ("random", "stratified", "sobol", "lattice"):
                for n in counts:
                    show(run_rt(scene, res, sampler, BakeSettings(resolution=res, samples=n, sampler=sampler)))
            for e in targets:
                show(run_rt(scene, res, "sobol+adaptive", BakeSettings(resolution=res, samples=4096, min_samples=32,
                                                                        target_error=e)))
                show(run_rt(scene, res, "sobol+adaptive-binomial",
                            BakeSettings(resolution=res, samples=4096, min_samples=32, target_error=e,
                                         stopping="binomial")))
            for n in counts[:3]:
                show(run_denoised(scene, res, n))
            if res == resolutions[0]:
                for n in counts[:3]:
                    show(run_diy(scene, res, n))
            if not args.no_gl:
                try:
                    for n in lights:
                        show(run_gl(scene, res, n))
                except BackendUnavailable as exc:  # no GL on this machine: say so, keep the RT rows
                    print(f"GL bake skipped: {exc}")
    summary = {}
    for name in scenes:
        for res in resolutions:
            t_random, how_random = time_to_error(rows, name, res, "random")
            best = [(time_to_error(rows, name, res, c), c)
                    for c in ("stratified", "sobol", "lattice", "sobol+adaptive", "sobol+adaptive-binomial",
                              "lattice+denoise")]
            best = [((t, how), c) for (t, how), c in best if t]
            (t_best, how_best), config = min(best) if best else ((None, None), None)
            t_sobol, _ = time_to_error(rows, name, res, "sobol")
            t_adaptive, how_adaptive = time_to_error(rows, name, res, "sobol+adaptive")
            summary[f"{name}@{res}"] = {"seconds_to_F_rmse_0.01_sobol": t_sobol,
                                        "seconds_to_F_rmse_0.01_adaptive_qmc": t_adaptive,
                                        "adaptive_qmc_how": how_adaptive,
                                        "adaptive_qmc_over_sobol": (t_adaptive / t_sobol) if t_adaptive and t_sobol
                                        else None,
                                        "seconds_to_F_rmse_0.01_random": t_random, "random": how_random,
                                        "seconds_to_F_rmse_0.01_best": t_best, "best": config, "best_how": how_best,
                                        "speedup": (t_random / t_best) if t_random and t_best else None}
    print(json.dumps(summary, indent=1))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "time_error.json"), "w") as f:
        json.dump({**header, "rows": rows, "time_to_rmse_0.01": summary}, f, indent=1)
    plot(rows, os.path.join(args.out, "time_error.png"))


if __name__ == "__main__":
    main()
