"""The occluding scene: what occludes besides the baked mesh, and what max distance rules out.  [pure]

A bake traces rays from the texels of one mesh (the baked mesh). What those rays may meet is
described here, as plain arrays, apart from the mesh whose texels are baked:

* **occluder meshes** (`--occluder`): geometry that occludes but gets no texels, charts or
  output faces;
* **the ground**: the half-space y <= H, solid (a ray that reaches below H is blocked), H the
  lowest y of the baked meshes or `ground_height`; exact, with no triangles to run out of;
* **groups** (`--self-occlusion same-mesh`): each input mesh (a file, or a glTF mesh node) is
  occluded only by its own faces and the occluders; `same_mesh_suffixes` merges meshes whose
  names agree once a suffix is removed (Substance's `_low` / `_high` matching), and an occluder
  so named occludes only its namesake;
* **culling**: with a finite max distance D, an occluder triangle farther than D (plus the
  largest lift of a ray origin off its triangle) from every baked triangle of a group can never
  be reached by that group's rays, so it never enters its BVH (`far_triangles`, exact
  triangle-to-triangle distances).

`aobake.trace` turns an `OccludingSet` into an Embree scene; issue 19's high-to-low bake builds
one from its source mesh the same way (`occluding_sets` takes any "baked" triangles).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .exchange.manifest import sha256_file
from .mesh import Mesh, load_meshes, mesh_parts

PAIR_CHUNK = 1 << 18  # triangle pairs per exact-distance batch (bounds the (n, 3, 3) temporaries)
MAX_BALL_POINTS = 1 << 16  # occluder triangles per KD-tree ball query (bounds the candidate lists)


@dataclass(frozen=True)
class SceneOccluders:
    """What occludes the baked mesh besides itself (world space, plain arrays).

    vertices : (V, 3) float64, faces : (T, 3) int64
        Every occluder mesh's triangles, in the order of `sources`.
    face_group : (T,) int64
        The group an occluder face occludes alone (by the mesh-name rule), or -1: every group.
    ground : float or None
        Height H of the ground half-space y <= H; None: no ground.
    groups : (F,) int64 or None
        Group of each baked face ('same-mesh'); None: one group, every face occludes every face.
    group_names : tuple of str
        Name of each group.
    sources : tuple of str
        The occluder files.
    blocks : (M, 4) int64 or None
        (first face, end face, first vertex, end vertex) of each occluder mesh: faces of a block
        index only its vertices, so a block whose vertex box is out of reach is culled whole.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_group: np.ndarray
    ground: float | None
    groups: np.ndarray | None
    group_names: tuple
    sources: tuple
    blocks: np.ndarray | None = None

    @property
    def triangles(self) -> np.ndarray:
        """(T, 3, 3) float64 occluder triangles."""
        return self.vertices[self.faces]

    def block_ranges(self) -> np.ndarray:
        """(M, 4) int64 blocks (one block of everything when none are recorded)."""
        if self.blocks is not None:
            return self.blocks
        return np.array([[0, len(self.faces), 0, len(self.vertices)]], dtype=np.int64)


@dataclass(frozen=True)
class OccludingSet:
    """What occludes the points of one group: its own baked faces, the kept occluder faces and
    the ground.

    group : int            the group (0 when there is one)
    baked_faces : (k,) int64  faces of the baked mesh that are baked and occlude
    occluder_faces : (j,) int64  SceneOccluders faces that occlude, after culling
    culled : int           occluder faces of this group left out by culling
    ground : float or None
    """

    group: int
    baked_faces: np.ndarray
    occluder_faces: np.ndarray
    culled: int
    ground: float | None


def occluders_from(meshes=(), ground: float | None = None, groups: np.ndarray | None = None,
                   group_names: tuple = (), face_groups=None) -> SceneOccluders:
    """A SceneOccluders from Mesh objects (procedural scenes, tests, other bakes' sources).

    face_groups : per mesh, the group it alone occludes (-1 or None: every group)."""
    vertices, faces, owner, offset = [], [], [], 0
    for k, m in enumerate(meshes):
        vertices.append(m.vertices)
        faces.append(m.faces + offset)
        offset += len(m.vertices)
        g = -1 if face_groups is None or face_groups[k] is None else int(face_groups[k])
        owner.append(np.full(len(m.faces), g, dtype=np.int64))
    names = tuple(group_names)
    if not names:
        names = ("all",) if groups is None else tuple(f"mesh{i}" for i in range(int(np.max(groups)) + 1))
    return SceneOccluders(np.concatenate(vertices) if vertices else np.zeros((0, 3)),
                          np.concatenate(faces).astype(np.int64) if faces else np.zeros((0, 3), np.int64),
                          np.concatenate(owner) if owner else np.zeros(0, np.int64), ground,
                          None if groups is None else np.asarray(groups, np.int64), names, (),
                          _blocks([len(f) for f in faces], [len(v) for v in vertices]))


