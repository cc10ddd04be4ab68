"""The data flow of DESIGN.md: load, unwrap, rasterize, trace (or GL), dilate. Returns data; writes nothing.

`bake()` computes a scene's maps into a `TextureBake` (or per-vertex values into a `VertexBake`);
`aobake.exchange.bakedir.write_bake` writes either as a bake folder. The ray tracer
(`compute_rt_maps`) and GL (`aobake.gl.bake.compute_gl_maps`) are `Backend`s of one signature.
"""

from __future__ import annotations

import functools
import logging
import os
import time
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from .adaptive import adaptive_report
from .atlas import Atlas
from .bakes import TextureBake, VertexBake
from .cache import Cache, default_cache_dir
from .config import BakeSettings, estimated_bytes
from .denoise import denoise_maps
from .dilate import dilate
from .errors import ConfigError
from .exchange.engines import ORM
from .exchange.gltfasset import Flat
from .exchange.gltfpack import baked_set, pack_problem
from .exchange.meshfile import mesh_parts, read_mesh
from .gl.bake import compute_gl_maps
from .gltfbake import asset_input, asset_parts, asset_tangents, load_asset, texture_sets
from .highlow import make_cage, projection_stage
from .maps import Maps, PointSums, reduce_to_maps
from .mesh import Mesh
from .occlusion.occluders import SceneOccluders, faces_clear_of_occluders, needs_occluders, scene_occluders
from .occlusion.unoccludable import unoccludable_faces
from .paths import check_name
from .progress import NULL_PROGRESS, Stopwatch
from .projection import Projection, all_missed, fill_misses
from .raster import report_uv_reuse, require_coverage, udim_tiles
from .rastercache import cached_rasterize
from .setbake import Shared, bake_sets, bake_udim, summed
from .surface import OFFSET_REL, Texels
from .tangent.bent import atlas_tangents, bent_tangent
from .texsets import obj_sets
from .trace import trace as trace_texels
from .unwrap import UnwrapOptions, Weighting, make_atlas
from .vertexbake import reduce_to_vertices, vertex_points

log = logging.getLogger("aobake")


class Backend(Protocol):
    """A way to compute maps, shared by the ray tracer and GL (as pbrt's integrators share Li):
    (mesh, texels, settings, progress, occluders, watch) -> (Maps, info for the manifest). Each
    backend times its own stages on `watch` (the ray tracer's 'trace' and 'denoise', GL's 'gl')."""

    def __call__(self, mesh: Mesh, texels: Texels, settings: BakeSettings, progress=NULL_PROGRESS,
                 occluders: SceneOccluders | None = None, watch: Stopwatch | None = None) -> tuple[Maps, dict]: ...


@dataclass(frozen=True)
class Method:
    """One backend as a bake runs it: what it computes with and how its fill is timed.

    compute : Backend
    fill_stage : str    the Stopwatch key of its miss fill and gutter ('dilate'; GL's count as 'gl')
    no_rays : dict      its info when a projection missed everywhere and nothing is computed
    """

    compute: Backend
    fill_stage: str
    no_rays: dict


def methods(settings: BakeSettings, trace_fn=None) -> dict[str, Method]:
    """{'rt' and/or 'gl': Method} of settings.method, in the order they run (with 'both', GL first).

    trace_fn : replaces trace.trace in the ray tracer (aobake.distributed traces tiles).
    """
    rt = Method(functools.partial(compute_rt_maps, trace_fn=trace_fn), "dilate", {"rays": 0})
    gl = Method(compute_gl_maps, "gl", {"method": "gl", "points": 0})
    return {"rt": {"rt": rt}, "gl": {"gl": gl}, "both": {"gl": gl, "rt": rt}}[settings.method]


def unwrap_options(settings: BakeSettings) -> UnwrapOptions:
    return UnwrapOptions.from_settings(settings)


def atlas_cache(settings: BakeSettings) -> Cache | None:
    """The atlas cache the settings ask for, or None."""
    if not settings.use_cache:
        return None
    return Cache(settings.cache_dir or default_cache_dir())


def check_memory(settings: BakeSettings) -> None:
    """Refuse, before allocating, a resolution that cannot fit in this machine's memory."""
    need = estimated_bytes(settings.resolution, settings.supersample)
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return
    if need > 0.8 * have:
        raise ConfigError(f"resolution {settings.resolution} x supersample {settings.supersample} needs about "
                          f"{need / 2**30:.1f} GiB, more than this machine's {have / 2**30:.1f} GiB can hold")


