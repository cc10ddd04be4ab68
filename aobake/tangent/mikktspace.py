"""MikkTSpace tangents per face corner, and TANGENT per vertex for glTF: pure numpy, no files.

`mikktspace` mirrors Morten Mikkelsen's mikktspace.c (genTangSpaceDefault, the 180° threshold)
as Blender (4.x, 5.x) runs it, intern/mikktspace/mikktspace.hh, in float32 with the same
operation order, so that it agrees with Blender's `Mesh.calc_tangents()` to float rounding:

1. Corners are welded by value: one welded vertex per distinct (position, normal, uv), compared
   bit for bit as Blender's hash does (so +0.0 and -0.0 differ). Shared indices play no part.
2. Degenerate triangles (two corners at an equal position) are set aside; their corners copy the
   tangent space of the first healthy corner with the same welded vertex (the default below when
   there is none).
3. Per healthy triangle: the UV-space signed area decides the orientation (area > 0: orientation
   preserving, w = +1), and ∂P/∂s (eq. 18 of the thesis) gives the face tangent, normalised and
   signed so that it points along +s. A triangle whose UV area or ∂P/∂s or ∂P/∂t is zero
   (|x| <= FLT_MIN) is "group with any": it adds nothing, and takes the orientation of the first
   group that reaches it.
4. Triangles are neighbours across an edge whose two welded vertices they share in opposite
   directions (greedy in triangle order on non-manifold edges). Around each welded vertex, the
   corners reachable through neighbours of the same orientation form one group (the four rules:
   same position, normal, uv, orientation, and connected).
5. A group's tangent is the sum over its corners of the face tangent projected into the plane of
   the vertex normal and normalised, weighted by the corner angle measured in that plane (Blender
   uses Cycles' fast_acosf for the angle, as here), then normalised. The tangent is therefore
   orthogonal to the given normal. Every corner of the group gets it, w = ±1 of the group.
6. Corners in no group (of an unreached "group with any" triangle) get (1, 0, 0), w = -1.

mikktspace.c's angular-threshold split into subgroups never happens at the default 180°
(it needs two exactly opposite tangents in one group) and Blender's port dropped it; so do we.
The non-basic outputs of mikktspace.c (m_setTSpace: the "real" bitangent and the magnitudes
fMagS = |∂P/∂s|, fMagT = |∂P/∂t|, angle-weighted like the tangent) are in `TangentSpace`; they
do not feed the tangent or the sign, and glTF, Blender and normal maps use only tangent and sign.

Texel frames follow the convention the MikkTSpace header prescribes and Blender's baker
(RE_bake_normal_world_to_tangent) and Cycles' normal-map node use: tangent and normal are
interpolated with barycentrics and NOT renormalised, the bitangent is sign · cross(N, T) per
pixel, a tangent-space vector t maps to normalize(t.x T + t.y B + t.z N), and a baker uses the
exact inverse of that matrix (not its transpose). See `aobake.tangent.bent.texel_frames`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_F32 = np.float32


_FLT_MIN = np.finfo(np.float32).tiny  # FLT_MIN: mikktspace's not_zero() threshold


_PI_F = np.float32(3.1415926535897932)


@dataclass(frozen=True)
class TangentSpace:
    """MikkTSpace output per face corner (unindexed, as mikktspace.c returns it).

    tangent : (F, 3, 3) float32
        Unit tangent (along +s), orthogonal to the corner's normal; (1, 0, 0) where no group
        reached the corner, zero only if every contribution to its group was zero.
    sign : (F, 3) float32
        +1 where the corner's group preserves orientation (UV area > 0), else -1.
    bitangent : (F, 3, 3) float32
        mikktspace.c's "real" bitangent (along +t; not forced orthogonal to the tangent).
    mag_s, mag_t : (F, 3) float32
        Angle-weighted |∂P/∂s| and |∂P/∂t| (object units per UV unit).
    """

    tangent: np.ndarray
    sign: np.ndarray
    bitangent: np.ndarray
    mag_s: np.ndarray
    mag_t: np.ndarray

    def as_vec4(self) -> np.ndarray:
        """(F, 3, 4) float32: xyz tangent, w sign (glTF's TANGENT layout)."""
        return np.concatenate([self.tangent, self.sign[..., None]], axis=-1)


def mikktspace(positions, normals, uvs, faces) -> np.ndarray:
    """MikkTSpace tangents per face corner.

    positions : (V, 3), normals : (V, 3) unit shading normals, uvs : (V, 2), faces : (F, 3) int
        Triangles. Values are used as float32 (what Blender and glTF store).

    Returns (F, 3, 4) float32: xyz the unit tangent, w the handedness ±1, for corner j of face f
    at [f, j]; the bitangent of a glTF/Blender renderer is w · cross(normal, tangent).
    """
    return tangent_space(positions, normals, uvs, faces).as_vec4()


def tangent_space(positions, normals, uvs, faces) -> TangentSpace:
    """Everything mikktspace.c computes per corner (see the module docstring for the rules).

    Shapes as `mikktspace`; returns a `TangentSpace`.
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    v_pos = np.asarray(positions, dtype=_F32).reshape(-1, 3)
    scale = _unit_scale(v_pos)
    if scale != 1.0:  # a power of two: exact, so welding, ties and directions are as at unit size
        v_pos = (v_pos.astype(np.float64) * scale).astype(_F32)
    v_nrm = np.asarray(normals, dtype=_F32).reshape(-1, 3)
    v_tex = np.asarray(uvs, dtype=_F32).reshape(-1, 2)
    pos, nrm, tex = v_pos[faces], v_nrm[faces], v_tex[faces]  # (F, 3, 3), (F, 3, 3), (F, 3, 2)
    n_faces = len(faces)

    tangent = np.zeros((n_faces, 3, 3), _F32)
    tangent[..., 0] = 1
    bitangent = np.zeros((n_faces, 3, 3), _F32)
    bitangent[..., 1] = 1
    sign = np.full((n_faces, 3), -1, _F32)
    mag_s = np.ones((n_faces, 3), _F32)
    mag_t = np.ones((n_faces, 3), _F32)
    out = (tangent, sign, bitangent, mag_s, mag_t)
    if n_faces == 0:
        return TangentSpace(*out)

    weld = _weld(v_pos, v_nrm, v_tex)[faces]  # (F, 3) welded vertex of each corner
    degenerate = (_eq3(pos[:, 0], pos[:, 1]) | _eq3(pos[:, 0], pos[:, 2]) | _eq3(pos[:, 1], pos[:, 2]))
    good = np.flatnonzero(~degenerate)
    if len(good):
        _healthy(pos[good], nrm[good], tex[good], weld[good], out, good)
    bad = np.flatnonzero(degenerate)
    if len(bad) and len(good):
        _copy_to_degenerate(weld, good, bad, out)
    if scale != 1.0:  # |dP/ds| and |dP/dt| in the caller's units
        mag_s[:], mag_t[:] = (mag_s.astype(np.float64) / scale), (mag_t.astype(np.float64) / scale)
    return TangentSpace(*out)


UNSCALED = 2.0**16  # positions whose largest |coordinate| is within [1 / this, this] are used as given


def _unit_scale(pos) -> float:
    """The power of two bringing (V, 3) `pos`'s largest |coordinate| near 1 when outside [1 / UNSCALED,
    UNSCALED], else 1: float32 products of positions overflowed at x1e20 (numpy warnings)."""
    largest = float(np.abs(pos).max()) if pos.size else 0.0
    if largest == 0.0 or not np.isfinite(largest) or 1.0 / UNSCALED <= largest <= UNSCALED:
        return 1.0
    return 2.0 ** -math.frexp(largest)[1]


def _healthy(pos, nrm, tex, weld, out, good) -> None:
    """Tangent spaces of the healthy triangles `good` (their corner arrays given), into `out`."""
    face_t, face_b, orient, any_, ms, mt = _face_derivatives(pos, tex)
    neighbor = _neighbors(weld)
    group, group_orient = _groups(weld, neighbor, orient, any_)

    # angle of each corner in the plane of its normal, Blender's order: corner i uses the edges
    # to i+1 and i+2
    e1 = np.roll(pos, -1, axis=1) - pos
    e2 = np.roll(pos, -2, axis=1) - pos
    cos = _dot(_project(nrm, e1), _project(nrm, e2))
    angle = _fast_acos(np.clip(cos, _F32(-1), _F32(1)))  # (G, 3)
    contributes = ~any_[:, None] & (group >= 0)
    t_idx, c_idx = np.nonzero(contributes)  # (triangle, corner) in C order: the order of the sums
    g = group[t_idx, c_idx]
    a = angle[t_idx, c_idx][:, None]
    n = nrm[t_idx, c_idx]
    n_groups = len(group_orient)
    sums_t = np.zeros((n_groups, 3), _F32)
    np.add.at(sums_t, g, _project(n, face_t[t_idx]) * a)
    sums_b = np.zeros((n_groups, 3), _F32)
    np.add.at(sums_b, g, _project(n, face_b[t_idx]) * a)
    sums_m = np.zeros((n_groups, 3), _F32)  # angle * magS, angle * magT, angle
    np.add.at(sums_m, g, np.concatenate([a * ms[t_idx, None], a * mt[t_idx, None], a], axis=1))
    group_t = _normalize(sums_t)
    group_b = _normalize(sums_b)
    total = sums_m[:, 2:3]
    group_m = np.where(total > 0, sums_m[:, :2] / np.where(total > 0, total, 1), _F32(0))

    tangent, sign, bitangent, mag_s, mag_t = out
    rows, cols = np.nonzero(group >= 0)
    gg = group[rows, cols]
    f = good[rows]
    tangent[f, cols] = group_t[gg]
    bitangent[f, cols] = group_b[gg]
    sign[f, cols] = np.where(group_orient[gg], _F32(1), _F32(-1))
    mag_s[f, cols] = group_m[gg, 0]
    mag_t[f, cols] = group_m[gg, 1]


def _face_derivatives(pos, tex):
    """Per triangle: unit ∂P/∂s and ∂P/∂t (signed to point along +s, +t), orientation, the
    "group with any" flag, |∂P/∂s| and |∂P/∂t|. float32, the order of mikktspace.hh."""
    v1, v2, v3 = pos[:, 0], pos[:, 1], pos[:, 2]
    t1, t2, t3 = tex[:, 0], tex[:, 1], tex[:, 2]
    t21x, t21y = t2[:, 0] - t1[:, 0], t2[:, 1] - t1[:, 1]
    t31x, t31y = t3[:, 0] - t1[:, 0], t3[:, 1] - t1[:, 1]
    d1, d2 = v2 - v1, v3 - v1
    area = t21x * t31y - t21y * t31x  # twice the signed UV area
    v_os = t31y[:, None] * d1 - t21y[:, None] * d2  # eq. 18
    v_ot = (-t31x)[:, None] * d1 + t21x[:, None] * d2  # eq. 19
    orient = area > 0
    area_ok = np.abs(area) > _FLT_MIN
    len_os2, len_ot2 = _dot(v_os, v_os), _dot(v_ot, v_ot)
    f_s = np.where(orient, _F32(1), _F32(-1))
    len_os, len_ot = np.sqrt(len_os2), np.sqrt(len_ot2)
    with np.errstate(divide="ignore", invalid="ignore"):
        face_t = np.where((area_ok & (len_os2 > _FLT_MIN))[:, None], v_os * (f_s / len_os)[:, None], _F32(0))
        face_b = np.where((area_ok & (len_ot2 > _FLT_MIN))[:, None], v_ot * (f_s / len_ot)[:, None], _F32(0))
        abs_area = np.abs(area)
        mag_s = np.where(area_ok, len_os / abs_area, _F32(0))
        mag_t = np.where(area_ok, len_ot / abs_area, _F32(0))
    group_with_any = ~(area_ok & (len_os2 > _FLT_MIN) & (len_ot2 > _FLT_MIN))
    return face_t, face_b, orient, group_with_any, mag_s, mag_t


def _neighbors(weld) -> np.ndarray:
    """(G, 3) int64: triangle across edge i (corner i to i+1), -1 if none.

    Two triangles are neighbours across an edge they traverse in opposite directions. Where more
    than two triangles share an edge, each half-edge in triangle order takes the first later
    unmatched opposite one, as mikktspace's buildNeighbors does.
    """
    n = len(weld)
    a = weld.reshape(-1)
    b = np.roll(weld, -1, axis=1).reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    half = np.arange(3 * n)
    order = np.lexsort((half, hi, lo))
    lo_s, hi_s = lo[order], hi[order]
    start = np.flatnonzero(np.r_[True, (lo_s[1:] != lo_s[:-1]) | (hi_s[1:] != hi_s[:-1])])
    count = np.diff(np.r_[start, len(order)])
    neighbor = np.full(3 * n, -1, np.int64)
    pairs = start[count == 2]
    h0, h1 = order[pairs], order[pairs + 1]
    opposite = a[h0] == b[h1]  # same key, so a[h1] == b[h0] too
    h0, h1 = h0[opposite], h1[opposite]
    neighbor[h0], neighbor[h1] = h1 // 3, h0 // 3
    for s, c in zip(start[count > 2], count[count > 2]):  # non-manifold edges: rare, in order
        members = order[s:s + c]  # ascending half-edge index = (triangle, corner) order
        for i, hx in enumerate(members):
            if neighbor[hx] >= 0:
                continue
            for hy in members[i + 1:]:
                if neighbor[hy] < 0 and a[hx] == b[hy] and b[hx] == a[hy]:
                    neighbor[hx], neighbor[hy] = hy // 3, hx // 3
                    break
    return neighbor.reshape(n, 3)


def _groups(weld, neighbor, orient, any_):
    """Group of each corner, (G, 3) int64 (-1: none), and each group's orientation (bool).

    Around a welded vertex, corners connected through neighbours of equal orientation share a
    group (connected components). "Group with any" triangles make this order dependent (the
    first group to reach one sets its orientation), so the corners at their vertices are
    grouped by mikktspace's own sequential flood fill, in its order; the rest never meet them.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(weld)
    orient = orient.copy()
    affected = np.zeros(int(weld.max()) + 1, bool)
    affected[weld[any_].reshape(-1)] = True
    # links between corners at one vertex across each neighbour edge: corner i of t sits on its
    # edges i and i-1; across edge i (vertex i -> i+1) the neighbour u has the same two vertices
    t, e = np.nonzero(neighbor >= 0)
    u = neighbor[t, e]
    keep = (t < u) & (orient[t] == orient[u]) & ~any_[t] & ~any_[u]
    t, e, u = t[keep], e[keep], u[keep]
    links = []
    for corner in (e, (e + 1) % 3):  # the edge's two corners in t
        v = weld[t, corner]
        j = np.argmax(weld[u] == v[:, None], axis=1)
        ok = ~affected[v]
        links.append((3 * t[ok] + corner[ok], 3 * u[ok] + j[ok]))
    src = np.concatenate([s for s, _ in links])
    dst = np.concatenate([d for _, d in links])
    graph = coo_matrix((np.ones(len(src), np.int8), (src, dst)), shape=(3 * n, 3 * n))
    _, label = connected_components(graph, directed=False)
    label = label.reshape(n, 3)
    plain = ~affected[weld]  # corners whose vertex meets no "group with any" triangle
    group = np.full((n, 3), -1, np.int64)
    used, group[plain] = np.unique(label[plain], return_inverse=True)
    first_t = np.zeros(len(used), np.int64)
    first_t[group[plain]] = np.nonzero(plain)[0]
    group_orient = list(orient[first_t])
    if affected.any():
        _flood_fill(weld, neighbor, orient, any_, affected, group, group_orient)
    return group, np.asarray(group_orient, bool)


