"""Surface-space denoising of baked F and B (`--denoise`).  [pure numeric core; scipy KD-tree]

An image-space denoiser sees an atlas as many small islands: a texel near a chart border has
few neighbours in the image, and those across the border belong to other parts of the surface.
This filter works on the surface instead. Each covered texel is a point with a 3-D position and
a shading normal; its neighbours are the texels nearest in 3-D on the same connected part of
the mesh that face the same way. So a texel takes values across a UV seam (where the image has
a cut and the surface has none) but never from another part (an object resting on a floor,
another chart packed next to it in the image), never from the gutter or an uncovered texel.

The estimate at a texel is a local polynomial fit of F over its neighbours (LPA; Katkovnik,
Foi, Egiazarian and Astola 2004), in the texel's tangent plane (u, v), with the neighbours'
normal tilt (two components) and height above the tangent plane as extra regressors: at 256²
a real scan's F changes from texel to texel mostly with the normal, which a plain spatial
smoother averages away (measured on the bunny at 256², noise-free input: the bias of a linear
fit over 2.3 texels falls from 0.016 to 0.006 RMSE with them, of a quadratic from 0.008 to
0.005). The bandwidth is chosen per texel by the intersection-of-confidence-intervals rule
(ICI, Goldenshluger and Nemirovski 1997): fits of growing radius are accepted while their
intervals (estimate +- gamma * sigma) all overlap, so
the widening stops where F bends faster than the noise can hide.

Contacts (the darkest texels) must not come out lighter, and any smoother lifts a minimum. So
a pilot (the linear fit) ranks each part's texels: its darkest 4% get a quadratic fit in (u, v)
(it reproduces a minimum instead of averaging it away), a tighter ICI (0.3 gamma) and may end at
most 0.5 noise sigma above their own F; the ordinary linear fit takes over by the 10% rank.
Ranks, not a darkness threshold: a broad smooth shadow (a floor under a disk) is dark without
being a contact, and is smoothed as widely as anything else. Everywhere the result stays within
3 noise sigmas of the texel's own F (a fit extrapolating over a one-sided neighbourhood is
caught).

Three radii (1.5, 2.2, 3.3 spacings; 40 neighbours): wider fits (to 20 spacings over coarse
cells) bought nothing on the bunny at 256² (96 rays: RMSE 0.00652 with them, 0.00635 without) at
8x the cost. A block builds its kernels once and keeps only the figures ICI and the error need,
so ICI runs over (n, 3) arrays; quadratic fits run only where the dark blend weighs them.
Measured (bunny, 8192-ray reference; scripts/bench_denoise.py): RMSE 0.0077 / 0.0063 / 0.0056 at
64 / 96 / 128 rays (0.0154 / 0.0116 / 0.0094 undenoised) at 256², 0.0066 / 0.0052 / 0.0044 at
512². The noise-free reference comes out at 0.0037 (256²): the model's bias, so little is gained
near 256 rays. About 40 us of CPU per texel.

Variance: the per-texel noise is the binomial variance scaled by a factor measured from the
data (leave-one-out residuals of a small local fit): Sobol's real error is several times below
the binomial bound, and the ICI intervals must use the real one. The denoised standard error
is the chosen fits' propagated sigma (the variance part; ICI keeps the bias below gamma sigma).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .lpa import equivalent_kernels, ici
from .maps import Maps
from .topology import face_components

SCALES = (1.5, 2.2, 3.3)  # kernel radii in texel spacings, smallest first (wider ones: see the docstring)
MAX_NEIGHBOURS = 40  # a little over pi * 3.3^2 texels: the largest kernel's support
NORMAL_COS = 0.7  # neighbours facing more than ~45 degrees away are another surface (or a crease)
GAMMA_PILOT, GAMMA_LINEAR, GAMMA_QUADRATIC = 0.8, 0.8, 1.2
SHRINK_FLOOR = 0.3  # ICI gamma at contacts, as a fraction of the ordinary one
DARK_QUANTILES = (0.04, 0.10)  # per part, by the pilot: the darkest 4% are contacts, blended out by 10%
CHUNK = 4000  # texels per block: bounds the (chunk, K, p) design arrays
CLAMP_SIGMAS = 3.0  # the denoised F stays within this many noise sigmas of the texel's own F
CLAMP_DARK_UP = 0.5  # ... and, where the pilot is dark, at most this many above it (bunny, 3 seeds)
RISK_NEIGHBOURS = 16  # texels pooled into each texel's error estimate
NOISE_ROWS = 8000  # texels sampled for the noise factor: one global ratio, to about 2%
WORKERS = 4  # threads over blocks (numpy's kernels release the GIL)


@dataclass(frozen=True)
class Denoised:
    """Per texel: F (n,), stderr (n,), B (n, 3) unit, scale (n,) radius of the linear fit
    in texel spacings, noise_factor (measured noise variance / binomial variance)."""

    F: np.ndarray
    stderr: np.ndarray
    B: np.ndarray | None
    scale: np.ndarray
    noise_factor: float


def tangent_frames(normal: np.ndarray):
    """Orthonormal (t, b) about unit normals (n, 3) (Duff et al. 2017)."""
    nx, ny, nz = normal[:, 0], normal[:, 1], normal[:, 2]
    sign = np.where(nz >= 0, 1.0, -1.0)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    t = np.stack([1.0 + sign * nx * nx * a, sign * b, -sign * nx], axis=-1)
    bt = np.stack([b, sign + ny * ny * a, -ny], axis=-1)
    return t, bt


def neighbours(position: np.ndarray, normal: np.ndarray, part: np.ndarray, k: int = MAX_NEIGHBOURS):
    """(n, k) neighbour indices (-1 = none), nearest first, and the texel spacing h.

    Neighbours lie within SCALES[-1] * h in 3-D, on the same part, facing alike (normals within
    about 45 degrees). The texel itself is its own first neighbour. h is the median distance to
    the four nearest texels (an atlas has one texel density), over a sample of NOISE_ROWS.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(position)
    every = position[:: max(1, len(position) // NOISE_ROWS)]  # a sample fixes one median spacing
    d4, _ = _query(tree, every, k=min(5, len(position)))
    h = float(np.median(d4[:, 1:])) if len(position) > 1 else 1.0
    h = h if h > 0 else 1.0
    k = min(k, len(position))
    d, j = _query(tree, position, k=k, distance_upper_bound=SCALES[-1] * h)
    j = np.where(np.isfinite(d), j, -1).reshape(len(position), k)
    jj = np.where(j >= 0, j, 0)
    ok = (j >= 0) & (np.take(part, jj) == part[:, None])  # np.take: several times faster than [jj]
    unit = normal.astype(np.float32)  # the facing test needs no more, and gathers half the bytes
    ok &= np.einsum("nd,nkd->nk", unit, np.take(unit, jj, axis=0)) > NORMAL_COS
    return np.where(ok, j, -1), h


def _query(tree, points: np.ndarray, **kw) -> tuple[np.ndarray, np.ndarray]:
    """tree.query(points, **kw) by blocks on our threads (scipy releases the GIL): scipy's own
    workers=-1 threads ran on after a Ctrl-C interrupted its join, writing into freed arrays
    (rc -11); ours are joined before the interrupt goes on."""
    parts = _each_block(np.arange(len(points)), lambda rows: tree.query(points[rows], **kw))
    if not parts:
        return tree.query(points, **kw)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


class _Block:
    """Regressors of one block of texels against their neighbours (float32: memory bound)."""

    def __init__(self, sl, position, normal, t, b, nbr):
        """position (n, 3) float32 in texel spacings (from any common origin), unit normal, t, b
        (n, 3) float32 of the texels; nbr (n, K) their neighbours (-1 = none); sl the block's rows."""
        j = nbr[sl]
        self.ok = j >= 0
        self.jj = np.where(self.ok, j, 0)
        rel = np.take(position, self.jj, axis=0) - position[sl, None, :]  # np.take: faster than [jj]
        frame = np.stack([t[sl], b[sl], normal[sl]], axis=2)  # (m, 3, 3): columns t, b, n
        local = np.matmul(rel, frame)  # (m, k, 3): u, v, height
        self.r2 = np.einsum("mkd,mkd->mk", local, local)
        tilt = np.matmul(np.take(normal, self.jj, axis=0) - normal[sl, None, :], frame[:, :, :2])  # (m, k, 2)
        c = np.float32(1.0 / SCALES[-1])  # regressors in units of the widest radius: A stays well scaled
        phi = np.empty(local.shape[:2] + (9,), dtype=np.float32)  # (m, k, 9): linear fits use the first 6
        phi[..., 0] = 1.0
        np.multiply(local[..., :2], c, out=phi[..., 1:3])
        phi[..., 3:5] = tilt
        np.multiply(local[..., 2], c, out=phi[..., 5])
        np.multiply(phi[..., 1], phi[..., 1], out=phi[..., 6])
        np.multiply(phi[..., 1], phi[..., 2], out=phi[..., 7])
        np.multiply(phi[..., 2], phi[..., 2], out=phi[..., 8])
        self.phi = phi

    def weights(self, radius: float, ks: int) -> np.ndarray:
        """(m, ks) Epanechnikov weights of the first ks neighbours at this radius."""
        w = 1.0 - self.r2[:, :ks] * np.float32(1.0 / (radius * radius))
        return np.where(self.ok[:, :ks], np.maximum(w, 0.0), 0.0).astype(np.float32)


def support(radius: float, k: int) -> int:
    """Neighbours a kernel of this radius looks at: twice its disk's texels, at most k."""
    return min(k, int(2.0 * np.pi * radius * radius) + 4)


@dataclass
class _Fits:
    """A fit's figures, (n, S) per radius: what ICI and the error estimate need of the
    kernels, so the kernels themselves never outlive their block.

    e : estimate sum l F;  l2b : sum l^2 binom (its variance over kappa);  l2 : sum l^2;
    self : l of the texel itself. Linear fits carry B too: Bw (n, S, 3) = sum w B."""

    e: np.ndarray
    l2b: np.ndarray
    l2: np.ndarray
    self: np.ndarray

    @classmethod
    def empty(cls, n: int) -> _Fits:
        return cls(*(np.empty((n, len(SCALES))) for _ in range(4)))

    def put(self, sl, si: int, lk: np.ndarray, Fj: np.ndarray, bj: np.ndarray) -> None:
        ks = lk.shape[1]
        l2 = lk * lk
        self.e[sl, si] = np.einsum("mk,mk->m", lk, Fj[:, :ks])
        self.l2b[sl, si] = np.einsum("mk,mk->m", l2, bj[:, :ks])
        self.l2[sl, si] = l2.sum(axis=1)
        self.self[sl, si] = lk[:, 0]


def _each_block(rows: np.ndarray, work) -> list:
    """work(block rows) for blocks of CHUNK of `rows`, on up to WORKERS threads (numpy's kernels
    release the GIL; blocks write disjoint rows). Returns the results in order."""
    blocks = [rows[s:s + CHUNK] for s in range(0, len(rows), CHUNK)]
    if len(blocks) > 1 and WORKERS > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(WORKERS, os.cpu_count() or 1)) as pool:
            return list(pool.map(work, blocks))
    return [work(b) for b in blocks]


def fit_linear(frames: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], nbr: np.ndarray, F: np.ndarray,
               binom: np.ndarray, B: np.ndarray | None = None):
    """The linear fits at every radius (_Fits) of every texel, their B sums (n, S, 3) or None,
    and the leave-one-out sums (num, den) of the noise factor.

    frames : (position, normal, t, b) float32, as _Block takes them; nbr (n, K); F, binom (n,).
    """
    n, k = nbr.shape
    linear = _Fits.empty(n)
    Bw = None if B is None else np.empty((n, len(SCALES), 3))
    step = max(1, n // NOISE_ROWS)

    def block(rows: np.ndarray) -> tuple[float, float]:
        blk = _Block(rows, *frames, nbr)
        Fj, bj = np.take(F, blk.jj), np.take(binom, blk.jj)
        for si, radius in enumerate(SCALES):
            ks = support(radius, k)
            w = blk.weights(radius, ks)
            linear.put(rows, si, equivalent_kernels(blk.phi[:, :ks], w, radius, SCALES[-1], (6,))[0], Fj, bj)
            if Bw is not None and B is not None:  # B: the linear fit's (positive) kernel weights
                Bw[rows, si] = np.matmul(w[:, None, :], np.take(B, blk.jj[:, :ks], axis=0))[:, 0]
        # noise factor: r = F_i - (the widest fit of the neighbours, the texel left out)
        sample = np.flatnonzero(rows % step == 0)
        ks = support(SCALES[-1], k)
        w = blk.weights(SCALES[-1], ks)[sample]
        w[:, 0] = 0.0
        lk = equivalent_kernels(blk.phi[sample, :ks], w, SCALES[-1], SCALES[-1], (9,))[0]
        r = F[rows[sample]] - np.einsum("mk,mk->m", lk, Fj[sample, :ks])
        good = w[:, 1:].sum(axis=1) > 3.0
        return (float((r[good] ** 2).sum()),
                float((binom[rows[sample]][good] * (1.0 + (lk[good] ** 2).sum(axis=1))).sum()))

    sums = _each_block(np.arange(n), block)
    return linear, Bw, (sum(x[0] for x in sums), sum(x[1] for x in sums))


def fit_quadratic(frames: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], nbr: np.ndarray, F: np.ndarray,
                  binom: np.ndarray, rows: np.ndarray, into: _Fits) -> None:
    """The quadratic fits at every radius of the texels `rows` (where the dark blend weighs them)
    into `into`'s rows."""
    def block(sub: np.ndarray) -> None:
        blk = _Block(sub, *frames, nbr)
        Fj, bj = np.take(F, blk.jj), np.take(binom, blk.jj)
        for si, radius in enumerate(SCALES):
            ks = support(radius, nbr.shape[1])
            lk = equivalent_kernels(blk.phi[:, :ks], blk.weights(radius, ks), radius, SCALES[-1], (9,))[0]
            into.put(sub, si, lk, Fj, bj)

    _each_block(rows, block)