def bake(inputs, settings: BakeSettings, progress=NULL_PROGRESS, mesh: Mesh | None = None,
         trace_fn=None, tile: int | None = None, atlas: Atlas | None = None, faces: np.ndarray | None = None,
         flat: Flat | None = None, shared: Shared | None = None) -> TextureBake | VertexBake:
    """Bake F and B for the scene formed by `inputs` (mesh files); nothing is written.

    `mesh` replaces loading (procedural scenes); `inputs` is then only recorded.
    `trace_fn` replaces trace.trace for the ray-traced maps (aobake.distributed traces tiles).
    With `settings.per_vertex`, bakes per vertex instead (bake_vertices). Kept UVs on UDIM tiles
    (raster.udim_tiles) bake one tile after another (setbake.bake_udim); `tile` is the one to bake,
    `atlas` the layout made once for all of them. A glTF asset or OBJ whose materials' UV spaces
    overlap each other bakes one texture set per material (setbake.bake_sets: `faces` (F,) bool is the
    set's, `flat` the asset loaded once); `shared`: what every part shares, computed once (setbake.Shared).
    """
    check_name(output_name(settings, inputs), "the output name (--name, else the first input's stem)", ConfigError)
    if settings.per_vertex:
        return bake_vertices(inputs, settings, progress, mesh)
    check_memory(settings)
    watch = Stopwatch()
    asset, sets, named = None, None, () if mesh is not None else inputs  # the files a mesh is read from name its parts
    with watch("load"), progress.stage("load", None, ""):
        asset_path = asset_input(inputs, settings) if mesh is None and flat is None else None
        if asset_path is not None:
            asset, sets = load_asset(str(asset_path), settings)
        elif flat is not None:  # a part's (faces given) or a caller's asset
            asset, sets = flat, texture_sets(flat, settings) if faces is None else None
        mesh = asset.mesh if asset is not None else mesh if mesh is not None else read_mesh(inputs)
    weighting = Weighting.of(settings.texel_density, named, asset)
    bake_one = PartBaker(list(inputs), progress, trace_fn)  # of a part, where the bake splits into parts
    sets = obj_sets(inputs, mesh, settings) if faces is None and asset is None else sets
    if faces is None and sets is not None:
        return bake_sets(bake_one, inputs, settings, mesh, asset, sets, watch.seconds)
    if tile is None and faces is None and asset is None and settings.uv != "xatlas" and mesh.uv is not None:
        tiles = udim_tiles(mesh.uv, mesh.faces)
        if tiles is not None:  # kept UVs on UDIM tiles; unwrapped (--uv auto, overlapping): one ordinary bake
            atlas = layout(mesh, settings, progress, watch, weighting)  # timed once, before the tiles
            if atlas.source != "mesh":  # the load and unwrap above are this bake's too
                unwrapped = bake_one(settings, mesh, tile=0, atlas=atlas)
                return replace(unwrapped, seconds=summed([unwrapped.seconds, watch.seconds]))
            return bake_udim(bake_one, settings, mesh, atlas, np.unique(tiles).tolist(), before=watch.seconds)
    cage = make_cage(mesh, settings) if settings.projects else None  # a wrong cage fails before the unwrap
    atlas, texels = prepare(mesh, settings, progress, watch, tile, atlas, faces, weighting)
    settings = replace(settings, resolution=texels.resolution)  # an asset's --texel-density may lower it
    check_pack_uvs(settings, atlas, asset)
    with watch("tangents"):
        tangents = shared.tangents if shared is not None else bake_tangents(mesh, atlas, asset, settings)
    # what is traced: the mesh's own texel points, or (high-to-low) the source points they project to
    traced_mesh, traced, projected = mesh, texels, None
    if settings.projects:
        projected = projection_stage(inputs, mesh, texels, settings, progress, watch, cage,
                                     output_name(settings, inputs))
        traced_mesh, traced = projected.occluding, projected.projection.texels
    # occluders, the ground and same-mesh groups around what is traced (the source of a projection)
    occluders = (shared.occluders if shared is not None and projected is None else
                 load_occluders([] if projected is not None else inputs, traced_mesh, settings, watch,
                                asset_parts(asset) if asset is not None and projected is None else None))
    computed = {key: compute_filled(method, traced_mesh, traced, texels, settings, progress, occluders,
                                    projected.projection if projected is not None else None, watch)
                for key, method in methods(settings, trace_fn).items()}
    maps, info = computed["gl" if settings.method == "gl" else "rt"]
    gl_maps = computed["gl"][0] if settings.method == "both" else None
    if settings.method == "both":
        info = dict(info, gl=computed["gl"][1])
    Bt = gl_Bt = None
    if wants_tangent_space(settings):
        with watch("tangents"):
            Bt = tangent_space_B(mesh, atlas, texels, maps, tangents, settings)
            if gl_maps is not None:
                gl_Bt = tangent_space_B(mesh, atlas, texels, gl_maps, tangents, settings)
    result = TextureBake(output_name(settings, inputs), list(inputs), settings, mesh, atlas, texels, maps, info,
                         watch.seconds, gl_maps, tangents, Bt, gl_Bt, asset)
    reuse = report_uv_reuse(mesh, atlas, texels, tile if tile and atlas.source == "mesh" else None, faces)
    if reuse is not None:
        result.extra["uv"] = reuse
    if projected is not None:
        result.misses = projected.projection.missed
        result.projection = projected.projection
        result.extra["projection"] = projected.report(info)
    return result


