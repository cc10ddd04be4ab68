"""The data flow of DESIGN.md: load, unwrap, rasterize, trace (or GL), dilate. Returns data; writes nothing.

`bake()` computes a scene's maps (or per-vertex values) into a `BakeResult`;
`aobake.exchange.bakedir.write_bake` writes it as a bake folder.
"""

from __future__ import annotations

import functools
import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .adaptive import adaptive_report
from .atlas import Atlas
from .cache import Cache, default_cache_dir
from .config import BakeSettings, estimated_bytes
from .denoise import denoise_maps
from .dilate import dilate
from .errors import ConfigError, InputError
from .exchange.gltfasset import Flat
from .exchange.manifest import sha256_file
from .gl.bake import bake_gl
from .gltfbake import asset_input, asset_parts, asset_tangents, load_asset
from .maps import Maps, PointSums, reduce_to_maps
from .mesh import SUFFIXES, Mesh, load_meshes, mesh_parts
from .occlusion.occluders import SceneOccluders, faces_clear_of_occluders, needs_occluders, scene_occluders
from .occlusion.unoccludable import unoccludable_faces
from .paths import check_name
from .progress import NULL_PROGRESS, Stopwatch
from .projection import (
    Cage,
    Projection,
    all_missed,
    auto_cage_distance,
    cage_rays,
    check_cage_reach,
    fill_misses,
    intersect,
    project,
)
from .raster import rasterize, require_coverage
from .surface import OFFSET_REL, Texels
from .tangent.maps import atlas_tangents, bent_tangent
from .trace import OcclusionScene
from .trace import trace as trace_texels
from .unwrap import UnwrapOptions, make_atlas
from .vertexbake import reduce_to_vertices, vertex_points

log = logging.getLogger("aobake")


