"""Topology of a triangle mesh: welding by position, connected parts, inside-out parts,
degenerate and duplicate faces, and shading normals split at creases. Arrays in, arrays out.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .maps import unit

CREASE_ANGLE_DEG = 60.0  # faces meeting at a sharper angle get separate shading normals


class Surface(Protocol):
    """What the topology reads of a mesh (aobake.mesh.Mesh is one)."""

    @property
    def vertices(self) -> np.ndarray: ...  # (V, 3) float64

    @property
    def faces(self) -> np.ndarray: ...  # (F, 3) int64

    @property
    def center(self) -> np.ndarray: ...  # (3,) float64 centre of the bounding box


def weld_index(vertices: np.ndarray) -> np.ndarray:
    """(V,) int64 index of each vertex's position among the distinct positions."""
    return weld_first(vertices)[1]


def weld_first(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first (D,), weld (V,)) as np.unique(vertices, axis=0, return_index=True,
    return_inverse=True) gives them: each distinct position's first vertex, in lexicographic
    order of the positions, and each vertex's index among them."""
    # np.unique(axis=0) gives the same labels (rows in lexicographic order) about 10x slower
    vertices = np.asarray(vertices)
    if len(vertices) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.lexsort(vertices.T[::-1])  # stable: each run starts at its first occurrence
    v = vertices[order]
    new = np.ones(len(v), dtype=bool)
    new[1:] = (v[1:] != v[:-1]).any(axis=1)
    weld = np.empty(len(v), dtype=np.int64)
    weld[order] = np.cumsum(new) - 1
    return order[new], weld


def unique_rows(rows: np.ndarray, return_index: bool = False, return_inverse: bool = False,
                return_counts: bool = False) -> tuple:
    """np.unique(rows, axis=0, ...) of (n, k) non-negative integer rows, as one int64 key per row
    (mixed radix: lexicographic order is the keys' order), so the same sorted rows, first
    indices, inverse (n,) and counts come from a 1-D sort, several times faster than axis=0's
    sort of structured rows. Other rows, or keys that would overflow, go to np.unique itself.
    Returns (unique rows, *the arrays asked for) in np.unique's order."""
    rows = np.asarray(rows)
    fits = rows.ndim == 2 and len(rows) > 0 and rows.dtype.kind in "iu" and rows.min() >= 0
    span = [int(m) + 1 for m in rows.max(axis=0)] if fits else []
    if fits and int(np.prod(np.array(span, dtype=object))) < 2**63:
        key = rows[:, 0].astype(np.int64)
        for j in range(1, rows.shape[1]):
            key = key * span[j] + rows[:, j]
        _, first, inverse, counts = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
        unique = rows[first]
    else:
        unique, first, inverse, counts = np.unique(rows, axis=0, return_index=True, return_inverse=True,
                                                   return_counts=True)
    asked = (first, inverse.reshape(-1), counts)
    return (unique, *(a for a, want in zip(asked, (return_index, return_inverse, return_counts)) if want))


def face_components(mesh: Surface, weld: np.ndarray | None = None) -> np.ndarray:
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


def inverted_parts(mesh: Surface) -> tuple[int, int]:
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
    _, edge_id, edge_count = unique_rows(edges, return_inverse=True, return_counts=True)
    open_face = np.zeros(len(f), dtype=bool)
    np.logical_or.at(open_face, np.tile(np.arange(len(f)), 3), edge_count[edge_id.reshape(-1)] != 2)
    n_parts = labels.max() + 1
    closed = np.bincount(labels, weights=open_face, minlength=n_parts) == 0
    part_volume = np.bincount(labels, weights=volume, minlength=n_parts)
    bad = closed & (part_volume < 0)
    return int(bad.sum()), int(bad[labels].sum())


def degenerate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: faces with repeated indices or an area below float64 resolution of the scene."""
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    double_area = np.linalg.norm(face_cross(vertices, faces), axis=1)
    return repeated | ~(double_area > (1e-12 * extent) ** 2)


def duplicate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: faces whose corner positions are an earlier face's in the same cyclic order.

    A face on the same corners in the opposite winding is kept: two-sided geometry is modelled
    so. (The Cornell box's relative indices repeat two quads: four triangles that would otherwise
    be baked twice over.)
    """
    if not len(faces):
        return np.zeros(0, dtype=bool)
    f = weld_index(vertices)[faces]
    first = np.argmin(f, axis=1)
    key = f[np.arange(len(f))[:, None], (first[:, None] + np.arange(3)[None, :]) % 3]
    _, index = unique_rows(key, return_index=True)
    out = np.ones(len(faces), dtype=bool)
    out[index] = False  # unique_rows's index is each key's first occurrence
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

    first, weld = weld_first(vertices)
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
    _, corner_first, corner_vertex = unique_rows(out_key, return_index=True, return_inverse=True)
    corner_vertex = corner_vertex.reshape(-1)
    new_faces = corner_vertex.reshape(-1, 3)
    source = faces.reshape(-1)[corner_first]
    # normals are shared by every corner at one position within one smooth patch
    _, normal_group = unique_rows(np.stack([weld[faces].reshape(-1), corner_patch], axis=1), return_inverse=True)
    normal_group = normal_group.reshape(-1)
    area_normals = np.repeat(face_cross(vertices, faces), 3, axis=0)  # length = 2 x area: area weights
    group_normals = np.zeros((normal_group.max() + 1, 3))
    np.add.at(group_normals, normal_group, area_normals)
    normals = np.zeros((len(source), 3))
    normals[corner_vertex] = group_normals[normal_group]
    return vertices[source], new_faces, unit(normals), source


def face_cross(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) cross products of each face's edges: the normal scaled by twice the area."""
    tri = vertices[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
