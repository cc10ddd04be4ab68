"""UV-space rasterization: which texels a chart touches, and the surface point of each.

Pixel space: column x = u * R, row y = (1 - v) * R, so row 0 is the image's top and v = 0 its
bottom (OBJ convention). Texel (row r, column c) covers [c, c+1] x [r, r+1]; its centre is
(c + 0.5, r + 0.5). R = resolution * supersample is the fine grid of sub-texel points.

Coverage is conservative: a texel whose square touches a triangle (separating-axis test against
the triangle's edges) is covered. Its surface point is the triangle point nearest the texel
centre (the centre itself when inside), and a texel touched by several triangles takes the
nearest one, so texels on chart borders sit on the surface rather than off it.
"""

from __future__ import annotations

import os

import numpy as np

from .atlas import Atlas
from .errors import InputError
from .mesh import Mesh
from .progress import NULL_PROGRESS
from .surface import Texels, surface_points

CHUNK_CANDIDATES = 1_000_000  # bounds memory (candidate texel-triangle pairs per chunk); feeds threads


def rasterize(mesh: Mesh, atlas: Atlas, resolution: int, supersample: int = 1, progress=NULL_PROGRESS) -> Texels:
    """Conservatively rasterize every atlas triangle into texels with surface attributes.

    Chunks of triangles are rasterized on all cores; their per-pixel winners are merged in
    chunk order, so the result does not depend on the thread count.
    """
    from concurrent.futures import ThreadPoolExecutor

    fine = resolution * supersample
    xy = _pixel_coords(atlas.uv, fine)
    best_dist = np.full(fine * fine, np.inf)
    best_face = np.full(fine * fine, -1, dtype=np.int64)
    best_bary = np.zeros((fine * fine, 2))
    progress.start("raster", len(atlas.faces), "triangles")
    pool = ThreadPoolExecutor(max_workers=os.cpu_count() or 1)
    try:
        for faces_idx, pix, dist, bary in pool.map(lambda job: _chunk_winners(*job, progress=progress),
                                                   _chunk_jobs(xy, atlas.faces, fine, conservative=True)):
            better = dist < best_dist[pix]  # earlier faces win ties: order-independent of chunking
            pix = pix[better]
            best_dist[pix] = dist[better]
            best_face[pix] = faces_idx[better]
            best_bary[pix] = bary[better, :2]
    finally:  # on Ctrl-C or SIGTERM, drop the queued chunks instead of rasterizing them all first
        pool.shutdown(wait=True, cancel_futures=True)
    pixel = np.flatnonzero(best_face >= 0)
    face = best_face[pixel]
    b12 = best_bary[pixel]
    bary = np.column_stack([b12, 1.0 - b12.sum(1)])
    points = surface_points(mesh, pixel, face, bary, resolution, supersample)
    progress.finish()
    return points


def require_coverage(mesh: Mesh, atlas: Atlas, texels: Texels) -> Texels:
    """The texels, or InputError when they are none: a bake that covers no texel has nothing in
    its maps, and ending with exit 0 and an empty atlas would hide that."""
    if len(texels) == 0:
        raise InputError(f"{', '.join(mesh.sources)}: the {atlas.source} atlas covers no texel at "
                         f"{texels.resolution}² ({len(atlas.faces)} faces, UV area {atlas.utilization():.3g})")
    return texels


