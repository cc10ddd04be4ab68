"""How much any per-texel adaptive rule could save over fixed Sobol, at best.

    .venv/bin/python -m scripts.bench.adaptive_ceiling [MESH] [--resolution 256] [--target 0.01]

Adaptive rounds continue each texel's Sobol sequence, so a texel stopped at n rays holds exactly
the fixed n-ray bake's value. From fixed bakes at 16 ... 512 rays and an 8192-ray reference:

1. Model ceiling. Each texel's error constant c_i is fitted as the mean of e_i(n)^2 n^(2a)
   (a = 0.8, Sobol's measured rate); with the c_i known exactly, the allocation
   n_i ~ c_i^(1/(2a+1)) minimises the rays for a given RMSE, and saves
   mean(c)^(1/2a) / mean(c^(1/(2a+1)))^((2a+1)/2a) over a fixed count. (Fitting c_i from one
   noisy error per count overstates their spread, so this errs high.)
2. Nested rule. The rule a bake could run: every texel starts at 32 rays; its error is
   estimated from the nested difference d = F(n) - F(n/2) of its own sequence (no replicates,
   so no loss of Sobol's rate), as kappa x (d^2 / binomial variance, pooled over the texel row)
   x its binomial variance, kappa = E[e_n^2] / E[d_n^2] taken from the reference (the best
   calibration any rule could have); each round plans every texel's final power-of-two count
   (minimum of predicted e^2 + lambda x rays, e^2 falling as n^-2a, lambda meeting the target
   RMSE) and doubles the texels planned above their count.
3. Luck oracle, for scale only: the same planning with every texel's true error at every count
   (it stops texels whose noise happened to be small: no estimator can know that).
"""

from __future__ import annotations

import os

import numpy as np

from aobake.config import BakeSettings
from aobake.exchange.meshfile import read_mesh
from aobake.pipeline import atlas_cache, trace_points, unwrap_options
from aobake.progress import NULL_PROGRESS
from aobake.raster import rasterize
from aobake.unwrap import make_atlas
from scripts.bench import _bench

COUNTS = (16, 32, 64, 128, 256, 512)


def rays_at(counts, rmse, target: float) -> float:
    """Rays per texel at which fixed Sobol's RMSE reaches `target` (log-log interpolation)."""
    n, r = np.asarray(counts, float), np.asarray(rmse)
    i = int(np.clip(np.searchsorted(-r, -target), 1, len(r) - 1))
    rate = np.log(r[i - 1] / r[i]) / np.log(n[i] / n[i - 1])
    return float(n[i - 1] * (r[i - 1] / target) ** (1 / rate))


def planned(e2: np.ndarray, level: np.ndarray, target: float, rate: float) -> np.ndarray:
    """(N,) each texel's planned level (index into COUNTS): the minimum over levels >= its own of
    predicted error^2 (e2 falling as n^-2 rate) + lambda x rays, lambda bisected so the mean
    predicted error^2 is target^2."""
    levels = np.arange(len(COUNTS))
    steps = np.clip(levels[None, :] - level[:, None], 0, None)
    pred = np.where(levels[None, :] >= level[:, None], e2[:, None] * 2.0 ** (-2 * rate * steps), np.inf)
    cost = np.asarray(COUNTS, float)[None, :]
    lo, hi = 1e-14, 1.0
    for _ in range(60):
        lam = np.sqrt(lo * hi)
        pick = np.argmin(pred + lam * cost, axis=1)
        lo, hi = (lo, lam) if pred[np.arange(len(e2)), pick].mean() > target ** 2 else (lam, hi)
    return np.argmin(pred + lo * cost, axis=1)