def noise_factor(num: float, den: float) -> float:
    """Measured noise variance over binomial variance, from leave-one-out residuals.

    r = F_i - (fit of the neighbours, the texel left out): E[r^2] = s^2 (1 + sum l^2) + bias^2,
    so num / den = sum r^2 / sum binom (1 + sum l^2) errs on the high side where F has structure
    (a conservative sigma)."""
    return float(np.clip(num / den, 0.02, 1.0)) if den > 0 else 1.0


def _picked(x: np.ndarray, pick: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """x (n, S) at each row's pick, or fallback (n,) where pick is -1."""
    rows = np.arange(len(pick))
    return np.where(pick >= 0, x[rows, np.maximum(pick, 0)], fallback)


def dark_blend(pilot: np.ndarray, part: np.ndarray) -> np.ndarray:
    """(n,) 0 at a part's contacts (its pilot's darkest DARK_QUANTILES[0]), rising to 1 by its
    DARK_QUANTILES[1]: "dark" is relative to the part's own F."""
    labels, inverse = np.unique(part, return_inverse=True)
    inverse = inverse.reshape(-1)
    lo_q, hi_q = np.empty(len(pilot)), np.empty(len(pilot))
    for i in range(len(labels)):
        sel = inverse == i
        lo_q[sel], hi_q[sel] = np.quantile(pilot[sel], DARK_QUANTILES)
    return np.clip((pilot - lo_q) / np.maximum(hi_q - lo_q, 1e-9), 0.0, 1.0)


def denoise(position, normal, F, binom, part, B=None) -> Denoised:
    """Denoise per-texel F (n,) (and B (n, 3)) given positions (n, 3), unit shading normals,
    binomial variances binom (n,) of F and part labels (n,) (connected parts of the mesh)."""
    position = np.asarray(position, dtype=np.float64)
    normal = np.asarray(normal, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    binom = np.asarray(binom, dtype=np.float64)
    n = len(F)
    if n == 0:
        return Denoised(F, np.sqrt(binom), B, np.zeros(0), 1.0)
    nbr, h = neighbours(position, normal, part)
    t, b = tangent_frames(normal)
    origin = position.mean(axis=0)
    frames = (((position - origin) / h).astype(np.float32), normal.astype(np.float32), t.astype(np.float32),
              b.astype(np.float32))  # the regressors' inputs, in texel spacings about the middle
    linear, Bw, (num, den) = fit_linear(frames, nbr, F, binom, B)
    kappa = noise_factor(num, den)
    var = kappa * binom
    sigma0 = np.sqrt(var)
    # the pilot (linear ICI, intervals from each neighbour's own variance) ranks each part's texels
    pilot = _picked(linear.e, ici(linear.e, np.sqrt(kappa * linear.l2b), GAMMA_PILOT), F)
    a = dark_blend(pilot, part)  # 0 = contact: quadratic fit, tight ICI, little room to lighten
    quadratic = _Fits(*(x.copy() for x in (linear.e, linear.l2b, linear.l2, linear.self)))  # weight 0 where a = 1
    fit_quadratic(frames, nbr, F, binom, np.flatnonzero(a < 1.0), quadratic)
    g = SHRINK_FLOOR + (1.0 - SHRINK_FLOOR) * a
    flat = np.sqrt(var.mean())  # ICI intervals: one noise floor, so darker texels get no more bias
    pick_l = ici(linear.e, flat * np.sqrt(linear.l2), GAMMA_LINEAR * g)
    pick_q = ici(quadratic.e, flat * np.sqrt(quadratic.l2), GAMMA_QUADRATIC * g)
    est = a * _picked(linear.e, pick_l, F) + (1 - a) * _picked(quadratic.e, pick_q, F)
    # never farther from the texel's own value than its noise can explain (a fit that
    # extrapolates over a one-sided neighbourhood is caught here)
    up = (CLAMP_DARK_UP + (CLAMP_SIGMAS - CLAMP_DARK_UP) * a) * sigma0  # dark texels: little room to lighten
    out_F = np.clip(np.clip(est, F - CLAMP_SIGMAS * sigma0, F + up), 0.0, 1.0)
    sig = (a * np.sqrt(kappa * _picked(linear.l2b, pick_l, binom))
           + (1 - a) * np.sqrt(kappa * _picked(quadratic.l2b, pick_q, binom)))  # >= the blend's sigma
    lself = a * _picked(linear.self, pick_l, np.ones(n)) + (1 - a) * _picked(quadratic.self, pick_q, np.ones(n))
    out_B = None
    if B is not None and Bw is not None:  # the picked linear fit's weights, renormalised
        acc = np.where(pick_l[:, None] >= 0, Bw[np.arange(n), np.maximum(pick_l, 0)], B)
        length = np.linalg.norm(acc, axis=1, keepdims=True)
        out_B = np.where(length > 1e-12, acc / np.maximum(length, 1e-300), B)
    # the error estimate: Stein's unbiased risk of a linear smoother per texel,
    # E[(D - F_true)^2] = E[(D - F)^2] - v + 2 l_self v, averaged over the nearest neighbours
    risk = (out_F - F) ** 2 - var + 2.0 * lself * var
    near = nbr[:, :RISK_NEIGHBOURS]
    ok = near >= 0
    risk = np.where(ok, risk[np.where(ok, near, 0)], 0.0).sum(axis=1) / np.maximum(ok.sum(axis=1), 1)
    out_s = np.sqrt(np.maximum(risk, sig ** 2))
    scale = np.asarray(SCALES)[np.maximum(pick_l, 0)]
    return Denoised(out_F, out_s, out_B, scale, kappa)


def denoise_maps(maps, texels, sums, mesh):
    """Maps with F, B and stderr denoised over the covered texels (gutter untouched).

    maps : Maps from reduce_to_maps; texels : the Texels traced; sums : their PointSums;
    mesh : the Mesh (its connected parts bound the neighbourhoods).
    Returns (Maps, info dict for the manifest).
    """

    R = maps.resolution
    size = R * R
    tex = texels.texel
    covered = np.flatnonzero(maps.coverage.ravel())
    count: np.ndarray = np.bincount(tex, minlength=size)[covered].astype(np.float64)
    position = np.stack([np.bincount(tex, weights=texels.position[:, d], minlength=size)[covered]
                         for d in range(3)], axis=1) / count[:, None]
    normal = np.stack([np.bincount(tex, weights=texels.normal[:, d], minlength=size)[covered]
                       for d in range(3)], axis=1).astype(np.float64)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    part_of_face = face_components(mesh)
    part = np.zeros(size, dtype=np.int64)
    part[tex] = part_of_face[texels.face]  # supersampled texels: any of their points' parts
    part = part[covered]
    total = np.bincount(tex, weights=sums.total, minlength=size)[covered]
    F = maps.F.ravel()[covered].astype(np.float64)
    # binomial variance, floored at a quarter ray so an all-clear or all-blocked texel still
    # owes some noise (a thin occluder every ray missed)
    binom = np.maximum(F * (1.0 - F), 0.25 / np.maximum(total, 1)) / np.maximum(total, 1)
    B = maps.B.reshape(-1, 3)[covered].astype(np.float64)
    d = denoise(position, normal, F, binom, part, B)
    Fo, So, Bo = maps.F.copy().ravel(), maps.stderr.copy().ravel(), maps.B.copy().reshape(-1, 3)
    Fo[covered], So[covered], Bo[covered] = d.F, d.stderr, d.B
    out = Maps(Fo.reshape(R, R).astype(np.float32), Bo.reshape(R, R, 3).astype(np.float32),
               So.reshape(R, R).astype(np.float32), maps.coverage)
    info = {"method": "surface LPA-ICI", "noise_factor": round(d.noise_factor, 4),
            "stderr_mean_before": float(maps.stderr.ravel()[covered].mean()) if len(covered) else None,
            "stderr_mean_after": float(d.stderr.mean()) if len(covered) else None,
            "median_radius_texels": float(np.median(d.scale)) if len(covered) else None}
    return out, info