def compute_filled(method: Method, mesh: Mesh, points: Texels, texels: Texels, settings: BakeSettings,
                   progress, occluders: SceneOccluders | None, projection: Projection | None,
                   watch: Stopwatch) -> tuple[Maps, dict]:
    """(Maps, info) of `method` at `points` on `mesh`, misses filled and the gutter dilated.

    texels : the bake's own texel points (the target's, when `points` are a projection's source
        points); projection : the high-to-low projection, or None.
    """
    if projection is not None and not projection.hit.any():
        # every texel a miss: nothing to trace or fill from; F = 0 and the target's normal, flagged
        return dilate(all_missed(texels), settings.padding), dict(method.no_rays)
    maps, info = method.compute(mesh, points, settings, progress, occluders, watch)
    with watch(method.fill_stage), progress.stage("dilate", None, ""):
        if projection is not None:
            maps = fill_misses(maps, projection.coverage)
        maps = dilate(maps, settings.padding)
    return maps, info


def bake_tangents(mesh: Mesh, atlas: Atlas, asset: Flat | None, settings: BakeSettings) -> np.ndarray:
    """(F, 3, 4) float32 corner tangents of `atlas`: its MikkTSpace (NAME.glb's TANGENT), or for an
    asset baked into tangent space the frames of the GLB written (gltfbake.asset_tangents)."""
    tangents = atlas_tangents(mesh, atlas)
    return asset_tangents(asset, atlas, tangents) if asset is not None and wants_tangent_space(settings) else tangents


def wants_tangent_space(settings: BakeSettings) -> bool:
    """Whether the bake writes tangent-space B (--bent-space tangent/both, or an engine preset)."""
    return settings.bent_space != "object" or settings.preset != "none"


def tangent_space_B(mesh: Mesh, atlas: Atlas, texels: Texels, maps: Maps, tangents: np.ndarray,
                    settings: BakeSettings) -> np.ndarray:
    """(R, R, 3) tangent-space B of `maps` in the MikkTSpace frames of `tangents` (OpenGL convention)."""
    normals = mesh.normals[atlas.vmapping][atlas.faces]
    return bent_tangent(maps, texels, tangents, normals, settings.padding)


def check_pack_uvs(settings: BakeSettings, atlas: Atlas, asset=None) -> None:
    """--pack-into writes F into a texture laid out on the mesh's own UVs: refuse an unwrapped atlas.
    --pack-into orm (each glTF material's own texture; `asset` the gltfasset.Flat or None): refuse
    what exchange.gltfpack.pack_problem refuses, and inputs that are not one glTF."""
    if settings.pack_into == ORM:
        if asset is None:
            raise ConfigError("--pack-into orm packs F into each material of one glTF/GLB input baked into maps; "
                              "for other inputs give --pack-into TEXTURE.png")
        problem = pack_problem(asset.asset, baked_set(asset, atlas.source != "mesh"))
        if problem:
            raise ConfigError(f"--pack-into orm: {asset.asset.path}: {problem}")
        return
    if settings.pack_into is not None and atlas.source != "mesh":
        raise ConfigError(f"--pack-into {settings.pack_into}: the texture is laid out on the mesh's own UVs, but "
                          f"this bake unwrapped the mesh ({atlas.source}); give a mesh with UVs in [0, 1] "
                          "and --uv keep")


