"""Marching cubes (scikit-image) over a lattice of density samples, in blocks with shared
vertices: each block is polygonised on its own (a large terrain streams block by block, or
runs as Dask tasks) and the blocks weld without seams.  [numpy, scikit-image]

**Vertex keys.** Every marching-cubes vertex lies on a lattice edge (or, where a sample is
exactly zero, on a lattice point). Its key is that edge's global identity,

    key = 4 * linear_index(i, j, k) + axis     (axis 0, 1, 2: the edge from (i, j, k) along x, y, z;
                                                 axis 3: the lattice point (i, j, k) itself)

so the two (or four) blocks that share a border face produce the same key for the same vertex,
and welding is `np.unique` on keys. Positions are then recomputed in float64 from the two
samples of the edge (t = d0 / (d0 - d1)), not taken from scikit-image's float32 block-local
coordinates, so a vertex's position, normal and density AO do not depend on which block
computed them.

**Orientation.** Faces wind counter-clockwise seen from the air (geometric normals point
towards air, down the density gradient); normals are -grad d / |grad d| from central
differences of the samples, interpolated along the vertex's edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import trilinear

SNAP = 1e-3  # vertices closer than this (in cells) to a lattice point are that point
MIN_BLOCK, MAX_BLOCK = 2, 256  # cells per block side (float32 block coordinates stay exact to SNAP)


@dataclass(frozen=True)
class Lattice:
    """Sample points origin + (i, j, k) * spacing, i in 0..cells[0] (cells + 1 points per axis).

    origin : (3,) float64; spacing : (3,) float64 > 0; cells : (3,) int64 >= 1
    """

    origin: np.ndarray
    spacing: np.ndarray
    cells: np.ndarray

    @classmethod
    def make(cls, origin, spacing, cells) -> Lattice:
        return cls(np.asarray(origin, dtype=np.float64).reshape(3), np.asarray(spacing, dtype=np.float64).reshape(3),
                   np.asarray(cells, dtype=np.int64).reshape(3))

    @classmethod
    def of_grid(cls, grid) -> Lattice:
        """A density volume's own lattice (grid.Grid): its samples are the lattice points."""
        return cls.make(grid.lo, grid.spacing, np.asarray(grid.values.shape) - 1)

    @classmethod
    def covering(cls, bounds, resolution: int) -> Lattice:
        """Cubic cells, `resolution` along the box's longest side, covering the box (its far
        corner rounded up to whole cells)."""
        bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        extent = bounds[1] - bounds[0]
        h = float(extent.max()) / resolution
        cells = np.maximum(1, np.ceil(extent / h - 1e-9)).astype(np.int64)
        return cls.make(bounds[0], np.full(3, h), cells)

    @property
    def shape(self) -> tuple:
        """Sample counts per axis."""
        return tuple(int(c) + 1 for c in self.cells)

    @property
    def cell(self) -> float:
        """The smallest spacing: the unit of the density AO's lengths."""
        return float(self.spacing.min())

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.origin, self.origin + self.cells * self.spacing])

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.cells * self.spacing))

    def points(self, index_lo, shape) -> np.ndarray:
        """(*shape, 3) positions of the samples index_lo + (0..shape-1) per axis."""
        axes = [self.origin[a] + (int(index_lo[a]) + np.arange(int(shape[a]))) * self.spacing[a] for a in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def key(self, index: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """(n,) int64 keys of lattice edges (axis 0-2) or points (axis 3) at (n, 3) indices."""
        sy, sz = self.shape[1], self.shape[2]
        linear = (index[:, 0] * sy + index[:, 1]) * sz + index[:, 2]
        return linear * 4 + axis

    def to_dict(self) -> dict:
        return {"origin": self.origin.tolist(), "spacing": self.spacing.tolist(), "cells": self.cells.tolist()}


def lattice_of(density, bounds=None, resolution: int = 96) -> Lattice:
    """The lattice a density is polygonised on: a sampled volume's own (bounds and resolution
    do not apply), else cubic cells over `bounds` (default: the density's)."""
    own = getattr(density, "lattice", None)
    if callable(own):
        return own()
    return Lattice.covering(density.default_bounds if bounds is None else bounds, resolution)


@dataclass(frozen=True)
class BlockVolume:
    """A block's samples with an apron: values[a] is the sample at lattice index index_lo + a,
    distance[a] the density's distance estimate there (what the density AO reads)."""

    values: np.ndarray  # (nx, ny, nz) float64
    distance: np.ndarray  # (nx, ny, nz) float64, world units, positive in rock
    index_lo: np.ndarray  # (3,) int64, may be negative (aprons reach past the lattice)

    def read(self, lattice: Lattice, points: np.ndarray) -> np.ndarray:
        """(n,) trilinear distance estimates at world points inside the volume (clamped)."""
        x = (np.asarray(points, dtype=np.float64) - lattice.origin) / lattice.spacing - self.index_lo
        return trilinear(self.distance, x)


@dataclass(frozen=True)
class BlockMesh:
    """The surface within one block, keyed for welding.

    keys : (v,) int64 lattice keys; positions : (v, 3) float64; normals : (v, 3) unit, towards air
    faces : (f, 3) int64 indices into this block's vertices
    """

    keys: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    faces: np.ndarray


def block_grid(lattice: Lattice, block: int) -> tuple[int, int, int]:
    """Blocks per axis for `block` cells per block side."""
    nx, ny, nz = (int(-(-int(c) // block)) for c in lattice.cells)
    return nx, ny, nz


def block_indices(lattice: Lattice, block: int) -> list[tuple[int, int, int]]:
    nb = block_grid(lattice, block)
    return [(i, j, k) for i in range(nb[0]) for j in range(nb[1]) for k in range(nb[2])]


def sample_block(density, lattice: Lattice, block_index, block: int, apron: int) -> BlockVolume:
    """The block's lattice samples plus `apron` samples on every side (from the density, also
    past the lattice's ends)."""
    lo = np.asarray(block_index, dtype=np.int64) * block
    hi = np.minimum(lo + block, lattice.cells)  # last sample index, inclusive
    index_lo = lo - apron
    shape = tuple(int(v) for v in (hi - lo + 1 + 2 * apron))
    own = getattr(density, "lattice", None)
    if callable(own) and _same_lattice(own(), lattice):  # a volume on its own lattice: its samples, exactly
        values = density.lattice_values(index_lo, shape)
        distance = density.lattice_values(index_lo, shape, distance=True)
    else:
        values = density(lattice.points(index_lo, shape).reshape(-1, 3)).reshape(shape)
        distance = values / density.gradient_scale
    return BlockVolume(np.ascontiguousarray(values, dtype=np.float64), np.ascontiguousarray(distance, np.float64),
                       index_lo)


def _same_lattice(a: Lattice, b: Lattice) -> bool:
    return bool(np.array_equal(a.origin, b.origin) and np.array_equal(a.spacing, b.spacing)
                and np.array_equal(a.cells, b.cells))


def polygonise_block(volume: BlockVolume, lattice: Lattice, block_index, block: int, apron: int) -> BlockMesh:
    """Marching cubes of one block's cells (its samples without the apron)."""
    from skimage import measure

    lo = np.asarray(block_index, dtype=np.int64) * block
    hi = np.minimum(lo + block, lattice.cells)
    inner = volume.values[tuple(slice(apron, apron + int(n) + 1) for n in (hi - lo))]
    if not (inner.min() <= 0.0 <= inner.max()) or inner.min() == inner.max() or not np.isfinite(inner).all():
        return _empty()
    try:  # 'ascent': faces wind counter-clockwise seen from the low (air) side
        verts, faces, _, _ = measure.marching_cubes(inner, 0.0, gradient_direction="ascent",
                                                    allow_degenerate=True)
    except (ValueError, RuntimeError):  # no crossing after all
        return _empty()
    if len(faces) == 0:
        return _empty()
    local = verts.astype(np.float64)
    nearest = np.round(local)
    off = np.abs(local - nearest)
    axis = np.argmax(off, axis=1)
    on_point = off.max(axis=1) < SNAP
    index = nearest.astype(np.int64)
    rows = np.arange(len(local))
    index[rows, axis] = np.floor(local[rows, axis]).astype(np.int64)
    index[on_point] = nearest[on_point].astype(np.int64)
    axis = np.where(on_point, 3, axis)
    index = np.minimum(index, (hi - lo)[None, :])  # a floor at the far face stays inside
    # weld within the block on keys (scikit-image may repeat a vertex), then positions in float64
    global_index = index + lo
    keys = lattice.key(global_index, axis)
    keys, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    index, axis = index[first], axis[first]
    positions, normals = _vertex_geometry(volume.values, index + apron, axis, lattice, global_index[first])
    faces = _drop_degenerate(faces, positions, lattice.cell)
    bad = ~np.isfinite(normals).all(axis=1)
    if bad.any():  # a flat density at the vertex: the block's own face normals
        normals[bad] = _face_normals_at(positions, faces, len(positions))[bad]
    return BlockMesh(keys, positions, normals, faces)


def _empty() -> BlockMesh:
    return BlockMesh(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.int64))


def _vertex_geometry(values, index, axis, lattice: Lattice, global_index):
    """Positions (float64 world) and outward unit normals of vertices on edges / points.

    index : (v, 3) indices into `values` (the padded block) of each edge's first sample.
    """
    step = np.zeros((len(index), 3), dtype=np.int64)
    on_edge = axis < 3
    step[np.flatnonzero(on_edge), axis[on_edge]] = 1
    d0 = values[index[:, 0], index[:, 1], index[:, 2]]
    j = index + step
    d1 = values[j[:, 0], j[:, 1], j[:, 2]]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d0 != d1, d0 / (d0 - d1), 0.5)
    t = np.where(on_edge, np.clip(t, 0.0, 1.0), 0.0)
    positions = lattice.origin + (global_index + t[:, None] * step) * lattice.spacing
    g0 = _lattice_gradient(values, index, lattice.spacing)
    g1 = _lattice_gradient(values, j, lattice.spacing)
    g = g0 + t[:, None] * (g1 - g0)
    length = np.linalg.norm(g, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        normals = np.where(length > 0, -g / length, np.nan)
    return positions, normals


def _lattice_gradient(values, index, spacing):
    """(v, 3) central-difference gradients of the samples at integer indices (one-sided at the
    array's border)."""
    n = np.asarray(values.shape)
    out = np.empty((len(index), 3))
    for a in range(3):
        e = np.zeros(3, dtype=np.int64)
        e[a] = 1
        up = np.minimum(index + e, n - 1)
        down = np.maximum(index - e, 0)
        span = (up[:, a] - down[:, a]) * spacing[a]
        out[:, a] = (values[up[:, 0], up[:, 1], up[:, 2]] - values[down[:, 0], down[:, 1], down[:, 2]]) / span
    return out


def _drop_degenerate(faces, positions, cell: float) -> np.ndarray:
    """Faces with a repeated vertex or (numerically) no area dropped: marching cubes emits
    some where samples are zero or the surface grazes a lattice point."""
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[keep]
    tri = positions[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return faces[area2 > 1e-12 * cell * cell]


def _face_normals_at(positions, faces, n: int) -> np.ndarray:
    tri = positions[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    acc = np.zeros((n, 3))
    for k in range(3):
        np.add.at(acc, faces[:, k], cross)
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.where(length > 0, acc / np.maximum(length, 1e-300), np.array([0.0, 1.0, 0.0]))


@dataclass(frozen=True)
class Welded:
    """The blocks welded into one mesh; `first` maps each vertex to its row in the
    concatenated block arrays (to carry per-vertex values such as the density AO along)."""

    keys: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    first: np.ndarray


def weld(blocks: list[BlockMesh], cell: float) -> Welded:
    """One mesh from block meshes: vertices with equal keys become one, degenerate faces and
    vertices no face uses are dropped. Vertex order: ascending key (independent of block
    order and count)."""
    blocks = [b for b in blocks if len(b.faces)]
    if not blocks:
        z = np.zeros(0, np.int64)
        return Welded(z, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.int64), z)
    keys = np.concatenate([b.keys for b in blocks])
    offsets = np.cumsum([0] + [len(b.keys) for b in blocks[:-1]])
    faces = np.concatenate([b.faces + o for b, o in zip(blocks, offsets)])
    unique, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    positions = np.concatenate([b.positions for b in blocks])[first]
    normals = np.concatenate([b.normals for b in blocks])[first]
    faces = _drop_degenerate(inverse.reshape(-1)[faces], positions, cell)
    used = np.zeros(len(unique), dtype=bool)
    used[faces.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    return Welded(unique[used], positions[used], normals[used], remap[faces], first[used])
