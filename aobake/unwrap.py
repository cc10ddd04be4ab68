"""UV atlas: keep the mesh's own valid UVs or unwrap with xatlas."""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np

from .atlas import Atlas, uv_double_areas
from .cache import content_key
from .config import BakeSettings
from .errors import InputError
from .mesh import Mesh
from .progress import NULL_PROGRESS
from .raster import center_coverage_count

log = logging.getLogger("aobake")


_DEFAULT = BakeSettings()  # the atlas_* settings' defaults are declared there, once


@dataclass(frozen=True)
class UnwrapOptions:
    """xatlas chart and pack options that matter (defaults: BakeSettings' atlas_* settings, chosen
    by scripts/bench_stages.py; conservative coverage of two charts must not meet in one texel, and
    charting cost is superlinear in mesh size, hence pieces).

    padding : texels between charts at the bake resolution
    piece_faces : faces per separately charted spatial piece (see xatlas_atlas)
    max_iterations : xatlas chart refinement iterations
    brute_force : xatlas brute-force packing (slower, tighter)
    texels_per_unit : 0 = fit the atlas to the resolution
    """

    padding: int = _DEFAULT.atlas_padding
    piece_faces: int = _DEFAULT.atlas_piece_faces
    max_iterations: int = _DEFAULT.atlas_max_iterations
    brute_force: bool = _DEFAULT.atlas_brute_force
    texels_per_unit: float = 0.0

    @classmethod
    def from_settings(cls, settings: BakeSettings) -> UnwrapOptions:
        return cls(padding=settings.atlas_padding, piece_faces=settings.atlas_piece_faces,
                   max_iterations=settings.atlas_max_iterations, brute_force=settings.atlas_brute_force)


def make_atlas(mesh: Mesh, mode: str, resolution: int, progress=NULL_PROGRESS, options: UnwrapOptions | None = None,
               cache=None) -> Atlas:
    """Atlas for `mesh` by `mode` ('auto', 'keep' or 'xatlas'), packed for `resolution`.

    cache : aobake.cache.Cache or None; xatlas atlases are stored there by a hash of the mesh
    geometry, the options, the resolution and the xatlas version, and reused when valid.
    """
    options = options or UnwrapOptions()
    if mode in ("auto", "keep"):
        problem = uv_problem(mesh, resolution)
        if problem is None and mesh.uv is not None:
            n = len(mesh.vertices)
            return Atlas(np.arange(n), mesh.faces, mesh.uv, "mesh")
        if mode == "keep":
            raise InputError(f"{', '.join(mesh.sources)}: --uv keep: {problem}")
        log.info("unwrapping with xatlas: %s", problem)
    if cache is None:
        return xatlas_atlas(mesh, resolution, progress, options)
    return cached_xatlas_atlas(mesh, resolution, progress, options, cache)


def atlas_key(mesh: Mesh, resolution: int, options: UnwrapOptions) -> str:
    from importlib.metadata import version


    arrays = {"vertices": mesh.vertices, "faces": mesh.faces, "normals": mesh.normals}
    return content_key("atlas", arrays, dict(asdict(options), resolution=resolution, xatlas=version("xatlas")))


def cached_xatlas_atlas(mesh: Mesh, resolution: int, progress, options: UnwrapOptions, cache) -> Atlas:
    key = atlas_key(mesh, resolution, options)
    stored = cache.load("atlas", key)
    if stored is not None:
        problem = atlas_inconsistency(mesh, stored)
        if problem is None:
            progress.note(f"atlas from cache {cache.path('atlas', key)}")
            return Atlas(stored["vmapping"], stored["faces"], stored["uv"], "xatlas")
        cache.reject("atlas", key, problem)
    atlas = xatlas_atlas(mesh, resolution, progress, options)
    cache.store("atlas", key, {"vmapping": atlas.vmapping, "faces": atlas.faces, "uv": atlas.uv})
    return atlas


def atlas_inconsistency(mesh: Mesh, stored: dict) -> str | None:
    """Why stored atlas arrays do not fit `mesh`, or None when they do."""
    try:
        vmapping, faces, uv = stored["vmapping"], stored["faces"], stored["uv"]
    except KeyError as exc:
        return f"missing array {exc}"
    if faces.shape != mesh.faces.shape or uv.ndim != 2 or uv.shape != (len(vmapping), 2):
        return "array shapes do not match the mesh"
    if faces.min() < 0 or faces.max() >= len(vmapping) or vmapping.min() < 0 or vmapping.max() >= len(mesh.vertices):
        return "indices out of range"
    if not np.array_equal(vmapping[faces], mesh.faces):
        return "vertex mapping does not reproduce the mesh's faces"
    if not np.isfinite(uv).all() or uv.min() < 0 or uv.max() > 1:
        return "texture coordinates outside [0, 1]"
    return None


