"""A glTF/GLB read as a document: every triangle primitive the default scene instances, in world
space, with an exact map from the flattened mesh back to (node, primitive, vertex).

trimesh flattens a scene into meshes and forgets where each triangle came from, so the asset
could only be rebuilt from the flattened mesh (one node, one material). Here the document is
kept as it is (gltfspec decodes its accessors as the specification says: normalized integers,
sparse substitutions), and `flatten` lays the instanced primitives end to end, remembering for
each face its piece and triangle and for each vertex its piece and local vertex, so that a
writer (exchange.gltfwrite) can put the bake back into the document it came from.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..maps import unit
from ..mesh import Mesh, crease_split_normals, kept_faces, size_problem
from ..paths import check_regular
from .gltfspec import decode_accessor, item, load_buffer, read_container, required_extension_problem

TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN = 4, 5, 6


@dataclass(frozen=True)
class Piece:
    """One triangle primitive as one node instances it.

    node, mesh, primitive : indices into the document
    world : (4, 4) float64 node-to-world matrix
    material : int or None
    positions : (n, 3) float64, local (default morph weights applied)
    normals : (n, 3) float64 local, or None when the primitive has none
    uvs : {set: (n, 2) float64}, TEXCOORD_set as stored (glTF convention, v down)
    triangles : (T, 3) int64 local vertex indices, the file's winding (strips and fans expanded)
    attributes : names of the primitive's attributes
    """

    node: int
    mesh: int
    primitive: int
    world: np.ndarray
    material: int | None
    positions: np.ndarray
    normals: np.ndarray | None
    uvs: dict
    triangles: np.ndarray
    attributes: tuple

    @property
    def flipped(self) -> bool:
        """A mirroring transform: the flattened faces are wound the other way."""
        return bool(np.linalg.det(self.world[:3, :3]) < 0)

    def label(self, doc: dict) -> str:
        name = doc.get("nodes", [])[self.node].get("name")
        return f"node {self.node}{f' ({name})' if name else ''} mesh {self.mesh} primitive {self.primitive}"


@dataclass(frozen=True)
class GltfAsset:
    """path, the JSON document, the bytes of each buffer, and the pieces of the default scene."""

    path: str
    doc: dict
    buffers: tuple
    pieces: tuple

    def uv_sets(self) -> list[int]:
        """The TEXCOORD sets every piece has (sorted)."""
        common = set.intersection(*(set(p.uvs) for p in self.pieces)) if self.pieces else set()
        return sorted(common)

    def lacking(self, uv_set: int) -> list[Piece]:
        return [p for p in self.pieces if uv_set not in p.uvs]


def read_asset(path: str) -> GltfAsset:
    """The glTF/GLB at `path` with its triangle pieces. InputError naming the file for bytes
    that are not glTF, a required extension aobake cannot decode, or no triangles."""
    check_regular(path)
    doc, glb_blob = read_container(path)
    problem = required_extension_problem(doc)
    if problem:
        raise InputError(f"{path}: {problem}")
    buffers = tuple(load_buffer(path, doc, glb_blob, i) for i in range(len(doc.get("buffers", []))))
    try:
        pieces = tuple(_pieces(path, doc, buffers))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{path}: cannot read the scene ({type(exc).__name__}: {exc})") from None
    if not pieces:
        raise InputError(f"{path}: no triangles in file")
    return GltfAsset(path, doc, buffers, pieces)


def node_matrix(node: dict) -> np.ndarray:
    """(4, 4) local matrix of a node: `matrix` (column-major) or T * R * S."""
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    x, y, z, w = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = r * np.asarray(node.get("scale", [1.0, 1.0, 1.0]), dtype=np.float64)[None, :]
    m[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    return m


def scene_nodes(doc: dict) -> list[tuple[int, np.ndarray]]:
    """(node, world matrix) of every node the default scene reaches, depth first, parents first.
    Without a `scene`, the first scene; without scenes, every root node."""
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes", [])
    if scenes:
        roots = list(scenes[doc.get("scene", 0)].get("nodes", []))
    else:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    out, seen = [], set()
    stack = [(r, np.eye(4)) for r in reversed(roots)]
    while stack:
        index, parent = stack.pop()
        if index in seen:  # a cycle or a node reached twice: the spec forbids both
            continue
        seen.add(index)
        world = parent @ node_matrix(nodes[index])
        out.append((index, world))
        stack += [(c, world) for c in reversed(nodes[index].get("children", []))]
    return out


def _pieces(path: str, doc: dict, buffers):
    for node_index, world in scene_nodes(doc):
        node = doc["nodes"][node_index]
        if node.get("mesh") is None:
            continue
        mesh = item(path, doc.get("meshes"), node["mesh"], "mesh")
        weights = node.get("weights", mesh.get("weights"))
        for p, prim in enumerate(mesh.get("primitives", [])):
            piece = _piece(path, doc, buffers, node_index, node["mesh"], p, prim, world, weights)
            if piece is not None:
                yield piece


def _piece(path, doc, buffers, node, mesh, p, prim, world, weights) -> Piece | None:
    mode = prim.get("mode", TRIANGLES)
    attrs = prim.get("attributes", {})
    if mode not in (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN) or "POSITION" not in attrs:
        return None

    def values(index):  # float32, as a renderer decodes attributes (normalized integers too)
        return decode_accessor(doc, buffers, index, path).astype(np.float32).astype(np.float64)

    positions = values(attrs["POSITION"])
    for w, target in zip(weights or [], prim.get("targets", [])):
        if w and "POSITION" in target:  # the rest pose a viewer shows: default morph weights applied
            positions = positions + w * values(target["POSITION"])
    n = len(positions)
    if prim.get("indices") is not None:
        indices = decode_accessor(doc, buffers, prim["indices"], path, keep_integers=True).reshape(-1)
    else:
        indices = np.arange(n)
    if len(indices) and (indices.min() < 0 or indices.max() >= n):
        raise InputError(f"{path}: mesh {mesh} primitive {p}: indices out of range ({n} vertices)")
    triangles = expand(indices, mode)
    if not len(triangles):
        return None
    normals = values(attrs["NORMAL"]) if "NORMAL" in attrs else None
    uvs = {int(k[9:]): values(v) for k, v in attrs.items() if k.startswith("TEXCOORD_") and k[9:].isdigit()}
    return Piece(node, mesh, p, world, prim.get("material"), positions, normals, uvs, triangles, tuple(attrs))


def expand(indices: np.ndarray, mode: int) -> np.ndarray:
    """(T, 3) int64 triangles of an index list drawn as TRIANGLES, TRIANGLE_STRIP or TRIANGLE_FAN
    (glTF 2.0, 3.7.2.1: strip p_i = v_i, v_(i+1+i%2), v_(i+2-i%2); fan p_i = v_(i+1), v_(i+2), v_0)."""
    indices = np.asarray(indices, dtype=np.int64)
    if mode == TRIANGLES:
        return indices[: len(indices) // 3 * 3].reshape(-1, 3)
    t = np.arange(max(len(indices) - 2, 0))
    if mode == TRIANGLE_STRIP:
        return np.stack([indices[t], indices[t + 1 + t % 2], indices[t + 2 - t % 2]], axis=1)
    return np.stack([indices[t + 1], indices[t + 2], np.full_like(t, indices[0])], axis=1)


@dataclass(frozen=True)
class Flat:
    """The pieces of a GltfAsset laid end to end in world space, and where each part came from.

    asset : GltfAsset          what was flattened
    mesh : Mesh                the validated mesh that is baked (faces kept by mesh.kept_faces;
                               vertices split at creases where the file has no normals)
    face_piece, face_tri : (F,) int64   piece and triangle of each mesh face
    vertex_piece, vertex_local : (V,) int64   piece and local vertex of each mesh vertex
    uv_set : int or None       the TEXCOORD set in mesh.uv (None: some piece lacks it)
    """

    asset: GltfAsset
    mesh: Mesh
    face_piece: np.ndarray
    face_tri: np.ndarray
    vertex_piece: np.ndarray
    vertex_local: np.ndarray
    uv_set: int | None


def flatten(asset: GltfAsset, uv_set: int = 0) -> Flat:
    """The asset's pieces as one world-space Mesh with TEXCOORD_uv_set as its UVs (OBJ convention,
    v = 1 - v_glTF), or no UVs when a piece lacks that set. InputError as mesh validation says."""
    path, pieces = asset.path, asset.pieces
    vertices, normals, uv, faces = [], [], [], []
    offset = 0
    for piece in pieces:
        m = piece.world
        with np.errstate(invalid="ignore", over="ignore"):
            vertices.append(piece.positions @ m[:3, :3].T + m[:3, 3])
        if piece.normals is not None:
            normals.append(piece.normals @ np.linalg.inv(m[:3, :3]))  # inverse-transpose, row vectors
        if uv_set in piece.uvs:
            gl = piece.uvs[uv_set]
            uv.append(np.column_stack([gl[:, 0], 1.0 - gl[:, 1]]))
        faces.append((piece.triangles[:, ::-1] if piece.flipped else piece.triangles) + offset)
        offset += len(piece.positions)
    counts = [len(p.positions) for p in pieces]
    v = np.concatenate(vertices)
    f = np.concatenate(faces)
    face_piece = np.repeat(np.arange(len(pieces)), [len(p.triangles) for p in pieces])
    face_tri = np.concatenate([np.arange(len(p.triangles)) for p in pieces])
    vertex_piece = np.repeat(np.arange(len(pieces)), counts)
    vertex_local = np.concatenate([np.arange(c) for c in counts])
    _check(path, v, f)
    keep = kept_faces(v, f)
    if not keep.any():
        raise InputError(f"{path}: mesh has no area (all {len(f)} faces are degenerate)")
    f, face_piece, face_tri = f[keep], face_piece[keep], face_tri[keep]
    used = np.unique(f)  # vertices no kept face uses would count in bounds and UV checks
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    v, f, vertex_piece, vertex_local = v[used], remap[f], vertex_piece[used], vertex_local[used]
    n = unit(np.concatenate(normals)[used]) if len(normals) == len(pieces) else None
    if n is not None and not (np.isfinite(n).all() and (np.linalg.norm(n, axis=1) > 0).all()):
        n = None
    t = np.concatenate(uv)[used] if len(uv) == len(pieces) else None
    if t is not None and not np.isfinite(t).all():
        t = None
    if n is None:
        v, f, n, source = crease_split_normals(v, f)
        vertex_piece, vertex_local = vertex_piece[source], vertex_local[source]
        t = t[source] if t is not None else None
    mesh = Mesh(v, f, n, t, (path,))
    return Flat(asset, mesh, face_piece, face_tri, vertex_piece, vertex_local, uv_set if t is not None else None)


def _check(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    used = np.unique(faces)
    bad = ~np.isfinite(vertices[used]).all(axis=1)
    if bad.any():
        raise InputError(f"{path}: {int(bad.sum())} vertices have non-finite coordinates (NaN or inf)")
    problem = size_problem(vertices[used])
    if problem:
        raise InputError(f"{path}: {problem}")


def referenced_files(path: str) -> list[str]:
    """The files a glTF/GLB names by relative URI (buffers, images), as paths beside it; [] for
    anything that is not a readable glTF (the reader reports that)."""
    try:
        doc, _ = read_container(path)
    except (InputError, OSError):
        return []
    from urllib.parse import unquote

    uris = [b.get("uri") for b in doc.get("buffers", []) + doc.get("images", []) if isinstance(b, dict)]
    return [os.path.join(os.path.dirname(path), unquote(u)) for u in uris
            if isinstance(u, str) and u and not u.startswith("data:")]


def is_gltf(path) -> bool:
    return os.path.splitext(os.fspath(path))[1].lower() in (".gltf", ".glb")
