"""Mesh files read through trimesh, one loader per format, into one validated `Mesh`.

OBJ text is decoded and cleaned first (exchange.obj), glTF/GLB is checked against the spec
(exchange.gltfspec); the rest go to trimesh as they are. Every file a mesh names (MTL, textures,
glTF buffers) is opened through a resolver that reads regular files only.
"""

from __future__ import annotations

import io
import logging
import os
import threading
from collections import OrderedDict

import numpy as np

from ..errors import InputError
from ..maps import unit
from ..mesh import Mesh, validate, warn_if_inverted
from ..paths import check_regular
from ..topology import crease_split_normals, degenerate_faces
from .gltfspec import spec_glb
from .obj import clean_obj_text, obj_needs_cleaning, read_text, utf8_resolver
from .ply import read_polygon_ply, tristrip_faces

log = logging.getLogger("aobake")


SUFFIXES = (".obj", ".ply", ".stl", ".off", ".gltf", ".glb")
READS_KEPT = 2  # files whose pieces stay parsed (read_pieces)
_reads: OrderedDict = OrderedDict()
_reads_lock = threading.Lock()


def read_mesh(paths) -> Mesh:
    """Read every file in `paths` (scenes flattened with their transforms) into one Mesh.

    Raises InputError naming the file for anything that cannot be baked.
    """
    parts = [_read_file(os.fspath(p)) for p in paths]
    if not parts:
        raise InputError("no mesh given")
    vertices, faces, normals, uv = concat_pieces(parts)
    has_normals = normals is not None
    if has_normals:
        mesh = Mesh(vertices, faces, unit(normals), uv, tuple(map(str, paths)))
    else:
        vertices, faces, normals, keep = crease_split_normals(vertices, faces)
        mesh = Mesh(vertices, faces, normals, uv[keep] if uv is not None else None, tuple(map(str, paths)))
    warn_if_inverted(mesh)
    return mesh


def _read_file(path: str):
    """One file -> (vertices, faces, normals or None, uv or None), validated, in world space."""
    return validate(path, *concat_pieces(read_pieces(path)))


def _obj_scene(trimesh, path: str):
    """An OBJ's scene: its text decoded in any encoding and cleaned of what trimesh misreads."""
    text = read_text(path)
    if obj_needs_cleaning(text):
        text = clean_obj_text(text)
    return trimesh.load(io.BytesIO(text.encode("utf-8")), file_type="obj", force="scene", process=False,
                        resolver=regular_file_resolver(path, utf8_resolver(path)))


def _glb_scene(trimesh, path: str, glb: bytes):
    """A glTF/GLB's scene from exchange.gltfspec's GLB of it (the file made to follow the spec)."""
    return trimesh.load(io.BytesIO(glb), file_type="glb", force="scene", process=False,
                        resolver=regular_file_resolver(path))


def _any_scene(trimesh, path: str):
    """PLY, STL, OFF (and a glTF that gltfspec leaves alone): trimesh reads the file as it is."""
    return trimesh.load(path, force="scene", process=False, resolver=regular_file_resolver(path))


def read_pieces(path: str, names: list | None = None) -> list[tuple]:
    """One file's triangle pieces in world space, as stored: no welding, no validation.

    Returns a list of (vertices (V, 3) float64, faces (F, 3) int64, normals (V, 3) or None,
    uv (V, 2) or None), one per scene-graph node holding triangles, read-only. InputError names
    the file when it is missing, has an unsupported extension, cannot be parsed or holds no
    triangles. names : a list that receives each piece's scene-graph node name, when given.

    A bake reads a file more than once (its mesh, then its parts for --texel-density NAME=D or
    same-mesh self-occlusion): it is parsed once while its absolute path, device, inode, size
    and modification and change times stay the same, and the last READS_KEPT files are kept
    (forget_reads drops them)."""
    check_regular(path)  # before opening: a FIFO blocks a reader, a link to /dev/zero never ends
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    with _reads_lock:
        found = _reads.get(key)
        if found is not None:
            _reads.move_to_end(key)
    if found is None:
        found = _parsed_pieces(path)
        with _reads_lock:
            _reads[key] = found
            while len(_reads) > READS_KEPT:
                _reads.popitem(last=False)
    if names is not None:
        names += found[1]
    return list(found[0])


def forget_reads() -> None:
    """Drop the kept files' pieces (a batch, between assets: a 2M-triangle mesh's are ~100 MB)."""
    with _reads_lock:
        _reads.clear()


