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
caught). Beyond 7 texel spacings the fits run over cells of about 2.5 x 2.5 texels (their mean
position, normal and F), out to 20 spacings, at the cost of a 7-spacing fit.
Measured (bunny 256², 64 rays, 3 seeds): RMSE 0.59x the undenoised map's, the darkest 2%'s
mean error within 0.0007 of the undenoised map's.

Variance: the per-texel noise is the binomial variance scaled by a factor measured from the
data (leave-one-out residuals of a small local fit): Sobol's real error is several times below
the binomial bound, and the ICI intervals must use the real one. The denoised standard error
is the chosen fits' propagated sigma (the variance part; ICI keeps the bias below gamma sigma).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .maps import Maps
from .topology import face_components

SCALES = (1.5, 2.0, 2.7, 3.6, 5.0, 7.0)  # kernel radii in texel spacings, smallest first
MAX_NEIGHBOURS = 160  # about pi * 7^2 texels: the largest kernel's support
NORMAL_COS = 0.7  # neighbours facing more than ~45 degrees away are another surface (or a crease)
GAMMA_PILOT, GAMMA_LINEAR, GAMMA_QUADRATIC = 0.8, 0.8, 1.2
SHRINK_FLOOR = 0.3  # ICI gamma at contacts, as a fraction of the ordinary one
DARK_QUANTILES = (0.04, 0.10)  # per part, by the pilot: the darkest 4% are contacts, blended out by 10%
CELL = 2.5  # coarse cells' size in texel spacings
COARSE_SCALES = (10.0, 14.0, 20.0)  # wider radii, fitted over cells
COARSE_NEIGHBOURS = 160  # about pi (20 / 2.5)^2 cells
CHUNK = 8000  # texels per block: bounds the (chunk, K, p) design arrays
CLAMP_SIGMAS = 3.0  # the denoised F stays within this many noise sigmas of the texel's own F
CLAMP_DARK_UP = 0.5  # ... and, where the pilot is dark, at most this many above it (bunny, 3 seeds)
RISK_NEIGHBOURS = 16  # texels pooled into each texel's error estimate
RIDGE = 1e-3  # on the non-constant terms: one-sided neighbourhoods (chart ends) stay solvable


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
    """(n, k) neighbour indices (-1 = none) and the texel spacing h.

    Neighbours lie within SCALES[-1] * h in 3-D, on the same part, facing alike (normals within
    about 45 degrees). The texel itself is its own first neighbour. h is the median distance to
    the four nearest texels (an atlas has one texel density).
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(position)
    d4, _ = tree.query(position, k=min(5, len(position)), workers=-1)
    h = float(np.median(d4[:, 1:])) if len(position) > 1 else 1.0
    h = h if h > 0 else 1.0
    k = min(k, len(position))
    d, j = tree.query(position, k=k, distance_upper_bound=SCALES[-1] * h, workers=-1)
    j = np.where(np.isfinite(d), j, -1).reshape(len(position), k)
    jj = np.where(j >= 0, j, 0)
    ok = (j >= 0) & (part[jj] == part[:, None])
    ok &= np.einsum("nd,nkd->nk", normal, normal[jj]) > NORMAL_COS
    return np.where(ok, j, -1), h


class _Block:
    """Regressors of one block of texels against their neighbours (float32: memory bound)."""

    def __init__(self, sl, position, normal, t, b, nbr, cells=None):
        """position (n, 3) float32 in texel spacings (from any common origin), unit normal, t, b
        (n, 3) float32 of the texels; neighbours nbr[sl] index other texels, or the coarse cells
        `cells` = (position, normal) in the same units."""
        npos, nnorm = (position, normal) if cells is None else cells
        j = nbr[sl]
        self.ok = j >= 0
        self.jj = np.where(self.ok, j, 0)
        rel = npos[self.jj] - position[sl, None, :]
        frame = np.stack([t[sl], b[sl], normal[sl]], axis=2)  # (m, 3, 3): columns t, b, n
        local = np.matmul(rel, frame)  # (m, k, 3): u, v, height
        u, v, height = local[..., 0], local[..., 1], local[..., 2]
        self.r2 = np.einsum("mkd,mkd->mk", local, local)
        tilt = np.matmul(nnorm[self.jj] - normal[sl, None, :], frame[:, :, :2])  # (m, k, 2)
        c = np.float32(1.0 / SCALES[2])  # regressors in units of a middle radius: A stays well scaled
        phi = np.empty(u.shape + (9,), dtype=np.float32)  # (m, k, 9): linear fits use the first 6
        phi[..., 0] = 1.0
        np.multiply(u, c, out=phi[..., 1])
        np.multiply(v, c, out=phi[..., 2])
        phi[..., 3:5] = tilt
        np.multiply(height, c, out=phi[..., 5])
        np.multiply(phi[..., 1], phi[..., 1], out=phi[..., 6])
        np.multiply(phi[..., 1], phi[..., 2], out=phi[..., 7])
        np.multiply(phi[..., 2], phi[..., 2], out=phi[..., 8])
        self.phi = phi

    def weights(self, radius: float) -> np.ndarray:
        return np.where(self.ok, np.maximum(0.0, 1.0 - self.r2 / np.float32(radius * radius)), 0.0).astype(np.float32)


DEGREE = np.array([0, 1, 1, 0, 0, 1, 2, 2, 2])  # of each regressor in the kernel radius


def equivalent_kernel(phi: np.ndarray, w: np.ndarray, radius: float = SCALES[2], drop_self: bool = False) -> np.ndarray:
    """(m, k) weights l with intercept = sum_k l F_k for the weighted least-squares fit.

    The ridge on each regressor follows its size at this radius (regressors are in units of
    SCALES[2]), so it is the same relative regularisation at every radius."""
    if drop_self:
        w = w.copy()
        w[:, 0] = 0.0
    return equivalent_kernels(phi, w, radius, (phi.shape[-1],))[0]


def equivalent_kernels(phi: np.ndarray, w: np.ndarray, radius: float, sizes) -> list[np.ndarray]:
    """equivalent_kernel of the fits on the first `size` regressors of phi (m, k, p), for each
    of `sizes`, from one normal matrix: a fit's matrix is the leading block of the widest one's."""
    p = max(sizes)
    phi = phi[..., :p]
    wp = phi * w[..., None]
    A = np.matmul(np.swapaxes(wp, 1, 2), phi).astype(np.float64)  # (m, p, p)
    idx = np.arange(1, p)
    size = (radius / SCALES[2]) ** (2.0 * DEGREE[1:p])
    A[:, idx, idx] += RIDGE * w.sum(axis=1, dtype=np.float64)[:, None] * size + 1e-12
    A[:, 0, 0] += 1e-12
    out = []
    for q in sizes:
        e0 = np.zeros((len(A), q, 1))
        e0[:, 0, 0] = 1.0
        z = np.linalg.solve(A[:, :q, :q], e0).astype(np.float32)  # (m, q, 1)
        out.append(np.matmul(wp[..., :q], z)[..., 0])
    return out


def noise_factor(frames: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], F, binom, nbr) -> float:
    """Measured noise variance over binomial variance, from leave-one-out residuals.

    frames : (position, normal, t, b) float32, as _Block takes them.
    r = F_i - (fit of the neighbours, the texel left out): E[r^2] = s^2 (1 + sum l^2) + bias^2,
    so the estimate errs on the high side where F has structure (a conservative sigma).
    """
    num = den = 0.0
    step = max(1, len(F) // 20000)  # a sample of texels is plenty for one global factor
    rows = np.arange(0, len(F), step)
    for s in range(0, len(rows), CHUNK):
        sl = rows[s:s + CHUNK]
        blk = _Block(sl, *frames, nbr)
        w = blk.weights(SCALES[2])
        lk = equivalent_kernel(blk.phi, w, SCALES[2], drop_self=True)
        r = F[sl] - np.einsum("mk,mk->m", lk, F[blk.jj])
        good = w[:, 1:].sum(axis=1) > 3.0
        num += float((r[good] ** 2).sum())
        den += float((binom[sl][good] * (1.0 + (lk[good] ** 2).sum(axis=1))).sum())
    return float(np.clip(num / den, 0.02, 1.0)) if den > 0 else 1.0


class _ICI:
    """Running intersection of confidence intervals over growing radii, for one block."""

    def __init__(self, F0, v0, k):
        m = len(F0)
        self.lo, self.hi = np.full(m, -np.inf), np.full(m, np.inf)
        self.alive = np.ones(m, dtype=bool)
        self.est, self.sig = F0.astype(np.float64), np.sqrt(v0)
        self.pick = np.zeros(m, dtype=np.int64)
        self.self_weight = np.ones(m)
        self.w = np.zeros((m, k), dtype=np.float32)
        self.w[:, 0] = 1.0

    def step(self, si, lk, w, Fj, vj, ij, gamma, own=None):
        """own: (m, ks) share of each neighbour that is the texel itself (coarse cells)."""
        ks = lk.shape[1]  # this radius's neighbours: the first ks (sorted by distance)
        Fj, vj, ij = Fj[:, :ks], vj[:, :ks], ij[:, :ks]
        e = np.einsum("mk,mk->m", lk, Fj)
        l2 = lk * lk
        sd = np.sqrt(np.einsum("mk,mk->m", l2, vj))
        width = gamma * np.sqrt(np.einsum("mk,mk->m", l2, ij))
        self.lo = np.maximum(self.lo, e - width)
        self.hi = np.minimum(self.hi, e + width)
        self.alive &= (self.lo <= self.hi) & np.isfinite(e)
        a = self.alive
        self.est = np.where(a, e, self.est)
        self.sig = np.where(a, sd, self.sig)
        self.pick = np.where(a, si, self.pick)
        self.self_weight = np.where(a, lk[:, 0] if own is None else (lk * own[:, :ks]).sum(axis=1), self.self_weight)
        if own is None:  # B keeps the finest level's weights
            self.w[:, :ks] = np.where(a[:, None], w, self.w[:, :ks])
            self.w[a, ks:] = 0.0


class _Coarse:
    """Cells of about CELL x CELL texels (3-D grid cells, split by part and by the normal's main
    axis) with their mean position, normal and F: the wide fits regress on cell means, whose
    variance is the mean of their texels' over the count, so a 20-texel radius costs no more
    than a 7-texel one."""

    def __init__(self, position, normal, part, F, var, h):
        from scipy.spatial import cKDTree

        axis = np.argmax(np.abs(normal), axis=1)
        side = axis * 2 + (normal[np.arange(len(normal)), axis] > 0)
        key = np.column_stack([part, side, np.floor(position / (CELL * h)).astype(np.int64)])
        _, self.label = np.unique(key, axis=0, return_inverse=True)
        self.label = self.label.reshape(-1)
        self.count = np.bincount(self.label).astype(np.float64)
        mean = lambda x: np.bincount(self.label, weights=x) / self.count  # noqa: E731
        self.position = np.stack([mean(position[:, d]) for d in range(3)], axis=1)
        nsum = np.stack([mean(normal[:, d]) for d in range(3)], axis=1)
        self.normal = nsum / np.maximum(np.linalg.norm(nsum, axis=1, keepdims=True), 1e-300)
        self.F = mean(F)
        self.var = mean(var) / self.count
        cell_part = np.zeros(len(self.count), dtype=np.int64)
        cell_part[self.label] = part
        k = min(COARSE_NEIGHBOURS, len(self.count))
        d, j = cKDTree(self.position).query(position, k=k, distance_upper_bound=COARSE_SCALES[-1] * h, workers=-1)
        j = np.where(np.isfinite(d), j, -1).reshape(len(position), k)
        jj = np.where(j >= 0, j, 0)
        ok = (j >= 0) & (cell_part[jj] == part[:, None])
        ok &= np.einsum("nd,nkd->nk", normal, self.normal[jj]) > NORMAL_COS
        self.nbr = np.where(ok, j, -1)


def denoise(position, normal, F, binom, part, B=None) -> Denoised:
    """Denoise per-texel F (n,) (and B (n, 3)) given positions (n, 3), unit shading normals,
    binomial variances binom (n,) of F and part labels (n,) (connected parts of the mesh)."""
    position = np.asarray(position, dtype=np.float64)
    normal = np.asarray(normal, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    n = len(F)
    if n == 0:
        return Denoised(F, np.sqrt(binom), B, np.zeros(0), 1.0)
    nbr, h = neighbours(position, normal, part)
    t, b = tangent_frames(normal)
    origin = position.mean(axis=0)
    frames = (((position - origin) / h).astype(np.float32), normal.astype(np.float32), t.astype(np.float32),
              b.astype(np.float32))  # the regressors' inputs, in texel spacings about the middle
    kappa = noise_factor(frames, F, binom, nbr)
    var = kappa * binom
    flat = np.full(n, var.mean())  # ICI intervals: one noise floor, so darker texels get no more bias
    out_F, out_s, scale, lself = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    out_B = None if B is None else np.empty((n, 3))
    # per part: "dark" is relative to the part's own typical F (the median of the raw F is robust)
    labels, inverse = np.unique(part, return_inverse=True)
    coarse = _Coarse(position, normal, part, F, var, h)
    cells = (((coarse.position - origin) / h).astype(np.float32), coarse.normal.astype(np.float32))
    pilot_all = np.empty(n)
    for s in range(0, n, CHUNK):  # the pilot (a linear ICI fit) everywhere, for the darkness ranks
        sl = slice(s, min(s + CHUNK, n))
        blk = _Block(sl, *frames, nbr)
        pilot = _ICI(F[sl], var[sl], nbr.shape[1])
        for si, radius in enumerate(SCALES):
            ks = min(nbr.shape[1], int(2.0 * np.pi * radius * radius) + 4)
            w = blk.weights(radius)[:, :ks]
            pilot.step(si, equivalent_kernel(blk.phi[:, :ks, :6], w, radius), w, F[blk.jj], var[blk.jj],
                       var[blk.jj], GAMMA_PILOT)
        pilot_all[sl] = pilot.est
    # per part, the pilot's darkest DARK_QUANTILES[0] are contacts (quadratic fit, tight clamp),
    # blending to the ordinary linear fit at DARK_QUANTILES[1]
    lo_q, hi_q = np.empty(n), np.empty(n)
    for i in range(len(labels)):
        sel = inverse == i
        lo_q[sel], hi_q[sel] = np.quantile(pilot_all[sel], DARK_QUANTILES)
    for s in range(0, n, CHUNK):
        sl = slice(s, min(s + CHUNK, n))
        blk = _Block(sl, *frames, nbr)
        Fj, vj, fj = F[blk.jj], var[blk.jj], flat[blk.jj]
        cblk = _Block(sl, *frames, coarse.nbr, cells)
        cF, cv, cf = coarse.F[cblk.jj], coarse.var[cblk.jj], np.full(cblk.jj.shape, flat[0]) / coarse.count[cblk.jj]
        own = (np.where(cblk.ok, cblk.jj, -1) == coarse.label[sl, None]) / coarse.count[cblk.jj]
        coarse_kernels = []
        for radius in COARSE_SCALES:
            w = cblk.weights(radius) * coarse.count[cblk.jj].astype(np.float32)  # a cell weighs its texels
            coarse_kernels.append((w, *equivalent_kernels(cblk.phi, w, radius, (6, 9))))
        kernels = []
        for radius in SCALES:
            ks = min(nbr.shape[1], int(2.0 * np.pi * radius * radius) + 4)  # twice the disk's texels
            w = blk.weights(radius)[:, :ks]
            lin, quad = equivalent_kernels(blk.phi[:, :ks], w, radius, (6, 9))
            kernels.append((w, lin, quad))
        a = np.clip((pilot_all[sl] - lo_q[sl]) / np.maximum(hi_q[sl] - lo_q[sl], 1e-9), 0.0, 1.0)  # 0 = contact
        g = SHRINK_FLOOR + (1.0 - SHRINK_FLOOR) * a  # gamma shrinks at contacts
        linear, quadratic = _ICI(F[sl], var[sl], nbr.shape[1]), _ICI(F[sl], var[sl], nbr.shape[1])
        for si, (w, lin, quad) in enumerate(kernels):
            linear.step(si, lin, w, Fj, vj, fj, GAMMA_LINEAR * g)
            quadratic.step(si, quad, w, Fj, vj, fj, GAMMA_QUADRATIC * g)
        for ci, (w, lin, quad) in enumerate(coarse_kernels):  # wider still, over cells of texels
            linear.step(len(SCALES) + ci, lin, w, cF, cv, cf, GAMMA_LINEAR * g, own)
            quadratic.step(len(SCALES) + ci, quad, w, cF, cv, cf, GAMMA_QUADRATIC * g, own)
        est = a * linear.est + (1 - a) * quadratic.est
        # never farther from the texel's own value than its noise can explain (a fit that
        # extrapolates over a one-sided neighbourhood is caught here)
        sigma = np.sqrt(var[sl])
        up = (CLAMP_DARK_UP + (CLAMP_SIGMAS - CLAMP_DARK_UP) * a) * sigma  # dark texels: little room to lighten
        out_F[sl] = np.clip(np.clip(est, F[sl] - CLAMP_SIGMAS * sigma, F[sl] + up), 0.0, 1.0)
        out_s[sl] = a * linear.sig + (1 - a) * quadratic.sig  # >= the blend's sigma, any correlation
        lself[sl] = a * linear.self_weight + (1 - a) * quadratic.self_weight
        scale[sl] = np.asarray(SCALES + COARSE_SCALES)[linear.pick]
        if B is not None and out_B is not None:  # B: the linear fit's (positive) kernel weights, renormalised
            acc = np.einsum("mk,mkd->md", linear.w, B[blk.jj])
            length = np.linalg.norm(acc, axis=1, keepdims=True)
            out_B[sl] = np.where(length > 1e-12, acc / np.maximum(length, 1e-300), B[sl])
    # the error estimate: Stein's unbiased risk of a linear smoother per texel,
    # E[(D - F_true)^2] = E[(D - F)^2] - v + 2 l_self v, averaged over the nearest neighbours
    risk = (out_F - F) ** 2 - var + 2.0 * lself * var
    near = nbr[:, :RISK_NEIGHBOURS]
    ok = near >= 0
    risk = np.where(ok, risk[np.where(ok, near, 0)], 0.0).sum(axis=1) / np.maximum(ok.sum(axis=1), 1)
    out_s = np.sqrt(np.maximum(risk, out_s ** 2))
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
