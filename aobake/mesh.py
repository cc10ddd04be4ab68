"""Load, validate and flatten meshes (trimesh) into one `Mesh` of plain arrays."""

from __future__ import annotations

import functools
import io
import logging
import os
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .exchange.gltfspec import spec_glb
from .exchange.obj import clean_obj_text, obj_needs_cleaning, read_text, utf8_resolver
from .exchange.ply import read_polygon_ply, tristrip_faces
from .maps import unit
from .paths import check_regular

log = logging.getLogger("aobake")


SUFFIXES = (".obj", ".ply", ".stl", ".off", ".gltf", ".glb")


CREASE_ANGLE_DEG = 60.0  # faces meeting at a sharper angle get separate shading normals


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in object space, the union of every input file.

    vertices : (V, 3) float64
    faces : (F, 3) int64
        Counter-clockwise triangles.
    normals : (V, 3) float64
        Unit shading normals (the file's, or area-weighted and split at creases).
    uv : (V, 2) float64 or None
        The files' own texture coordinates (OBJ convention, v = 0 at the image's bottom).
    sources : tuple of str
        The files this mesh came from.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None
    sources: tuple = ()

    # computed once per mesh (its arrays are never changed in place) and handed out read-only
    @functools.cached_property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 corners of the bounding box."""
        return _read_only(np.stack([self.vertices.min(0), self.vertices.max(0)]))

    @functools.cached_property
    def center(self) -> np.ndarray:
        """(3,) float64 centre of the bounding box."""
        return _read_only(self.bounds.mean(0))

    @functools.cached_property
    def radius(self) -> float:
        """Radius of the bounding sphere about `center`."""
        return float(np.linalg.norm(self.vertices - self.center, axis=1).max())

    def face_normals(self) -> np.ndarray:
        """(F, 3) unit geometric normals (read-only)."""
        return self._face_normals

    @functools.cached_property
    def _face_normals(self) -> np.ndarray:
        return _read_only(unit(_face_cross(self.vertices, self.faces)))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def load_meshes(paths) -> Mesh:
    """Load every file in `paths` (scenes flattened with their transforms) into one Mesh.

    Raises InputError naming the file for anything that cannot be baked.
    """
    parts = [_load_file(os.fspath(p)) for p in paths]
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


def _load_file(path: str):
    """One file -> (vertices, faces, normals or None, uv or None), validated, in world space."""
    return _validate(path, read_pieces(path))


def read_pieces(path: str, names: list | None = None) -> list[tuple]:
    """One file's triangle pieces in world space, as stored: no welding, no validation.

    Returns a list of (vertices (V, 3) float64, faces (F, 3) int64, normals (V, 3) or None,
    uv (V, 2) or None), one per scene-graph node holding triangles. InputError names the file
    when it is missing, has an unsupported extension, cannot be parsed or holds no triangles.
    names : a list that receives each piece's scene-graph node name, when given.
    """
    import trimesh

    check_regular(path)  # before opening: a FIFO blocks a reader, a link to /dev/zero never ends
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in SUFFIXES:
        raise InputError(f"{path}: unsupported extension {suffix or '(none)'!r}; use one of {', '.join(SUFFIXES)}")
    glb = spec_glb(path) if suffix in (".gltf", ".glb") and os.access(path, os.R_OK) else None
    try:
        if suffix == ".obj":
            text = read_text(path)
            if obj_needs_cleaning(text):
                text = clean_obj_text(text)
            scene = trimesh.load(io.BytesIO(text.encode("utf-8")), file_type="obj", force="scene", process=False,
                                 resolver=regular_file_resolver(path, utf8_resolver(path)))
        elif suffix == ".ply" and (polygons := read_polygon_ply(path)) is not None:
            return [polygons]  # faces of mixed sizes: trimesh rejects a valid file
        elif glb is not None:
            scene = trimesh.load(io.BytesIO(glb), file_type="glb", force="scene", process=False,
                                 resolver=regular_file_resolver(path))
        else:
            scene = trimesh.load(path, force="scene", process=False, resolver=regular_file_resolver(path))
    except PermissionError:
        raise InputError(f"{path}: permission denied") from None
    except Exception as exc:  # trimesh raises anything from ValueError to IndexError on bad bytes
        raise InputError(f"{path}: cannot read mesh ({type(exc).__name__}: {_first_line(exc)})") from None
    if not isinstance(scene, trimesh.Scene):  # force="scene" promises one
        raise InputError(f"{path}: cannot read mesh (trimesh returned {type(scene).__name__})")
    pieces = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        strips = tristrip_faces(geom.metadata.get("_ply_raw")) if suffix == ".ply" else None
        if strips is not None and not isinstance(geom, trimesh.Trimesh):  # trimesh reads no tristrips
            geom = trimesh.Trimesh(np.asarray(geom.vertices), strips, process=False)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        pieces.append(_flatten_piece(geom, np.asarray(transform, dtype=np.float64)))
        if names is not None:
            names.append(str(node))
    if not pieces:
        raise InputError(f"{path}: no triangles in file")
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
    """The input meshes of load_meshes(paths): (F,) int64 part of each of its faces, and each
    part's name. A part is a file (named by its stem), or one mesh node of a glTF/GLB (named by
    the node). Faces are counted as load_meshes keeps them (degenerate ones dropped, order kept).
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
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite input is reported by _validate
        vertices = vertices @ transform[:3, :3].T + transform[:3, 3]
    if normals is not None:
        normals = normals @ np.linalg.inv(transform[:3, :3])  # inverse-transpose, row vectors
    if np.linalg.det(transform[:3, :3]) < 0:
        faces = faces[:, ::-1]  # a mirroring transform flips winding
    return vertices, faces, normals, uv


