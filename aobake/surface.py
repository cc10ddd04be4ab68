"""Surface points and where rays leave them: the Texels a bake evaluates, and their ray origins.

`surface_points` evaluates a mesh at (face, barycentric) pairs: position, the interpolated
shading normal and the face normal. `ray_origins` lifts those points off the surface exactly
as every estimator needs it (the Embree trace, the GL bake's shadow tests, the environment
reference), so the three look from the same points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import Mesh
from .rowblocks import in_blocks


@dataclass(frozen=True)
class Texels:
    """Surface points to bake, one per covered sub-texel of the fine grid.

    pixel : (n,) int64
        Flat index r * R + c into the fine grid (R = resolution * supersample), ascending; a
        pixel that several faces' UVs cover holds one point per face (raster's overlap rule).
    face : (n,) int64
        Mesh face under each point.
    bary : (n, 3) float64
        Barycentric coordinates of the point in its face.
    position : (n, 3) float64
        Object-space surface point.
    normal : (n, 3) float64
        Unit interpolated shading normal.
    geo_normal : (n, 3) float64
        Unit geometric (face) normal.
    resolution, supersample : int
        Output resolution and K (K x K sub-texels per output texel).
    """

    pixel: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    geo_normal: np.ndarray
    resolution: int
    supersample: int

    def __len__(self) -> int:
        return len(self.pixel)

    @property
    def texel(self) -> np.ndarray:
        """(n,) int64 flat index of the output texel each point belongs to."""
        k, fine = self.supersample, self.resolution * self.supersample
        r, c = np.divmod(self.pixel, fine)
        return (r // k) * self.resolution + (c // k)

    def coverage(self) -> np.ndarray:
        """(resolution, resolution) bool: output texels with at least one surface point."""
        mask = np.zeros(self.resolution * self.resolution, dtype=bool)
        mask[self.texel] = True
        return mask.reshape(self.resolution, self.resolution)

    def subset(self, index) -> Texels:
        """The points selected by `index` (a slice, mask or index array)."""
        return Texels(self.pixel[index], self.face[index], self.bary[index], self.position[index],
                      self.normal[index], self.geo_normal[index], self.resolution, self.supersample)


def surface_points(mesh: Mesh, pixel: np.ndarray, face: np.ndarray, bary: np.ndarray, resolution: int,
                   supersample: int) -> Texels:
    """Texels at (face (n,), bary (n, 3)) of `mesh`, keyed by `pixel` (n,) on the fine grid."""
    n = len(face)
    position, normal = np.empty((n, 3)), np.empty((n, 3))
    geo = mesh.face_normals()[face]
    step = 1 << 20  # bounds the (n, 3, 3) corner arrays on large bakes
    for s in range(0, n, step):
        sl = slice(s, min(s + step, n))
        corners = mesh.faces[face[sl]]  # atlas faces index atlas vertices; mesh faces index mesh vertices
        position[sl] = np.einsum("nk,nkd->nd", bary[sl], mesh.vertices[corners])
        normal[sl] = np.einsum("nk,nkd->nd", bary[sl], mesh.normals[corners])
    # a shading normal that interpolates to zero (opposite corner normals) falls back to the face's
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(length > 1e-8, normal / np.maximum(length, 1e-300), geo)
    return Texels(pixel, face, bary, position, normal, geo, resolution, supersample)


def texels_for_points(mesh: Mesh, points: np.ndarray, keys: np.ndarray | None = None) -> Texels:
    """Texels at arbitrary surface points (the nearest surface point of each), one per point.

    points : (n, 3) float64 points on or near the mesh. keys : (n,) int64 sample keys
    (default 0..n-1). The result has resolution 1 and is meant for point queries (tests,
    per-vertex bakes), not for images.
    """
    import trimesh

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tris = mesh.vertices[mesh.faces]
    face = np.zeros(len(points), dtype=np.int64)
    closest = np.zeros_like(points)
    step = max(1, 2_000_000 // len(tris))  # exact: every triangle, in bounded chunks of points
    for s in range(0, len(points), step):
        p = points[s:s + step]
        near = trimesh.triangles.closest_point(np.tile(tris, (len(p), 1, 1)), np.repeat(p, len(tris), axis=0))
        near = near.reshape(len(p), len(tris), 3)
        pick = np.argmin(np.linalg.norm(near - p[:, None, :], axis=2), axis=1)
        face[s:s + step] = pick
        closest[s:s + step] = near[np.arange(len(p)), pick]
    bary = trimesh.triangles.points_to_barycentric(tris[face], closest)
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    keys = np.arange(len(points), dtype=np.int64) if keys is None else np.asarray(keys, dtype=np.int64)
    return surface_points(mesh, keys, face, bary, 1, 1)


ORIGIN_CHUNK = 1 << 15  # points per block of ray_origins' set-up arrays: each block's (n, 3) temporaries stay in cache
LIFT_THREADS = 2  # threads over the blocks at most (numpy's gathers and ufuncs release the GIL)


OFFSET_REL = 1e-5  # ray origin offset as a fraction of the scene radius


EDGE_MARGIN_LIFTS = 8  # clears concave edges whose opening is down to about 7 degrees (cot < 8)


def ray_origins(mesh: Mesh, texels: Texels, center: np.ndarray, radius: float, scale: float = 1.0) -> np.ndarray:
    """(n, 3) float32 origins in an Embree scene's frame, (x - `center`) * `scale` (its recentring
    and its power-of-two scale, trace.frame_scale), lifted by a multiple of `radius` (the
    scene's), lifted off the surface on the shading normal's side.

    Two lifts. (1) The shadow-terminator offset of Hanika (Ray Tracing Gems II, ch. 4): the
    point moves to the smooth surface the vertex normals describe (projections onto the
    vertices' tangent planes, blended by barycentrics, outward only), so rays about a smooth
    shading normal do not dive into the flat triangle and facet the map. (2) A scene-scaled lift
    along the geometric normal: float32 resolution of recentred coordinates is about
    6e-8 x radius, and 1e-5 x radius clears triangle-intersection error by two orders.
    Points on or near a triangle edge (chart-border texels sit on edges) first move into the
    triangle by a few lifts: at a concave edge whose opening is under 90 degrees, a point on the
    edge lifted along one face's normal would land behind the other face.
    """
    return lift_points(mesh, texels, center, radius, scale).origin


@dataclass(frozen=True)
class Lifts:
    """The preferred ray origin of each point and what its check needs, in a scene's frame.

    origin : (n, 3) float32  ray_origins' origins (smooth-surface lift + face-normal lift)
    start : (n, 3) float32   the surface points the lifts start from (moved off their edges)
    side : (n,) int8         +1 or -1: the side of its face each point is lifted to
    """

    origin: np.ndarray
    start: np.ndarray
    side: np.ndarray


def lift_points(mesh: Mesh, texels: Texels, center: np.ndarray, radius: float, scale: float = 1.0) -> Lifts:
    """The Lifts of the texels' points in the frame (x - center) * scale (ray_origins' origins
    with what aobake.occlusion.clearance checks them by). Blocks of ORIGIN_CHUNK points, on up to
    LIFT_THREADS threads: every point's lift is its own, so the blocks and threads never change a bit."""
    n = len(texels)
    origin = np.empty((n, 3), dtype=np.float32)
    start = np.empty((n, 3), dtype=np.float32)
    side = np.empty(n, dtype=np.int8)
    lift_length = OFFSET_REL * radius
    mesh.face_heights, mesh.face_centroids  # noqa: B018 - the per-face arrays computed once, not by each thread

    def block(s: int) -> None:
        sl = slice(s, min(s + ORIGIN_CHUNK, n))
        begin, lift_dir, smooth = lift_parts(mesh, texels.face[sl], texels.bary[sl], texels.position[sl],
                                             texels.normal[sl], texels.geo_normal[sl], lift_length)
        smooth -= center
        smooth += lift_length * lift_dir
        smooth *= scale
        origin[sl] = smooth
        begin -= center
        begin *= scale
        start[sl] = begin
        side[sl] = np.where(_rowdot(lift_dir, texels.geo_normal[sl]) < 0, -1, 1)

    in_blocks(range(0, n, ORIGIN_CHUNK), block, LIFT_THREADS)
    return Lifts(origin, start, side)


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) the dot products of the rows of a and b (n, 3)."""
    return np.einsum("nd,nd->n", a, b)


def lift_parts(mesh: Mesh, face, bary, position, normal, geo_normal, lift_length: float):
    """(start, lift direction, smooth point), each (n, 3) float64 object space, of ray_origins:
    the surface point moved off its triangle's edges (by EDGE_MARGIN_LIFTS x lift_length), the
    unit face normal on the shading normal's side, and the smooth-surface point of the
    shadow-terminator offset. aobake.occlusion.clearance checks the lifts between them."""
    heights, centroid = face_heights_centroids(mesh, face)
    position = away_from_edges(position, bary, heights, centroid, EDGE_MARGIN_LIFTS * lift_length)
    # the smooth point: sum_k b_k (p - min(0, (p - v_k) . n_k) n_k), the projections of p onto
    # the corners' tangent planes (outward only), blended by the barycentrics
    corners = np.take(mesh.faces, face, axis=0)
    smooth = position * (bary[:, 0] + bary[:, 1] + bary[:, 2])[:, None]
    for k in range(3):
        at = np.ascontiguousarray(corners[:, k])
        vk, nk = np.take(mesh.vertices, at, axis=0), np.take(mesh.normals, at, axis=0)
        vk -= position
        inward = np.maximum(0.0, _rowdot(vk, nk))  # (v_k - p) . n_k = -(p - v_k) . n_k, exactly
        inward *= bary[:, k]
        nk *= inward[:, None]
        smooth += nk
    side = np.sign(_rowdot(normal, geo_normal))
    side[side == 0] = 1.0
    return position, side[:, None] * geo_normal, smooth


def face_heights_centroids(mesh: Mesh, face: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point of the faces `face` (n,): its triangle's three heights (n, 3) (height i over the
    edge facing vertex i) and centroid (n, 3), from the mesh's per-face arrays (computed once per
    Mesh: a re-bake, a texture set or a tile of the same mesh gathers them)."""
    return np.take(mesh.face_heights, face, axis=0), np.take(mesh.face_centroids, face, axis=0)