def prepare(mesh: Mesh, settings: BakeSettings, progress=NULL_PROGRESS,
            watch: Stopwatch | None = None, tile: int | None = None,
            atlas: Atlas | None = None, faces: np.ndarray | None = None,
            weighting: Weighting | None = None) -> tuple[Atlas, Texels]:
    """The atlas of `mesh` (its UVs or an unwrap) and the texels it covers at the bake's resolution
    (the atlas's own where --texel-density lowered it; of one UDIM `tile` of the mesh's UVs, when
    the atlas is them; None or 0: all; `faces`, (F,) bool: only those, a texture set); `atlas`,
    when given, is the layout (else made: layout()); times 'unwrap' and 'raster' on `watch`."""
    watch = watch or Stopwatch()
    atlas = atlas if atlas is not None else layout(mesh, settings, progress, watch, weighting)
    with watch("raster"):
        tile = tile if tile and atlas.source == "mesh" else None
        texels = require_coverage(mesh, atlas, cached_rasterize(mesh, atlas, atlas.resolution or settings.resolution,
                                                                settings.supersample, progress, tile, faces,
                                                                atlas_cache(settings)))
    return atlas, texels


def layout(mesh: Mesh, settings: BakeSettings, progress=NULL_PROGRESS, watch: Stopwatch | None = None,
           weighting: Weighting | None = None) -> Atlas:
    """The atlas of `mesh` the settings ask for (make_atlas, weighted by --texel-density), timed as 'unwrap'."""
    with (watch or Stopwatch())("unwrap"):
        return make_atlas(mesh, settings.uv, settings.resolution, progress, unwrap_options(settings),
                          atlas_cache(settings), settings.strict_uv, weighting)


def load_occluders(inputs, mesh: Mesh, settings: BakeSettings, watch: Stopwatch,
                   parts: tuple | None = None) -> SceneOccluders | None:
    """The occluding scene beyond `mesh` (aobake.occlusion.occluders): occluder files, the ground,
    the input meshes for same-mesh (`parts`: mesh_parts' labels and names of `mesh`, when the
    caller has them); None when the settings ask for none. Timed as 'occluders'."""
    if not needs_occluders(settings):
        return None
    with watch("occluders"):
        if parts is None:
            parts = mesh_parts(inputs) if settings.self_occlusion == "same-mesh" and inputs else None
        elif settings.self_occlusion != "same-mesh":
            parts = None
        return scene_occluders(settings, mesh, parts)


def output_name(settings: BakeSettings, inputs) -> str:
    """NAME of the output files: --name, else the first input's stem, else 'bake'."""
    return settings.name or (os.path.splitext(os.path.basename(str(inputs[0])))[0] if inputs else "bake")


def bake_vertices(inputs, settings: BakeSettings, progress=NULL_PROGRESS, mesh: Mesh | None = None) -> VertexBake:
    """Per-vertex F and B (area-weighted over each vertex's surroundings); no atlas, no texels."""
    if settings.method != "rt":
        raise ConfigError("per-vertex bakes are ray traced: use --method rt with --per-vertex")
    watch = Stopwatch()
    with watch("load"):
        mesh = mesh if mesh is not None else read_mesh(inputs)
    occluders = load_occluders(inputs, mesh, settings, watch)
    with watch("trace"):
        points, owner, weight = vertex_points(mesh)
        sums, stats, skipped = trace_points(mesh, points, settings, progress, occluders=occluders)
        F, B, err = reduce_to_vertices(owner, weight, sums, len(mesh.vertices))
    scene = {} if stats.scene is None else {"scene": stats.scene}
    info = {"rays": int(stats.rays), "sampler": settings.point_set, **scene}
    return VertexBake(output_name(settings, inputs), list(inputs), settings, mesh, points, F, B, err,
                      info, watch.seconds, skipped)