def _validate(path: str, pieces):
    vertices, faces, normals, uv = concat_pieces(pieces)
    if len(vertices) == 0 or len(faces) == 0:
        raise InputError(f"{path}: mesh is empty")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{path}: face indices out of range")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise InputError(f"{path}: {int(bad.sum())} vertices have non-finite coordinates (NaN or inf)")
    problem = size_problem(vertices[np.unique(faces)])
    if problem:
        raise InputError(f"{path}: {problem}")
    if uv is not None and not np.isfinite(uv).all():
        uv = None
    if normals is not None and not (np.isfinite(normals).all() and (np.linalg.norm(normals, axis=1) > 0).all()):
        normals = None
    keep = ~degenerate_faces(vertices, faces)
    dropped = int((~keep).sum())
    if not keep.any():
        raise InputError(f"{path}: mesh has no area (all {len(faces)} faces are degenerate)")
    if dropped:
        log.warning("%s: dropped %d degenerate face%s (zero area or repeated vertices)",
                    path, dropped, "" if dropped == 1 else "s")
    repeats = duplicate_faces(vertices, faces[keep])
    if repeats.any():
        n = int(repeats.sum())
        log.warning("%s: dropped %d duplicate face%s (the corners of an earlier face, in the same order)",
                    path, n, "" if n == 1 else "s")
        keep[np.flatnonzero(keep)[repeats]] = False
    faces = faces[keep]
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return (vertices[used], remap[faces], normals[used] if normals is not None else None,
            uv[used] if uv is not None else None)


MAX_COORDINATE = 1e38  # float32's largest is 3.4e38


MIN_SIZE = 1e-30  # a millionth of it is 1e-36, still a normal float32 (above 1.2e-38)


