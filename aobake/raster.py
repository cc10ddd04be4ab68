"""UV-space rasterization: which texels a chart touches, and the surface point of each.

Pixel space: column x = u * R, row y = (1 - v) * R, so row 0 is the image's top and v = 0 its
bottom (OBJ convention). Texel (row r, column c) covers [c, c+1] x [r, r+1]; its centre is
(c + 0.5, r + 0.5). R = resolution * supersample is the fine grid of sub-texel points.

Coverage is conservative: a texel whose square touches a triangle (separating-axis test against
the triangle's edges) is covered. Its surface point is the triangle point nearest the texel
centre (the centre itself when inside), and a texel touched by several triangles takes the
nearest one, so texels on chart borders sit on the surface rather than off it.

Two rules for UVs that reuse texels (docs/guides/texture-sets.md):

- Overlap (mirrored or stacked islands): a texel centre inside several faces at distinct surface
  points gets one point on each of them, so the trace pools their samples and the texel holds
  the mean of their F (equal samples per point; adaptive sampling weights by each point's samples, as
  sub-texel points are pooled). Not the face rasterization order happens to put first.
- REPEAT wrap: UVs outside [0, 1] are read as a REPEAT sampler reads them. Each face is
  rasterized at every integer shift (u - i, v - j) that brings part of it into the unit tile: a
  face wholly in a neighbouring tile moves into [0, 1]^2, a face across a tile boundary is
  rasterized in pieces on both sides, as the sampler will read it.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from .atlas import Atlas
from .errors import InputError
from .mesh import Mesh
from .progress import NULL_PROGRESS
from .surface import Texels, surface_points

log = logging.getLogger("aobake")

CHUNK_CANDIDATES = 1_000_000  # bounds memory (candidate texel-triangle pairs per chunk); feeds threads


def rasterize(mesh: Mesh, atlas: Atlas, resolution: int, supersample: int = 1, progress=NULL_PROGRESS,
              tile: int | None = None, only: np.ndarray | None = None) -> Texels:
    """Conservatively rasterize every atlas triangle (or, with `tile`, those of one UDIM tile:
    udim_tiles; with `only`, an (F,) bool mask, those faces: a texture set) into texels with
    surface attributes (raster_points, then surface.surface_points; aobake.rastercache keeps the
    points in the atlas cache)."""
    pixel, face, bary = raster_points(mesh, atlas, resolution, supersample, progress, tile, only)
    return surface_points(mesh, pixel, face, bary, resolution, supersample)


def raster_points(mesh: Mesh, atlas: Atlas, resolution: int, supersample: int = 1, progress=NULL_PROGRESS,
                  tile: int | None = None, only: np.ndarray | None = None) -> tuple:
    """rasterize's points before their surface attributes: (pixel (n,) int64 ascending, face (n,)
    int64 of the mesh, bary (n, 3) float64).

    Chunks of triangles are rasterized on all cores; their per-pixel winners are merged in
    chunk order, so the result does not depend on the thread count. Pixels whose centre lies
    inside several faces at distinct surface points (overlapping UVs) keep a point on each (see
    the module's rules)."""
    from concurrent.futures import ThreadPoolExecutor

    fine = resolution * supersample
    copy_face, xy, tri_faces = wrapped_triangles(atlas.uv, atlas.faces, fine, tile)
    if only is not None:
        copy_face, tri_faces = copy_face[only[copy_face]], tri_faces[only[copy_face]]
    best_dist = np.full(fine * fine, np.inf)
    best_face = np.full(fine * fine, -1, dtype=np.int64)
    best_bary = np.zeros((fine * fine, 2))
    first_inside = np.full(fine * fine, -1, dtype=np.int32 if len(copy_face) < 2**31 else np.int64)
    extra_pix, extra_face = [], []
    progress.start("raster", len(atlas.faces), "triangles")
    pool = ThreadPoolExecutor(max_workers=os.cpu_count() or 1)
    try:
        jobs = _chunk_jobs(xy, tri_faces, fine, conservative=True)
        for (faces_idx, pix, dist, bary), (in_face, in_pix) in pool.map(
                lambda job: _chunk_winners(*job, progress=progress), jobs):
            better = dist < best_dist[pix]  # earlier faces win ties: order-independent of chunking
            pix = pix[better]
            best_dist[pix] = dist[better]
            best_face[pix] = faces_idx[better]
            best_bary[pix] = bary[better, :2]
            first = np.ones(len(in_pix), dtype=bool)  # in_pix sorted, faces ascending within a pixel
            first[1:] = in_pix[1:] != in_pix[:-1]
            new = first & (first_inside[in_pix] < 0)
            first_inside[in_pix[new]] = in_face[new]
            extra_pix.append(in_pix[~new])
            extra_face.append(in_face[~new])
    finally:  # on Ctrl-C or SIGTERM, drop the queued chunks instead of rasterizing them all first
        pool.shutdown(wait=True, cancel_futures=True)
    pixel = np.flatnonzero(best_face >= 0)
    face = best_face[pixel]
    b12 = best_bary[pixel]
    bary = np.column_stack([b12, 1.0 - b12.sum(1)])
    pixel, face, bary = _with_overlaps(mesh, copy_face, pixel, face, bary, first_inside, np.concatenate(extra_pix),
                                       np.concatenate(extra_face), xy, tri_faces, fine)
    progress.finish()
    return pixel.astype(np.int64), copy_face[face].astype(np.int64), bary


def _with_overlaps(mesh: Mesh, copy_face, pixel, face, bary, first_inside, extra_pix, extra_face, xy, tri_faces,
                   fine):
    """The winners (pixel, face, bary) with each overlapped pixel's single winner replaced by a
    point on every face whose triangle holds its centre, one per distinct surface point (faces
    that meet on an edge through the centre give one point): (pixel, face, bary), pixel ascending.
    Faces here are rasterized copies (wrapped_triangles)."""
    if len(extra_pix) == 0:
        return pixel, face, bary
    shared = np.unique(extra_pix)
    all_pix = np.concatenate([shared, extra_pix])
    all_face = np.concatenate([first_inside[shared].astype(np.int64), extra_face.astype(np.int64)])
    order = np.lexsort((all_face, all_pix))
    all_pix, all_face = all_pix[order], all_face[order]
    centre = np.column_stack([all_pix % fine + 0.5, all_pix // fine + 0.5])
    all_bary = np.clip(_barycentrics(centre, xy[tri_faces[all_face]]), 0.0, 1.0)
    all_bary /= all_bary.sum(axis=1, keepdims=True)
    position = np.einsum("nk,nkd->nd", all_bary, mesh.vertices[mesh.faces[copy_face[all_face]]])
    distinct = _distinct_points(all_pix, position, SAME_POINT * max(mesh.radius, 1e-300))
    all_pix, all_face, all_bary = all_pix[distinct], all_face[distinct], all_bary[distinct]
    many = np.zeros(len(all_pix), dtype=bool)  # pixels left with several distinct points
    many[1:] = all_pix[1:] == all_pix[:-1]
    many[:-1] |= many[1:]
    all_pix, all_face, all_bary = all_pix[many], all_face[many], all_bary[many]
    keep = ~np.isin(pixel, all_pix)
    pixel = np.concatenate([pixel[keep], all_pix])
    order = np.argsort(pixel, kind="stable")
    return (pixel[order], np.concatenate([face[keep], all_face])[order],
            np.concatenate([bary[keep], all_bary])[order])


SAME_POINT = 1e-9  # points of one pixel closer than this times the mesh radius are one surface point


def _distinct_points(pix: np.ndarray, position: np.ndarray, tol: float) -> np.ndarray:
    """(n,) bool: the first of each run of points of one pixel (pix (n,) sorted) at one position
    (n, 3) within `tol`; groups are a few points, compared pairwise by offset."""
    keep = np.ones(len(pix), dtype=bool)
    start = np.searchsorted(pix, pix)  # first index of each point's pixel
    longest = int((np.arange(len(pix)) - start).max(initial=0))
    for k in range(1, longest + 1):
        same = pix[k:] == pix[:-k]
        near = np.linalg.norm(position[k:] - position[:-k], axis=1) <= tol
        keep[k:] &= ~(same & near & keep[:-k])
    return keep


def _barycentrics(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(n, 3) barycentrics of points p (n, 2) in triangles tri (n, 3, 2) (non-degenerate)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area2 = _cross2(b - a, c - a)
    w = np.stack([_cross2(c - b, p - b), _cross2(a - c, p - c), _cross2(b - a, p - a)], axis=1)
    return w / area2[:, None]


MAX_TILE_SPAN = 4  # a face across more unit tiles than this in u or v is tiling a texture, not a bake layout


def tile_shifts(uv: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The REPEAT wrap of the faces (F, 3) of uv (W, 2): (copy_face (m,), shift (m, 2)), one row
    per integer tile (i, j) a face reaches, face ascending: the copy's UVs are uv - (i, j).
    A face inside [0, 1]^2 has one copy, shift (0, 0); a face on a tile's closing edge (u = 1)
    stays in that tile."""
    t = uv[faces]
    lo = np.floor(t.min(axis=1)).astype(np.int64)
    hi = np.maximum(np.ceil(t.max(axis=1)).astype(np.int64) - 1, lo)
    span = np.minimum(hi - lo + 1, MAX_TILE_SPAN + 1)  # uv_problem refuses wider faces before a bake
    counts = span[:, 0] * span[:, 1]
    copy_face = np.repeat(np.arange(len(faces)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    shift = lo[copy_face] + np.column_stack([local % span[copy_face, 0], local // span[copy_face, 0]])
    return copy_face, shift


UDIM_COLUMNS = 10  # UDIM tiles: u in [i, i + 1], v in [j, j + 1] is tile 1001 + i + 10 j, 0 <= i < 10


def udim_tiles(uv: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """(F,) int64 UDIM tile number of each face, when the UVs (W, 2) of faces (F, 3) are a UDIM
    layout: they span more than one unit tile, each face lies within one tile (its closing edges
    included), and every tile is a UDIM one (u in [0, 10), v >= 0). Else None (one unit tile,
    or faces across tile edges: wrapped as REPEAT instead)."""
    if len(faces) == 0:
        return None
    t = uv[faces]
    lo = np.floor(t.min(axis=1)).astype(np.int64)
    hi = np.maximum(np.ceil(t.max(axis=1)).astype(np.int64) - 1, lo)
    if (hi != lo).any() or (lo < 0).any() or (lo[:, 0] >= UDIM_COLUMNS).any():
        return None
    number = 1001 + lo[:, 0] + UDIM_COLUMNS * lo[:, 1]
    return number if len(np.unique(number)) > 1 else None


def wrapped_triangles(uv: np.ndarray, faces: np.ndarray, fine: int,
                      tile: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(copy_face (m,), xy (W', 2), faces (m, 3)): the triangles the rasterizer draws on a
    `fine`-pixel grid. UVs in [0, 1] are drawn as they are (copy_face = arange(F)); otherwise
    each face's REPEAT copies (tile_shifts), with their own corners. With `tile` (a UDIM
    number), only the faces of that tile, moved into the unit square."""
    if tile is None and (len(faces) == 0 or (uv.min() >= 0 and uv.max() <= 1)):
        return np.arange(len(faces)), _pixel_coords(uv, fine), faces
    copy_face, shift = tile_shifts(uv, faces)
    if tile is not None:
        i, j = (tile - 1001) % UDIM_COLUMNS, (tile - 1001) // UDIM_COLUMNS
        mine = (shift[:, 0] == i) & (shift[:, 1] == j)
        copy_face, shift = copy_face[mine], shift[mine]
    corners = (uv[faces[copy_face]] - shift[:, None, :]).reshape(-1, 2)
    return copy_face, _pixel_coords(corners, fine), np.arange(len(corners)).reshape(-1, 3)


def require_coverage(mesh: Mesh, atlas: Atlas, texels: Texels) -> Texels:
    """The texels, or InputError when they are none: a bake that covers no texel has nothing in
    its maps, and ending with exit 0 and an empty atlas would hide that."""
    if len(texels) == 0:
        raise InputError(f"{', '.join(mesh.sources)}: the {atlas.source} atlas covers no texel at "
                         f"{texels.resolution}² ({len(atlas.faces)} faces, UV area {atlas.utilization():.3g})")
    return texels


def _chunk_winners(*job, progress=NULL_PROGRESS):
    """Candidates of one chunk of triangles, reduced to the nearest (then lowest face) per pixel;
    and (face, pixel) of the centres inside a face, sorted by pixel then face."""
    faces_idx, pix, dist, bary, inside = _candidates(*job)
    progress.advance(len(job[4]))  # job[4]: the chunk's face indices
    # candidates come face by face, faces ascending: a stable sort by (pixel, distance) keeps
    # them so, which breaks ties towards the lower face; the inside ones (distance 0) then lead
    # each pixel's run, already sorted by pixel then face
    order = np.lexsort((dist, pix))
    pix, dist, faces_idx, bary, inside = pix[order], dist[order], faces_idx[order], bary[order], inside[order]
    first = np.ones(len(pix), dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    return (faces_idx[first], pix[first], dist[first], bary[first]), (faces_idx[inside], pix[inside])


def center_coverage_count(uv: np.ndarray, faces: np.ndarray, resolution: int) -> np.ndarray:
    """(resolution, resolution) int: how many triangles hold each texel centre strictly inside
    (UVs outside [0, 1] wrapped as REPEAT reads them: wrapped_triangles). A UDIM layout
    (udim_tiles) counts per tile: (T, resolution, resolution), its tiles in ascending order."""
    tiles = udim_tiles(uv, faces)
    out = []
    for tile in [None] if tiles is None else np.unique(tiles):
        _, xy, tri_faces = wrapped_triangles(uv, faces, resolution, None if tile is None else int(tile))
        count = np.zeros(resolution * resolution, dtype=np.int64)
        for _, pix, _, _, _ in _candidate_chunks(xy, tri_faces, resolution, conservative=False):
            count += np.bincount(pix, minlength=resolution * resolution)
        out.append(count.reshape(resolution, resolution))
    return out[0] if tiles is None else np.stack(out)


def report_uv_reuse(mesh: Mesh, atlas: Atlas, texels: Texels, tile: int | None = None,
                    only: np.ndarray | None = None) -> dict | None:
    """uv_reuse of a bake on the mesh's own UVs (of one UDIM `tile`; of the faces `only`, (F,)
    bool, a texture set's), after a warning that counts what was reused (overlapping texels,
    wrapped faces); None for an unwrapped atlas (it reuses nothing)."""
    if atlas.source != "mesh":
        return None
    reuse = uv_reuse(atlas, texels, only)
    if tile is not None:  # a UDIM tile's faces are moved into the unit square, not wrapped
        reuse["wrapped_faces"] = 0
        reuse["tile"] = int(tile)
    where = ", ".join(mesh.sources) or "the mesh"
    if reuse["overlapping_texels"]:
        where += f" (UDIM tile {tile})" if tile is not None else ""
        log.warning("%s: %d of %d texels are covered by several faces (mirrored or stacked UVs): each holds the "
                    "mean of its faces' F", where, reuse["overlapping_texels"], reuse["covered_texels"])
    if reuse["wrapped_faces"]:
        log.warning("%s: %d of %d faces have UVs outside [0, 1]: baked where a REPEAT sampler reads them",
                    where, reuse["wrapped_faces"], len(atlas.faces) if only is None else int(only.sum()))
    return reuse


def uv_reuse(atlas: Atlas, texels: Texels, only: np.ndarray | None = None) -> dict:
    """How the bake reused texels (the manifest's `uv` entry): output texels holding points of
    several faces' interiors (overlapping UVs, baked by their mean), and faces (of `only`, (F,)
    bool, where given) wrapped into the unit tile from outside [0, 1] (REPEAT)."""
    fine_dup = texels.pixel[1:] == texels.pixel[:-1]  # pixel ascending: repeats are overlaps
    overlapping = len(np.unique(texels.texel[1:][fine_dup]))
    t = atlas.uv[atlas.faces if only is None else atlas.faces[only]]
    wrapped = int(((t.min(axis=1) < 0) | (t.max(axis=1) > 1)).any(axis=1).sum())
    return {"overlapping_texels": int(overlapping), "covered_texels": int(texels.coverage().sum()),
            "wrapped_faces": wrapped, "overlap_rule": "mean of the covering faces' points"}


def _pixel_coords(uv: np.ndarray, fine: int) -> np.ndarray:
    return np.column_stack([uv[:, 0] * fine, (1.0 - uv[:, 1]) * fine])


def _candidate_chunks(xy: np.ndarray, faces: np.ndarray, fine: int, conservative: bool):
    """Yield (face, pixel, distance, bary, inside) for texels each triangle touches (or whose
    centre it holds).

    distance is 0 for centres inside the triangle, else the distance from the centre to the
    triangle in texels; bary (m, 3) are the barycentrics of the nearest triangle point; inside
    (m,) bool: the centre is in the triangle (edges included).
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
    edges = _edges(tri)
    return [(edges, lo, ext, counts, np.arange(start, stop), fine, conservative)
            for start, stop in zip(bounds[:-1], bounds[1:])]


def _edges(tri: np.ndarray) -> tuple:
    """Per-triangle edge data of tri (F, 3, 2), computed once rather than per candidate texel:
    (tri, origin (F, 3, 2), direction (F, 3, 2), sign (F,) of the doubled area, conservative
    slack (F, 3), |doubled area| (F,) with 1 for degenerate faces). Edge i is opposite vertex i."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area2 = _cross2(b - a, c - a)
    sign = np.sign(area2)
    origin = np.stack([b, c, a], axis=1)
    direction = np.stack([c - b, a - c, b - a], axis=1)
    slack = 0.5 * (np.abs(direction[..., 0]) + np.abs(direction[..., 1]))
    return tri, origin, direction, sign, slack, np.where(sign != 0, np.abs(area2), 1.0)


def _candidates(edges, lo, ext, counts, f, fine, conservative):
    tri, origin, direction, face_sign, face_slack, face_area2 = edges
    reps = counts[f]
    fidx = np.repeat(f, reps)
    local = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
    down, across = np.divmod(local, ext[fidx, 0])
    col = lo[fidx, 0] + across
    row = lo[fidx, 1] + down
    px, py = col + 0.5, row + 0.5
    sign = face_sign[fidx]
    # e_i > 0 inside for counter-clockwise triangles (sign folds in the winding)
    e = np.empty((len(fidx), 3))
    for i in range(3):
        d, o = direction[fidx, i], origin[fidx, i]
        e[:, i] = sign * (d[:, 0] * (py - o[:, 1]) - d[:, 1] * (px - o[:, 0]))
    inside = (e[:, 0] >= 0) & (e[:, 1] >= 0) & (e[:, 2] >= 0) & (sign != 0)
    if conservative:
        slack = face_slack[fidx]
        keep = (e[:, 0] >= -slack[:, 0]) & (e[:, 1] >= -slack[:, 1]) & (e[:, 2] >= -slack[:, 2])
    else:  # strict interior: centres on a shared edge belong to neither face, so only overlap counts twice
        keep = (e[:, 0] > 0) & (e[:, 1] > 0) & (e[:, 2] > 0) & (sign != 0)
    kept = np.flatnonzero(keep)
    fidx, e, inside, px, py = fidx[kept], e[kept], inside[kept], px[kept], py[kept]
    bary = np.zeros((len(kept), 3))
    dist = np.zeros(len(kept))
    bary[inside] = e[inside] / face_area2[fidx[inside], None]
    border = ~inside
    if border.any():
        t = tri[fidx[border]]
        p = np.column_stack([px[border], py[border]])
        dist[border], bary[border] = _nearest_on_edges(p, t[:, 0], t[:, 1], t[:, 2])
    return fidx, row[kept] * fine + col[kept], dist, bary, inside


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