@dataclass
class BakeResult:
    """What a bake computed, ready for `exchange.bakedir.write_bake`.

    name : str                      NAME of the output files
    inputs : list                   the mesh paths (recorded in the manifest)
    settings : BakeSettings
    mesh : Mesh                     the baked scene
    atlas : Atlas or None           None for per-vertex bakes
    texels : Texels                 the bake's surface points (per-vertex: 3 per face)
    maps : Maps or None             F (R, R), B (R, R, 3), stderr, coverage; None per vertex
    info : dict                     trace (or GL) figures for the manifest
    seconds : dict                  stage timings
    gl_maps : Maps or None          with method 'both': the GL bake beside the ray-traced one
    tangents : (F, 3, 4) float32 or None  MikkTSpace per atlas face corner (NAME.glb's TANGENT)
    asset : Flat or None            a glTF input as its document, flattened into `mesh` (gltfbake)
    Bt, gl_Bt : (R, R, 3) float32 or None  tangent-space B of maps / gl_maps (OpenGL convention),
                                    when settings.bent_space or a preset asks for it
    misses : (R, R) float32 or None high-to-low bakes: fraction of each texel's points whose
                                    projection ray found no source (NAME_misses.png)
    projection : Projection or None high-to-low bakes: the source points traced (keyed by the
                                    target's texels, which `texels` holds), hits and heights
    vertex_F, vertex_B, vertex_stderr : per-vertex bakes: (V,), (V, 3), (V,)
    points_skipped : int          per-vertex bakes: points skipped as unoccludable
    files, manifest : filled in by write_bake
    """

    name: str
    inputs: list
    settings: BakeSettings
    mesh: Mesh
    atlas: Atlas | None
    texels: Texels
    maps: Maps | None
    info: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    gl_maps: Maps | None = None
    tangents: np.ndarray | None = None
    Bt: np.ndarray | None = None
    gl_Bt: np.ndarray | None = None
    asset: Flat | None = None  # a glTF input baked as an asset: NAME.glb is the input plus AO
    misses: np.ndarray | None = None
    projection: Projection | None = None
    vertex_F: np.ndarray | None = None
    vertex_B: np.ndarray | None = None
    vertex_stderr: np.ndarray | None = None
    points_skipped: int = 0
    extra: dict = field(default_factory=dict)  # merged into the manifest (tiled bakes: 'distributed')
    files: dict = field(default_factory=dict)
    manifest: dict = field(default_factory=dict)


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
         trace_fn=None) -> BakeResult:
    """Bake F and B for the scene formed by `inputs` (mesh files); nothing is written.

    `mesh` replaces loading (procedural scenes); `inputs` is then only recorded.
    `trace_fn` replaces trace.trace for the ray-traced maps (aobake.distributed traces tiles).
    With `settings.per_vertex`, bakes per vertex instead (bake_vertices).
    """
    check_name(output_name(settings, inputs), "the output name (--name, else the first input's stem)", ConfigError)
    if settings.per_vertex:
        return bake_vertices(inputs, settings, progress, mesh)
    check_memory(settings)
    watch = Stopwatch()
    asset = None
    with watch("load"), progress.stage("load", None, ""):
        asset_path = asset_input(inputs, settings) if mesh is None else None
        if asset_path is not None:
            asset = load_asset(asset_path, settings)
            mesh = asset.mesh
        mesh = mesh if mesh is not None else load_meshes(inputs)
    atlas, texels = prepare(mesh, settings, progress, watch)
    check_pack_uvs(settings, atlas)
    with watch("tangents"):
        tangents = atlas_tangents(mesh, atlas)
        if asset is not None and wants_tangent_space(settings):  # B in the frames of the GLB written
            tangents = asset_tangents(asset, atlas, tangents)
    # what is traced: the mesh's own texel points, or (high-to-low) the source points they project to
    traced_mesh, traced, projected = mesh, texels, None
    if settings.projects:
        projected = projection_stage(inputs, mesh, texels, settings, progress, watch)
        traced_mesh, traced = projected.occluding, projected.projection.texels
    # occluders, the ground and same-mesh groups around what is traced (the source of a projection)
    occluders = load_occluders([] if projected is not None else inputs, traced_mesh, settings, watch,
                               asset_parts(asset) if asset is not None and projected is None else None)
    gl_maps: Maps | None = None
    maps: Maps | None = None
    info: dict = {}
    gl_info: dict = {}
    if projected is not None and not projected.projection.hit.any():
        # every texel a miss: nothing to trace or fill from; F = 0 and the target's normal, flagged
        maps, info = dilate(all_missed(texels), settings.padding), {"rays": 0}
        gl_maps = maps if settings.method != "rt" else None
        gl_info = {"method": "gl", "points": 0}
    if settings.method in ("gl", "both") and gl_maps is None:
        with watch("gl"):
            gl_maps, gl_info = compute_gl_maps(traced_mesh, traced, settings, progress, occluders)
            with progress.stage("dilate", None, ""):
                if projected is not None:
                    gl_maps = fill_misses(gl_maps, projected.projection.coverage)
                gl_maps = dilate(gl_maps, settings.padding)
    if settings.method == "gl":
        maps, info = gl_maps, gl_info
    elif projected is None or projected.projection.hit.any():
        maps, info = compute_maps(traced_mesh, traced, settings, progress, trace_fn, occluders, watch)
        with watch("dilate"), progress.stage("dilate", None, ""):
            if projected is not None:
                maps = fill_misses(maps, projected.projection.coverage)
            maps = dilate(maps, settings.padding)
    if settings.method == "both":
        info = dict(info, gl=gl_info)
    Bt = gl_Bt = None
    if wants_tangent_space(settings):
        assert maps is not None
        with watch("tangents"):
            Bt = tangent_space_B(mesh, atlas, texels, maps, tangents, settings)
            if gl_maps is not None and settings.method == "both":
                gl_Bt = tangent_space_B(mesh, atlas, texels, gl_maps, tangents, settings)
    result = BakeResult(output_name(settings, inputs), list(inputs), settings, mesh, atlas, texels, maps, info,
                        watch.seconds, gl_maps if settings.method == "both" else None, tangents, Bt, gl_Bt, asset)
    if projected is not None:
        result.misses = projected.projection.missed
        result.projection = projected.projection
        result.extra["projection"] = projected.report(info)
    return result


def wants_tangent_space(settings: BakeSettings) -> bool:
    """Whether the bake writes tangent-space B (--bent-space tangent/both, or an engine preset)."""
    return settings.bent_space != "object" or settings.preset != "none"


