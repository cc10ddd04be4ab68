"""Exact distances between triangles, and which triangles a distance rules out.  [pure]

Used by aobake.occlusion.occluders to cull occluder triangles that no ray of a baked mesh can reach: two
disjoint triangles are closest at a vertex of one against the other or between two edges, and
they touch when an edge of one passes through the other (triangle_distance); far_triangles
decides "farther than reach from every one of these triangles" exactly, after cheap bounds.
"""

from __future__ import annotations

import math

import numpy as np

PAIR_CHUNK = 1 << 18  # triangle pairs per exact-distance batch (bounds the (n, 3, 3) temporaries)
MAX_BALL_POINTS = 1 << 16  # triangles per KD-tree ball query (bounds the candidate lists)


def far_triangles(tri: np.ndarray, baked: np.ndarray, reach: float) -> np.ndarray:
    """(T,) bool: triangles `tri` (T, 3, 3) farther than `reach` from every triangle of `baked`
    (B, 3, 3), decided exactly (float64).

    Bounds first: a triangle whose bounding box is farther than reach from the box of all of
    `baked` is far (one vectorized test culls most of a large scene around a small part);
    centroids lie on their triangles, so a centroid pair within reach keeps a
    triangle at once; a triangle lies within its bounding sphere (centroid c, radius r), so only
    baked triangles with |c_t - c_b| <= reach + r_t + r_b can be within reach (found with a
    KD-tree per power-of-two class of r_b, so one large baked triangle does not widen every
    query). The pairs left are measured exactly (triangle_distance).
    """
    tri = np.asarray(tri, dtype=np.float64)
    baked = np.asarray(baked, dtype=np.float64)
    far = np.ones(len(tri), dtype=bool)
    if not math.isfinite(reach):
        return ~far  # nothing is out of reach
    if not len(tri) or not len(baked):
        return far
    t_lo, t_hi = np.minimum(np.minimum(tri[:, 0], tri[:, 1]), tri[:, 2]), np.maximum(np.maximum(tri[:, 0], tri[:, 1]),
                                                                                     tri[:, 2])
    near_box = np.flatnonzero(box_gaps(t_lo, t_hi, baked.min(axis=(0, 1)), baked.max(axis=(0, 1))) <= reach)
    if not len(near_box):
        return far
    far[near_box] = _far_near_box(tri[near_box], baked, reach)
    return far


def triangle_boxes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((T, 3), (T, 3)) bounding boxes of triangles `faces` of `vertices`."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)


def box_gaps(lo: np.ndarray, hi: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray) -> np.ndarray:
    """(T,) distance from each box (lo, hi (T, 3)) to the box (box_lo, box_hi): a lower bound of
    the distance between anything inside them."""
    gap = box_lo - hi
    np.maximum(gap, lo - box_hi, out=gap)
    np.maximum(gap, 0.0, out=gap)
    return np.sqrt(np.einsum("td,td->t", gap, gap))


def _far_near_box(tri: np.ndarray, baked: np.ndarray, reach: float) -> np.ndarray:
    """far_triangles for triangles whose boxes are within reach of the baked box."""
    from scipy.spatial import cKDTree

    far = np.ones(len(tri), dtype=bool)
    c_t, r_t = _spheres(tri)
    c_b, r_b = _spheres(baked)
    tree = cKDTree(c_b)
    d_near, _ = tree.query(c_t, k=1, distance_upper_bound=reach)
    far &= ~(d_near <= reach)
    size_class = np.floor(np.log2(np.maximum(r_b, 1e-300))).astype(np.int64)
    for k in np.unique(size_class):
        members = np.flatnonzero(size_class == k)
        sub = cKDTree(c_b[members])
        r_max = float(r_b[members].max())
        undecided = np.flatnonzero(far)
        for s in range(0, len(undecided), MAX_BALL_POINTS):
            idx = undecided[s:s + MAX_BALL_POINTS]
            idx = idx[far[idx]]
            if not len(idx):
                continue
            lists = sub.query_ball_point(c_t[idx], reach + r_t[idx] + r_max)
            counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
            if not counts.sum():
                continue
            i = np.repeat(idx, counts)
            j = members[np.concatenate([np.asarray(x, dtype=np.int64) for x in lists if len(x)])]
            close = np.linalg.norm(c_t[i] - c_b[j], axis=1) <= reach + r_t[i] + r_b[j]
            i, j = i[close], j[close]
            for p in range(0, len(i), PAIR_CHUNK):
                ii, jj = i[p:p + PAIR_CHUNK], j[p:p + PAIR_CHUNK]
                pending = far[ii]
                ii, jj = ii[pending], jj[pending]
                if len(ii):
                    near = triangle_distance(tri[ii], baked[jj]) <= reach
                    far[ii[near]] = False
    return far


