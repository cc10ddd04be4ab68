"""UV atlas: keep the mesh's own valid UVs or unwrap with xatlas."""

from __future__ import annotations

import logging
import threading
from dataclasses import asdict, dataclass

import numpy as np

from .atlas import Atlas, uv_double_areas
from .cache import content_key
from .config import BakeSettings
from .errors import BackendError, InputError
from .exchange.atomic import deferred_signals
from .mesh import Mesh
from .progress import NULL_PROGRESS
from .raster import center_coverage_count

log = logging.getLogger("aobake")


_DEFAULT = BakeSettings()  # the atlas_* settings' defaults are declared there, once


UNWRAP_EXTENT = 1024.0  # xatlas sees the mesh centred, its longest box side this long (see unwrap_frame)


@dataclass(frozen=True)
class UnwrapOptions:
    """xatlas chart and pack options that matter (defaults: BakeSettings' atlas_* settings, chosen
    by scripts/bench/bench_stages.py; conservative coverage of two charts must not meet in one texel, and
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
        problem = uv_problem(mesh, resolution, flat_ok=mode == "keep")
        if problem is None and mesh.uv is not None:
            n = len(mesh.vertices)
            return warn_flat_faces(mesh, Atlas(np.arange(n), mesh.faces, mesh.uv, "mesh"))
        if mode == "keep":
            raise InputError(f"{', '.join(mesh.sources)}: --uv keep: {problem}")
        log.info("unwrapping with xatlas: %s", problem)
    if cache is None:
        return warn_flat_faces(mesh, xatlas_atlas(mesh, resolution, progress, options))
    return warn_flat_faces(mesh, cached_xatlas_atlas(mesh, resolution, progress, options, cache))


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


def atlas_key(mesh: Mesh, resolution: int, options: UnwrapOptions) -> str:
    from importlib.metadata import version


    arrays = {"vertices": mesh.vertices, "faces": mesh.faces, "normals": mesh.normals}
    # the frame enters the key: atlases unwrapped at the mesh's own size (before unwrap_frame) are not reused
    return content_key("atlas", arrays, dict(asdict(options), resolution=resolution, xatlas=version("xatlas"),
                                             unwrap_extent=UNWRAP_EXTENT))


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
    # xatlas gives every face with 3-D area a chart with UV area: an entry whose faces have
    # collapsed (a damaged or planted file) failed every rebake instead of being rebuilt
    p = mesh.vertices[mesh.faces]
    solid = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) > 0
    flat = int(((uv_double_areas(uv, faces) <= FLAT_UV) & solid).sum())
    if flat > max(4, int(solid.sum()) // 100) or (flat and flat == int(solid.sum())):
        return f"texture coordinates collapsed ({flat} faces without UV area)"
    return None


def uv_problem(mesh: Mesh, resolution: int, flat_ok: bool = False) -> str | None:
    """Why the mesh's own UVs cannot be baked into, or None when they can.

    flat_ok : faces with no UV area are not a reason (--uv keep: the user asked for these UVs;
    the faces are counted by warn_flat_faces), unless no face has any.
    """
    if mesh.uv is None:
        return "the mesh has no texture coordinates"
    if mesh.uv.min() < 0 or mesh.uv.max() > 1:
        return (f"texture coordinates leave [0, 1] (range u {mesh.uv[:, 0].min():.3g}..{mesh.uv[:, 0].max():.3g}, "
                f"v {mesh.uv[:, 1].min():.3g}..{mesh.uv[:, 1].max():.3g})")
    flat = int((uv_double_areas(mesh.uv, mesh.faces) <= FLAT_UV).sum())
    if flat == len(mesh.faces):
        return f"all {flat} faces have zero area in UV space (nothing to bake them into)"
    if flat and not flat_ok:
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


def xatlas_atlas(mesh: Mesh, resolution: int, progress=NULL_PROGRESS, options: UnwrapOptions | None = None) -> Atlas:
    """Unwrap and pack with xatlas for a `resolution`² texture.

    xatlas charting grows much faster than linearly with mesh size (the 69k-triangle bunny: 32 s
    as one mesh, 3.2 s as 32 pieces, same utilization), and it charts separate meshes on
    separate threads, so large meshes are cut into spatial pieces of about `faces_per_piece`
    faces, charted separately and packed into one atlas. Charts never cross a cut.

    xatlas holds the GIL for the whole unwrap (measured: a 13 s unwrap in a thread starved the
    main thread for 12.9 s), so Ctrl-C and SIGTERM would wait for it; it runs in a forked child
    process instead (see `run_interruptibly`), which the main thread kills on an interrupt.
    """
    options = options or UnwrapOptions()
    progress.note(f"unwrapping {len(mesh.faces)} triangles with xatlas")
    center, scale = unwrap_frame(mesh)
    pieces = spatial_pieces(mesh, options.piece_faces)
    inputs, piece_vertices = [], []
    for g in pieces:
        used, local = np.unique(mesh.faces[g], return_inverse=True)
        piece_vertices.append(used)
        inputs.append((((mesh.vertices[used] - center) * scale).astype(np.float32),
                       local.reshape(-1, 3).astype(np.uint32), mesh.normals[used].astype(np.float32)))
    with progress.stage("unwrap", None, "triangles"):  # xatlas reports no progress: elapsed time only
        count, stats, meshes = run_interruptibly(xatlas_generate, inputs, resolution, options, scale,
                                                 what=f"{', '.join(mesh.sources)}: xatlas")
    if count > 1:
        raise InputError(f"{', '.join(mesh.sources)}: xatlas split the atlas into {count} pages")
    vmapping, uvs = [], []
    faces = np.zeros_like(mesh.faces)
    offset = 0
    for (vm, idx, uv), g, used in zip(meshes, pieces, piece_vertices):
        vmapping.append(used[vm.astype(np.int64)])
        uvs.append(uv.astype(np.float64))
        faces[g] = idx.astype(np.int64).reshape(-1, 3) + offset
        offset += len(vm)
    return Atlas(np.concatenate(vmapping), faces, np.concatenate(uvs), "xatlas", stats)


def xatlas_generate(inputs: list, resolution: int, options: UnwrapOptions, scale: float = 1.0):
    """xatlas on pieces [(vertices (V, 3) float32, faces (F, 3) uint32, normals (V, 3) float32)],
    vertices in the unwrap frame (`scale` xatlas units per mesh unit): returns (atlas count,
    stats, [(vmapping, indices, uv)] per piece)."""
    import xatlas

    atlas = xatlas.Atlas()
    for vertices, faces, normals in inputs:
        atlas.add_mesh(vertices, faces, normals)
    chart = xatlas.ChartOptions()
    chart.max_iterations = options.max_iterations
    pack = xatlas.PackOptions()
    pack.resolution = resolution
    pack.padding = options.padding
    pack.bilinear = True
    pack.bruteForce = options.brute_force
    pack.texels_per_unit = options.texels_per_unit / scale  # texels per mesh unit -> per xatlas unit
    atlas.generate(chart, pack)
    stats = {"charts": int(atlas.chart_count), "width": int(atlas.width), "height": int(atlas.height),
             "texel_utilization": float(atlas.utilization)}
    return int(atlas.atlas_count), stats, [atlas.get_mesh(i) for i in range(len(inputs))]


def run_interruptibly(fn, *args, what: str = "worker"):
    """fn(*args) in a forked child process, so that the main thread can honour Ctrl-C and SIGTERM
    within a fraction of a second while a C extension that holds the GIL runs: the child is
    killed and the interrupt raised. A child that dies (a crash in the extension) is a
    BackendError. Runs fn in this process where a child cannot be forked (not the main thread,
    a daemonic Dask worker process, no fork on this platform)."""
    import multiprocessing

    if (threading.current_thread() is not threading.main_thread() or multiprocessing.current_process().daemon
            or "fork" not in multiprocessing.get_all_start_methods()):
        return fn(*args)
    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child_main, args=(send, fn, args), daemon=True)
    with deferred_signals():  # a signal during fork() would land in an at-fork hook, which swallows it
        child.start()
    send.close()
    try:
        while not receive.poll(0.1):
            if not child.is_alive() and not receive.poll(0):
                child.join()
                raise BackendError(f"{what} died (exit code {child.exitcode}) without a result")
        try:
            kind, value = receive.recv()
        except EOFError:
            child.join()
            raise BackendError(f"{what} died (exit code {child.exitcode}) without a result") from None
    except BaseException:
        if child.is_alive():
            child.kill()
        child.join()
        raise
    finally:
        receive.close()
    child.join()
    if kind == "error":
        raise value
    return value


def _child_main(send, fn, args) -> None:
    """The forked child: interrupts are the parent's to handle (it kills this process); die with
    the parent (Linux); send ('ok', result) or ('error', exception)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})  # blocked by the fork
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    try:
        result = ("ok", fn(*args))
    except Exception as exc:
        result = ("error", exc)
    try:
        send.send(result)
    except Exception as exc:  # an exception that does not pickle
        send.send(("error", BackendError(f"{type(result[1]).__name__}: {result[1]} ({exc})")))
