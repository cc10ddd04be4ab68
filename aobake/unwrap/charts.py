"""What both unwrap paths share: the frame xatlas works in, spatial pieces, one xatlas run, and
turning its per-piece output into atlas arrays."""

from __future__ import annotations

import numpy as np

from ..mesh import Mesh
from .child import keep_until_exit
from .options import UNWRAP_EXTENT


def spatial_pieces(mesh: Mesh, faces_per_piece: int, weights: np.ndarray | None = None) -> list[np.ndarray]:
    """Split faces into pieces of at most about `faces_per_piece` by recursive median cuts of
    face centroids along the longest axis. Returns a list of (k,) face-index arrays.

    weights : (F,) float64 each face's atlas weight (aobake.unwrap.weights), or None: a piece
    then holds faces of one weight only (see weighted_pieces)."""
    return weighted_pieces(face_centroids(mesh), np.arange(len(mesh.faces)), faces_per_piece, weights)


def weighted_pieces(centroids: np.ndarray, faces: np.ndarray, faces_per_piece: int,
                    weights: np.ndarray | None) -> list[np.ndarray]:
    """median_pieces of the faces (k,) int64, cut first by their weight (F,) (None: one weight):
    each piece is scaled by its one weight before xatlas sees it, and xatlas charts pieces apart,
    so no chart mixes two weights. Pieces ordered by their lowest face."""
    if weights is None:
        return median_pieces(centroids, faces, faces_per_piece)
    pieces = []
    for w in np.unique(weights[faces]):
        pieces += median_pieces(centroids, faces[weights[faces] == w], faces_per_piece)
    return sorted(pieces, key=lambda g: int(g.min()))


def face_centroids(mesh: Mesh) -> np.ndarray:
    """(F, 3) float64 mean of each face's corners."""
    return mesh.vertices[mesh.faces].mean(axis=1)


def median_pieces(centroids: np.ndarray, faces: np.ndarray, faces_per_piece: int) -> list[np.ndarray]:
    """The faces (k,) int64 cut into pieces of at most `faces_per_piece` by recursive median cuts
    of their centroids (F, 3) along the longest axis; pieces ordered by their lowest face."""
    pieces = [faces]
    done = []
    while pieces:
        g = pieces.pop()
        if len(g) <= faces_per_piece:
            done.append(g)
            continue
        axis = int(np.argmax(np.ptp(centroids[g], axis=0)))
        order = np.argsort(centroids[g, axis], kind="stable")
        half = len(g) // 2
        pieces += [g[order[:half]], g[order[half:]]]
    return sorted(done, key=lambda g: int(g.min()))


def unwrap_frame(mesh: Mesh) -> tuple[np.ndarray, float]:
    """(centre, scale) of the frame xatlas unwraps in: x -> (x - centre) * scale puts the mesh's
    bounding box about the origin with its longest side UNWRAP_EXTENT long.

    xatlas works in float32 with absolute tolerances (in xatlas.cpp, FLT_EPSILON for face areas,
    1e-4 for edge lengths): meshes a few centimetres across lost their small faces to them (the
    Stanford bunny scaled by 0.3 kept 1,782 of 69,451 faces, below 1e-3 units it kept none), and
    meshes of 1e10 units never came back. UV charts do not depend on scale, so unwrapping every
    mesh at one size makes the atlas the same at any scale and position. Measured on the bunny and
    spot: the atlas is identical for longest sides 256 ... 4096 (charts, sizes, UVs); 1 and 65536
    differ, as the tolerances start to matter.
    """
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    center = (lo + hi) / 2
    return center, UNWRAP_EXTENT / float((hi - lo).max())


def piece_inputs(mesh: Mesh, pieces: list[np.ndarray], center: np.ndarray, scale: float,
                 weights: np.ndarray | None = None):
    """([(vertices (V, 3) float32 in the unwrap frame, faces (F, 3) uint32, normals (V, 3) float32)],
    [(V,) int64 mesh vertex of each piece vertex]) for xatlas, one entry per piece.

    weights : (F,) float64 face weights in (0, 1], one per piece (weighted_pieces), or None: a
    piece is scaled by its weight about the frame's centre, so xatlas, which packs every chart at
    one density, gives it `weight` times the texels per unit length of a piece of weight 1."""
    inputs, piece_vertices = [], []
    for g in pieces:
        used, local = np.unique(mesh.faces[g], return_inverse=True)
        piece_vertices.append(used)
        s = scale if weights is None else scale * float(weights[g[0]])
        inputs.append((((mesh.vertices[used] - center) * s).astype(np.float32),
                       local.reshape(-1, 3).astype(np.uint32), mesh.normals[used].astype(np.float32)))
    return inputs, piece_vertices


def xatlas_run(inputs: list, resolution: int, padding: int, brute_force: bool, max_iterations: int,
               texels_per_unit: float):
    """xatlas on pieces [(vertices, faces, normals)] as from piece_inputs; texels_per_unit per
    xatlas unit (0: fit `resolution`). Returns (atlas count, stats, [(vmapping (W,) uint32,
    indices (F, 3) uint32, uv (W, 2) float32 in [0, 1] of width and height)] per piece)."""
    import xatlas

    atlas = xatlas.Atlas()
    for vertices, faces, normals in inputs:
        atlas.add_mesh(vertices, faces, normals)
    chart = xatlas.ChartOptions()
    chart.max_iterations = max_iterations
    pack = xatlas.PackOptions()
    pack.resolution = resolution
    pack.padding = padding
    pack.bilinear = True
    pack.bruteForce = brute_force
    pack.texels_per_unit = texels_per_unit
    atlas.generate(chart, pack)
    stats = {"charts": int(atlas.chart_count), "width": int(atlas.width), "height": int(atlas.height),
             "texel_utilization": float(atlas.utilization)}
    out = int(atlas.atlas_count), stats, [atlas.get_mesh(i) for i in range(len(inputs))]
    keep_until_exit(atlas)  # in a forked child its destructor can hang (child.keep_until_exit): never run it
    return out


def join_pieces(n_faces: int, pieces: list[np.ndarray], piece_vertices: list[np.ndarray], meshes: list,
                uv_of=lambda uv: uv.astype(np.float64)):
    """(vmapping (W,) int64, faces (n_faces, 3) int64, uv (W, 2) float64) of xatlas's per-piece
    output [(vmapping, indices, uv)] (pieces (k,) mesh faces, piece_vertices (V,) mesh vertices);
    uv_of maps a piece's uv (float32) to the atlas's."""
    vmapping, uvs = [], []
    faces = np.zeros((n_faces, 3), np.int64)
    offset = 0
    for (vm, idx, uv), g, used in zip(meshes, pieces, piece_vertices):
        vmapping.append(used[vm.astype(np.int64)])
        uvs.append(uv_of(uv))
        faces[g] = idx.astype(np.int64).reshape(-1, 3) + offset
        offset += len(vm)
    return np.concatenate(vmapping), faces, np.concatenate(uvs)
