"""bake(): the data flow of DESIGN.md in order - load, unwrap, rasterize, trace, dilate, write."""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from . import __version__
from .config import BakeSettings, estimated_bytes
from .dilate import dilate
from .errors import ConfigError, OutputError
from .images import write_exr, write_png16
from .maps import Maps, PointSums, reduce_to_maps
from .mesh import Mesh, load_meshes
from .raster import Texels, rasterize
from .unwrap import Atlas, UnwrapOptions, make_atlas

log = logging.getLogger("aobake")

AO_CHANNELS = ("R", "G", "B", "A", "coverage")  # coverage: 1 on charts, 0 in the gutter


@dataclass
class BakeResult:
    mesh: Mesh
    atlas: Atlas | None  # None for per-vertex bakes
    texels: Texels
    maps: Maps | None  # None for per-vertex bakes
    files: dict = field(default_factory=dict)
    manifest: dict = field(default_factory=dict)
    gl_maps: Maps | None = None  # with method 'both': the GL bake beside the ray-traced one
    vertex_F: np.ndarray | None = None  # per-vertex bakes: (V,) F and (V, 3) B
    vertex_B: np.ndarray | None = None


def unwrap_options(settings: BakeSettings) -> UnwrapOptions:
    return UnwrapOptions(padding=settings.atlas_padding, piece_faces=settings.atlas_piece_faces,
                         max_iterations=settings.atlas_max_iterations, brute_force=settings.atlas_brute_force)


def atlas_cache(settings: BakeSettings):
    """The atlas cache the settings ask for, or None."""
    if not settings.use_cache:
        return None
    from .cache import Cache, default_cache_dir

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


def bake(inputs, outdir: str, settings: BakeSettings, progress=None, mesh: Mesh | None = None,
         manifest_extra: dict | None = None, trace_fn=None) -> BakeResult:
    """Bake F and B for the scene formed by `inputs` (mesh files) into `outdir`.

    `mesh` replaces loading (procedural scenes); `inputs` is then only recorded.
    `manifest_extra` is merged into the manifest (batch builds record their build key).
    `trace_fn` replaces trace.trace for the ray-traced maps (aobake.distributed traces tiles).
    With `settings.per_vertex`, bakes per vertex instead (bake_vertices).
    """
    if settings.per_vertex:
        return bake_vertices(inputs, outdir, settings, progress, mesh, manifest_extra)
    check_memory(settings)
    prepare_outdir(outdir)
    seconds = {}
    mesh = load_timed(inputs, mesh, seconds)
    if settings.method != "gl" and trace_fn is None:
        from . import prefetch

        prefetch.start(mesh, settings.max_distance)  # scene and skip test overlap unwrap and raster
    t = time.perf_counter()
    atlas = make_atlas(mesh, settings.uv, settings.resolution, progress, unwrap_options(settings),
                       atlas_cache(settings))
    seconds["unwrap"] = time.perf_counter() - t
    t = time.perf_counter()
    texels = rasterize(mesh, atlas, settings.resolution, settings.supersample)
    seconds["raster"] = time.perf_counter() - t
    name = output_name(settings, inputs)
    files = {}
    gl_maps = None
    if settings.method in ("gl", "both"):
        t = time.perf_counter()
        gl_maps, gl_info = compute_gl_maps(mesh, atlas, texels, settings, progress)
        seconds["gl"] = time.perf_counter() - t
        gl_maps = dilate(gl_maps, settings.padding)
    if settings.method == "gl":
        maps, trace_info = gl_maps, gl_info
    else:
        t = time.perf_counter()
        maps, trace_info = compute_maps(mesh, texels, settings, progress, trace_fn)
        seconds["trace"] = time.perf_counter() - t
        t = time.perf_counter()
        maps = dilate(maps, settings.padding)
        seconds["dilate"] = time.perf_counter() - t
    t = time.perf_counter()
    files.update(write_maps(outdir, name, maps, weighting=settings.weighting))
    if settings.method == "both":
        gl_files = write_maps(outdir, name, gl_maps, prefix="gl_", weighting=settings.weighting)
        files.update({f"gl_{k}": v for k, v in gl_files.items()})
        trace_info = dict(trace_info, gl=gl_info)
    if settings.method != "gl" and trace_fn is None:
        prefetch.release(mesh)
    files.update(write_meshes(outdir, name, mesh, atlas, files["F_png"]))
    seconds["write"] = time.perf_counter() - t
    manifest = make_manifest(inputs, settings, mesh, atlas, texels, maps, trace_info, seconds, files)
    manifest.update(manifest_extra or {})
    from .manifest import write_manifest

    files["manifest"] = os.path.join(outdir, f"{name}_manifest.json")
    write_manifest(files["manifest"], manifest)
    return BakeResult(mesh, atlas, texels, maps, files, manifest, gl_maps)