def _blocks(face_counts, vertex_counts) -> np.ndarray:
    f = np.cumsum([0, *face_counts])
    v = np.cumsum([0, *vertex_counts])
    return np.column_stack([f[:-1], f[1:], v[:-1], v[1:]]).astype(np.int64)


def needs_occluders(settings) -> bool:
    """Whether the settings add geometry or groups to the occluding scene."""
    return bool(settings.occluders) or settings.wants_ground or settings.self_occlusion != "all"


def scene_occluders(settings, mesh: Mesh, parts: tuple[np.ndarray, tuple] | None = None) -> SceneOccluders | None:
    """The occluding scene the settings ask for around `mesh`, or None (the default scene).

    parts : (labels (F,), names) of the input meshes (aobake.mesh.mesh_parts), needed for
        'same-mesh'; None: the whole mesh is one input.
    Occluder files are loaded here; a bad one is an InputError naming it.
    """
    if not needs_occluders(settings):
        return None
    groups, name_index = None, {}
    group_names: tuple = ("all",)
    if settings.self_occlusion == "same-mesh":
        labels, names = parts if parts is not None else (np.zeros(len(mesh.faces), np.int64), ("mesh",))
        if len(labels) != len(mesh.faces):
            raise RuntimeError("scene_occluders: mesh parts do not match the mesh's faces")
        keys = [strip_suffix(n, settings.same_mesh_suffixes) for n in names]
        group_names = tuple(dict.fromkeys(keys))
        name_index = {n: i for i, n in enumerate(group_names)}
        groups = np.array([name_index[k] for k in keys], dtype=np.int64)[labels]
    vertices, faces, face_group, offset = [], [], [], 0
    for path in settings.occluders:
        occ = load_meshes([path])
        vertices.append(occ.vertices)
        faces.append(occ.faces + offset)
        offset += len(occ.vertices)
        if settings.same_mesh_suffixes and groups is not None:
            labels, names = mesh_parts([path])
            own = np.array([name_index.get(strip_suffix(n, settings.same_mesh_suffixes), -1) for n in names])
            face_group.append(own[labels])
        else:
            face_group.append(np.full(len(occ.faces), -1, dtype=np.int64))
    ground = None
    if settings.wants_ground:
        lowest = float(mesh.vertices[:, 1].min())
        ground = float(settings.ground_height) if settings.ground_height is not None else lowest
    return SceneOccluders(
        np.concatenate(vertices) if vertices else np.zeros((0, 3)),
        np.concatenate(faces).astype(np.int64) if faces else np.zeros((0, 3), np.int64),
        np.concatenate(face_group).astype(np.int64) if face_group else np.zeros(0, np.int64),
        ground, groups, group_names, tuple(os.fspath(p) for p in settings.occluders),
        _blocks([len(f) for f in faces], [len(v) for v in vertices]))


def strip_suffix(name: str, suffixes) -> str:
    """`name` without the first of `suffixes` it ends with (the mesh-name rule)."""
    for suffix in suffixes:
        if suffix and name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def origin_lift_bound(mesh: Mesh, faces: np.ndarray, lift: float) -> np.ndarray:
    """(k,) float64 bound on how far a ray origin of each face lies off its triangle.

    aobake.trace.ray_origins moves a point to the smooth surface of the vertex normals, by
    -sum_k b_k min(0, (p - v_k).n_k) n_k, whose length is at most max_jk |(v_j - v_k).n_k|
    (linear in p, so largest at a corner), then lifts it by `lift` along the face normal.
    """
    out = np.empty(len(faces))
    for s in range(0, len(faces), PAIR_CHUNK):  # bounds the (k, 3, 3, 3) differences
        corners = mesh.faces[faces[s:s + PAIR_CHUNK]]
        v, n = mesh.vertices[corners], mesh.normals[corners]  # (k, 3, 3)
        rel = np.abs(np.einsum("kjid,kid->kji", v[:, :, None, :] - v[:, None, :, :], n))  # |(v_j - v_i).n_i|
        out[s:s + PAIR_CHUNK] = rel.reshape(len(corners), -1).max(axis=1)
    return out + 2.0 * lift


def occluding_sets(mesh: Mesh, occ: SceneOccluders | None, max_distance: float, lift: float,
                   groups_traced=None) -> list[OccludingSet]:
    """What occludes each group's points: one OccludingSet per group in `groups_traced`
    (default: every group), occluder faces culled by distance.

    A ray of length max_distance from an origin within `origin_lift_bound` of its triangle
    reaches no farther than max_distance + that bound from the group's baked triangles, so
    occluder triangles farther than that from all of them are left out.
    """
    n_faces = len(mesh.faces)
    groups = occ.groups if occ is not None else None
    labels = groups if groups is not None else np.zeros(n_faces, np.int64)
    wanted = np.unique(labels) if groups_traced is None else np.asarray(groups_traced)
    out = []
    for g in wanted:
        baked = np.flatnonzero(labels == g)
        if occ is None or len(occ.faces) == 0:
            out.append(OccludingSet(int(g), baked, np.zeros(0, np.int64), 0, occ.ground if occ else None))
            continue
        mine = np.flatnonzero((occ.face_group == -1) | (occ.face_group == g))
        keep = mine
        if math.isfinite(max_distance) and len(mine):
            reach = max_distance + float(origin_lift_bound(mesh, baked, lift).max())
            baked_tri = mesh.vertices[mesh.faces[baked]]
            near = reachable_faces(occ, mine, baked_tri.min(axis=(0, 1)), baked_tri.max(axis=(0, 1)), reach)
            keep = near[~far_triangles(occ.vertices[occ.faces[near]], baked_tri, reach)]
        culled = len(mine) - len(keep)
        out.append(OccludingSet(int(g), baked, keep, culled, occ.ground))
    return out


