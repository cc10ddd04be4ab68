"""Surface-space denoising of baked F and B (`--denoise`).  [pure numeric core; scipy KD-tree]

An image-space denoiser sees an atlas as many small islands: a texel near a chart border has
few neighbours in the image, and those across the border belong to other parts of the surface.
This filter works on the surface instead. Each covered texel is a point with a 3-D position and
a shading normal; its neighbours are the texels nearest in 3-D on the same connected part of
the mesh that face the same way. So a texel takes values across a UV seam (where the image has
a cut and the surface has none) but never from another part (an object resting on a floor,
another chart packed next to it in the image), never from the gutter or an uncovered texel.

Its fits are local polynomial fits of F over the neighbours (LPA; Katkovnik, Foi, Egiazarian
and Astola 2004), in the texel's tangent plane (u, v), with the neighbours' normal tilt (two
components) and height above the tangent plane as extra regressors: at 256² a real scan's F
changes from texel to texel mostly with the normal, which a plain spatial smoother averages
away. A fit is a linear smoother whose weights depend only on the atlas, so they are built once
and kept (aobake.denoise_design): a bake applies them in about 2 us of CPU per texel.

Candidates per texel: its own F, and the linear and quadratic (u^2, uv, v^2 too) fits at radii
1.5 and 3.3 texel spacings. A pilot (the linear fits, ICI: Goldenshluger and Nemirovski 1997,
gamma 1.2) is a smooth first guess at F; each candidate's bias is measured on it (the same fit
applied to the pilot, minus the pilot: there it shows without the noise), pooled over the 8
nearest neighbours with its noise variance, and the candidates are weighed by that risk ** -3
(reweighed). A fit whose bias shows loses weight to a narrower one and to the texel's own value,
so the filter backs off where F has structure finer than its kernels (a middle radius, 2.2,
bought 0.3% of RMSE on the bunny at 256²). Where the design was streamed as it was built (too
large to keep, denoise_design.too_large) no kernels remain to apply to a pilot: there the
candidates are weighed by their Stein unbiased risk pooled over the 40 nearest neighbours
(aggregate, _one_pass). The pilot replaced that aggregate as the reweighing's first estimate: it
needs no pooling of its own, so the filter is a third faster (bunny at 256²: 48 -> 34 ms after a
trace), for RMSE 0.6% higher on the bunny at 96 - 128 rays and 3% lower on the floor under a disk
(the narrower ICI of gamma 0.8: 0.6% and -9%; 3 seeds).

Contacts (the darkest texels) must not come out lighter, and any smoother lifts a minimum. So
the pilot ranks each part's texels: at its darkest 2% no linear fit takes part, and the
candidates are the texel's own F and the quadratic fits, weighed among themselves by the same
risk. A contact may end at most 0.3 noise sigma above its own F; the ordinary estimate takes
over by the 5% rank. Ranks, not a darkness threshold: a broad smooth shadow (a floor under a
disk) is dark without being a contact. (4% and 10%: RMSE 1.7% higher on the bunny at 256² at
96 rays, and the contacts' mean error -0.0009 against -0.0015: both darker, never lighter.)
Everywhere the result stays within 3 noise sigmas of the texel's own F (a fit extrapolating over
a one-sided neighbourhood is caught).

Measured (bunny, 8192-ray reference; scripts/bench/bench_denoise.py, 3 seeds): RMSE 0.0066 /
0.0057 / 0.0048 at 64 / 96 / 128 Sobol rays at 256² (0.0147 / 0.0118 / 0.0088 undenoised), 0.0061
/ 0.0053 / 0.0044 at 64 / 96 / 128 lattice rays (the default sampler); the contacts' mean error
-0.0022 to -0.0008 (darker, never lighter).

Variance: the per-texel noise is the binomial variance scaled by factors measured from the
data (leave-one-out residuals of a local fit, per bin of F: noise_factors): Sobol's real error
is several times below the binomial bound, and by a ratio that changes with F. The denoised
standard error is the larger of the pooled Stein risk of the result and the candidates'
weighted noise sigma.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .denoise_design import CHUNK, SCALES, Design, build, design, too_large
from .lpa import ici
from .maps import Maps
from .rowblocks import executor
from .topology import face_components

GAMMA_PILOT, GAMMA_LINEAR, GAMMA_QUADRATIC = 1.2, 0.8, 1.2
SHRINK_FLOOR = 0.3  # ICI gamma at contacts, as a fraction of the ordinary one
DARK_QUANTILES = (0.02, 0.05)  # per part, by the pilot: the darkest 2% are contacts, blended out by 5%
CLAMP_SIGMAS = 3.0  # the denoised F stays within this many noise sigmas of the texel's own F
CLAMP_DARK_UP = 0.3  # ... and where the pilot is dark, at most this many above (0.5 lifted contacts at 256 rays)
NOISE_EDGES = (0.5, 0.7, 0.8, 0.9, 0.95, 0.99)  # F bins of the noise factor (see noise_factors)
NOISE_MIN_ROWS = 50  # sampled texels a bin needs for its own factor, else the global one
TEMPERATURE = 0.1  # of the aggregation's weights, in units of the pooled noise variance


@dataclass(frozen=True)
class Denoised:
    """Per texel: F (n,), stderr (n,), B (n, 3) unit, scale (n,) radius of the linear fit
    in texel spacings, noise_factor (measured noise variance / binomial variance), source of the
    design ("memory" or "cache": an earlier bake of the same texels; "built"), design_seconds
    (its build or look-up), passes (2, or 1 where the design's kernels were not kept: reweighed)."""

    F: np.ndarray
    stderr: np.ndarray
    B: np.ndarray | None
    scale: np.ndarray
    noise_factor: float
    source: str = "built"
    design_seconds: float = 0.0
    passes: int = 2


@dataclass
class _Fits:
    """The fits' figures, (n, 2S): the linear fits at SCALES, then the quadratic ones.

    e : estimate sum l F;  l2b : its noise variance sum l^2 v, each neighbour's v taken as the
    neighbourhood's mean (des.pool @ var: the same to first order, and no second pass over the
    kernels);  l2 : sum l^2;  self : l of the texel itself."""

    e: np.ndarray
    l2b: np.ndarray
    l2: np.ndarray
    self: np.ndarray

    def linear(self) -> _Fits:
        return _Fits(*(x[:, :len(SCALES)] for x in (self.e, self.l2b, self.l2, self.self)))

    def quadratic(self) -> _Fits:
        return _Fits(*(x[:, len(SCALES):] for x in (self.e, self.l2b, self.l2, self.self)))


def apply(des: Design, F: np.ndarray) -> np.ndarray:
    """(n, 2S) every fit of every texel on this bake's F (n,): batched dot products of the kept
    kernels with the gathered neighbours, by blocks on the shared threads."""
    n, _, c = des.L.shape
    e = np.empty((n, c))
    F32 = F.astype(np.float32)

    def block(s: int) -> None:
        rows = slice(s, min(s + CHUNK, n))
        e[rows] = np.matmul(np.take(F32, des.jj[rows])[:, None, :], des.L[rows])[:, 0]

    for _ in executor().map(block, range(0, n, CHUNK)):
        pass
    return e


def built_and_applied(position, normal, part, F: np.ndarray, B: np.ndarray | None):
    """(Design without kernels, fits e (n, 2S), their l2 and self weights (n, 2S), B sums per
    radius (n, S, 3) or None): a design too large to keep (denoise_design.too_large) applied as
    it is built, block by block, so only one block's kernels exist at a time."""
    n, S = len(F), len(SCALES)
    e, l2, lself = np.empty((n, 2 * S)), np.empty((n, 2 * S)), np.empty((n, 2 * S))
    Bsum = None if B is None else np.empty((n, S, 3), dtype=np.float32)
    F32 = F.astype(np.float32)
    B32 = None if B is None else B.astype(np.float32)

    def consume(rows, Lb, Wb, jj) -> None:
        e[rows] = np.matmul(np.take(F32, jj)[:, None, :], Lb)[:, 0]
        l2[rows] = np.einsum("mkc,mkc->mc", Lb, Lb)  # float32 sums, as a kept design's (_assemble)
        lself[rows] = Lb[:, 0, :]
        if Bsum is not None and B32 is not None:
            Bsum[rows] = np.matmul(Wb, np.take(B32, jj, axis=0))

    des = build(position, normal, part() if callable(part) else np.asarray(part), consume)
    return des, e, l2, lself, Bsum


def noise_factor(num: float, den: float) -> float:
    """Measured noise variance over binomial variance, from leave-one-out residuals.

    r = F_i - (fit of the neighbours, the texel left out): E[r^2] = s^2 (1 + sum l^2) + bias^2,
    so num / den = sum r^2 / sum binom (1 + sum l^2) errs on the high side where F has structure
    (a conservative sigma)."""
    return float(np.clip(num / den, 0.02, 1.0)) if den > 0 else 1.0


def noise_factors(des: Design, F: np.ndarray, binom: np.ndarray) -> tuple[float, np.ndarray]:
    """(global noise factor, (n,) each texel's): measured noise variance over binomial variance
    from the design's left-out residuals (noise_factor), per bin of F (NOISE_EDGES). Sobol's error
    is not the binomial one scaled: on the bunny at 96 rays, its ratio to the binomial variance
    is about 0.11 at F = 0.6, 0.23 at 0.9 and 0.62 above 0.99; one global factor overstates
    the noise of half-lit texels twice and understates the open ones'."""
    rows, good = des.loo_rows, des.loo_good
    r2 = (F[rows] - np.einsum("mk,mk->m", des.loo_L, np.take(F, des.jj[rows]))) ** 2
    den = binom[rows] * (1.0 + des.loo_l2)
    kappa = noise_factor(float(r2[good].sum()), float(den[good].sum()))
    bins = np.searchsorted(NOISE_EDGES, F, side="right")
    nb = len(NOISE_EDGES) + 1
    sb = bins[rows][good]
    num, dsum = np.bincount(sb, r2[good], nb), np.bincount(sb, den[good], nb)
    per = np.where(np.bincount(sb, minlength=nb) >= NOISE_MIN_ROWS,
                   np.clip(num / np.maximum(dsum, 1e-300), 0.02, 1.0), kappa)
    return kappa, per[bins]


def pooled_risk(des: Design, C: np.ndarray, S: np.ndarray, F: np.ndarray, var: np.ndarray) -> np.ndarray:
    """(n, c) each candidate's Stein unbiased risk, (D - F)^2 - v + 2 S v, pooled over the
    texel's POOL nearest neighbours (des.pool): C (n, c) linear smoothers of F with self-weights
    S (n, c) (the raw F is one, S = 1), v = var (n,) the noise variance."""
    return np.asarray(des.pool @ ((C - F[:, None]) ** 2 + (2.0 * S - 1.0) * var[:, None]))


def aggregate(C: np.ndarray, risk: np.ndarray, v: np.ndarray):
    """(estimate (n,), weights (n, c)): the candidates C (n, c) weighted by
    exp(-risk / (TEMPERATURE v)), risk their pooled_risk, v (n,) the pooled noise variance.
    Where a fit's bias shows in its residuals it loses weight to narrower fits and to the
    texel's own value (exponential weights: Leung and Barron 2006)."""
    w = risk - np.minimum.reduce(list(risk.T))[:, None]
    w *= (-1.0 / np.maximum(TEMPERATURE * v, 1e-300))[:, None]
    np.exp(w, out=w)
    w /= rowsum(w)[:, None]
    return rowdot(w, C), w


def pilot_risk(des: Design, pilot: np.ndarray, C: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """(n, c) the candidates' risk: each fit's squared bias measured on a smooth `pilot` (n,) (the
    same fit applied to it, minus it: there the bias shows without the noise; 0 for the texel's
    own F) plus its noise variance sd ** 2 (n, c), pooled over each texel's NEAR_POOL nearest
    neighbours (des.pool_near). C (n, c): the candidates, whose first column is the texel's F."""
    bias = np.concatenate([pilot[:, None], apply(des, pilot)], axis=1)
    bias -= pilot[:, None]
    return np.maximum(np.asarray(des.pool_near @ (bias * bias + sd * sd)), 1e-100)  # 1e-100: w stays finite


def reweighed(risk: np.ndarray) -> np.ndarray:
    """(n, c) candidate weights proportional to risk ** -3 (pilot_risk; -2 and -4 did as well,
    to 0.3%). Against the Stein-risk aggregate alone (bunny, 4 seeds at 96 rays): RMSE 0.00593 ->
    0.00576 at 256², 0.00500 -> 0.00477 at 512², p99 4-5% lower, contacts and seams as before."""
    w = np.reciprocal(risk * risk * risk)  # 30x numpy's pow
    return w / rowsum(w)[:, None]


def rowsum(x: np.ndarray) -> np.ndarray:
    """(n,) the sums of the rows of x (n, c): a product, as numpy's reductions along a short last
    axis cost several times as much."""
    return x @ np.ones(x.shape[1], dtype=x.dtype)


def rowdot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n,) sum_c x[:, c] y[:, c] of two (n, c) arrays."""
    return np.einsum("nc,nc->n", x, y)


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


def denoise(position, normal, F, binom, part, B=None, fixing: tuple = (), store=None,
            second_pass: bool = True) -> Denoised:
    """Denoise per-texel F (n,) (and B (n, 3)) given positions (n, 3), unit shading normals,
    binomial variances binom (n,) of F and part labels (n,) (connected parts of the mesh), or a
    function returning them with the arrays `fixing` that determine them; store : a Cache for
    the design, or None (denoise_design.design); second_pass : the candidates weighed by their bias
    on the pilot (reweighed), where the design's kernels are kept; else by pooled Stein risk
    (_one_pass), as a streamed design is."""
    F = np.asarray(F, dtype=np.float64)
    binom = np.asarray(binom, dtype=np.float64)
    n = len(F)
    if n == 0:
        return Denoised(F, np.sqrt(binom), B, np.zeros(0), 1.0)
    t0 = time.perf_counter()
    position, normal = np.asarray(position, dtype=np.float64), np.asarray(normal, dtype=np.float64)
    Bsum = None
    if too_large(n):  # kept, it would not fit beside the bake: applied as it is built
        des, e, l2, lself, Bsum = built_and_applied(position, normal, part, F, B)
        source = "built, not kept"
    else:
        des, source = design(position, normal, part, fixing, store)
        e, l2, lself = apply(des, F), des.l2, des.lself
    seconds = time.perf_counter() - t0
    kappa, kb = noise_factors(des, F, binom)
    var = kb * binom
    sigma0 = np.sqrt(var)
    v = np.asarray(des.pool @ var)  # the pooled noise variance
    fits = _Fits(e, v[:, None] * l2, l2, lself)  # fit variances: see _Fits
    linear = fits.linear()
    # the pilot (linear ICI, intervals from each neighbour's own variance) ranks each part's texels
    pilot = _picked(linear.e, ici(linear.e, np.sqrt(linear.l2b), GAMMA_PILOT), F)
    a = dark_blend(pilot, des.part)  # 0 = contact: quadratic fit, tight ICI, little room to lighten
    g = SHRINK_FLOOR + (1.0 - SHRINK_FLOOR) * a
    flat = np.sqrt(var.mean())  # ICI intervals: one noise floor, so darker texels get no more bias
    pick_l = ici(linear.e, flat * np.sqrt(linear.l2), GAMMA_LINEAR * g)
    # B needs only the linear fits' picks: it is denoised on a thread while F's aggregation runs
    out_B = None if B is None else executor().submit(_denoise_B, des, np.asarray(B, dtype=np.float64), pick_l, Bsum)
    C = np.concatenate([F[:, None], fits.e], axis=1)  # the texel's own F, then every fit
    Sc = np.concatenate([np.ones((n, 1)), fits.self], axis=1)
    sd = np.sqrt(np.concatenate([var[:, None], fits.l2b], axis=1))  # each candidate's noise sigma
    q = np.r_[0, 1 + len(SCALES):C.shape[1]]  # contacts' candidates: the texel's own F and the quadratic fits
    dark = np.flatnonzero(a < 1.0)  # only where the blend weighs it
    # never farther from the texel's own value than its noise can explain (a fit that
    # extrapolates over a one-sided neighbourhood is caught here)
    up = (CLAMP_DARK_UP + (CLAMP_SIGMAS - CLAMP_DARK_UP) * a) * sigma0  # dark texels: little room to lighten
    lo, hi = np.maximum(F - CLAMP_SIGMAS * sigma0, 0.0), np.minimum(F + up, 1.0)  # and F stays in [0, 1]
    passes = 2 if second_pass and Bsum is None else 1  # a design streamed as it was built kept no kernels
    if passes == 2:  # the candidates weighed by their bias on the pilot; contacts among their own
        risk = pilot_risk(des, np.clip(pilot, lo, hi), C, sd)
        w, w_q = reweighed(risk), np.zeros((n, len(q)))
        w_q[dark] = reweighed(risk[np.ix_(dark, q)])
        out_F = np.clip(a * rowdot(w, C) + (1 - a) * rowdot(w_q, C[:, q]), lo, hi)
        # a weighted mean's sigma is at most the mean of the sigmas (Minkowski)
        sig = a * rowdot(w, sd) + (1 - a) * rowdot(w_q, sd[:, q])
        lself = a * rowdot(w, Sc) + (1 - a) * rowdot(w_q, Sc[:, q])
    else:
        out_F, sig, lself = _one_pass(des, fits, F, var, v, a, g, flat, C, Sc, sd, q, dark, lo, hi)
    # the error estimate: Stein's unbiased risk of a linear smoother per texel,
    # E[(D - F_true)^2] = E[(D - F)^2] - v + 2 l_self v, averaged over the RISK_POOL nearest
    risk = np.asarray(des.pool_risk @ ((out_F - F) ** 2 - var + 2.0 * lself * var))
    out_s = np.sqrt(np.maximum(risk, sig ** 2))
    scale = np.asarray(SCALES)[np.maximum(pick_l, 0)]
    return Denoised(out_F, out_s, None if out_B is None else out_B.result(), scale, kappa, source, seconds, passes)


def _one_pass(des: Design, fits: _Fits, F, var, v, a, g, flat, C, Sc, sd, q, dark, lo, hi):
    """(F (n,), its noise sigma (n,), its self-weight (n,)) where there is no second pass (a
    design streamed as it was built: denoise_design.too_large): the candidates weighed by their
    Stein risk pooled over POOL neighbours (aggregate); at contacts no linear fit (it lifts a
    minimum): half the quadratic fits' ICI pick, half the aggregate of the texel's own F and the
    quadratic fits."""
    n, quadratic = len(F), fits.quadratic()
    pick_q = ici(quadratic.e, flat * np.sqrt(quadratic.l2), GAMMA_QUADRATIC * g)
    risk = pooled_risk(des, C, Sc, F, var)
    agg, w = aggregate(C, risk, v)
    agg_q, w_q = np.zeros(n), np.zeros((n, len(q)))
    agg_q[dark], w_q[dark] = aggregate(C[np.ix_(dark, q)], risk[np.ix_(dark, q)], v[dark])
    out_F = np.clip(a * agg + (1 - a) * 0.5 * (agg_q + _picked(quadratic.e, pick_q, F)), lo, hi)
    half = (1 - a) * 0.5
    sig = a * rowdot(w, sd) + half * (rowdot(w_q, sd[:, q]) + np.sqrt(_picked(quadratic.l2b, pick_q, var)))
    lself = a * rowdot(w, Sc) + half * (rowdot(w_q, Sc[:, q]) + _picked(quadratic.self, pick_q, np.ones(n)))
    return out_F, sig, lself


def _denoise_B(des: Design, B: np.ndarray, pick: np.ndarray, Bsum: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) unit B: the picked linear fit's (positive) kernel weights over B, renormalised;
    the texel's own B where no fit was picked (pick -1). Bsum (n, S, 3): those sums at every
    radius already (built_and_applied), else from the design's sparse weights."""
    B32 = B.astype(np.float32)
    acc = B.copy()
    if Bsum is not None:
        ok = pick >= 0
        acc[ok] = Bsum[np.flatnonzero(ok), pick[ok]]
    for s, W in enumerate(() if Bsum is not None else des.Wsparse):  # sparse: a third of gather + matmul
        sel = np.flatnonzero(pick == s)
        acc[sel] = W[sel] @ B32 if len(sel) < len(pick) else W @ B32
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.where(length > 1e-12, acc / np.maximum(length, 1e-300), B)


def texel_means(tex: np.ndarray, covered: np.ndarray, size: int, position, normal, total):
    """(position (m, 3) mean, normal (m, 3) sum, total (m,) sum), float64, over the points of each
    covered texel (m,) of a map of `size` texels, tex (n,) each point's texel. One point per
    texel (no supersampling, no overlap) is a permutation: a gather, not six bincounts."""
    slot = np.full(size, -1, dtype=np.int64)
    slot[tex] = np.arange(len(tex))
    perm = slot[covered]
    if len(tex) == len(covered) and (perm >= 0).all():  # n points onto n texels: a bijection
        return (position[perm].astype(np.float64), normal[perm].astype(np.float64),
                np.asarray(total)[perm].astype(np.float64))
    count = np.bincount(tex, minlength=size)[covered].astype(np.float64)
    sums = [np.stack([np.bincount(tex, weights=x[:, d], minlength=size)[covered] for d in range(3)], axis=1)
            for x in (position, normal)]
    return sums[0] / count[:, None], sums[1], np.bincount(tex, weights=total, minlength=size)[covered]


def denoise_maps(maps, texels, sums, mesh, cache=None, second_pass: bool = True):
    """Maps with F, B and stderr denoised over the covered texels (gutter untouched).

    maps : Maps from reduce_to_maps; texels : the Texels traced; sums : their PointSums;
    mesh : the Mesh (its connected parts bound the neighbourhoods); cache : the atlas cache
    (aobake.cache.Cache) that keeps the filter's design too, or None; second_pass : denoise's.
    Returns (Maps, info dict for the manifest).
    """

    R = maps.resolution
    size = R * R
    tex = texels.texel
    covered = np.flatnonzero(maps.coverage.ravel())
    position, normal, total = texel_means(tex, covered, size, texels.position, texels.normal, sums.total)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)

    def part() -> np.ndarray:  # only when the design is built: it keeps them
        labels = np.zeros(size, dtype=np.int64)
        labels[tex] = face_components(mesh)[texels.face]  # supersampled texels: any of their points' parts
        return labels[covered]

    F = maps.F.ravel()[covered].astype(np.float64)
    # binomial variance, floored at a quarter ray so an all-clear or all-blocked texel still
    # owes some noise (a thin occluder every ray missed)
    binom = np.maximum(F * (1.0 - F), 0.25 / np.maximum(total, 1)) / np.maximum(total, 1)
    B = maps.B.reshape(-1, 3)[covered].astype(np.float64)
    # the parts follow from the mesh (its content key, hashed once per Mesh) and each point's face
    fixing = (np.frombuffer(bytes.fromhex(mesh.geometry_key), np.uint8), texels.face, tex)
    d = denoise(position, normal, F, binom, part, B, fixing, cache, second_pass)
    Fo, So, Bo = maps.F.copy().ravel(), maps.stderr.copy().ravel(), maps.B.copy().reshape(-1, 3)
    Fo[covered], So[covered], Bo[covered] = d.F, d.stderr, d.B
    out = Maps(Fo.reshape(R, R).astype(np.float32), Bo.reshape(R, R, 3).astype(np.float32),
               So.reshape(R, R).astype(np.float32), maps.coverage)
    info = {"method": "surface LPA, Stein-risk weighted", "passes": d.passes, "noise_factor": round(d.noise_factor, 4),
            "stderr_mean_before": float(maps.stderr.ravel()[covered].mean()) if len(covered) else None,
            "stderr_mean_after": float(d.stderr.mean()) if len(covered) else None,
            "median_radius_texels": float(np.median(d.scale)) if len(covered) else None,
            "design": d.source, "design_seconds": round(d.design_seconds, 4)}
    return out, info