def _chunk_winners(*job, progress=NULL_PROGRESS):
    """Candidates of one chunk of triangles, reduced to the nearest (then lowest face) per pixel."""
    faces_idx, pix, dist, bary = _candidates(*job)
    progress.advance(len(job[4]))  # job[4]: the chunk's face indices
    order = np.lexsort((faces_idx, dist, pix))
    pix, dist, faces_idx, bary = pix[order], dist[order], faces_idx[order], bary[order]
    first = np.ones(len(pix), dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    return faces_idx[first], pix[first], dist[first], bary[first]


def center_coverage_count(uv: np.ndarray, faces: np.ndarray, resolution: int) -> np.ndarray:
    """(resolution, resolution) int: how many triangles hold each texel centre strictly inside."""
    xy = _pixel_coords(uv, resolution)
    count = np.zeros(resolution * resolution, dtype=np.int64)
    for _, pix, _, _ in _candidate_chunks(xy, faces, resolution, conservative=False):
        count += np.bincount(pix, minlength=resolution * resolution)
    return count.reshape(resolution, resolution)


def _pixel_coords(uv: np.ndarray, fine: int) -> np.ndarray:
    return np.column_stack([uv[:, 0] * fine, (1.0 - uv[:, 1]) * fine])


def _candidate_chunks(xy: np.ndarray, faces: np.ndarray, fine: int, conservative: bool):
    """Yield (face, pixel, distance, bary) for texels each triangle touches (or whose centre it holds).

    distance is 0 for centres inside the triangle, else the distance from the centre to the
    triangle in texels; bary (m, 3) are the barycentrics of the nearest triangle point.
    """
    for job in _chunk_jobs(xy, faces, fine, conservative):
        yield _candidates(*job)


def _chunk_jobs(xy: np.ndarray, faces: np.ndarray, fine: int, conservative: bool):
    """Argument tuples for _candidates, one per chunk of about CHUNK_CANDIDATES candidates."""
    tri = xy[faces]  # (F, 3, 2)
    lo = np.floor(tri.min(axis=1)).astype(np.int64)
    hi = np.ceil(tri.max(axis=1)).astype(np.int64) - 1
    lo = np.clip(lo, 0, fine - 1)
    hi = np.clip(hi, 0, fine - 1)
    ext = hi - lo + 1  # (F, 2): columns, rows in the bounding box
    counts = ext[:, 0] * ext[:, 1]
    cuts = np.searchsorted(np.cumsum(counts), np.arange(1, counts.sum() // CHUNK_CANDIDATES + 1) * CHUNK_CANDIDATES)
    bounds = np.unique(np.concatenate([[0], np.minimum(cuts + 1, len(faces)), [len(faces)]]))
    return [(tri, lo, ext, counts, np.arange(start, stop), fine, conservative)
            for start, stop in zip(bounds[:-1], bounds[1:])]


def _candidates(tri, lo, ext, counts, f, fine, conservative):
    reps = counts[f]
    fidx = np.repeat(f, reps)
    local = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
    col = lo[fidx, 0] + local % ext[fidx, 0]
    row = lo[fidx, 1] + local // ext[fidx, 0]
    p = np.column_stack([col + 0.5, row + 0.5])
    t = tri[fidx]  # (m, 3, 2)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    area2 = _cross2(b - a, c - a)
    sign = np.sign(area2)
    # edge i is opposite vertex i: e_i > 0 inside for counter-clockwise triangles
    edges = [(b, c), (c, a), (a, b)]
    e = np.stack([sign * _cross2(q - o, p - o) for o, q in edges], axis=1)  # (m, 3)
    inside = (e >= 0).all(axis=1) & (sign != 0)
    if conservative:
        slack = np.stack([0.5 * np.abs(q - o).sum(axis=1) for o, q in edges], axis=1)
        keep = (e >= -slack).all(axis=1)
    else:  # strict interior: centres on a shared edge belong to neither face, so only overlap counts twice
        keep = (e > 0).all(axis=1) & (sign != 0)
    bary = np.zeros((len(p), 3))
    dist = np.zeros(len(p))
    safe = np.where(sign != 0, np.abs(area2), 1.0)
    bary[inside] = e[inside] / safe[inside, None]
    border = keep & ~inside
    if border.any():
        dist[border], bary[border] = _nearest_on_edges(p[border], a[border], b[border], c[border])
    row_col = row * fine + col
    return fidx[keep], row_col[keep], dist[keep], bary[keep]


def _nearest_on_edges(p, a, b, c):
    """Distance from p to the triangle's boundary and the barycentrics of the nearest point."""
    best = np.full(len(p), np.inf)
    bary = np.zeros((len(p), 3))
    for i, j, o, q in ((1, 2, b, c), (2, 0, c, a), (0, 1, a, b)):
        d = q - o
        length2 = (d * d).sum(1)
        s = np.clip(((p - o) * d).sum(1) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
        dist = np.linalg.norm(o + s[:, None] * d - p, axis=1)
        better = dist < best
        best[better] = dist[better]
        bary[better] = 0.0
        bary[better, i] = 1.0 - s[better]
        bary[better, j] = s[better]
    return best, bary


def _cross2(u, v):
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