def compute_rt_maps(mesh: Mesh, texels: Texels, settings: BakeSettings, progress=NULL_PROGRESS,
                    occluders: SceneOccluders | None = None, watch: Stopwatch | None = None,
                    trace_fn=None) -> tuple[Maps, dict]:
    """Ray-trace the texels into Maps; returns (maps, trace info for the manifest).

    Points on faces that nothing can occlude (aobake.occlusion.unoccludable) get F = 1, B = n
    without rays. A Backend (its signature is compute_gl_maps'), with one more argument:
    occluders : the occluding scene beyond the mesh (aobake.occlusion.occluders), or None.
    watch : times 'trace' and, with --denoise, 'denoise' (its own stage, in progress too).
    trace_fn : replaces trace.trace (see trace_points).
    """
    watch = watch or Stopwatch()
    with watch("trace"):
        sums, stats, skipped = trace_points(mesh, texels, settings, progress, trace_fn, occluders)
        maps = reduce_to_maps(texels.texel, sums, settings.resolution)
    info = {"rays": stats.rays, "sampler": settings.point_set, "threads": stats.threads,
            "embree_seconds": round(stats.embree_seconds, 4), "points_skipped_unoccludable": skipped,
            "rays_per_second": round(stats.rays / stats.seconds) if stats.seconds > 0 else None,
            "points_in_contact": stats.contact_points, **({} if stats.scene is None else {"scene": stats.scene})}
    if settings.target_error is not None:
        info["adaptive"] = adaptive_report(sums, settings, stats.rays, stats.predicted_error, stats.estimated_error)
    if settings.denoise:
        with watch("denoise"), progress.stage("denoise", None, ""):
            t = time.perf_counter()
            maps, info["denoise"] = denoise_maps(maps, texels, sums, mesh, atlas_cache(settings))
            info["denoise"]["seconds"] = round(time.perf_counter() - t, 4)
    return maps, info


def trace_points(mesh: Mesh, texels: Texels, settings: BakeSettings, progress=NULL_PROGRESS, trace_fn=None,
                 occluders: SceneOccluders | None = None):
    """PointSums for every texel point, tracing only those an occluder could reach.

    trace_fn : callable like trace.trace(mesh, texels, settings, progress) -> (PointSums,
        TraceStats), or None for trace.trace itself.
    occluders : the occluding scene beyond the mesh, passed to the tracer (and to the skip: a
        face within reach of an occluder or the ground is traced).
    Returns (sums, TraceStats, number of points skipped).
    """
    trace = trace_fn or trace_texels
    if occluders is not None:  # the occluding scene goes to trace.trace (tiles refuse scene controls)
        trace = functools.partial(trace_texels, occluders=occluders)

    free = unoccludable_faces(mesh, settings.max_distance)
    if occluders is not None and free.any():
        free &= faces_clear_of_occluders(mesh, occluders, settings.max_distance, OFFSET_REL * max(mesh.radius, 1e-300))
    free = free[texels.face]
    if not free.any():
        sums, stats = trace(mesh, texels, settings, progress)
        return sums, stats, 0
    traced = np.flatnonzero(~free)
    part, stats = trace(mesh, texels.subset(traced), settings, progress)
    n = len(texels)
    total = np.full(n, settings.samples, dtype=np.int64)  # an exact F = 1: as if every ray were clear
    total[traced] = part.total
    clear = total.astype(part.clear.dtype)  # counts, or weights with a falloff
    clear[traced] = part.clear
    direction = texels.normal * total[:, None] if settings.bent_normal else np.zeros((n, 3))
    direction[traced] = part.direction
    return PointSums(clear, total, direction, texels.normal), stats, int(free.sum())


def texture_bake(*args, **kwargs) -> TextureBake:
    """bake() of one tile or set: always maps (per-vertex bakes never reach setbake)."""
    result = bake(*args, **kwargs)
    assert isinstance(result, TextureBake)
    return result


@dataclass(frozen=True)
class PartBaker:
    """texture_bake of one part (a UDIM tile, a texture set) of a bake of `inputs` (setbake.BakeOne),
    with `shared` (setbake.Shared) once `sharing` has computed it."""

    inputs: list
    progress: object
    trace_fn: object
    shared: Shared | None = None

    def __call__(self, settings: BakeSettings, mesh: Mesh | None, **part) -> TextureBake:
        return texture_bake(self.inputs, settings, self.progress, mesh, self.trace_fn, shared=self.shared, **part)

    def sharing(self, settings: BakeSettings, mesh: Mesh, atlas: Atlas, flat: Flat | None,
                watch: Stopwatch) -> PartBaker:
        """This baker with the whole mesh's tangents on `atlas` and its occluders (but a high-to-low
        bake's, loaded around each part's projection) computed once, timed on `watch`."""
        with watch("tangents"):
            tangents = bake_tangents(mesh, atlas, flat, settings)
        occluders = None if settings.projects else load_occluders(
            self.inputs, mesh, settings, watch, asset_parts(flat) if flat is not None else None)
        return replace(self, shared=Shared(tangents, occluders))