def run_rule(estimate, F, ref, target: float, rate: float = 0.7):
    """Rounds of planning and doubling from 32 rays; estimate(level) -> (N,) error^2 now.
    Returns (rays per texel, achieved RMSE)."""
    level = np.ones(len(ref), dtype=np.int64)
    for _ in range(4 * len(COUNTS)):
        e2 = estimate(level)
        if e2.mean() <= target ** 2:
            break
        grow = planned(e2, level, target, rate) > level
        if not grow.any():
            break
        level[grow] += 1
    value = np.choose(level, F)
    return float(np.asarray(COUNTS)[level].mean()), float(np.sqrt(np.mean((value - ref) ** 2)))


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("mesh", nargs="?", default=_bench.BUNNY)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--rate", type=float, default=0.8)
    ap.add_argument("--target", type=float, default=0.01)
    ap.add_argument("--reference-samples", type=int, default=8192)
    args = _bench.parse(ap, {"mesh": os.path.join(_bench.MESHES, "spot.obj"), "resolution": 32,
                             "reference_samples": 1024})
    _bench.require(args.mesh)
    mesh = read_mesh([args.mesh])
    settings = BakeSettings(resolution=args.resolution, quiet=True)
    atlas = make_atlas(mesh, "auto", args.resolution, NULL_PROGRESS, unwrap_options(settings), atlas_cache(settings))
    texels = rasterize(mesh, atlas, args.resolution)
    ref_sums, _, _ = trace_points(mesh, texels, settings.replace(samples=args.reference_samples, seed=987654321))
    ref = ref_sums.clear / ref_sums.total
    clear = [trace_points(mesh, texels, settings.replace(samples=n))[0].clear for n in COUNTS]
    F = [k / n for k, n in zip(clear, COUNTS)]
    e2 = [(f - ref) ** 2 for f in F]
    rmse = [float(np.sqrt(e.mean())) for e in e2]
    for n, r in zip(COUNTS, rmse):
        print(f"fixed Sobol {n:4d} rays: RMSE {r:.4f}")
    fixed = rays_at(COUNTS, rmse, args.target)
    print(f"fixed Sobol reaches RMSE {args.target} at {fixed:.1f} rays/texel")

    a = args.rate
    c = sum(e * n ** (2 * a) for e, n in zip(e2[1:-1], COUNTS[1:-1])) / (len(COUNTS) - 2)
    gain = np.mean(c) ** (1 / (2 * a)) / np.mean(c ** (1 / (2 * a + 1))) ** ((2 * a + 1) / (2 * a))
    print(f"1. model ceiling: the best per-texel allocation needs {gain:.2f}x fewer rays than a fixed count")

    row = texels.pixel // (texels.resolution * texels.supersample)
    kappa = [float(e2[i].mean() / np.mean((F[i] - F[i - 1]) ** 2)) for i in range(1, len(COUNTS))]

    def nested(level):
        n = np.asarray(COUNTS)[level]
        k = np.choose(level, clear)
        d2 = (np.choose(level, F) - np.choose(level - 1, F)) ** 2
        p = (k + 0.5) / (n + 1.0)
        binom = p * (1.0 - p) / n
        unanimous = (k == 0) | (k == n)
        _, pool = np.unique(row * len(COUNTS) + level, return_inverse=True)
        num = np.bincount(pool, weights=np.where(unanimous, 0.0, d2))
        den = np.bincount(pool, weights=np.where(unanimous, 0.0, binom))
        ratio = np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0)
        return np.where(unanimous, binom, np.asarray(kappa)[level - 1] * ratio[pool] * binom)

    rays, achieved = run_rule(nested, F, ref, args.target)
    print(f"2. nested rule (kappa by count {', '.join(f'{k:.2f}' for k in kappa)}): {rays:.1f} rays/texel, "
          f"RMSE {achieved:.4f}: {rays / fixed:.2f}x fixed Sobol's rays")
    rays, achieved = run_rule(lambda level: np.choose(level, e2), F, ref, args.target)
    print(f"3. luck oracle (true errors): {rays:.1f} rays/texel, RMSE {achieved:.4f}: {rays / fixed:.2f}x "
          f"(unreachable: it knows each texel's realised error)")


if __name__ == "__main__":
    main()