def _flood_fill(weld, neighbor, orient, any_, affected, group, group_orient) -> None:
    """mikktspace's build4RuleGroups/assignRecur over the corners at `affected` vertices."""
    for t, i in zip(*np.nonzero(affected[weld])):
        if any_[t] or group[t, i] >= 0:
            continue
        gid = len(group_orient)
        g_orient = bool(orient[t])
        group_orient.append(g_orient)
        group[t, i] = gid
        v = weld[t, i]
        stack = [neighbor[t, i], neighbor[t, (i - 1) % 3]]
        while stack:
            u = stack.pop()
            if u < 0:
                continue
            j = int(np.flatnonzero(weld[u] == v)[0])
            if group[u, j] >= 0:
                continue
            if any_[u] and (group[u] < 0).all():
                orient[u] = g_orient  # the first group to reach it decides
            if bool(orient[u]) != g_orient:
                continue
            group[u, j] = gid
            stack += [neighbor[u, j], neighbor[u, (j - 1) % 3]]


def _copy_to_degenerate(weld, good, bad, out) -> None:
    """Corners of degenerate triangles copy the first healthy corner with their welded vertex."""
    good_w = weld[good].reshape(-1)
    keys, first = np.unique(good_w, return_index=True)  # first healthy corner, C order
    bad_w = weld[bad].reshape(-1)
    at = np.minimum(np.searchsorted(keys, bad_w), len(keys) - 1)
    found = keys[at] == bad_w
    src = first[at[found]]
    src_f, src_c = good[src // 3], src % 3
    dst = np.flatnonzero(found)
    dst_f, dst_c = bad[dst // 3], dst % 3
    for a in out:
        a[dst_f, dst_c] = a[src_f, src_c]


def _weld(pos, nrm, tex) -> np.ndarray:
    """(V,) int64: one id per distinct (position, normal, uv) bit pattern of the vertices (a
    corner's values are its vertex's, so welding vertices welds corners)."""
    key = np.ascontiguousarray(np.concatenate([pos, nrm, tex], axis=1))
    _, inverse = np.unique(key.view(np.dtype((np.void, 32))).reshape(-1), return_inverse=True)
    return inverse.reshape(-1)


def _eq3(a, b) -> np.ndarray:
    return (a == b).all(axis=-1)


def _dot(a, b) -> np.ndarray:
    """Dot product over the last axis in C's order ((x + y) + z), in the inputs' dtype."""
    return (a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]) + a[..., 2] * b[..., 2]


def _normalize(v) -> np.ndarray:
    """mikk float3::normalize: v * (1 / |v|), zero vectors unchanged."""
    length = np.sqrt(_dot(v, v))
    with np.errstate(divide="ignore"):
        inv = np.where(length != 0, _F32(1) / length, _F32(1)).astype(v.dtype)
    return v * inv[..., None]


def _project(n, v) -> np.ndarray:
    """mikk project(): v minus its component along n, normalised."""
    return _normalize(v - n * _dot(n, v)[..., None])


def _fast_acos(x) -> np.ndarray:
    """Cycles' fast_acosf (max error 4.5e-5 rad), the corner-angle weight Blender uses."""
    f = np.abs(x)
    m = np.where(f < 1, _F32(1) - (_F32(1) - f), _F32(1))
    poly = _F32(1.5707963267) + m * (_F32(-0.213300989) + m * (_F32(0.077980478) + m * _F32(-0.02164095)))
    a = np.sqrt(_F32(1) - m) * poly
    return np.where(x < 0, _PI_F - a, a)


def vertex_tangents(corner_tangents, faces):
    """Per-vertex TANGENT, splitting a vertex only where its corners got different tangents.

    corner_tangents : (F, 3, 4) float, from `mikktspace`; faces : (F, 3) int indexing V vertices.

    Returns
    -------
    vertex_map : (V',) int64
        Input vertex each output vertex copies (carry positions, normals, uvs with it).
    faces : (F, 3) int64
        The same triangles over the output vertices.
    tangents : (V', 4) float32
        glTF TANGENT (xyz unit, w = ±1).

    Corners are compared bit for bit in float32: corners in one MikkTSpace group carry the very
    same value, so a vertex splits only where its corners are in different groups. (Blender's
    glTF exporter dedups loops the same way, np.unique over all attributes, but after rounding
    tangents to a few decimals, so it can merge two nearly equal tangents that this keeps.)
    Output vertices are ordered by input vertex, then by tangent; a mesh without splits keeps
    its vertex order (unused vertices are dropped).
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    vertex = faces.reshape(-1)
    tan = np.ascontiguousarray(np.asarray(corner_tangents, dtype=_F32).reshape(-1, 4))
    bits = tan.view(np.uint32)
    order = np.lexsort((bits[:, 3], bits[:, 2], bits[:, 1], bits[:, 0], vertex))
    v_s, b_s = vertex[order], bits[order]
    new = np.r_[True, (v_s[1:] != v_s[:-1]) | (b_s[1:] != b_s[:-1]).any(axis=1)]
    index = np.cumsum(new) - 1  # output vertex of each sorted corner
    inverse = np.empty_like(index)
    inverse[order] = index
    first = order[new]
    return vertex[first], inverse.reshape(-1, 3), tan[first]
