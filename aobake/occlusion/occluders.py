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
  triangle-to-triangle distances, aobake.occlusion.proximity).

`aobake.trace` turns an `OccludingSet` into an Embree scene; the high-to-low bake builds
one from its source mesh the same way (`occluding_sets` takes any "baked" triangles).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from ..errors import Field, SettingError
from ..exchange.manifest import sha256_file
from ..exchange.meshfile import mesh_parts, read_mesh
from ..mesh import Mesh
from .proximity import box_gaps, far_triangles, triangle_boxes

FACE_CHUNK = 1 << 18  # faces per block of origin_lift_bound (bounds its (k, 3, 3, 3) differences)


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

    parts : (labels (F,), names) of the input meshes (aobake.exchange.meshfile.mesh_parts), needed for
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
        occ = read_mesh([path])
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
        highest = float(mesh.vertices[:, 1].max())
        if ground > highest:  # every point lies inside the solid ground: F = 0 everywhere, silently
            raise SettingError(Field("ground_height"), f" {ground:g} is above the whole mesh (its highest y is "
                               f"{highest:g}): every point would lie inside the solid ground; give a height at "
                               "or below the mesh", owner=type(settings))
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

    aobake.surface.ray_origins moves a point to the smooth surface of the vertex normals, by
    -sum_k b_k min(0, (p - v_k).n_k) n_k, whose length is at most max_jk |(v_j - v_k).n_k|
    (linear in p, so largest at a corner), then lifts it by `lift` along the face normal.
    """
    out = np.empty(len(faces))
    for s in range(0, len(faces), FACE_CHUNK):
        corners = mesh.faces[faces[s:s + FACE_CHUNK]]
        v, n = mesh.vertices[corners], mesh.normals[corners]  # (k, 3, 3)
        rel = np.abs(np.einsum("kjid,kid->kji", v[:, :, None, :] - v[:, None, :, :], n))  # |(v_j - v_i).n_i|
        out[s:s + FACE_CHUNK] = rel.reshape(len(corners), -1).max(axis=1)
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