def load_timed(inputs, mesh: Mesh | None, seconds: dict) -> Mesh:
    """The given mesh, or the inputs loaded as one scene; the time goes to seconds['load']."""
    t = time.perf_counter()
    mesh = mesh if mesh is not None else load_meshes(inputs)
    seconds["load"] = time.perf_counter() - t
    return mesh


def output_name(settings: BakeSettings, inputs) -> str:
    """NAME of the output files: --name, else the first input's stem, else 'bake'."""
    return settings.name or (os.path.splitext(os.path.basename(str(inputs[0])))[0] if inputs else "bake")


def bake_vertices(inputs, outdir: str, settings: BakeSettings, progress=None, mesh: Mesh | None = None,
                  manifest_extra: dict | None = None) -> BakeResult:
    """Per-vertex F and B (area-weighted over each vertex's surroundings) into NAME.glb
    (COLOR_0 = F, _BENT_NORMAL = B) and NAME.ply; no atlas, no texels."""
    from .export import write_glb
    from .manifest import sha256_file, versions, write_manifest
    from .vertexbake import reduce_to_vertices, vertex_points, write_ply

    if settings.method != "rt":
        raise ConfigError("per-vertex bakes are ray traced: use --method rt with --per-vertex")
    prepare_outdir(outdir)
    seconds = {}
    mesh = load_timed(inputs, mesh, seconds)
    t = time.perf_counter()
    points, owner, weight = vertex_points(mesh)
    sums, stats, skipped = trace_points(mesh, points, settings, progress)
    F, B, err = reduce_to_vertices(owner, weight, sums, len(mesh.vertices))
    seconds["trace"] = time.perf_counter() - t
    t = time.perf_counter()
    name = output_name(settings, inputs)
    files = {"glb": os.path.join(outdir, f"{name}.glb"), "ply": os.path.join(outdir, f"{name}.ply")}
    color = np.repeat(F[:, None], 3, axis=1)
    write_glb(files["glb"], mesh.vertices, mesh.normals, mesh.faces,
              attributes={"COLOR_0": color, "_BENT_NORMAL": B})
    write_ply(files["ply"], mesh.vertices, mesh.normals, mesh.faces, F, B)
    seconds["write"] = time.perf_counter() - t
    manifest = {"aobake_version": __version__, "versions": versions(), "mode": "per-vertex",
                "inputs": [{"path": str(p), "sha256": sha256_file(p)} for p in inputs if os.path.isfile(p)],
                "settings": settings.to_dict(),
                "counts": {"triangles": int(len(mesh.faces)), "vertices": int(len(mesh.vertices)),
                           "points": int(len(points)), "rays": int(stats.rays),
                           "points_skipped_unoccludable": skipped},
                "seconds": {k: round(v, 4) for k, v in seconds.items()},
                "F": {"mean": float(F.mean()), "min": float(F.min()), "max": float(F.max())},
                "stderr_mean": float(err.mean()),
                "files": {k: os.path.basename(v) for k, v in files.items()}}
    manifest.update(manifest_extra or {})
    files["manifest"] = os.path.join(outdir, f"{name}_manifest.json")
    write_manifest(files["manifest"], manifest)
    return BakeResult(mesh, None, points, None, files, manifest, vertex_F=F, vertex_B=B)


