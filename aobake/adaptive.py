"""A stopping rule that knows QMC: per-point error from independent randomisations.  [pure]

The binomial standard error sqrt(p (1 - p) / n) is the error of independent random rays.
Sobol points with a random shift do several times better (measured on the bunny at 64 rays:
RMSE 0.0154 against a binomial 0.0346), so a rule that stops on the binomial error traces far
too long. Here each point's rays form K independent replicates: replicate r is the point's
Sobol sequence under its own random shift (the shift hashed from (seed, r), the point key and
the dimension), and the spread of the K replicate means estimates the error of their mean,
whatever the point set's convergence rate:

    var(F) ~= sum_r (F_r - F)^2 / (K (K - 1))

A point whose rays so far all agree (all clear or all blocked) has no spread to show and may
yet hide a thin occluder; it keeps the binomial rule with p = (k + 1/2) / (n + 1) (about
0.7 / n), so it cannot stop before about 0.7 / target rays.

Determinism: a sample depends only on (seed, replicate, point key, sample index).
"""

from __future__ import annotations

import numpy as np

from .sampling import hemisphere_directions, mix64

POOL = "global"
REPLICATES = 2  # K: measured on the bunny at 256², 2 beat 4 (less loss of Sobol's rate per replicate)


def replicate_seed(seed: int, r: int) -> int:
    """The seed of replicate r (replicate 0 keeps the bake's seed)."""
    if r == 0:
        return seed
    return int(mix64(np.uint64(seed) ^ mix64(np.uint64(r))) >> np.uint64(1))


def replicate_directions(normals, keys, per_replicate: int, weighting: str, seed: int, first: int,
                         replicates: int = REPLICATES) -> np.ndarray:
    """(m, K * per_replicate, 3) directions: K blocks of `per_replicate`, replicate r's Sobol
    samples first..first + per_replicate under its own random shift."""
    return np.concatenate([hemisphere_directions(normals, keys, per_replicate, "sobol", weighting,
                                                 replicate_seed(seed, r), first)
                           for r in range(replicates)], axis=1)


def qmc_stopping_error(rep_clear: np.ndarray, per_replicate: np.ndarray) -> np.ndarray:
    """(n,) error of F from replicate clear counts (n, K) after per_replicate (n,) rays each.

    Points whose rays all agree fall back to the binomial rule (the thin-occluder guard)."""
    K = rep_clear.shape[1]
    m = np.maximum(per_replicate, 1)[:, None]
    means = rep_clear / m
    spread = np.sqrt(((means - means.mean(axis=1, keepdims=True)) ** 2).sum(axis=1) / (K * (K - 1)))
    clear = rep_clear.sum(axis=1)
    total = K * np.maximum(per_replicate, 1)
    p = (clear + 0.5) / (total + 1.0)
    binomial = np.sqrt(p * (1.0 - p) / total)
    unanimous = (clear == 0) | (clear == total)
    if POOL == "global":
        # one measured ratio of real to binomial variance over the round's mixed points: many
        # degrees of freedom instead of K - 1 per point, and each point keeps its own p (1 - p)
        mixed = ~unanimous
        kappa = (spread[mixed] ** 2).sum() / max((binomial[mixed] ** 2).sum(), 1e-300) if mixed.any() else 1.0
        spread = np.sqrt(kappa) * binomial
    return np.where(unanimous, binomial, spread)