def _spheres(tri: np.ndarray):
    c = tri.mean(axis=1)
    return c, np.linalg.norm(tri - c[:, None, :], axis=2).max(axis=1)


def triangle_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) float64 distance between triangles a[i] and b[i] (n, 3, 3): 0 where they touch.

    Two disjoint triangles are closest at a vertex of one against the other, or between two
    edges; they intersect when an edge of one passes through the other.
    """
    d = np.full(len(a), np.inf)
    for k in range(3):
        d = np.minimum(d, point_triangle_distance(a[:, k], b))
        d = np.minimum(d, point_triangle_distance(b[:, k], a))
    edges = ((0, 1), (1, 2), (2, 0))
    for i, j in edges:
        for k, m in edges:
            d = np.minimum(d, segment_distance(a[:, i], a[:, j], b[:, k], b[:, m]))
    for i, j in edges:
        d[segment_hits_triangle(a[:, i], a[:, j], b)] = 0.0
        d[segment_hits_triangle(b[:, i], b[:, j], a)] = 0.0
    return d


def point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(n,) distance from points p (n, 3) to triangles (n, 3, 3): Ericson's closest point by
    Voronoi region (Real-Time Collision Detection, 5.1.5), vectorized."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + v[:, None] * ab + w[:, None] * ac  # inside the face
        # edge regions, then vertex regions, each overriding what lies outside it
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    closest = np.where(on_bc[:, None], b + t_bc[:, None] * (c - b), closest)
    closest = np.where(on_ac[:, None], a + t_ac[:, None] * ac, closest)
    closest = np.where(on_ab[:, None], a + t_ab[:, None] * ab, closest)
    closest = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, closest)
    return np.linalg.norm(p - closest, axis=1)


def segment_distance(p1, q1, p2, q2) -> np.ndarray:
    """(n,) distance between segments p1q1 and p2q2 (each (n, 3)): Ericson 5.1.9, vectorized."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    tiny = 1e-300
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = a * e - b * b
        s = np.where(denom > 1e-12 * np.maximum(a * e, tiny), np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        t = np.where(e > tiny, (b * s + f) / e, 0.0)
        s = np.where(t < 0, np.where(a > tiny, np.clip(-c / a, 0, 1), 0.0), s)
        s = np.where(t > 1, np.where(a > tiny, np.clip((b - c) / a, 0, 1), 0.0), s)
        t = np.clip(t, 0, 1)
    return np.linalg.norm((p1 + s[:, None] * d1) - (p2 + t[:, None] * d2), axis=1)


def segment_hits_triangle(p, q, tri) -> np.ndarray:
    """(n,) bool: segment pq (n, 3) crosses triangle (n, 3, 3) (Moeller-Trumbore, t in [0, 1];
    segments in the triangle's plane are left to the vertex and edge distances)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    d = q - p
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = _dot(e1, h)
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    ok = np.abs(det) > 1e-12 * np.maximum(scale, 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p - a
    u = inv * _dot(s, h)
    qv = np.cross(s, e1)
    v = inv * _dot(d, qv)
    t = inv * _dot(e2, qv)
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("nd,nd->n", u, v)
