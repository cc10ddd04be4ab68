"""Gutter fill: extend chart values into the padding so bilinear and mip lookups never see black."""

from __future__ import annotations

import numpy as np

from .exchange.images import fill_holes
from .maps import Maps, unit


def dilate(maps: Maps, padding: int) -> Maps:
    """Fill texels within `padding` texels (chessboard distance) of a chart; farther ones get
    F = 0, B = 0, stderr = 0. Covered texels are unchanged; filled B is renormalized."""
    if padding <= 0 or maps.coverage.all() or not maps.coverage.any():
        return maps
    from scipy.ndimage import distance_transform_cdt

    stack = np.concatenate([maps.F[..., None], maps.B, maps.stderr[..., None]], axis=-1)
    filled = fill_holes(stack, maps.coverage)
    near = distance_transform_cdt(~maps.coverage, metric="chessboard") <= padding
    filled[~near] = 0.0
    B = np.where(maps.coverage[..., None], maps.B, unit(filled[..., 1:4])).astype(np.float32)
    return Maps(filled[..., 0], B, filled[..., 4], maps.coverage)
