"""What a bake puts back into each glTF primitive, per triangle corner: the UV set baked into
and, where the primitive lacks one, a MikkTSpace TANGENT.  [pure: numpy]

A primitive's vertices carry one value per attribute; an atlas aobake made cuts charts where
the file's vertices do not, so the primitive is split into as many vertices as distinct
(vertex, new UV, new tangent) corners it has (`split_corners`), and every attribute of the
primitive (morph targets too) is copied along that split by the writer (exchange.gltfwrite).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..tangent.mikktspace import mikktspace
from .gltfasset import Flat, GltfAsset, Piece


@dataclass(frozen=True)
class CornerData:
    """New per-corner values of one primitive (the first piece that instances it).

    piece : Piece
    uv : (T, 3, 2) float32 or None   the new UV set (glTF convention), None when the bake used a set the file has
    tangent : (T, 3, 4) float32 or None   MikkTSpace TANGENT, None when none is added
    """

    piece: Piece
    uv: np.ndarray | None
    tangent: np.ndarray | None

    @property
    def changes(self) -> bool:
        return self.uv is not None or self.tangent is not None


def to_gl(uv: np.ndarray) -> np.ndarray:
    """glTF-convention UVs (v down) of OBJ-convention ones (v up), float32."""
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([uv[..., 0], 1.0 - uv[..., 1]], axis=-1).astype(np.float32)


def first_instances(asset: GltfAsset) -> dict[tuple[int, int], int]:
    """{(mesh, primitive): index of the first piece instancing it}."""
    first: dict[tuple[int, int], int] = {}
    for i, piece in enumerate(asset.pieces):
        first.setdefault((piece.mesh, piece.primitive), i)
    return first


def atlas_corner_uvs(asset: GltfAsset, flat: Flat, atlas_uv: np.ndarray, atlas_faces: np.ndarray) -> list:
    """Per piece, (T, 3, 2) float32 glTF-convention UVs of the atlas at each triangle corner.

    atlas_uv : (W, 2) OBJ convention; atlas_faces : (F, 3), one per flat.mesh face, same order.
    Corners of triangles the bake dropped (degenerate or repeated) take a UV their vertex has
    elsewhere in the piece, else (0, 0): they have no area, nothing samples them.
    """
    corners = to_gl(atlas_uv[atlas_faces])  # (F, 3, 2)
    local = flat.vertex_local[flat.mesh.faces]  # (F, 3) the file's vertex at each mesh corner
    out = []
    for p, piece in enumerate(asset.pieces):
        uv = np.full((len(piece.triangles), 3, 2), np.nan, dtype=np.float32)
        mine = np.flatnonzero(flat.face_piece == p)
        tri = piece.triangles[flat.face_tri[mine]]  # (k, 3)
        # which mesh corner is each file corner: a mirror reverses the winding, and a reader of
        # strips and fans may start its triangles at another corner
        which = np.argmax(tri[:, :, None] == local[mine][:, None, :], axis=2)
        uv[flat.face_tri[mine]] = np.take_along_axis(corners[mine], which[:, :, None], axis=1)
        out.append(_fill_dropped(uv, piece.triangles))
    return out


def _fill_dropped(uv: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    missing = np.isnan(uv[..., 0])
    if not missing.any():
        return uv
    vertex = triangles.reshape(-1)
    flat_uv = uv.reshape(-1, 2)
    have = ~missing.reshape(-1)
    known = np.zeros((int(vertex.max()) + 1, 2), dtype=np.float32)
    known[vertex[have]] = flat_uv[have]
    flat_uv[~have] = known[vertex[~have]]
    return flat_uv.reshape(uv.shape)


def piece_tangents(piece: Piece, uv_gl: np.ndarray) -> np.ndarray:
    """(T, 3, 4) float32 MikkTSpace TANGENT of a piece's triangles in its local space, on the
    corner UVs `uv_gl` (T, 3, 2), flipped to v up as glTF readers do before MikkTSpace."""
    t = piece.triangles
    assert piece.normals is not None
    faces = np.arange(3 * len(t)).reshape(-1, 3)
    uv = np.asarray(uv_gl, dtype=np.float32).reshape(-1, 2)
    uv_obj = np.column_stack([uv[:, 0], np.float32(1.0) - uv[:, 1]])
    tangents = mikktspace(piece.positions[t].reshape(-1, 3), piece.normals[t].reshape(-1, 3), uv_obj, faces)
    zero = ~(np.abs(tangents[..., :3]).max(axis=-1) > 0)
    if zero.any():  # a group degenerate in UV space: glTF requires unit tangents, any orthogonal one
        n = piece.normals[t][zero]
        axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]
        c = np.cross(n, axis)
        c /= np.linalg.norm(c, axis=1, keepdims=True)
        tangents[zero] = np.column_stack([c, np.ones(len(c))]).astype(np.float32)
    return tangents


def world_frames(flat: Flat, atlas_uv: np.ndarray, atlas_faces: np.ndarray, new_set: bool,
                 fallback: np.ndarray) -> np.ndarray:
    """(F, 3, 4) float32 TANGENT at each mesh face corner, in world space, as the round-tripped
    GLB holds it: the file's own where a primitive has one (B is expressed in the asset's frame),
    the MikkTSpace one the writer adds where it has NORMAL (corner_data), else `fallback`'s
    (pipeline's atlas tangents; a client computes its own there).

    A tangent is a surface direction: it maps by the node's matrix, and a mirror flips w.
    """
    from .gltfspec import decode_accessor

    asset = flat.asset
    out = np.array(fallback, dtype=np.float32, copy=True)
    first = first_instances(asset)
    uvs = atlas_corner_uvs(asset, flat, atlas_uv, atlas_faces) if new_set else None
    local = flat.vertex_local[flat.mesh.faces]
    for p, piece in enumerate(asset.pieces):
        mine = np.flatnonzero(flat.face_piece == p)
        if not len(mine):
            continue
        if "TANGENT" in piece.attributes:
            index = asset.doc["meshes"][piece.mesh]["primitives"][piece.primitive]["attributes"]["TANGENT"]
            corner = decode_accessor(asset.doc, asset.buffers, index, asset.path)[local[mine]]
        elif piece.normals is not None:
            src = asset.pieces[first[(piece.mesh, piece.primitive)]]  # the instance whose UVs the file holds
            baked = uvs[first[(piece.mesh, piece.primitive)]] if uvs is not None else \
                src.uvs[flat.uv_set][src.triangles].astype(np.float32)
            per_file_corner = piece_tangents(piece, baked)[flat.face_tri[mine]]
            tri = piece.triangles[flat.face_tri[mine]]
            which = np.argmax(local[mine][:, :, None] == tri[:, None, :], axis=2)  # file corner of each mesh corner
            corner = np.take_along_axis(per_file_corner, which[:, :, None], axis=1).astype(np.float64)
        else:
            continue
        m = piece.world[:3, :3]
        xyz = corner[..., :3] @ m.T
        xyz /= np.maximum(np.linalg.norm(xyz, axis=-1, keepdims=True), 1e-300)
        w = np.where(corner[..., 3] < 0, -1.0, 1.0) * (-1.0 if piece.flipped else 1.0)
        out[mine] = np.concatenate([xyz, w[..., None]], axis=-1).astype(np.float32)
    return out


def corner_data(flat: Flat, atlas_uv: np.ndarray, atlas_faces: np.ndarray, new_set: bool,
                tangents: bool) -> list[CornerData]:
    """What changes in each primitive (one entry per (mesh, primitive), its first instance).

    new_set : the atlas is aobake's (its UVs become a new TEXCOORD set); else the bake used
        TEXCOORD_flat.uv_set, which stays as it is.
    tangents : add TANGENT (from the baked UVs) to primitives with NORMAL and no TANGENT.
    """
    asset = flat.asset
    uvs = atlas_corner_uvs(asset, flat, atlas_uv, atlas_faces) if new_set else None
    out = []
    for i in first_instances(asset).values():
        piece = asset.pieces[i]
        uv = uvs[i] if uvs is not None else None
        tangent = None
        if tangents and "TANGENT" not in piece.attributes and piece.normals is not None:
            baked = uv if uv is not None else piece.uvs[flat.uv_set][piece.triangles].astype(np.float32)
            tangent = piece_tangents(piece, baked)
        out.append(CornerData(piece, uv, tangent))
    return out


def split_corners(triangles: np.ndarray, *corner_values) -> tuple[np.ndarray, np.ndarray, list]:
    """Vertices for distinct (vertex, values...) corners.

    triangles : (T, 3) int64 local vertices; corner_values : (T, 3, k) float32 arrays (or None).

    Returns (source (V',) int64: the original vertex of each new one, triangles (T, 3) over the new
    vertices, [(V', k) values per new vertex for each of corner_values]). Corners are compared bit
    for bit; a primitive whose corners agree at every vertex keeps one vertex per used vertex.
    """
    vertex = triangles.reshape(-1).astype(np.int64)
    values = [np.ascontiguousarray(v, dtype=np.float32).reshape(len(vertex), -1)
              for v in corner_values if v is not None]
    key = np.column_stack([vertex[:, None]] + [v.view(np.uint32).astype(np.int64) for v in values])
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    return vertex[first], inverse.reshape(-1, 3), [v[first] for v in values]
