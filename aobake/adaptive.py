"""A stopping rule that knows QMC: per-point error from independent randomisations.  [pure]

The binomial standard error sqrt(p (1 - p) / n) is the error of independent random rays.
Sobol points with a random shift do several times better (measured on the bunny at 64 rays:
RMSE 0.0154 against a binomial 0.0346), so a rule that stops on the binomial error traces far
too long. Here each point's rays form K independent replicates: replicate r is the point's
Sobol sequence under its own random shift (the shift hashed from (seed, r), the point key and
the dimension), and the spread of the K replicate means estimates the error of their mean,
whatever the point set's convergence rate:

    var(F) ~= sum_r (F_r - F)^2 / (K (K - 1))

With K = 2 that is one degree of freedom per point: too few (points stop early by luck). So the
measured quantity is the ratio of that variance to the binomial one, pooled over the points of
a fine-grid row, and each point's error is the ratio times its own binomial variance.

A point whose rays so far all agree (all clear or all blocked) has no spread to show and may
yet hide a thin occluder; it keeps the binomial rule with p = (k + 1/2) / (n + 1) (about
0.7 / n), so it cannot stop before about 0.7 / target rays.

Determinism: a sample depends only on (seed, replicate, point key, sample index).
"""

from __future__ import annotations

import numpy as np

from .config import BakeSettings
from .maps import Maps
from .sampling import hemisphere_directions, mix64

REPLICATES = 2  # K: measured on the bunny at 256², 2 beat 4 (less loss of Sobol's rate per replicate)


def replicate_seed(seed: int, r: int) -> int:
    """The seed of replicate r (replicate 0 keeps the bake's seed)."""
    if r == 0:
        return seed
    return int(mix64(np.uint64(seed) ^ mix64(np.uint64(r))) >> np.uint64(1))


def replicate_directions(normals, keys, per_replicate: int, weighting: str, seed: int, first: int,
                         replicates: int = REPLICATES, spread: float = 180.0) -> np.ndarray:
    """(m, K * per_replicate, 3) directions: K blocks of `per_replicate`, replicate r's Sobol
    samples first..first + per_replicate under its own random shift (in the cone of full opening
    `spread` degrees, as hemisphere_directions)."""
    return np.concatenate([hemisphere_directions(normals, keys, per_replicate, "sobol", weighting,
                                                 replicate_seed(seed, r), first, spread=spread)
                           for r in range(replicates)], axis=1)


def qmc_stopping_error(rep_clear: np.ndarray, per_replicate: np.ndarray, group: np.ndarray | None = None) -> np.ndarray:
    """(n,) error of F from replicate clear counts (n, K) after per_replicate (n,) rays each.

    group : (n,) int, optional
        Pools of points (aobake.trace passes the fine-grid row): within a pool, the ratio of
        the replicate variance to the binomial variance is measured over its mixed points
        (many degrees of freedom instead of K - 1 per point, which stop points early by luck),
        and each point's error is that ratio times its own binomial variance. Pools are rows so
        that the result depends on no chunking, thread count or tiling (tiles are cut at rows).
    Points whose rays all agree fall back to the binomial rule (the thin-occluder guard).
    """
    K = rep_clear.shape[1]
    m = np.maximum(per_replicate, 1)[:, None]
    means = rep_clear / m
    spread2 = ((means - means.mean(axis=1, keepdims=True)) ** 2).sum(axis=1) / (K * (K - 1))
    clear = rep_clear.sum(axis=1)
    total = K * np.maximum(per_replicate, 1)
    p = (clear + 0.5) / (total + 1.0)
    binomial2 = p * (1.0 - p) / total
    unanimous = (clear == 0) | (clear == total)
    if group is None:
        err2 = spread2
    else:
        mixed = ~unanimous
        _, g = np.unique(group, return_inverse=True)
        num = np.bincount(g, weights=np.where(mixed, spread2, 0.0))
        den = np.bincount(g, weights=np.where(mixed, binomial2, 0.0))
        # a pool with no mixed point has nothing to measure: the binomial bound (ratio 1)
        ratio = np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0)
        err2 = ratio[g] * binomial2
    return np.sqrt(np.where(unanimous, binomial2, err2))


def adaptive_report(sums, maps: Maps, settings: BakeSettings, rays: int) -> dict:
    """Rays saved against the fixed budget and the achieved standard-error distribution."""
    budget = int(len(sums.total)) * settings.samples
    err = maps.stderr[maps.coverage]
    q = np.quantile(err, [0.5, 0.95, 0.99]) if err.size else [0.0, 0.0, 0.0]
    counts, n = np.unique(sums.total, return_counts=True)
    return {"target_error": settings.target_error, "min_samples": settings.min_samples,
            "max_samples": settings.samples, "rays_fixed_budget": budget,
            "rays_saved": budget - rays, "saved_fraction": 1 - rays / budget,
            "stderr_median": float(q[0]), "stderr_p95": float(q[1]), "stderr_p99": float(q[2]),
            "stderr_max": float(err.max()) if err.size else 0.0,
            "texels_above_target": int((err > settings.target_error).sum()),
            "points_by_samples": {str(int(c)): int(k) for c, k in zip(counts, n)}}
