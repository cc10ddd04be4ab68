"""A density given as samples (a .npy volume): trilinear inside its box, its border values
extended beyond it, and the signed distance the density AO reads, redistanced from the samples
when they are not one already.  [pure numpy]

`Grid` has the interface of the analytic densities (terrain.density): ``__call__``,
``distance``, ``gradient_scale``, ``default_bounds``, ``describe()``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .limits import unit_magnitude

# a volume whose density / gradient_scale stays this close (median, in cells) to its redistanced
# signed distance within this many cells of the surface is a signed distance already
DISTANCE_LIKE_TOLERANCE, DISTANCE_LIKE_BAND = 0.2, 8.0

@dataclass(frozen=True, eq=False)
class Grid:
    """A density given as samples: values[i, j, k] is the density at
    lo + (i, j, k) * (hi - lo) / (shape - 1), so the bounds are the first and last samples.

    Trilinear in between; beyond the box each coordinate is clamped to it (the border values
    extend outwards), so the volume reads as the function it samples would where that function
    is constant across the border (flat ground, open sky).

    The density AO reads a signed distance: the values divided by their gradient scale when
    they already are one (within 0.2 cells of their redistanced version, median over the 8 cells
    next to the surface), else `signed_distance(values)` (a rock mask, a quadratic, noise).
    An extruded border is no distance
    field (the air above the box's top stays as near the surface as the top row), so the
    density AO makes a hard decision there (`outside`).
    """

    values: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    sdf: np.ndarray  # what the density AO reads: values / gradient_scale or signed_distance(values)
    gradient_scale: float = 1.0
    source: str = "<array>"

    @classmethod
    def from_array(cls, values: np.ndarray, bounds, source: str = "<array>") -> Grid:
        values = np.ascontiguousarray(values, dtype=np.float64)
        bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        if values.ndim != 3 or min(values.shape) < 2:
            raise ValueError(f"a density volume must be 3-D with at least 2 samples per axis, got shape "
                             f"{values.shape}")
        values = unit_magnitude(values)
        spacing = (bounds[1] - bounds[0]) / (np.asarray(values.shape) - 1)
        scale = grid_gradient_scale(values, bounds)
        sdf = signed_distance(values, spacing)
        h = spacing.min()
        near = np.abs(sdf) <= DISTANCE_LIKE_BAND * h
        if near.any() and np.median(np.abs(values[near] / scale - sdf[near])) <= DISTANCE_LIKE_TOLERANCE * h:
            sdf = values / scale  # already a signed distance (up to scale): read as given, it is exact
        return cls(values, bounds[0].copy(), bounds[1].copy(), sdf, scale, source)

    def __post_init__(self):
        if not np.all(self.hi > self.lo):
            raise ValueError(f"bounds must have x1 > x0, y1 > y0, z1 > z0, got {self.lo.tolist()}, {self.hi.tolist()}")

    @property
    def spacing(self) -> np.ndarray:
        return (self.hi - self.lo) / (np.asarray(self.values.shape) - 1)

    @property
    def default_bounds(self) -> np.ndarray:
        return np.stack([self.lo, self.hi])

    def __call__(self, p: np.ndarray, detail: float = 0.0) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        shape = p.shape[:-1]
        x = (p.reshape(-1, 3) - self.lo) / self.spacing
        return trilinear(self.values, x).reshape(shape)

    def distance(self, p: np.ndarray, detail: float = 0.0) -> np.ndarray:
        """Trilinear in the redistanced volume (border values extended, like the density)."""
        p = np.asarray(p, dtype=np.float64)
        x = (p.reshape(-1, 3) - self.lo) / self.spacing
        return trilinear(self.sdf, x).reshape(p.shape[:-1])

    def outside(self, p: np.ndarray) -> np.ndarray:
        """(n,) bool: points beyond the box, where the density is the border's, extruded."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        return np.asarray(((p < self.lo) | (p > self.hi)).any(axis=1))

    def lattice_values(self, index_lo: np.ndarray, shape, distance: bool = False) -> np.ndarray:
        """Samples at lattice indices index_lo + (0..shape-1) per axis, clamped to the grid: the
        volume's own values (or its signed distance), bit for bit, with the border extended."""
        idx = [np.clip(np.arange(int(index_lo[a]), int(index_lo[a]) + int(shape[a])), 0, self.values.shape[a] - 1)
               for a in range(3)]
        return (self.sdf if distance else self.values)[np.ix_(*idx)]

    def describe(self) -> dict:
        return {"kind": "volume", "source": self.source, "shape": list(self.values.shape),
                "bounds": [self.lo.tolist(), self.hi.tolist()], "gradient_scale": self.gradient_scale}


def trilinear(values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(n,) trilinear interpolation of a (nx, ny, nz) array at (n, 3) continuous index
    coordinates, clamped to the array (border values extend outwards)."""
    n = np.asarray(values.shape)
    x = np.clip(x, 0.0, n - 1)
    i = np.minimum(np.floor(x).astype(np.int64), n - 2)
    i = np.maximum(i, 0)
    f = x - i
    sy, sz = values.shape[1] * values.shape[2], values.shape[2]
    flat = values.reshape(-1)
    base = i[:, 0] * sy + i[:, 1] * sz + i[:, 2]
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    c00 = flat[base] * (1 - fx) + flat[base + sy] * fx
    c01 = flat[base + 1] * (1 - fx) + flat[base + sy + 1] * fx
    c10 = flat[base + sz] * (1 - fx) + flat[base + sy + sz] * fx
    c11 = flat[base + sy + sz + 1] * fx + flat[base + sz + 1] * (1 - fx)
    c0 = c00 * (1 - fy) + c10 * fy
    c1 = c01 * (1 - fy) + c11 * fy
    return c0 * (1 - fz) + c1 * fz


def signed_distance(values: np.ndarray, spacing) -> np.ndarray:
    """(nx, ny, nz) float64 estimated signed distance (world units, positive in rock) to the
    surface of a sampled density, whatever its scale or shape.

    Samples next to a sign change (an interface sample) take the distance to the plane through
    the crossings on their lattice edges: with the nearest crossing at t_a * h_a along each axis
    a that has one (t = d0 / (d0 - d1), the crossing marching cubes puts a vertex on),
    1 / sqrt(sum_a (t_a h_a)^-2). Every other sample takes its distance to the surface point
    of the nearest interface sample on its side (found by scipy.ndimage's Euclidean distance
    transform; that point lies the interface sample's distance along its outward normal,
    -grad d / |grad d| by central differences). Exact for planes.
    """
    from scipy import ndimage

    spacing = np.asarray(spacing, dtype=np.float64)
    rock = values > 0
    inv2 = np.zeros(values.shape)
    for a in range(3):
        best = np.full(values.shape, np.inf)
        for shift in (1, -1):
            other = np.roll(values, -shift, axis=a)
            valid = np.ones(values.shape, dtype=bool)
            edge = [slice(None)] * 3
            edge[a] = slice(-1, None) if shift == 1 else slice(0, 1)
            valid[tuple(edge)] = False  # np.roll wraps: the far border has no neighbour
            cross = valid & (rock != (other > 0))
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(cross, values / (values - other), np.inf)
            best = np.minimum(best, np.where(cross, np.clip(t, 0.0, 1.0) * spacing[a], np.inf))
        with np.errstate(divide="ignore"):
            inv2 += np.where(np.isfinite(best), 1.0 / np.maximum(best, 1e-300) ** 2, 0.0)
    interface = inv2 > 0
    sign = np.where(rock, 1.0, -1.0)
    if not interface.any():  # no surface: as far as the volume is wide
        return sign * float(np.linalg.norm((np.asarray(values.shape) - 1) * spacing))
    grad = np.stack(np.gradient(values, *spacing), axis=-1)
    length = np.linalg.norm(grad, axis=-1)
    near = 1.0 / np.sqrt(np.where(interface, inv2, 1.0))
    with np.errstate(divide="ignore", invalid="ignore"):  # a smooth density's own linear estimate
        linear = np.where(length > 0, np.abs(values) / length, np.inf)
    near = np.where(interface, np.minimum(near, linear), 0.0)
    # each interface sample's surface point: `near` along the outward normal (towards air)
    outward = -grad / np.where(length > 0, length, 1.0)[..., None]
    position = np.indices(values.shape).transpose(1, 2, 3, 0) * spacing
    surface = (position + (sign * near)[..., None] * outward).reshape(-1, 3)
    # every other sample: the nearest of the surface points of its nearest interface sample
    # (distance transform) and of those its 26 neighbours found
    seed = ndimage.distance_transform_edt(~interface, sampling=spacing, return_distances=False,
                                          return_indices=True)
    seed = np.ravel_multi_index(tuple(seed), values.shape)
    flat_pos = position.reshape(-1, 3)
    best = np.linalg.norm(flat_pos - surface[seed.reshape(-1)], axis=1).reshape(values.shape)
    chosen = seed
    for offset in [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)]:
        candidate = np.roll(chosen, offset, axis=(0, 1, 2))
        d = np.linalg.norm(flat_pos - surface[candidate.reshape(-1)], axis=1).reshape(values.shape)
        better = d < best
        best = np.where(better, d, best)
        seed = np.where(better, candidate, seed)
    out = np.where(interface, near, best)
    return sign * out


def grid_gradient_scale(values: np.ndarray, bounds) -> float:
    """Median |grad d| (central differences, world units) over the lattice points next to a sign
    change: the density's scale at its surface. 1.0 when the grid has no surface."""
    bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    spacing = (bounds[1] - bounds[0]) / (np.asarray(values.shape) - 1)
    rock = values > 0
    near = np.zeros_like(rock)
    for a in range(3):
        change = np.diff(rock, axis=a)
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(0, -1), slice(1, None)
        near[tuple(lo)] |= change
        near[tuple(hi)] |= change
    if not near.any():
        return 1.0
    grads = np.gradient(values, *spacing)
    magnitude = np.sqrt(sum(g[near] ** 2 for g in grads))
    magnitude = magnitude[np.isfinite(magnitude) & (magnitude > 0)]
    return float(np.median(magnitude)) if magnitude.size else 1.0
