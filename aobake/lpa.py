"""Local polynomial fits: equivalent kernels, nested LDL^T solves, ICI.  [pure numeric core]

The pieces of aobake.denoise that know nothing of surfaces: a weighted least-squares fit of F
over a texel's neighbours is a linear smoother, intercept = sum_k l_k F_k, and its weights l
(the equivalent kernel) follow from the design alone; the intersection-of-confidence-intervals
rule (Goldenshluger and Nemirovski 1997) picks one of several such fits per texel.
"""

from __future__ import annotations

import numpy as np

RIDGE = 1e-3  # on the non-constant terms: one-sided neighbourhoods (chart ends) stay solvable
# degree in the kernel radius of each regressor: 1, u, v, the normal's two tilts, height, u^2, uv, v^2
DEGREE = np.array([0, 1, 1, 0, 0, 1, 2, 2, 2])


def equivalent_kernels(phi: np.ndarray, w: np.ndarray, radius: float, unit: float, sizes) -> list[np.ndarray]:
    """(m, k) weights l with intercept = sum_k l F_k of the weighted least-squares fits on the
    first `size` regressors of phi (m, k, p), for each of `sizes`, from one normal matrix (a
    fit's matrix is the leading block of the widest one's).

    The ridge on each regressor follows its size at this radius (the regressors are in units of
    the radius `unit`), so it is the same relative regularisation at every radius."""
    p = max(sizes)
    phi = phi[..., :p]
    wp = phi * w[..., None]
    A = np.matmul(np.swapaxes(wp, 1, 2), phi).astype(np.float64)  # (m, p, p)
    idx = np.arange(1, p)
    size = (radius / unit) ** (2.0 * DEGREE[1:p])
    A[:, idx, idx] += RIDGE * w.sum(axis=1, dtype=np.float64)[:, None] * size + 1e-12
    A[:, 0, 0] += 1e-12
    lower, d = ldl(A)
    return [np.matmul(wp[..., :q], intercept_row(lower, d, q).astype(np.float32)[..., None])[..., 0]
            for q in sizes]


def ldl(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = L diag(d) L^T of symmetric positive definite matrices A (m, p, p), vectorised over m
    (LAPACK's per-matrix calls cost more than the arithmetic at p <= 9). Returns the unit lower
    triangular L (m, p, p) and d (m, p). A leading block A[:q, :q] is L[:q, :q] diag(d[:q])
    L[:q, :q]^T, so one factorisation serves every nested fit."""
    m, p, _ = A.shape
    L = np.zeros_like(A)
    d = np.empty((m, p))
    for j in range(p):
        Lj = L[:, j, :j]
        d[:, j] = A[:, j, j] - np.einsum("mk,mk,mk->m", Lj, Lj, d[:, :j])
        if j + 1 < p:
            L[:, j + 1:, j] = (A[:, j + 1:, j] - np.einsum("mik,mk,mk->mi", L[:, j + 1:, :j], Lj, d[:, :j])) \
                / d[:, j, None]
        L[:, j, j] = 1.0
    return L, d


def intercept_row(L: np.ndarray, d: np.ndarray, q: int) -> np.ndarray:
    """(m, q) z = A[:q, :q]^-1 e0 from the factors of A (ldl): the intercept of the fit on the
    first q regressors is z . (Phi^T W F)."""
    m = len(d)
    y = np.zeros((m, q))  # L y = e0 (forward; L is unit lower triangular)
    y[:, 0] = 1.0
    for i in range(1, q):
        y[:, i] = -np.einsum("mk,mk->m", L[:, i, :i], y[:, :i])
    y /= d[:, :q]
    z = np.empty((m, q))  # L^T z = y (backward)
    for i in range(q - 1, -1, -1):
        z[:, i] = y[:, i] - np.einsum("mk,mk->m", L[:, i + 1:q, i], z[:, i + 1:q])
    return z


def ici(e: np.ndarray, width: np.ndarray, gamma) -> np.ndarray:
    """(n,) index of the widest radius whose confidence interval e +- gamma * width (n, S) still
    meets all narrower ones' (intersection of confidence intervals); -1 where even the first
    is unusable (not finite). gamma : scalar or (n,)."""
    g = np.asarray(gamma, dtype=np.float64).reshape(-1)
    e = np.asarray(e, dtype=np.float64)
    lo, hi = np.full(len(e), -np.inf), np.full(len(e), np.inf)
    alive = np.ones(len(e), dtype=bool)
    pick = np.full(len(e), -1)
    for s in range(e.shape[1]):  # S is small: a loop over columns beats ufunc.accumulate along rows
        lo = np.maximum(lo, e[:, s] - g * width[:, s])
        hi = np.minimum(hi, e[:, s] + g * width[:, s])
        alive &= (lo <= hi) & np.isfinite(e[:, s])
        pick += alive
    return pick