def tangent_space_B(mesh: Mesh, atlas: Atlas, texels: Texels, maps: Maps, tangents: np.ndarray,
                    settings: BakeSettings) -> np.ndarray:
    """(R, R, 3) tangent-space B of `maps` in the MikkTSpace frames of `tangents` (OpenGL convention)."""
    normals = mesh.normals[atlas.vmapping][atlas.faces]
    return bent_tangent(maps, texels, tangents, normals, settings.padding)


def check_pack_uvs(settings: BakeSettings, atlas: Atlas) -> None:
    """--pack-into writes F into a texture laid out on the mesh's own UVs: refuse an unwrapped atlas."""
    if settings.pack_into is not None and atlas.source != "mesh":
        raise ConfigError(f"--pack-into {settings.pack_into}: the texture is laid out on the mesh's own UVs, but "
                          f"this bake unwrapped the mesh ({atlas.source}); give a mesh with UVs in [0, 1] "
                          "and --uv keep")


@dataclass(frozen=True)
class Projected:
    """A high-to-low bake's projection: the source, what occludes, the source points traced.

    source : Mesh           the detailed mesh (every --from file, one scene)
    occluding : Mesh        what the trace sees: the source, with --low-occludes the source then
                            the target (source faces first, so the points' faces index both)
    projection : Projection the source points of the target's texel points, and the misses
    cage : Cage
    paths : list of str     the source files
    seconds : float         wall time of the projection (rays, hits, source points)
    embree_seconds : float  of which inside Embree's INTERSECT queries, summed over threads
    bvh_seconds : float     of which building the source's BVH
    """

    source: Mesh
    occluding: Mesh
    projection: Projection
    cage: Cage
    paths: list
    seconds: float
    embree_seconds: float
    bvh_seconds: float

    def report(self, trace_info: dict) -> dict:
        """The manifest's `projection` entry: sources, cage, misses, the projection rays' cost."""
        out = {"sources": [{"path": p, "sha256": sha256_file(p) if os.path.isfile(p) else None}
                           for p in self.paths],
               "source_triangles": int(len(self.source.faces)), "cage": self.cage.describe(),
               "low_occludes": len(self.occluding.faces) != len(self.source.faces),
               **self.projection.summary(), "seconds": round(self.seconds, 4),
               "embree_seconds": round(self.embree_seconds, 4), "bvh_seconds": round(self.bvh_seconds, 4)}
        cage_path = self.cage.mesh.sources[0] if self.cage.mesh is not None and self.cage.mesh.sources else None
        if cage_path is not None and os.path.isfile(cage_path):
            out["cage_file"] = {"path": cage_path, "sha256": sha256_file(cage_path)}
        ao_rays, ao_seconds = trace_info.get("rays"), trace_info.get("embree_seconds")
        if ao_rays and ao_seconds and out["rays"]:
            # Embree time of one projection ray (INTERSECT) against one AO ray (OCCLUDED), and of
            # all projection rays against all AO rays (the AO figure holds its own BVH build)
            out["cost_per_ray_vs_ao_ray"] = round((self.embree_seconds / out["rays"]) / (ao_seconds / ao_rays), 3)
            out["cost_vs_ao_rays"] = round(self.embree_seconds / ao_seconds, 5)
        return out


def source_paths(inputs, settings: BakeSettings) -> list[str]:
    """The source meshes of a high-to-low bake: --from, or --from-rule's namesakes of the inputs.

    With the rule LOW:HIGH, each input whose name (without extension) ends in LOW bakes from the
    file beside it whose name ends in HIGH instead (same extension first, then any mesh format).
    InputError names an input the rule does not fit or whose namesake is missing.
    """
    if settings.sources:
        return list(settings.sources)
    if settings.from_rule is None:
        return []
    low, high = settings.from_rule.split(":")
    out = []
    for path in map(str, inputs):
        folder, base = os.path.split(path)
        stem, ext = os.path.splitext(base)
        if not stem.endswith(low) or stem == low:
            raise InputError(f"{path}: its name does not end in {low!r} (--from-rule {settings.from_rule})")
        twin = stem[: -len(low)] + high
        candidates = [os.path.join(folder, twin + e) for e in (ext, *SUFFIXES, *(x.upper() for x in SUFFIXES))]
        found = next((c for c in candidates if os.path.isfile(c)), None)
        if found is None:
            raise InputError(f"{path}: --from-rule {settings.from_rule} finds no {twin}.* beside it")
        out.append(found)
    return out