def size_problem(vertices: np.ndarray) -> str | None:
    """Why the mesh's size cannot be baked, or None. (V, 3) float64 vertices in use.

    Inside, every scale works alike (xatlas, Embree and the crease test each see the mesh at
    unit size); the outputs cannot: GLB positions are float32, so are the GL bake's. The
    Stanford bunny at 1e200 units ended in an OverflowError traceback, in float64 squares of
    its cross products.
    """
    largest = float(np.abs(vertices).max())
    size = float(np.ptp(vertices, axis=0).max())
    if largest > MAX_COORDINATE:
        return (f"coordinates reach {largest:.3g}, beyond {MAX_COORDINATE:.0e}: float32 (GLB positions, the GL bake) "
                "cannot hold them; scale the mesh down")
    if 0 < size < MIN_SIZE:  # size 0: no area at all, which _validate reports as such
        return (f"the mesh is {size:.3g} units across, below {MIN_SIZE:.0e}: float32 (GLB positions, the GL bake) "
                "cannot resolve it; scale the mesh up")
    return None


def weld_index(vertices: np.ndarray) -> np.ndarray:
    """(V,) int64 index of each vertex's position among the distinct positions."""
    # np.unique(axis=0) gives the same labels (rows in lexicographic order) about 10x slower
    vertices = np.asarray(vertices)
    if len(vertices) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort(vertices.T[::-1])
    v = vertices[order]
    new = np.ones(len(v), dtype=bool)
    new[1:] = (v[1:] != v[:-1]).any(axis=1)
    weld = np.empty(len(v), dtype=np.int64)
    weld[order] = np.cumsum(new) - 1
    return weld


def face_components(mesh: Mesh, weld: np.ndarray | None = None) -> np.ndarray:
    """(F,) int64 label of the connected part each face belongs to (shared positions connect).

    weld : (V,) the mesh's weld_index, when the caller has it already.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    weld = weld_index(mesh.vertices) if weld is None else weld
    f = weld[mesh.faces]
    n = len(f)
    rows = np.repeat(np.arange(n), 3)
    graph = coo_matrix((np.ones(3 * n), (rows, n + f.ravel())), shape=(n + weld.max() + 1,) * 2)
    _, labels = connected_components(graph, directed=False)
    return labels[:n]


def inverted_parts(mesh: Mesh) -> tuple[int, int]:
    """(parts, faces) of closed parts wound inside out (negative enclosed volume).

    Only closed parts (every edge shared by exactly two faces) have an inside to test.
    """
    weld = weld_index(mesh.vertices)  # one sort of the vertices serves both
    labels = face_components(mesh, weld)
    f = weld[mesh.faces]
    # about the box centre: with the coordinates' own origin 1e6 sizes away, the signed volumes
    # cancelled to noise and a fandisk there read as inside out
    tri = mesh.vertices[mesh.faces] - mesh.center
    volume = np.einsum("nd,nd->n", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0  # signed, per face
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, edge_id, edge_count = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    open_face = np.zeros(len(f), dtype=bool)
    np.logical_or.at(open_face, np.tile(np.arange(len(f)), 3), edge_count[edge_id.reshape(-1)] != 2)
    n_parts = labels.max() + 1
    closed = np.bincount(labels, weights=open_face, minlength=n_parts) == 0
    part_volume = np.bincount(labels, weights=volume, minlength=n_parts)
    bad = closed & (part_volume < 0)
    return int(bad.sum()), int(bad[labels].sum())


def warn_if_inverted(mesh: Mesh) -> None:
    parts, faces = inverted_parts(mesh)
    if parts:
        log.warning("%s: %d closed part%s (%d faces) face inwards (negative volume): F there measures the "
                    "view into the part's interior (0 when closed); flip their winding or normals",
                    ", ".join(mesh.sources), parts, "" if parts == 1 else "s", faces)


def degenerate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: faces with repeated indices or an area below float64 resolution of the scene."""
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    double_area = np.linalg.norm(_face_cross(vertices, faces), axis=1)
    return repeated | ~(double_area > (1e-12 * extent) ** 2)


