"""UV atlas: keep the mesh's own valid UVs or unwrap with xatlas.

The package: options (what keys an atlas), charts (the frame, pieces and one xatlas run), split
(large meshes: groups charted and packed in worker processes), child (forked workers), weights
(each mesh's share of the atlas by --texel-density).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, replace

import numpy as np

from ..atlas import Atlas, uv_double_areas
from ..cache import content_key
from ..errors import InputError
from ..mesh import Mesh
from ..progress import NULL_PROGRESS
from ..raster import MAX_TILE_SPAN, center_coverage_count
from .charts import join_pieces, piece_inputs, spatial_pieces, unwrap_frame, xatlas_run
from .child import run_in_children, run_interruptibly
from .options import UNWRAP_EXTENT, UnwrapOptions
from .split import split_atlas
from .weights import FaceNames, Weighting, density_report, face_weights, fitted_unwrap, wanted_densities

__all__ = ["Atlas", "UNWRAP_EXTENT", "UnwrapOptions", "atlas_inconsistency", "atlas_key", "cached_xatlas_atlas",
           "flat_faces", "make_atlas", "run_in_children", "run_interruptibly", "spatial_pieces", "split_atlas",
           "unwrap_frame", "uv_problem", "warn_flat_faces", "Weighting", "xatlas_atlas", "xatlas_generate"]

log = logging.getLogger("aobake")


def make_atlas(mesh: Mesh, mode: str, resolution: int, progress=NULL_PROGRESS, options: UnwrapOptions | None = None,
               cache=None, strict: bool = False, weighting: Weighting | None = None) -> Atlas:
    """Atlas for `mesh` by `mode` ('auto', 'keep' or 'xatlas'), packed for `resolution`.

    cache : aobake.cache.Cache or None; xatlas atlases are stored there by a hash of the mesh
    geometry, the options, the resolution, the face weights and the xatlas version, and reused
    when valid.
    strict : --strict-uv: under 'keep', UVs that overlap or leave [0, 1] are an InputError
    (by default 'keep' bakes them: shared texels by their faces' mean, outside wrapped as REPEAT).
    weighting : --texel-density (aobake.unwrap.weights): an unwrap gives each mesh its share by it,
    at the smallest of `resolution` halved that reaches the asset's D where one is given (the
    atlas's `resolution` then says which), and the atlas's stats['texel_density'] report each
    mesh's achieved texels per scene unit.
    """
    options = options or UnwrapOptions()
    if mode in ("auto", "keep"):
        problem = uv_problem(mesh, resolution, flat_ok=mode == "keep", reuse_ok=mode == "keep" and not strict,
                             wrap_ok=not strict)
        if problem is None and mesh.uv is not None:
            n = len(mesh.vertices)
            kept = Atlas(np.arange(n), mesh.faces, mesh.uv, "mesh")
            return warn_flat_faces(mesh, reported(mesh, kept, weighting, None, resolution))
        if mode == "keep":
            raise InputError(f"{', '.join(mesh.sources)}: --uv keep{' --strict-uv' if strict else ''}: {problem}")
        log.info("unwrapping with xatlas: %s", problem)
    if weighting is None:
        return warn_flat_faces(mesh, unwrapped(mesh, resolution, progress, options, cache))
    return warn_flat_faces(mesh, weighted_atlas(mesh, resolution, progress, options, cache, weighting))


def unwrapped(mesh: Mesh, resolution: int, progress, options: UnwrapOptions, cache,
              weights: np.ndarray | None = None) -> Atlas:
    """The xatlas atlas, from the cache where there is one."""
    if cache is None:
        return xatlas_atlas(mesh, resolution, progress, options, weights)
    return cached_xatlas_atlas(mesh, resolution, progress, options, cache, weights)


def weighted_atlas(mesh: Mesh, resolution: int, progress, options: UnwrapOptions, cache,
                   weighting: Weighting) -> Atlas:
    """The xatlas atlas weighted by --texel-density (aobake.unwrap.weights): NAME=D alone shares
    the atlas at `resolution`; with the asset's D, at the smallest of `resolution` halved that
    reaches the densities (fitted_unwrap), the atlas's `resolution` saying which."""
    names = weighting.face_names(mesh)
    wanted = wanted_densities(mesh, weighting.density, names, resolution, options.padding)
    weights = face_weights(wanted)
    if weighting.density.asset is None:
        return reported(mesh, unwrapped(mesh, resolution, progress, options, cache, weights), weighting, names,
                        resolution)
    atlas, r = fitted_unwrap(lambda r: unwrapped(mesh, r, progress, options, cache, weights), mesh, wanted, weights,
                             resolution, options.padding)
    if r != resolution:
        log.info("--texel-density: the atlas is %d² (-r %d), enough for %.4g texels per scene unit", r, resolution,
                 float(wanted.max()))
        atlas = replace(atlas, resolution=r)
    return reported(mesh, atlas, weighting, names, r)


def reported(mesh: Mesh, atlas: Atlas, weighting: Weighting | None, names: FaceNames | None,
             resolution: int) -> Atlas:
    """The atlas with stats['texel_density'] ({mesh name: texels per scene unit at `resolution`})
    when weighted."""
    if weighting is None:
        return atlas
    names = names if names is not None else weighting.face_names(mesh)
    return replace(atlas, stats=dict(atlas.stats, texel_density=density_report(mesh, atlas, names, resolution)))


FLAT_UV = 1e-14  # twice a UV area this small is none: a 16384² texel's is 7.5e-9
FLAT_NAMED = 8  # faces named in the warning


def flat_faces(atlas: Atlas) -> np.ndarray:
    """(k,) int64 faces of the atlas with no UV area: no texel holds them, they are not baked."""
    return np.flatnonzero(uv_double_areas(atlas.uv, atlas.faces) <= FLAT_UV)


def warn_flat_faces(mesh: Mesh, atlas: Atlas) -> Atlas:
    """The atlas, after a warning that counts and names its faces without UV area (if any).

    xatlas drops faces under its float32 tolerances and gives them no UV area: the bunny lost 13
    faces so at its own scale, at 0.3 times it 67,669 of 69,451, all silently. Unwrapping at one
    size (unwrap_frame) keeps them; what remains is said here, never passed over.
    """
    flat = flat_faces(atlas)
    if len(flat):
        names = ", ".join(str(int(i)) for i in flat[:FLAT_NAMED]) + (", ..." if len(flat) > FLAT_NAMED else "")
        log.warning("%s: %d of %d faces have no area in the %s atlas and are not baked (faces %s)",
                    ", ".join(mesh.sources), len(flat), len(atlas.faces),
                    "file's" if atlas.source == "mesh" else atlas.source, names)
    return atlas


def atlas_key(mesh: Mesh, resolution: int, options: UnwrapOptions, weights: np.ndarray | None = None) -> str:
    """The cache key of the xatlas atlas of `mesh`: its geometry, the options that decide it, the
    resolution, the face weights (when weighted), the xatlas version and the unwrap frame. The
    split_* options enter only where the mesh takes the split path (below split_faces they change
    nothing, so they key nothing)."""
    from importlib.metadata import version

    arrays = {"vertices": mesh.vertices, "faces": mesh.faces, "normals": mesh.normals}
    if weights is not None:  # unweighted keys stay what they were: cached atlases are reused
        arrays["weights"] = weights
    decided = asdict(options)
    if len(mesh.faces) < options.split_faces:
        decided = {k: v for k, v in decided.items() if not k.startswith("split_")}
    # the frame enters the key: atlases unwrapped at the mesh's own size (before unwrap_frame) are not reused
    return content_key("atlas", arrays, dict(decided, resolution=resolution, xatlas=version("xatlas"),
                                             unwrap_extent=UNWRAP_EXTENT))


def cached_xatlas_atlas(mesh: Mesh, resolution: int, progress, options: UnwrapOptions, cache,
                        weights: np.ndarray | None = None) -> Atlas:
    key = atlas_key(mesh, resolution, options, weights)
    stored = cache.load("atlas", key)
    if stored is not None:
        problem = atlas_inconsistency(mesh, stored)
        if problem is None:
            progress.note(f"atlas from cache {cache.path('atlas', key)}")
            return Atlas(stored["vmapping"], stored["faces"], stored["uv"], "xatlas")
        cache.reject("atlas", key, problem)
    atlas = xatlas_atlas(mesh, resolution, progress, options, weights)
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
    # xatlas gives every face with 3-D area a chart with UV area: an entry whose faces have
    # collapsed (a damaged or planted file) failed every rebake instead of being rebuilt
    p = mesh.vertices[mesh.faces]
    solid = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) > 0
    flat = int(((uv_double_areas(uv, faces) <= FLAT_UV) & solid).sum())
    if flat > max(4, int(solid.sum()) // 100) or (flat and flat == int(solid.sum())):
        return f"texture coordinates collapsed ({flat} faces without UV area)"
    return None


def uv_problem(mesh: Mesh, resolution: int, flat_ok: bool = False, reuse_ok: bool = False,
               wrap_ok: bool = True) -> str | None:
    """Why the mesh's own UVs cannot be baked into, or None when they can.

    flat_ok : faces with no UV area are not a reason (--uv keep: the user asked for these UVs;
    the faces are counted by warn_flat_faces), unless no face has any.
    reuse_ok : overlapping UVs are not a reason (--uv keep: shared texels are baked by the mean
    of their faces' points, raster's overlap rule).
    wrap_ok : UVs outside [0, 1] are not a reason (raster wraps them as a REPEAT sampler reads
    them), unless a face spans more than raster.MAX_TILE_SPAN tiles.
    """
    if mesh.uv is None:
        return "the mesh has no texture coordinates"
    if not np.isfinite(mesh.uv).all():
        return "texture coordinates are not finite"
    outside = mesh.uv.min() < 0 or mesh.uv.max() > 1
    if outside:
        ranges = (f"range u {mesh.uv[:, 0].min():.3g}..{mesh.uv[:, 0].max():.3g}, "
                  f"v {mesh.uv[:, 1].min():.3g}..{mesh.uv[:, 1].max():.3g}")
        if not wrap_ok:
            return f"texture coordinates leave [0, 1] ({ranges})"
        t = mesh.uv[mesh.faces]
        wide = int((np.ptp(t, axis=1) > MAX_TILE_SPAN).any(axis=1).sum())
        if wide:
            return f"{wide} faces span more than {MAX_TILE_SPAN} UV tiles ({ranges}): a tiling texture's UVs"
    flat = int((uv_double_areas(mesh.uv, mesh.faces) <= FLAT_UV).sum())
    if flat == len(mesh.faces):
        return f"all {flat} faces have zero area in UV space (nothing to bake them into)"
    if flat and not flat_ok:
        return f"{flat} faces have zero area in UV space (nothing to bake them into)"
    if reuse_ok:
        return None
    res = min(resolution, 1024)
    count = center_coverage_count(mesh.uv, mesh.faces, res)
    overlapped = int((count > 1).sum())
    covered = int((count > 0).sum())
    if overlapped > max(4, covered // 10000):  # a few centres exactly on shared edges are not overlap
        wrapped = " once wrapped as REPEAT reads them" if outside else ""
        return f"texture coordinates overlap{wrapped} ({overlapped} of {covered} texels at {res}² are covered twice)"
    return None



def xatlas_atlas(mesh: Mesh, resolution: int, progress=NULL_PROGRESS, options: UnwrapOptions | None = None,
                 weights: np.ndarray | None = None) -> Atlas:
    """Unwrap and pack with xatlas for a `resolution`² texture.

    xatlas charting grows much faster than linearly with mesh size (the 69k-triangle bunny: 32 s
    as one mesh, 3.2 s as 32 pieces, same utilization), and it charts separate meshes on
    separate threads, so large meshes are cut into spatial pieces of about `faces_per_piece`
    faces, charted separately and packed into one atlas. Charts never cross a cut. Meshes of at
    least `options.split_faces` faces take the split path (aobake.unwrap.split).

    xatlas holds the GIL for the whole unwrap (measured: a 13 s unwrap in a thread starved the
    main thread for 12.9 s), so Ctrl-C and SIGTERM would wait for it; it runs in a forked child
    process instead (see `run_interruptibly`), which the main thread kills on an interrupt.

    weights : (F,) float64 in (0, 1], each face's atlas weight (aobake.unwrap.weights), or None:
    a face of weight w gets w times the texels per unit length of a face of weight 1.
    """
    options = options or UnwrapOptions()
    if len(mesh.faces) >= options.split_faces:
        return split_atlas(mesh, resolution, progress, options, weights)
    progress.note(f"unwrapping {len(mesh.faces)} triangles with xatlas")
    center, scale = unwrap_frame(mesh)
    pieces = spatial_pieces(mesh, options.piece_faces, weights)
    inputs, piece_vertices = piece_inputs(mesh, pieces, center, scale, weights)
    with progress.stage("unwrap", None, "triangles"):  # xatlas reports no progress: elapsed time only
        count, stats, meshes = run_interruptibly(xatlas_generate, inputs, resolution, options, scale,
                                                 what=f"{', '.join(mesh.sources)}: xatlas")
    if count > 1:
        raise InputError(f"{', '.join(mesh.sources)}: xatlas split the atlas into {count} pages")
    vmapping, faces, uv = join_pieces(len(mesh.faces), pieces, piece_vertices, meshes)
    return Atlas(vmapping, faces, uv, "xatlas", stats)


def xatlas_generate(inputs: list, resolution: int, options: UnwrapOptions, scale: float = 1.0):
    """xatlas on pieces [(vertices (V, 3) float32, faces (F, 3) uint32, normals (V, 3) float32)],
    vertices in the unwrap frame (`scale` xatlas units per mesh unit of a face of weight 1, the
    largest): returns (atlas count, stats, [(vmapping, indices, uv)] per piece)."""
    return xatlas_run(inputs, resolution, options.padding, options.brute_force, options.max_iterations,
                      options.texels_per_unit / scale)  # texels per mesh unit -> per xatlas unit