def away_from_edges(position: np.ndarray, bary: np.ndarray, heights: np.ndarray, centroid: np.ndarray,
                    margin: float) -> np.ndarray:
    """(n, 3) points moved towards their triangle's centroid until about `margin` from every edge
    (never past half the way to the centroid). position (n, 3), bary (n, 3); heights (n, 3) and
    centroid (n, 3) of each point's triangle (face_heights_centroids)."""
    bh = bary * heights
    nearest = np.minimum(np.minimum(bh[:, 0], bh[:, 1]), bh[:, 2])
    to_centre = centroid - position
    dist = np.sqrt(_rowdot(to_centre, to_centre))
    step = np.minimum(2.0 * np.maximum(margin - nearest, 0.0), 0.5 * dist)
    to_centre *= (step / np.maximum(dist, 1e-300))[:, None]
    to_centre += position
    return to_centre


def repeat_rows(rows: np.ndarray, count: int) -> np.ndarray:
    """(n * count, 3): each of the rows (n, 3) (ray origins) `count` times over, as a transposed
    view of three planar copies; Embree's binding (embreex) reads any strides. np.repeat(rows,
    count, axis=0) copies the 12-byte rows one at a time, about 10x slower: on simple scenes it
    was a tenth of the trace."""
    return np.repeat(rows.T, count, axis=1).T
