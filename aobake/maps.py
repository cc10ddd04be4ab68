"""Maps: the baked F, B and standard error as images, and the point-to-texel reduction.  [pure]"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Maps:
    """Baked maps, image layout (row 0 = top of the image = v near 1).

    F : (R, R) float32
        Unoccluded fraction in [0, 1] (1 = fully open).
    B : (R, R, 3) float32
        Unit bent normal, object space (the shading normal where F = 0).
    stderr : (R, R) float32
        Standard error of F.
    coverage : (R, R) bool
        Texels that hold a surface point; the rest is gutter.
    """

    F: np.ndarray
    B: np.ndarray
    stderr: np.ndarray
    coverage: np.ndarray

    @property
    def resolution(self) -> int:
        return self.F.shape[0]


@dataclass(frozen=True)
class PointSums:
    """Per surface point Monte Carlo sums, exact counts and float64 direction sums.

    clear : (n,) int64      unoccluded samples (or unoccluded weight for weighted estimators)
    total : (n,) int64      samples (or total weight)
    direction : (n, 3) float64  sum of unoccluded directions (weighted)
    normal : (n, 3) float64 shading normal, B where nothing is unoccluded
    """

    clear: np.ndarray
    total: np.ndarray
    direction: np.ndarray
    normal: np.ndarray


def reduce_to_maps(texel: np.ndarray, sums: PointSums, resolution: int) -> Maps:
    """Average point sums into output texels (supersampled points pool their samples).

    texel : (n,) int64 flat output texel index of each point.
    """
    size = resolution * resolution
    clear = np.bincount(texel, weights=sums.clear, minlength=size)
    total = np.bincount(texel, weights=sums.total, minlength=size)
    covered = total > 0
    F = np.divide(clear, total, out=np.zeros(size), where=covered)
    del clear
    stderr = np.sqrt(np.divide(F * (1.0 - F), total - 1, out=np.zeros(size), where=total > 1))
    del total
    # per channel into float32 (sums in float64 inside bincount): a 4096² bake stays lean
    B = np.empty((size, 3), dtype=np.float32)
    for d in range(3):
        B[:, d] = np.bincount(texel, weights=sums.direction[:, d], minlength=size)
    blocked = covered & ~(np.abs(B).sum(axis=1) > 0)
    if blocked.any():  # nothing unoccluded: B is the (mean) shading normal
        sel = blocked[texel]
        for d in range(3):
            B[blocked, d] = np.bincount(texel[sel], weights=sums.normal[sel, d], minlength=size)[blocked]
    B = unit(B)
    shape = (resolution, resolution)
    return Maps(F.reshape(shape).astype(np.float32), B.reshape(shape + (3,)),
                stderr.reshape(shape).astype(np.float32), covered.reshape(shape))


def unit(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero), in v's precision."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0).astype(v.dtype)