def projection_stage(inputs, target: Mesh, texels: Texels, settings: BakeSettings, progress=NULL_PROGRESS,
                     watch: Stopwatch | None = None) -> Projected:
    """Load the source (and cage), cast one projection ray per target texel point; times
    'load_source' and 'projection'. Misses are logged as a warning (all of them too: the bake then
    holds F = 0 and says so)."""
    watch = watch or Stopwatch()
    paths = source_paths(inputs, settings)
    with watch("load_source"):
        source = load_meshes(paths)
        cage = make_cage(target, settings)
    with watch("projection"):
        progress.start("projection", len(texels))
        t0 = time.perf_counter()
        rays = cage_rays(target, texels, cage)
        face, bary, t, embree_seconds, bvh_seconds = intersect(OcclusionScene(source, robust=True), rays,
                                                                 settings.threads)
        seconds = time.perf_counter() - t0
        projection = project(source, texels, rays, face, bary, t)
        progress.advance(len(texels))
        progress.finish()
    summary = projection.summary()
    where = f"cage front {cage.front:g}, back {cage.back:g}" if cage.mesh is None else f"cage {settings.cage}"
    if not projection.hit.any():
        log.warning("%s: no projection ray from the target's texels reached the source within the cage (%s): "
                    "every texel is a miss (F = 0, B = the target's normal; NAME_misses.png is white); widen the "
                    "cage (--cage-distance)", ", ".join(paths), where)
    elif summary["texels_missed"]:
        log.warning("%d of %d texels (%.2f%%) found no source within the cage (%s): filled from their "
                    "neighbours, shown in NAME_misses.png", summary["texels_missed"], summary["texels"],
                    100 * summary["miss_fraction"], where)
    occluding = source
    if settings.low_occludes:
        occluding = Mesh(np.concatenate([source.vertices, target.vertices]),
                         np.concatenate([source.faces, target.faces + len(source.vertices)]),
                         np.concatenate([source.normals, target.normals]), None, source.sources + target.sources)
    return Projected(source, occluding, projection, cage, paths, seconds, embree_seconds, bvh_seconds)


def make_cage(target: Mesh, settings: BakeSettings) -> Cage:
    """The Cage the settings describe; a cage mesh must have the target's faces, in order."""
    if settings.cage is not None:
        cage_mesh = load_meshes([settings.cage])
        if len(cage_mesh.faces) != len(target.faces):
            raise InputError(f"{settings.cage}: a cage needs the target's topology: it has {len(cage_mesh.faces)} "
                             f"faces, the target {len(target.faces)}")
        offset = (cage_mesh.vertices[cage_mesh.faces] - target.vertices[target.faces]).mean(axis=1)
        if not np.abs(cage_mesh.vertices[cage_mesh.faces] - target.vertices[target.faces]).any():
            raise InputError(f"{settings.cage}: the cage is the target itself (no vertex pushed out): its rays "
                             "have no length and find no source; push it outwards, or give --cage-distance")
        inside = int((np.einsum("fd,fd->f", offset, target.face_normals()) < 0).sum())
        if inside:
            log.warning("%s: %d of %d cage faces lie inside the target (a cage is the target pushed outwards; are "
                        "its faces in the target's order?)", settings.cage, inside, len(target.faces))
        return Cage(0.0, settings.cage_back, cage_mesh)
    if settings.cage_distance is not None:
        return check_cage_reach(target, Cage(settings.cage_distance, settings.cage_distance))
    if settings.cage_front is not None and settings.cage_back is not None:
        return check_cage_reach(target, Cage(settings.cage_front, settings.cage_back))
    d = auto_cage_distance(target)
    return Cage(d, d)