def _parsed_pieces(path: str) -> tuple[list, list]:
    """(read_pieces' pieces, their node names) of the file at `path`, parsed, arrays read-only."""
    import trimesh

    suffix = os.path.splitext(path)[1].lower()
    if suffix not in SUFFIXES:
        raise InputError(f"{path}: unsupported extension {suffix or '(none)'!r}; use one of {', '.join(SUFFIXES)}")
    glb = spec_glb(path) if suffix in (".gltf", ".glb") and os.access(path, os.R_OK) else None
    try:
        if suffix == ".obj":
            scene = _obj_scene(trimesh, path)
        elif suffix == ".ply" and (polygons := read_polygon_ply(path)) is not None:
            return _read_only([polygons]), [os.path.basename(path)]  # mixed sizes: trimesh rejects a valid file
        elif glb is not None:
            scene = _glb_scene(trimesh, path, glb)
        else:
            scene = _any_scene(trimesh, path)
    except PermissionError:
        raise InputError(f"{path}: permission denied") from None
    except Exception as exc:  # trimesh raises anything from ValueError to IndexError on bad bytes
        raise InputError(f"{path}: cannot read mesh ({type(exc).__name__}: {_first_line(exc)})") from None
    if not isinstance(scene, trimesh.Scene):  # force="scene" promises one
        raise InputError(f"{path}: cannot read mesh (trimesh returned {type(scene).__name__})")
    pieces, names = [], []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        strips = tristrip_faces(geom.metadata.get("_ply_raw")) if suffix == ".ply" else None
        if strips is not None and not isinstance(geom, trimesh.Trimesh):  # trimesh reads no tristrips
            geom = trimesh.Trimesh(np.asarray(geom.vertices), strips, process=False)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        pieces.append(_flatten_piece(geom, np.asarray(transform, dtype=np.float64)))
        names.append(str(node))
    if not pieces:
        raise InputError(f"{path}: no triangles in file")
    return _read_only(pieces), names


def _read_only(pieces: list[tuple]) -> list[tuple]:
    """The pieces with every array made read-only: a kept read is shared."""
    for piece in pieces:
        for a in piece:
            if isinstance(a, np.ndarray):
                a.flags.writeable = False
    return pieces


def regular_file_resolver(path: str, resolver=None):
    """`resolver` (trimesh's resolver of the files a mesh file names: MTL, textures, glTF buffers;
    by default a FilePathResolver of `path`) reading regular files only: a FIFO or a link to a
    device named by a mesh would hang its loading."""
    import trimesh

    resolver = resolver if resolver is not None else trimesh.resolvers.FilePathResolver(path)
    get = resolver.get

    def regular_get(name: str):
        for candidate in (name.strip(), name.strip().lstrip("/"), os.path.split(name)[-1]):
            try:
                target = str(resolver.absolute(candidate))
            except (ValueError, AttributeError):
                continue
            if os.path.lexists(target):
                check_regular(target, f" (named by {path})")
                break
        return get(name)

    resolver.get = regular_get
    return resolver


def concat_pieces(pieces) -> tuple:
    """(vertices, faces, normals or None, uv or None) of pieces laid end to end; normals and uv
    only when every piece has them."""
    offsets = np.cumsum([0] + [len(p[0]) for p in pieces[:-1]])
    vertices = np.concatenate([p[0] for p in pieces])
    faces = np.concatenate([p[1] + o for p, o in zip(pieces, offsets)])
    normals = np.concatenate([p[2] for p in pieces]) if all(p[2] is not None for p in pieces) else None
    uv = np.concatenate([p[3] for p in pieces]) if all(p[3] is not None for p in pieces) else None
    return vertices, faces, normals, uv


def mesh_parts(paths) -> tuple[np.ndarray, tuple]:
    """The input meshes of read_mesh(paths): (F,) int64 part of each of its faces, and each
    part's name. A part is a file (named by its stem), or one mesh node of a glTF/GLB (named by
    the node). Faces are counted as read_mesh keeps them (degenerate ones dropped, order kept).
    """
    labels: list = []
    names: list = []
    for path in paths:
        path = os.fspath(path)
        node_names: list = []
        pieces = read_pieces(path, node_names)
        vertices, faces, _, _ = concat_pieces(pieces)
        keep = ~degenerate_faces(vertices, faces)
        stem = os.path.splitext(os.path.basename(path))[0]
        if os.path.splitext(path)[1].lower() in (".gltf", ".glb"):
            piece = np.repeat(np.arange(len(pieces)), [len(p[1]) for p in pieces])[keep]
            used, piece = np.unique(piece, return_inverse=True)
            labels.append(len(names) + piece.reshape(-1))
            names += [node_names[i] for i in used]
        else:
            labels.append(np.full(int(keep.sum()), len(names), dtype=np.int64))
            names.append(stem)
    return np.concatenate(labels).astype(np.int64), tuple(names)


def _flatten_piece(geom, transform: np.ndarray):
    vertices = np.asarray(geom.vertices, dtype=np.float64)
    faces = np.asarray(geom.faces, dtype=np.int64)
    normals = None
    if "vertex_normals" in geom._cache.cache:  # only present when the file carried normals
        normals = np.asarray(geom.vertex_normals, dtype=np.float64)
    uv = getattr(geom.visual, "uv", None)
    uv = np.asarray(uv, dtype=np.float64) if uv is not None and len(uv) == len(vertices) else None
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite input is reported by mesh.validate
        vertices = vertices @ transform[:3, :3].T + transform[:3, 3]
    if normals is not None:
        normals = normals @ np.linalg.inv(transform[:3, :3])  # inverse-transpose, row vectors
    if np.linalg.det(transform[:3, :3]) < 0:
        faces = faces[:, ::-1]  # a mirroring transform flips winding
    return vertices, faces, normals, uv


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else "unknown error"