def compute_maps(mesh: Mesh, texels: Texels, settings: BakeSettings, progress=None, trace_fn=None):
    """Ray-trace the texels into Maps; returns (maps, trace info for the manifest).

    Points on faces that nothing can occlude (aobake.skip) get F = 1, B = n without rays.
    """
    sums, stats, skipped = trace_points(mesh, texels, settings, progress, trace_fn)
    maps = reduce_to_maps(texels.texel, sums, settings.resolution)
    info = {"rays": stats.rays, "threads": stats.threads, "embree_seconds": round(stats.embree_seconds, 4),
            "rays_per_second": round(stats.rays / stats.seconds) if stats.seconds > 0 else None,
            "points_skipped_unoccludable": skipped}
    if settings.target_error is not None:
        info["adaptive"] = adaptive_report(sums, maps, settings, stats.rays)
    if settings.denoise:
        from .denoise import denoise_maps

        t = time.perf_counter()
        maps, info["denoise"] = denoise_maps(maps, texels, sums, mesh)
        info["denoise"]["seconds"] = round(time.perf_counter() - t, 4)
    return maps, info


def trace_points(mesh: Mesh, texels: Texels, settings: BakeSettings, progress=None, trace_fn=None):
    """PointSums for every texel point, tracing only those an occluder could reach.

    trace_fn : callable like trace.trace(mesh, texels, settings, progress) -> (PointSums,
        TraceStats), or None for trace.trace itself.
    Returns (sums, TraceStats, number of points skipped).
    """
    from .skip import unoccludable_faces
    from .trace import trace

    trace = trace_fn or trace

    from .prefetch import free_faces_for

    free = free_faces_for(mesh, settings.max_distance)
    free = (unoccludable_faces(mesh, settings.max_distance) if free is None else free)[texels.face]
    if not free.any():
        sums, stats = trace(mesh, texels, settings, progress)
        return sums, stats, 0
    traced = np.flatnonzero(~free)
    part, stats = trace(mesh, texels.subset(traced), settings, progress)
    n = len(texels)
    total = np.full(n, settings.samples, dtype=np.int64)  # an exact F = 1: as if every ray were clear
    total[traced] = part.total
    clear = total.copy()
    clear[traced] = part.clear
    direction = texels.normal * total[:, None] if settings.bent_normal else np.zeros((n, 3))
    direction[traced] = part.direction
    return PointSums(clear, total, direction, texels.normal), stats, int(free.sum())


def adaptive_report(sums, maps: Maps, settings: BakeSettings, rays: int) -> dict:
    """Rays saved against the fixed budget and the achieved standard-error distribution."""
    budget = int(len(sums.total)) * settings.samples
    err = maps.stderr[maps.coverage]
    q = np.quantile(err, [0.5, 0.95, 0.99]) if err.size else [0.0, 0.0, 0.0]
    counts, n = np.unique(sums.total, return_counts=True)
    return {"target_error": settings.target_error, "min_samples": settings.min_samples,
            "max_samples": settings.samples, "rays_fixed_budget": budget,
            "rays_saved": budget - rays, "saved_fraction": 1 - rays / budget,
            "stderr_median": float(q[0]), "stderr_p95": float(q[1]), "stderr_p99": float(q[2]),
            "stderr_max": float(err.max()) if err.size else 0.0,
            "texels_above_target": int((err > settings.target_error).sum()),
            "points_by_samples": {str(int(c)): int(k) for c, k in zip(counts, n)}}


def compute_gl_maps(mesh: Mesh, atlas: Atlas, texels: Texels, settings: BakeSettings, progress=None):
    """Shadow-map many-lights bake of the same texels; returns (maps, info for the manifest)."""
    from .gl.bake import bake_gl

    return bake_gl(mesh, atlas, texels, settings, progress)


