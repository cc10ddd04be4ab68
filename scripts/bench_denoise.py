"""--denoise against the undenoised bake and against Intel Open Image Denoise, at equal rays.

    .venv/bin/python scripts/bench_denoise.py [--quick] [--out build/bench_denoise]

Scenes: the shared Stanford bunny at 256² against an 8192-ray reference over every traced
texel (cached under build/), and a floor under a thin disk whose floor texels have an exact F
(1 - the view factor of a parallel disk). For 16, 64 and 256 rays per texel, the undenoised
bake, aobake's surface denoiser and, when pyoidn is importable (pip install pyoidn, or
--pyoidn-path to a folder it was installed into with pip --target), OIDN's RTLightmap filter
and its RT filter (albedo 1, normal = B) on the gutter-filled F image. Per row: F RMSE, p99
absolute error, contact bias (mean signed error over the texels darkest 2% by the reference;
> 0 = lightened), the seam metric (mean |F_i - F_j| over texel pairs of different UV charts
less than one texel spacing apart in 3-D, minus the same for the reference: what the map adds
across seams), the claimed error (rms stderr) and seconds. Writes OUT/denoise.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from aobake.config import BakeSettings  # noqa: E402
from aobake.denoise import denoise_maps  # noqa: E402
from aobake.dilate import dilate  # noqa: E402
from aobake.exchange.meshfile import read_mesh  # noqa: E402
from aobake.maps import reduce_to_maps  # noqa: E402
from aobake.pipeline import atlas_cache, trace_points, unwrap_options  # noqa: E402
from aobake.progress import NULL_PROGRESS  # noqa: E402
from aobake.raster import rasterize  # noqa: E402
from aobake.unwrap import make_atlas  # noqa: E402

MESH_DIR = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "assets", "meshes")
REF_SAMPLES = 8192


def disk_scene():
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
    from test_denoise import disk_scene, exact_floor_F

    return disk_scene(), exact_floor_F


def prepare(name: str, resolution: int):
    """(mesh, atlas, texels, eval index into texels, reference F at those texels)."""
    settings = BakeSettings(resolution=resolution)
    if name == "disk":
        mesh, exact = disk_scene()
        atlas = make_atlas(mesh, "xatlas", resolution, NULL_PROGRESS, unwrap_options(settings), atlas_cache(settings))
        texels = rasterize(mesh, atlas, resolution)
        idx = np.flatnonzero((np.abs(texels.position[:, 2]) < 1e-9) & (texels.geo_normal[:, 2] > 0.99))
        return mesh, atlas, texels, idx, exact(texels.position[idx])
    mesh = read_mesh([os.path.join(MESH_DIR, name)])
    atlas = make_atlas(mesh, "auto", resolution, NULL_PROGRESS, unwrap_options(settings), atlas_cache(settings))
    texels = rasterize(mesh, atlas, resolution)
    path = os.path.join("build", "bench", f"reference_all_{os.path.splitext(name)[0]}_{resolution}_{REF_SAMPLES}.npz")
    if os.path.exists(path) and np.array_equal(np.load(path)["pixel"], texels.pixel):
        F = np.load(path)["F"]
    else:
        print(f"reference: {name} {resolution}², {len(texels)} texels x {REF_SAMPLES} rays ...", flush=True)
        sums, _, _ = trace_points(mesh, texels, BakeSettings(samples=REF_SAMPLES, seed=987654321))
        F = sums.clear / sums.total
        os.makedirs(os.path.dirname(path), exist_ok=True)
        np.savez(path, pixel=texels.pixel, F=F)
    return mesh, atlas, texels, np.arange(len(texels)), F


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64 rays only")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--pyoidn-path", default=os.path.join("build", "pyoidn"))
    ap.add_argument("--out", default=os.path.join("build", "bench_denoise"))
    args = ap.parse_args()
    if os.path.isdir(args.pyoidn_path):
        sys.path.append(os.path.abspath(args.pyoidn_path))  # appended: never shadows the venv's numpy
    try:
        import pyoidn  # noqa: F401
        have_oidn = True
    except ImportError:
        have_oidn = False
        print("pyoidn not importable: OIDN rows skipped")
    counts = [64] if args.quick else [16, 64, 256]
    rows = []
    print(f"load average {os.getloadavg()[0]:.2f}")
    print("| scene | rays | method | seed | F RMSE | p99 | contact bias | seam excess | claimed rms | seconds |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in ("stanford-bunny.obj", "disk"):
        mesh, atlas, texels, idx, ref = prepare(name, args.resolution)
        dark = ref <= np.quantile(ref, 0.02)
        pairs = seam_pairs(atlas, texels, idx)
        ref_seam = np.abs(ref[pairs[:, 0]] - ref[pairs[:, 1]]).mean() if len(pairs) else 0.0
        for n in counts:
            for seed in range(args.seeds):
                settings = BakeSettings(resolution=args.resolution, samples=n, seed=seed, quiet=True)
                t0 = time.perf_counter()
                sums, stats, _ = trace_points(mesh, texels, settings)
                maps = reduce_to_maps(texels.texel, sums, args.resolution)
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
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "denoise.json"), "w") as f:
        json.dump({"load_average": os.getloadavg(), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