def prepare(mesh: Mesh, settings: BakeSettings, progress=NULL_PROGRESS,
            watch: Stopwatch | None = None) -> tuple[Atlas, Texels]:
    """The atlas of `mesh` (its UVs or an unwrap) and the texels it covers at the bake's resolution;
    times 'unwrap' and 'raster' on `watch`."""
    watch = watch or Stopwatch()
    with watch("unwrap"):
        atlas = make_atlas(mesh, settings.uv, settings.resolution, progress, unwrap_options(settings),
                           atlas_cache(settings))
    with watch("raster"):
        texels = require_coverage(mesh, atlas, rasterize(mesh, atlas, settings.resolution, settings.supersample,
                                                         progress))
    return atlas, texels


def load_occluders(inputs, mesh: Mesh, settings: BakeSettings, watch: Stopwatch,
                   parts: tuple | None = None) -> SceneOccluders | None:
    """The occluding scene beyond `mesh` (aobake.occluders): occluder files, the ground, the input
    meshes for same-mesh (`parts`: mesh_parts' labels and names of `mesh`, when the caller has
    them); None when the settings ask for none. Timed as 'occluders'."""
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


def bake_vertices(inputs, settings: BakeSettings, progress=NULL_PROGRESS, mesh: Mesh | None = None) -> BakeResult:
    """Per-vertex F and B (area-weighted over each vertex's surroundings); no atlas, no texels."""
    if settings.method != "rt":
        raise ConfigError("per-vertex bakes are ray traced: use --method rt with --per-vertex")
    watch = Stopwatch()
    with watch("load"):
        mesh = mesh if mesh is not None else load_meshes(inputs)
    occluders = load_occluders(inputs, mesh, settings, watch)
    with watch("trace"):
        points, owner, weight = vertex_points(mesh)
        sums, stats, skipped = trace_points(mesh, points, settings, progress, occluders=occluders)
        F, B, err = reduce_to_vertices(owner, weight, sums, len(mesh.vertices))
    info = {"rays": int(stats.rays)} if stats.scene is None else {"rays": int(stats.rays), "scene": stats.scene}
    return BakeResult(output_name(settings, inputs), list(inputs), settings, mesh, None, points, None,
                      info, watch.seconds, vertex_F=F, vertex_B=B, vertex_stderr=err,
                      points_skipped=skipped)


def compute_maps(mesh: Mesh, texels: Texels, settings: BakeSettings, progress=NULL_PROGRESS, trace_fn=None,
                 occluders: SceneOccluders | None = None, watch: Stopwatch | None = None):
    """Ray-trace the texels into Maps; returns (maps, trace info for the manifest).

    Points on faces that nothing can occlude (aobake.unoccludable) get F = 1, B = n without rays.
    occluders : the occluding scene beyond the mesh (aobake.occluders), or None.
    watch : times 'trace' and, with --denoise, 'denoise' (its own stage, in progress too).
    """
    watch = watch or Stopwatch()
    with watch("trace"):
        sums, stats, skipped = trace_points(mesh, texels, settings, progress, trace_fn, occluders)
        maps = reduce_to_maps(texels.texel, sums, settings.resolution)
    info = {"rays": stats.rays, "threads": stats.threads, "embree_seconds": round(stats.embree_seconds, 4),
            "rays_per_second": round(stats.rays / stats.seconds) if stats.seconds > 0 else None,
            "points_skipped_unoccludable": skipped, "points_in_contact": stats.contact_points}
    if stats.scene is not None:
        info["scene"] = stats.scene
    if settings.target_error is not None:
        info["adaptive"] = adaptive_report(sums, maps, settings, stats.rays)
    if settings.denoise:
        with watch("denoise"), progress.stage("denoise", None, ""):
            t = time.perf_counter()
            maps, info["denoise"] = denoise_maps(maps, texels, sums, mesh)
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


def compute_gl_maps(mesh: Mesh, texels: Texels, settings: BakeSettings, progress=NULL_PROGRESS,
                    occluders: SceneOccluders | None = None):
    """Shadow-map many-lights bake of the same texels; returns (maps, info for the manifest)."""
    return bake_gl(mesh, texels, settings, progress, occluders)
