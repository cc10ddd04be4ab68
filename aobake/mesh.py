"""The `Mesh` type (one triangle mesh of plain arrays) and the checks that make arrays bakeable.

Files are read in aobake.exchange.meshfile; weld, parts and creases are aobake.topology's.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from .cache import content_key
from .errors import InputError
from .maps import unit
from .topology import crease_split_normals, degenerate_faces, duplicate_faces, face_cross, inverted_parts

log = logging.getLogger("aobake")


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

    @functools.cached_property
    def geometry_key(self) -> str:
        """sha256 of the vertices and faces (aobake.cache.content_key): what an Embree scene is
        built from, asked for by every stage that takes this mesh's scene (embreescene.mesh_key)."""
        return content_key("embree-scene", {"vertices": self.vertices, "faces": self.faces}, {})

    def face_normals(self) -> np.ndarray:
        """(F, 3) unit geometric normals (read-only)."""
        return self._face_normals

    @functools.cached_property
    def _face_normals(self) -> np.ndarray:
        return _read_only(unit(face_cross(self.vertices, self.faces)))

    @functools.cached_property
    def face_heights(self) -> np.ndarray:
        """(F, 3) float64 each triangle's three heights (height i over the edge facing vertex i):
        how far a point of the face is from its edges (aobake.surface's ray origins), asked for
        by every trace of this mesh."""
        tri = self.vertices[self.faces]  # (F, 3, 3)
        e = [tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2], tri[:, 1] - tri[:, 0]]  # edge i faces vertex i
        c = np.cross(e[1], e[2])
        area2 = np.sqrt(np.einsum("fd,fd->f", c, c))
        return _read_only(np.stack([area2 / np.maximum(np.sqrt(np.einsum("fd,fd->f", ei, ei)), 1e-300) for ei in e],
                                   axis=1))

    @functools.cached_property
    def face_centroids(self) -> np.ndarray:
        """(F, 3) float64 the triangles' centroids."""
        return _read_only(self.vertices[self.faces].mean(axis=1))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def validate(path: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None,
             uv: np.ndarray | None) -> tuple:
    """A file's arrays made bakeable: (vertices, faces, normals or None, uv or None) without
    degenerate or duplicate faces and unused vertices; unusable normals or uv dropped (None).

    vertices (V, 3) float64, faces (F, 3) int64, normals (V, 3) or None, uv (V, 2) or None.
    Raises InputError naming `path` for a mesh that cannot be baked (empty, out-of-range
    indices, non-finite or unrepresentable coordinates, no area); warns of dropped faces.
    """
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
    if 0 < size < MIN_SIZE:  # size 0: no area at all, which validate reports as such
        return (f"the mesh is {size:.3g} units across, below {MIN_SIZE:.0e}: float32 (GLB positions, the GL bake) "
                "cannot resolve it; scale the mesh up")
    return None


def warn_if_inverted(mesh: Mesh) -> None:
    """Warn of closed parts wound inside out (topology.inverted_parts)."""
    parts, faces = inverted_parts(mesh)
    if parts:
        log.warning("%s: %d closed part%s (%d faces) face inwards (negative volume): F there measures the "
                    "view into the part's interior (0 when closed); flip their winding or normals",
                    ", ".join(mesh.sources), parts, "" if parts == 1 else "s", faces)


def from_arrays(vertices, faces, normals=None, uv=None, name: str = "<arrays>") -> Mesh:
    """Build a validated Mesh from arrays (procedural scenes, tests), like a loaded file."""
    v, f, n, t = validate(name, np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                          None if normals is None else np.asarray(normals, np.float64),
                          None if uv is None else np.asarray(uv, np.float64))
    if n is None:
        v, f, n, keep = crease_split_normals(v, f)
        t = t[keep] if t is not None else None
    mesh = Mesh(v, f, unit(n), t, (name,))
    warn_if_inverted(mesh)
    return mesh
