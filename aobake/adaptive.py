"""Adaptive sampling over nested Sobol sequences: a pilot, a plan, one round.  [pure; drives a tracer]

Every point traces its own Sobol sequence (aobake.sampling), so a point stopped at n rays holds
exactly the fixed n-ray bake's value, and the first n/2 of its n rays are a bake of their own.
The difference d = F(n) - F(n/2) of those nested estimates measures the point's error without
replicates (which would cost Sobol's rate of convergence):

    sigma_i^2 = kappa(n) x ratio_w x shape_i,   ratio_w = sum d^2 / sum b over the window's mixed points

b_i = p (1 - p) / n is the point's binomial variance (p = (k + 1/2) / (n + 1)), which only shapes
the error within its 7 x 7 window of the fine grid (shape_i = b_i^SHAPE x mean_w(b)^(1 - SHAPE):
shrunk towards the window's mean); kappa(n) = E[e^2] / E[d^2], the true error
over the nested difference, was measured against 8192-ray references and is nearly the same on
every scene (0.32-0.43 at 32 rays, 0.64-0.66 at 256, 0.5 at 1024: the table KAPPA, interpolated in
log n; lower where n / 2 is no power of two). ratio_w is shrunk towards its band's ratio by
PRIOR_POINTS mixed points' worth: a window holding one mixed point whose two halves agree by
chance (about 1 in 5 at 32 rays, at chart borders) would otherwise say sigma = 0 and stop it.

A point whose rays all agree (all clear or all blocked) shows no difference and may hide a thin
occluder. It stops only where every traced point of its window agrees too (an open region:
F = 1 exactly behind a max distance); in a window with mixed points it takes the window's ratio
with GUARD x its own guarded binomial variance, so it traces on like its neighbours. (Alone, the
all-agree stop is unsafe: on the bunny a quarter of the texels all clear at 32 rays are off by
more than 0.01.)

The plan: after a pilot of `min_samples` rays, each point's error at n rays is predicted as
sigma_i (n0 / n)^RATE, and each point gets the count n_i (from a ladder of STEPS per octave) that
minimises n_i + lambda x loss_i(n_i), lambda bisected so that the band's mean loss meets the
target: loss = sigma^2 for --error-metric rmse (mean sigma^2 <= target^2), and for p99 the
probability that |error| exceeds the target (at most 1% of the points), with a Student-t tail of
TAIL_DOF degrees of freedom (Sobol errors at visibility edges are heavier-tailed than Gaussian).
Then ONE round to each point's planned count: tracing scattered subsets in doubling rounds costs
Embree efficiency.

A band is WINDOW rows of the fine grid, and a window WINDOW x WINDOW pixels of it: every quantity
above depends only on the points of one band, so the result is the same for any thread count,
chunking or tiling (tiles are cut at band starts, aobake.distributed.tile_bounds).
"""

from __future__ import annotations

import functools
import logging

import numpy as np

WINDOW = 7  # fine-grid pixels per side of an error-pooling window, and rows per planning band
RATE = 0.7  # error ~ n^-RATE: measured on the demo scene and the bunny, 32 -> 1024 rays (0.65-0.75)
TAIL_DOF = 24  # the p99 plan's Student-t tail: measured, a Gaussian one left the bunny's p99 1.15x over
P99_FRACTION = 0.01
TAIL_X = 64.0  # target / sigma beyond which P(|error| > target) is 0 (it is below 1e-20)
# measured (demo and bunny, 256², against 8192-ray references): the pilot's binomial variance
# spreads the points' errors wider than they are (the points planned the fewest rays erred
# 1.5-2.8x their predicted variance, those planned the most 0.5x), so a mixed point's shape is
# b^SHAPE x (its window's mean b)^(1 - SHAPE); and all-agreeing points beside mixed ones erred
# 1.8x their guarded binomial variance (bunny), which GUARD multiplies
SHAPE = 0.5
GUARD = 2.0
PRIOR_POINTS = 2.0  # mixed points' worth of its band's ratio a window's ratio is shrunk towards
BINS = 64  # histogram bins of log sigma per band in the plan's bisection
STEPS = 8  # planned counts per octave (multiples of 16): coarser ladders overshoot the target
KAPPA_COUNTS = (32, 64, 128, 256, 512, 1024)
KAPPA = (0.39, 0.52, 0.58, 0.65, 0.59, 0.50)  # E[e^2] / E[d^2] at powers of two: demo (max distance 0.2 R), bunny
KAPPA_UNEVEN = 0.85  # its factor where n / 2 is no power of two (F(n / 2) is then worse balanced): 0.73-0.97
ERROR_METRICS = ("rmse", "p99")