def uv_problem(mesh: Mesh, resolution: int) -> str | None:
    """Why the mesh's own UVs cannot be baked into, or None when they can."""
    if mesh.uv is None:
        return "the mesh has no texture coordinates"
    if mesh.uv.min() < 0 or mesh.uv.max() > 1:
        return (f"texture coordinates leave [0, 1] (range u {mesh.uv[:, 0].min():.3g}..{mesh.uv[:, 0].max():.3g}, "
                f"v {mesh.uv[:, 1].min():.3g}..{mesh.uv[:, 1].max():.3g})")
    flat = int((uv_double_areas(mesh.uv, mesh.faces) <= 1e-14).sum())
    if flat:
        return f"{flat} faces have zero area in UV space (nothing to bake them into)"

    res = min(resolution, 1024)
    count = center_coverage_count(mesh.uv, mesh.faces, res)
    overlapped = int((count > 1).sum())
    covered = int((count > 0).sum())
    if overlapped > max(4, covered // 10000):  # a few centres exactly on shared edges are not overlap
        return f"texture coordinates overlap ({overlapped} of {covered} texels at {res}² are covered twice)"
    return None


def spatial_pieces(mesh: Mesh, faces_per_piece: int) -> list[np.ndarray]:
    """Split faces into pieces of at most about `faces_per_piece` by recursive median cuts of
    face centroids along the longest axis. Returns a list of (k,) face-index arrays."""
    centroids = mesh.vertices[mesh.faces].mean(axis=1)
    pieces = [np.arange(len(mesh.faces))]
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


def xatlas_atlas(mesh: Mesh, resolution: int, progress=NULL_PROGRESS, options: UnwrapOptions | None = None) -> Atlas:
    """Unwrap and pack with xatlas for a `resolution`² texture.

    xatlas charting grows much faster than linearly with mesh size (the 69k-triangle bunny: 32 s
    as one mesh, 3.2 s as 32 pieces, same utilization), and it charts separate meshes on
    separate threads, so large meshes are cut into spatial pieces of about `faces_per_piece`
    faces, charted separately and packed into one atlas. Charts never cross a cut.
    """
    import xatlas

    options = options or UnwrapOptions()
    progress.note(f"unwrapping {len(mesh.faces)} triangles with xatlas")
    pieces = spatial_pieces(mesh, options.piece_faces)
    atlas = xatlas.Atlas()
    piece_vertices = []
    for g in pieces:
        used, local = np.unique(mesh.faces[g], return_inverse=True)
        piece_vertices.append(used)
        atlas.add_mesh(mesh.vertices[used].astype(np.float32), local.reshape(-1, 3).astype(np.uint32),
                       mesh.normals[used].astype(np.float32))
    chart = xatlas.ChartOptions()
    chart.max_iterations = options.max_iterations
    pack = xatlas.PackOptions()
    pack.resolution = resolution
    pack.padding = options.padding
    pack.bilinear = True
    pack.bruteForce = options.brute_force
    pack.texels_per_unit = options.texels_per_unit
    with progress.stage("unwrap", None, "triangles"):  # xatlas reports no progress: elapsed time only
        atlas.generate(chart, pack)
    if atlas.atlas_count > 1:
        raise InputError(f"{', '.join(mesh.sources)}: xatlas split the atlas into {atlas.atlas_count} pages")
    vmapping, uvs = [], []
    faces = np.zeros_like(mesh.faces)
    offset = 0
    for i, (g, used) in enumerate(zip(pieces, piece_vertices)):
        vm, idx, uv = atlas.get_mesh(i)
        vmapping.append(used[vm.astype(np.int64)])
        uvs.append(uv.astype(np.float64))
        faces[g] = idx.astype(np.int64).reshape(-1, 3) + offset
        offset += len(vm)
    stats = {"charts": int(atlas.chart_count), "width": int(atlas.width), "height": int(atlas.height),
             "texel_utilization": float(atlas.utilization)}
    return Atlas(np.concatenate(vmapping), faces, np.concatenate(uvs), "xatlas", stats)