def prepare_outdir(outdir: str) -> None:
    try:
        os.makedirs(outdir, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{outdir}: cannot create output folder ({exc.strerror or exc})") from None
    if not os.access(outdir, os.W_OK):
        raise OutputError(f"{outdir}: output folder is not writable")


def write_maps(outdir: str, name: str, maps: Maps, prefix: str = "", weighting: str = "cosine") -> dict:
    """NAME_ao.exr (RGB = B, A = F, coverage), NAME_F.png, NAME_B.png, NAME_stderr.exr and
    NAME_latlong.exr (envmap.LATLONG_DOC: lat-long u, v of B, mip level, cone of F by `weighting`)."""
    from .envmap import LATLONG_CHANNELS, latlong_channels

    stem = os.path.join(outdir, f"{name}_{prefix}")
    files = {"ao_exr": f"{stem}ao.exr", "F_png": f"{stem}F.png", "B_png": f"{stem}B.png",
             "stderr_exr": f"{stem}stderr.exr", "latlong_exr": f"{stem}latlong.exr"}
    ao = np.concatenate([maps.B, maps.F[..., None], maps.coverage[..., None]], axis=-1)
    in_parallel([  # compression dominates and OpenImageIO releases the GIL: one file per core
        lambda: write_exr(files["ao_exr"], ao, AO_CHANNELS),
        lambda: write_png16(files["F_png"], maps.F),
        lambda: write_png16(files["B_png"], 0.5 + 0.5 * maps.B),
        lambda: write_exr(files["stderr_exr"], maps.stderr, ("Y",)),
        lambda: write_exr(files["latlong_exr"], latlong_channels(maps, weighting), LATLONG_CHANNELS),
    ])
    return files


def in_parallel(jobs) -> None:
    """Run independent writes on a thread pool; the first error is raised after all finish."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        futures = [pool.submit(job) for job in jobs]
    for future in futures:
        future.result()


def write_meshes(outdir: str, name: str, mesh: Mesh, atlas: Atlas, f_png: str) -> dict:
    """NAME.obj (+ .mtl) and NAME.glb with the atlas UVs and NAME_F.png as occlusion."""
    from .export import write_glb, write_obj

    positions = mesh.vertices[atlas.vmapping]
    normals = mesh.normals[atlas.vmapping]
    files = {"obj": os.path.join(outdir, f"{name}.obj"), "mtl": os.path.join(outdir, f"{name}.mtl"),
             "glb": os.path.join(outdir, f"{name}.glb")}
    with open(f_png, "rb") as f:
        png = f.read()
    in_parallel([
        lambda: write_obj(files["obj"], positions, normals, atlas.uv, atlas.faces, texture=os.path.basename(f_png)),
        lambda: write_glb(files["glb"], positions, normals, atlas.faces, atlas.uv, occlusion_png=png),
    ])
    return files


def make_manifest(inputs, settings, mesh, atlas, texels, maps, trace_info, seconds, files) -> dict:
    from .manifest import sha256_file, versions

    covered = maps.coverage
    F = maps.F[covered]
    return {
        "aobake_version": __version__,
        "versions": versions(),
        "inputs": [{"path": str(p), "sha256": sha256_file(p)} for p in inputs if os.path.isfile(p)],
        "settings": settings.to_dict(),
        "atlas": {"source": atlas.source, "vertices": int(len(atlas.uv)), "utilization": round(atlas.utilization(), 4)},
        "counts": {"triangles": int(len(mesh.faces)), "texels_covered": int(covered.sum()),
                   "points": int(len(texels)), "rays": int(trace_info.get("rays", 0))},
        "trace": trace_info,
        "seconds": {k: round(v, 4) for k, v in seconds.items()},
        "F": {"mean": float(F.mean()), "min": float(F.min()), "max": float(F.max())} if F.size else None,
        "stderr_mean": float(maps.stderr[covered].mean()) if F.size else None,
        "files": {k: os.path.basename(v) for k, v in files.items()},
    }
