"""A UV layout of a mesh (Atlas) and UV-space measures of it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Atlas:
    """A UV layout of a Mesh.

    vmapping : (W,) int64
        Mesh vertex each atlas vertex was copied from (atlas vertices split at UV seams):
        any per-vertex attribute `a` of the mesh becomes `a[vmapping]`.
    faces : (F, 3) int64
        Mesh faces, same order, indexing atlas vertices.
    uv : (W, 2) float64
        Texture coordinates, OBJ convention (v = 0 is the image's bottom row): in [0, 1] for
        xatlas; a file's own may leave it (aobake.raster wraps them as REPEAT reads them).
    source : str
        'mesh' (the file's UVs) or 'xatlas'.
    resolution : int or None
        The resolution the atlas is packed for when it is not the bake's -r (--texel-density with
        an asset D chose a smaller one: the bake's maps are written at it); None: -r.
    """

    vmapping: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    source: str
    stats: dict = field(default_factory=dict, compare=False)  # packer's own figures (xatlas)
    resolution: int | None = field(default=None, compare=False)

    def utilization(self) -> float:
        """Fraction of the unit square covered by charts (UV area, overlaps counted twice)."""
        return float(uv_double_areas(self.uv, self.faces).sum() / 2)


def uv_double_areas(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) twice the unsigned UV-space area of each face."""
    t = uv[faces]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
