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
    direction = np.stack([np.bincount(texel, weights=sums.direction[:, d], minlength=size) for d in range(3)], axis=-1)
    normal = np.stack([np.bincount(texel, weights=sums.normal[:, d], minlength=size) for d in range(3)], axis=-1)
    covered = total > 0
    F = np.divide(clear, total, out=np.zeros(size), where=covered)
    stderr = np.sqrt(np.divide(F * (1.0 - F), total - 1, out=np.zeros(size), where=total > 1))
    B = np.where(np.linalg.norm(direction, axis=1, keepdims=True) > 0, direction, normal)
    B = unit(B)
    shape = (resolution, resolution)
    return Maps(F.reshape(shape).astype(np.float32), B.reshape(shape + (3,)).astype(np.float32),
                stderr.reshape(shape).astype(np.float32), covered.reshape(shape))


def unit(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)