def reachable_faces(occ: SceneOccluders, mine: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    reach: float) -> np.ndarray:
    """The faces of `mine` whose bounding boxes lie within reach of the box (lo, hi): whole
    occluder meshes out of reach are dropped by their vertex boxes first (contiguous ranges,
    no per-face gather), then the faces of the others by their own boxes."""
    wanted = np.zeros(len(occ.faces), dtype=bool)
    wanted[mine] = True
    pieces = []
    for f0, f1, v0, v1 in occ.block_ranges():
        if f1 == f0 or v1 == v0:
            continue
        block = occ.vertices[v0:v1]
        if box_gaps(block.min(axis=0)[None], block.max(axis=0)[None], lo, hi)[0] > reach:
            continue  # the whole mesh is out of reach
        faces = np.arange(f0, f1)[wanted[f0:f1]]
        f_lo, f_hi = triangle_boxes(occ.vertices, occ.faces[faces])
        pieces.append(faces[box_gaps(f_lo, f_hi, lo, hi) <= reach])
    return np.concatenate(pieces) if pieces else np.zeros(0, dtype=np.int64)


def faces_clear_of_occluders(mesh: Mesh, occ: SceneOccluders | None, max_distance: float, lift: float) -> np.ndarray:
    """(F,) bool: baked faces with no occluder triangle and no ground within reach of their rays
    (max_distance plus their origins' lift bound). With infinite max distance, only a scene
    without occluders or ground is clear."""
    n = len(mesh.faces)
    if occ is None:
        return np.ones(n, dtype=bool)
    if not math.isfinite(max_distance):
        return np.full(n, len(occ.faces) == 0 and occ.ground is None)
    reach = max_distance + origin_lift_bound(mesh, np.arange(n), lift)
    clear = np.ones(n, dtype=bool)
    if occ.ground is not None:
        clear &= mesh.vertices[mesh.faces][:, :, 1].min(axis=1) - occ.ground > reach
    if len(occ.faces):
        tri = mesh.vertices[mesh.faces]
        r = float(reach.max())
        near = reachable_faces(occ, np.arange(len(occ.faces)), tri.min(axis=(0, 1)), tri.max(axis=(0, 1)), r)
        clear &= far_triangles(tri, occ.vertices[occ.faces[near]], r)
    return clear


# --- exact distances between triangles -----------------------------------------------------------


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


# --- falloff ---------------------------------------------------------------------------------------


def falloff_weight(t: np.ndarray, max_distance: float, falloff: str) -> np.ndarray:
    """(n,) weight w(t) of an occluder met at distance t (inf: none met): 0 at t >= D, else
    none: 1; linear: 1 - t/D; smooth: 1 - (3 s^2 - 2 s^3), s = t/D. The ray then counts 1 - w
    as unoccluded, F = 1 - mean weighted occlusion."""
    t = np.asarray(t, dtype=np.float64)
    if falloff == "none" or not math.isfinite(max_distance):
        return (t < max_distance).astype(np.float64)
    s = np.clip(t / max_distance, 0.0, 1.0)
    if falloff == "linear":
        return 1.0 - s
    if falloff == "smooth":
        return 1.0 - s * s * (3.0 - 2.0 * s)
    raise ValueError(f"unknown falloff {falloff!r}")


def describe(occ: SceneOccluders | None, sets: list[OccludingSet], hashes: bool = True) -> dict:
    """The manifest's account of the occluding scene: occluders (files, triangles), ground, groups
    and the culled triangles."""
    out: dict = {"occluder_triangles": int(len(occ.faces)) if occ is not None else 0,
           "occluder_triangles_culled": int(sum(s.culled for s in sets)),
           "ground_height": occ.ground if occ is not None else None}
    if occ is not None and occ.sources:
        out["occluders"] = [{"path": p, "sha256": sha256_file(p) if hashes and os.path.isfile(p) else None}
                            for p in occ.sources]
    if occ is not None and occ.groups is not None:
        out["groups"] = [{"name": occ.group_names[s.group], "faces": int(len(s.baked_faces)),
                          "occluder_triangles": int(len(s.occluder_faces)), "culled": int(s.culled)}
                         for s in sets]
    return out


def check_inputs(paths) -> None:
    """InputError for an occluder path that is not a file (before any work)."""
    for p in paths:
        if not os.path.isfile(p):
            raise InputError(f"{p}: no such occluder file")