def kappa(n: np.ndarray) -> np.ndarray:
    """(n,) the calibration E[e^2] / E[d^2] at counts n: the powers-of-two table interpolated in
    log n (held at the ends), times KAPPA_UNEVEN where n is no power of two."""
    n = np.maximum(np.asarray(n, dtype=np.int64), 1)
    even = (n & (n - 1)) == 0
    return np.interp(np.log2(n), np.log2(KAPPA_COUNTS), KAPPA) * np.where(even, 1.0, KAPPA_UNEVEN)


def windows(pixel: np.ndarray, fine: int) -> tuple[np.ndarray, np.ndarray]:
    """((n,) window id, (n,) band id) of flat fine-grid pixels (grid `fine` wide)."""
    row, col = np.divmod(np.asarray(pixel, dtype=np.int64), fine)
    band = row // WINDOW
    return band * (-(-fine // WINDOW)) + col // WINDOW, band


def nested_error2(clear: np.ndarray, half: np.ndarray, total: np.ndarray, window: np.ndarray,
                  band: np.ndarray | None = None):
    """Estimated error^2 of F = clear / total from the nested difference with F(total / 2) = half / (total / 2).

    clear, half : (n,) clear counts (or weights) after `total` and total // 2 rays
    total : (n,) int rays per point (even)
    window : (n,) int pooling window of each point
    band : (n,) int planning band of each point (a window lies in one), or None: a window's ratio
        is then its own alone; with it, shrunk towards its band's by PRIOR_POINTS mixed points
        (a window of one mixed point whose two halves agree by chance would otherwise say 0)
    Returns (sigma2 (n,), stop (n,) bool): stop marks points whose window agrees throughout
    (sigma2 0).
    """
    n = np.maximum(total, 2).astype(np.float64)
    d2 = (clear / n - half / np.floor(n / 2)) ** 2
    p = (clear + 0.5) / (n + 1.0)
    b = p * (1.0 - p) / n
    mixed = (clear > 0) & (clear < n)
    _, w = np.unique(window, return_inverse=True)
    num: np.ndarray = np.bincount(w, weights=np.where(mixed, d2, 0.0))
    den: np.ndarray = np.bincount(w, weights=np.where(mixed, b, 0.0))
    count = np.bincount(w, weights=mixed)
    mean_b = den / np.maximum(count, 1)
    if band is not None:
        _, k = np.unique(band, return_inverse=True)
        band_num = np.bincount(k, weights=np.where(mixed, d2, 0.0))
        band_den = np.bincount(k, weights=np.where(mixed, b, 0.0))
        window_band = np.zeros(len(num), dtype=np.int64)
        window_band[w] = k
        prior = (band_num / np.where(band_den > 0, band_den, 1.0))[window_band]
        num, den = num + PRIOR_POINTS * mean_b * prior, den + PRIOR_POINTS * mean_b
    ratio = num / np.where(den > 0, den, 1.0)
    stop = (count == 0)[w]
    shape = np.where(mixed, b ** SHAPE * mean_b[w] ** (1 - SHAPE), b * GUARD)
    return np.where(stop, 0.0, kappa(total) * ratio[w] * shape), stop


def ladder(first: int, most: int) -> np.ndarray:
    """(k,) the counts a plan may choose: `first` (stop after the pilot) and, from 2 x first (so
    that F(n / 2) is a prefix past the pilot) to `most`, STEPS per octave in multiples of 16."""
    steps = [first]
    if 2 * first <= most:
        octaves = np.log2(most / (2 * first))
        grid = 2 * first * 2.0 ** (np.arange(int(np.ceil(octaves * STEPS)) + 1) / STEPS)
        steps += sorted({min(most, max(2 * first, int(round(g / 16)) * 16)) for g in grid})
    return np.unique(np.array(steps, dtype=np.int64))


@functools.lru_cache(maxsize=1)
def _tail_table() -> tuple[np.ndarray, np.ndarray]:
    """P(|t| > x) of the unit-variance Student-t (TAIL_DOF) on a grid of x (scipy's stdtr is
    too slow for a plan's (points x counts) table)."""
    from scipy.special import stdtr

    x = np.linspace(0.0, TAIL_X, 16385)
    nu = TAIL_DOF
    return x, (2.0 * stdtr(nu, -x / np.sqrt((nu - 2) / nu))).astype(np.float32)


def exceed_probability(sigma: np.ndarray, target: float) -> np.ndarray:
    """P(|error| > target) for errors of standard deviation sigma (float32), Student-t tail (TAIL_DOF)."""
    x, p = _tail_table()
    step = np.float32((len(x) - 1) / TAIL_X)
    with np.errstate(divide="ignore", over="ignore"):
        at = np.float32(target) * step / np.maximum(np.asarray(sigma, dtype=np.float32), np.float32(1e-30))
    # the grid point at or below: steps of 1/256 in target / sigma, far under the tail's curvature
    return p[np.minimum(at, np.float32(len(x) - 1)).astype(np.int32)]


def plan_counts(sigma2: np.ndarray, first: int, most: int, band: np.ndarray, target: float, metric: str):
    """Each point's planned count and predicted error^2 at it.

    sigma2 : (n,) estimated error^2 after the pilot's `first` rays
    band : (n,) planning band of each point (the target holds within each band)
    Returns (counts (n,) int64, predicted sigma2 (n,) float64).

    The bisection works on each band's histogram of log sigma (BINS bins between the band's
    least and largest sigma, the loss at each bin's centre): a band's cost is then BINS x counts
    per step, not points x counts.
    """
    counts = ladder(first, most)
    _, b = np.unique(band, return_inverse=True)
    size = np.bincount(b)  # the band's budget counts its stopped points too (their loss is 0)
    planned, predicted = np.full(len(sigma2), first, dtype=np.int64), np.zeros(len(sigma2))
    live = np.flatnonzero(sigma2 > 0)
    if not len(live) or len(counts) == 1:
        return planned, np.asarray(sigma2, dtype=np.float64)
    b, log_s = b[live], 0.5 * np.log(sigma2[live])
    lo = np.full(len(size), np.inf)
    hi = np.full(len(size), -np.inf)
    np.minimum.at(lo, b, log_s)
    np.maximum.at(hi, b, log_s)
    empty = ~np.isfinite(lo)  # bands whose points all stopped: nothing to plan
    lo[empty], hi[empty] = 0.0, 0.0
    width = np.maximum(hi - lo, 1e-9) / BINS
    cell = np.minimum(((log_s - lo[b]) / width[b]).astype(np.int64), BINS - 1)
    weight = np.bincount(b * BINS + cell, minlength=len(size) * BINS).reshape(len(size), BINS)
    centre = np.exp(lo[:, None] + (np.arange(BINS) + 0.5) * width[:, None])  # (bands, BINS) sigma
    decay = (first / counts) ** RATE
    loss = _loss(centre[:, :, None] * decay, target, metric)  # (bands, BINS, k)
    cost = counts.astype(np.float32)
    # per band, lambda (rays per unit of the band's loss budget) such that the band's mean loss
    # is at most 1: bisected in log10 lambda over [-6, 12] to 18 / 2^30 decades, far under a step
    low, high = np.full(len(size), -6.0), np.full(len(size), 12.0)
    for _ in range(30):
        mid = (low + high) / 2
        met = _band_loss(cost, loss, weight, mid) <= size
        high, low = np.where(met, mid, high), np.where(met, low, mid)
    pick = np.argmin(cost + (10.0 ** high).astype(np.float32)[:, None, None] * loss, axis=2)  # (bands, BINS)
    planned[live] = counts[pick[b, cell]]
    predicted[live] = sigma2[live] * (first / planned[live]) ** (2 * RATE)
    return planned, predicted


def _loss(sigma: np.ndarray, target: float, metric: str) -> np.ndarray:
    """Each error's loss in units of its budget: (sigma / target)^2 for rmse, P(|error| > target)
    / P99_FRACTION for p99 (float32, sigma's shape)."""
    if metric == "rmse":
        return ((sigma / target) ** 2).astype(np.float32)
    return exceed_probability(sigma, target) / np.float32(P99_FRACTION)


def _band_loss(cost: np.ndarray, loss: np.ndarray, weight: np.ndarray, log_lambda: np.ndarray) -> np.ndarray:
    """(bands,) summed loss of each band's points at its lambda (their picks: least count + lambda x loss)."""
    lam = (10.0 ** log_lambda).astype(np.float32)[:, None, None]
    pick = np.argmin(cost + lam * loss, axis=2)
    return (weight * np.take_along_axis(loss, pick[:, :, None], axis=2)[:, :, 0]).sum(axis=1)


def error_metric(sigma: np.ndarray, metric: str) -> float:
    """The metric over points of error standard deviations sigma (n,): sqrt(mean sigma^2), or the
    99th percentile of |error| of their mixture (the tail of exceed_probability)."""
    if not len(sigma):
        return 0.0
    if metric == "rmse":
        return float(np.sqrt(np.mean(sigma ** 2)))
    lo, hi = 0.0, max(float(sigma.max()) * 20.0, 1e-12)
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if exceed_probability(sigma, mid).mean() > P99_FRACTION else (lo, mid)
    return hi


def nested_rounds(state, pool, active: np.ndarray, first: int, progress) -> tuple:
    """After the pilot of `first` rays: plan each active point's count from its nested error and
    trace ONE round to it (every count in one pool of chunks).

    state : the tracer's accumulators (aobake.trace._TraceState): clear, half, total (n,), texels,
        settings and run_rounds(pool, [(points, count), ...], progress)
    active : (m,) int64 the points traced (not in contact), each with `first` rays so far
    Returns the per-point error standard deviations (n,): (predicted, estimated after the
    round); 0 for the points not active."""
    s, t = state.settings, state.texels
    window, band = windows(t.pixel[active], t.resolution * t.supersample)
    sigma2, _ = nested_error2(state.clear[active], state.half[active], state.total[active], window, band)
    counts, predicted2 = plan_counts(sigma2, first, s.samples, band, s.target_error, s.target_metric)
    rounds = [(active[counts == n], int(n) - first) for n in np.unique(counts[counts > first])[::-1]]
    progress.total += sum(len(p) * c for p, c in rounds)
    state.run_rounds(pool, rounds, progress)
    estimated2, _ = nested_error2(state.clear[active], state.half[active], state.total[active], window, band)
    predicted, estimated = np.zeros(len(t)), np.zeros(len(t))
    predicted[active], estimated[active] = np.sqrt(predicted2), np.sqrt(estimated2)
    return predicted, estimated


def binomial_rounds(state, pool, active: np.ndarray, first: int, progress) -> None:
    """Rounds that double the count of the points whose binomial error (stopping_error) is still
    above the target, up to settings.samples."""
    s = state.settings
    count = first
    while len(active) and count > 0:
        err = stopping_error(state.clear[active], state.total[active])
        active = active[err > s.target_error]
        done = int(state.total[active[0]]) if len(active) else s.samples  # equal within a round
        count = min(done, s.samples - done)
        if len(active) and count > 0:
            progress.total += len(active) * count
            state.run_round(pool, active, count, progress)


def stopping_error(clear: np.ndarray, total: np.ndarray) -> np.ndarray:
    """Standard error of F used to stop sampling: binomial with p = (k + 1/2) / (n + 1), so
    that an all-clear or all-blocked start still owes error (it cannot stop a point early)."""
    p = (clear + 0.5) / (total + 1.0)
    return np.sqrt(p * (1.0 - p) / np.maximum(total, 1))


def adaptive_report(sums, settings, rays: int, predicted: np.ndarray | None, estimated: np.ndarray | None) -> dict:
    """The manifest's account of an adaptive bake: rays against the fixed budget, the counts, and
    the predicted (the plan's) and estimated (the nested difference after the last round) error
    of F over the bake's points, in the target's metric.

    sums : PointSums of every point (n,)
    predicted, estimated : per-point error standard deviations of the traced points (m <= n; the
        n - m points not traced have exact F), or None where the tracer does not keep them (tiled
        bakes, the binomial rule).
    """
    n = len(sums.total)
    budget = n * settings.samples
    counts, k = np.unique(sums.total, return_counts=True)
    out = {"target_error": settings.target_error, "error_metric": settings.target_metric,
           "stopping": settings.stopping, "min_samples": settings.min_samples, "max_samples": settings.samples,
           "rays_fixed_budget": budget, "rays_saved": budget - rays, "saved_fraction": 1 - rays / max(budget, 1),
           "rays_per_point": rays / max(n, 1), "points_by_samples": {str(int(c)): int(m) for c, m in zip(counts, k)}}
    for key, sigma in (("predicted_error", predicted), ("estimated_error", estimated)):
        if sigma is not None:
            every = np.concatenate([sigma, np.zeros(max(n - len(sigma), 0))])
            out[key] = round(error_metric(every, settings.target_metric), 6)
    if out.get("predicted_error", 0.0) > 1.05 * settings.target_error:
        logging.getLogger("aobake").warning(
            "--target-error %g (%s) is out of reach within --samples %d: predicted %s %.4g; raise --samples",
            settings.target_error, settings.target_metric, settings.samples, settings.target_metric,
            out["predicted_error"])
    return out