def duplicate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: faces whose corner positions are an earlier face's in the same cyclic order.

    A face on the same corners in the opposite winding is kept: two-sided geometry is modelled
    so. (The Cornell box's relative indices repeat two quads: four triangles, which used to bake
    twice over, unannounced, though the README promised a warning.)
    """
    if not len(faces):
        return np.zeros(0, dtype=bool)
    f = weld_index(vertices)[faces]
    first = np.argmin(f, axis=1)
    key = f[np.arange(len(f))[:, None], (first[:, None] + np.arange(3)[None, :]) % 3]
    _, index = np.unique(key, axis=0, return_index=True)
    out = np.ones(len(faces), dtype=bool)
    out[index] = False  # np.unique's index is each key's first occurrence
    return out


def kept_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: the faces _validate keeps (neither degenerate nor a duplicate), in order."""
    keep = ~degenerate_faces(vertices, faces)
    keep[np.flatnonzero(keep)[duplicate_faces(vertices, faces[keep])]] = False
    return keep


def crease_split_normals(vertices: np.ndarray, faces: np.ndarray, crease_deg: float = CREASE_ANGLE_DEG):
    """Smooth shading normals that stay sharp across creases.

    Vertices are welded by position, faces are grouped into smooth patches (edge-adjacent with
    a dihedral angle below `crease_deg`), and each (welded vertex, patch) pair becomes one
    output vertex with the area-weighted normal of its faces. Face order is kept.

    Returns
    -------
    vertices : (V', 3) float64
    faces : (F, 3) int64
    normals : (V', 3) float64
    source : (V',) int64
        Input vertex each output vertex was copied from (to carry other attributes).
    """
    import trimesh
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    _, first, weld = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    weld = weld.reshape(-1)
    # dihedral angles do not depend on scale, but trimesh's zero tolerances are absolute (1e-12 on
    # face normals' lengths): a fandisk 1e-6 units across lost every crease. Measure it at unit size.
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    unit_size = (vertices[first] - (lo + hi) / 2) / max(float((hi - lo).max()), 1e-300)
    welded = trimesh.Trimesh(unit_size, weld[faces], process=False, validate=False)
    pairs = welded.face_adjacency
    smooth = pairs[welded.face_adjacency_angles < np.radians(crease_deg)]
    n_faces = len(faces)
    graph = coo_matrix((np.ones(len(smooth)), (smooth[:, 0], smooth[:, 1])), shape=(n_faces, n_faces))
    _, patch = connected_components(graph, directed=False)
    corner_patch = np.repeat(patch, 3)
    # output vertices keep the input's splits (UV seams) and add crease splits
    out_key = np.stack([faces.reshape(-1), corner_patch], axis=1)
    _, corner_first, corner_vertex = np.unique(out_key, axis=0, return_index=True, return_inverse=True)
    corner_vertex = corner_vertex.reshape(-1)
    new_faces = corner_vertex.reshape(-1, 3)
    source = faces.reshape(-1)[corner_first]
    # normals are shared by every corner at one position within one smooth patch
    _, normal_group = np.unique(np.stack([weld[faces].reshape(-1), corner_patch], axis=1), axis=0, return_inverse=True)
    normal_group = normal_group.reshape(-1)
    area_normals = np.repeat(_face_cross(vertices, faces), 3, axis=0)  # length = 2 x area: area weights
    group_normals = np.zeros((normal_group.max() + 1, 3))
    np.add.at(group_normals, normal_group, area_normals)
    normals = np.zeros((len(source), 3))
    normals[corner_vertex] = group_normals[normal_group]
    return vertices[source], new_faces, unit(normals), source


def _face_cross(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])



def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else "unknown error"


def from_arrays(vertices, faces, normals=None, uv=None, name: str = "<arrays>") -> Mesh:
    """Build a validated Mesh from arrays (procedural scenes, tests), like a loaded file."""
    v, f, n, t = _validate(name, [(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                                   None if normals is None else np.asarray(normals, np.float64),
                                   None if uv is None else np.asarray(uv, np.float64))])
    if n is None:
        v, f, n, keep = crease_split_normals(v, f)
        t = t[keep] if t is not None else None
    mesh = Mesh(v, f, unit(n), t, (name,))
    warn_if_inverted(mesh)
    return mesh
