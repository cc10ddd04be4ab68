"""Keyframe bakes of a moving model on one atlas, and interpolation between keyframes.

The atlas is unwrapped once, on the rest pose, and texels are rasterized once in UV space: the
(face, barycentrics) of a texel do not depend on the pose, so each pose only re-evaluates the
texels' positions and normals (`texels_at_pose`) and traces them. A texel is the same surface
point at every keyframe, so keyframe maps can be blended texel by texel: F linearly, B along
the great circle (`slerp_unit`).

The functions above `bake_keyframes` are pure; `bake_keyframes` and the manifest readers are
the shell around them.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError, InputError
from .gltf_anim import Pose, RawMesh
from .maps import Maps, unit
from .mesh import Mesh, degenerate_faces, from_arrays
from .raster import Texels

log = logging.getLogger("aobake")

# Poses closer than this (x the rest pose's bounding radius) are one pose. float32 animation data
# resolves about 6e-8 x radius, so two evaluations of one pose differ by a few ulps (below 1e-6),
# and 1e-6 is ten times below the tracer's ray lift (trace.OFFSET_REL = 1e-5): poses that close
# cannot bake differently beyond the offset's own effect.
POSE_TOLERANCE_REL = 1e-6
NORMAL_TOLERANCE = 1e-5  # and shading normals within this (unit vectors, max component)
# Keyframe bent normals further apart than this are "nearly opposite": near 180 degrees a great
# circle through them is decided by noise (Monte Carlo B carries a few degrees of it; 2.5 degrees
# of noise turns the circle's plane by about 2.5 / sin(5 deg) = 29 degrees at 175), so no
# in-between direction is trustworthy and the nearer keyframe's B is kept instead.
OPPOSITE_DEG = 175.0
B_MIN_F = 0.05  # B angle errors count only where both F exceed this (B of a closed texel is its normal)
ERROR_METRICS = ("F_mae", "F_p99")


# --- one layout for every pose -------------------------------------------------------------------


@dataclass(frozen=True)
class RestLayout:
    """The rest pose as the pipeline bakes it, and how each pose maps onto it.

    mesh : Mesh
        `aobake.mesh.from_arrays` of the rest pose (degenerate faces dropped, vertices split at
        creases when the file has no normals): what is unwrapped and rasterized.
    source : (V,) int64
        Raw (file) vertex each mesh vertex was copied from: pose positions `p` become `p[source]`.
    normal_group : (V,) int64 or None
        Without file normals: mesh vertices that share one computed normal (one position within
        one smooth patch); a pose's normals are recomputed over the same groups.
    """

    mesh: Mesh
    source: np.ndarray
    normal_group: np.ndarray | None


def rest_layout(raw: RawMesh) -> RestLayout:
    """Validate the rest pose exactly as `from_arrays` does and keep the vertex mapping.

    from_arrays keeps face order (it drops degenerate faces and renumbers vertices, and a crease
    split copies vertices), so corner k of kept face i is raw corner k of that face.
    """
    mesh = from_arrays(raw.vertices, raw.faces, raw.normals, raw.uv, name=raw.source)
    keep = ~degenerate_faces(np.asarray(raw.vertices, np.float64), np.asarray(raw.faces, np.int64))
    kept = np.asarray(raw.faces, np.int64)[keep]
    if kept.shape != mesh.faces.shape:  # from_arrays changed its rules: fail, never misalign poses
        raise RuntimeError("rest_layout: from_arrays no longer keeps one face per non-degenerate face")
    source = np.zeros(len(mesh.vertices), dtype=np.int64)
    source[mesh.faces.reshape(-1)] = kept.reshape(-1)
    if not np.array_equal(mesh.vertices, np.asarray(raw.vertices, np.float64)[source]):
        raise RuntimeError("rest_layout: mesh vertices are not copies of the file's")
    group = None
    file_normals = raw.normals is not None and np.allclose(mesh.normals, unit(np.asarray(raw.normals)[source]))
    if not file_normals:
        _, group = np.unique(np.column_stack([mesh.vertices, mesh.normals]), axis=0, return_inverse=True)
        group = group.reshape(-1)
    return RestLayout(mesh, source, group)


def posed_mesh(layout: RestLayout, pose: Pose) -> Mesh:
    """The rest mesh with a pose's positions and normals: same vertices, faces and UVs."""
    positions = np.asarray(pose.positions, np.float64)[layout.source]
    if not np.isfinite(positions).all():
        raise InputError(f"{layout.mesh.sources[0]}: the pose has non-finite vertex positions")
    if layout.normal_group is None and pose.normals is not None:
        normals = unit(np.asarray(pose.normals, np.float64)[layout.source])
    else:
        normals = group_normals(positions, layout.mesh.faces, layout.normal_group)
    return Mesh(positions, layout.mesh.faces, normals, layout.mesh.uv, layout.mesh.sources)


def group_normals(vertices: np.ndarray, faces: np.ndarray, group: np.ndarray) -> np.ndarray:
    """(V, 3) unit normals: area-weighted face normals summed over each vertex group, as
    `aobake.mesh.crease_split_normals` computes them on the rest pose.

    vertices (V, 3), faces (F, 3), group (V,) int64."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length 2 x area: area weights
    sums = np.zeros((group.max() + 1, 3))
    np.add.at(sums, group[faces.reshape(-1)], np.repeat(cross, 3, axis=0))
    return unit(sums[group])


def texels_at_pose(texels: Texels, mesh: Mesh) -> Texels:
    """The same texels (pixel, face, barycentrics) on a posed mesh of the same layout: positions,
    shading and geometric normals re-evaluated, as `aobake.raster.rasterize` evaluates them."""
    corners = mesh.faces[texels.face]
    position = np.einsum("nk,nkd->nd", texels.bary, mesh.vertices[corners])
    normal = np.einsum("nk,nkd->nd", texels.bary, mesh.normals[corners])
    geo = mesh.face_normals()[texels.face]
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(length > 1e-8, normal / np.maximum(length, 1e-300), geo)  # raster's fallback
    return Texels(texels.pixel, texels.face, texels.bary, position, normal, geo, texels.resolution,
                  texels.supersample)


def same_pose(a: Mesh, b: Mesh, tolerance: float) -> bool:
    """Positions within `tolerance` (scene units) and normals within NORMAL_TOLERANCE."""
    return bool(np.abs(a.vertices - b.vertices).max() <= tolerance
                and np.abs(a.normals - b.normals).max() <= NORMAL_TOLERANCE)


# --- time ----------------------------------------------------------------------------------------


def keyframe_times(start: float, end: float, count: int, loop: bool = False) -> np.ndarray:
    """(count,) evenly spaced times over [start, end]; looping: over [start, end), as `end` is
    `start` again."""
    if count < 1:
        raise ConfigError(f"keyframes must be at least 1, got {count}")
    if count == 1 or end <= start:
        return np.array([float(start)])
    if loop:
        return start + (end - start) * np.arange(count) / count
    return np.linspace(start, end, count)


def segment(times: np.ndarray, t: float, loop: bool = False, period: tuple | None = None):
    """(i, j, a): time t lies a of the way from keyframe i to keyframe j (a in [0, 1)).

    Outside the keys' range t clamps to the first or last keyframe (i = j, a = 0). Looping over
    `period` = (start, end), t wraps into [start, end) first and the stretch after the last key
    blends into the first key of the next cycle. At a keyframe's time a = 0 and i = j.
    """
    times = np.asarray(times, np.float64)
    k = len(times)
    if loop:
        start, end = period
        length = end - start
        if length > 0:
            t = start + (t - start) % length
    if k == 1 or (not loop and t <= times[0]):
        return 0, 0, 0.0
    if not loop and t >= times[-1]:
        return k - 1, k - 1, 0.0
    if loop and (t < times[0] or t > times[-1]):
        gap = times[0] + (period[1] - period[0]) - times[-1]
        after = t - times[-1] if t > times[-1] else t + (period[1] - period[0]) - times[-1]
        a = after / gap if gap > 0 else 0.0
        return (k - 1, 0, a) if a > 0 else (k - 1, k - 1, 0.0)
    i = int(np.searchsorted(times, t, side="right")) - 1
    if times[i] == t or i == k - 1:
        return i, i, 0.0
    return i, i + 1, float((t - times[i]) / (times[i + 1] - times[i]))


def frame_times(start: float, end: float, fps: float, loop: bool = False) -> np.ndarray:
    """Frame times start + n / fps up to end (looping: end excluded, it is the next cycle's start)."""
    if not fps > 0:
        raise ConfigError(f"fps must be positive, got {fps}")
    n = int(np.floor((end - start) * fps + 1e-9)) + 1
    times = start + np.arange(max(n, 1)) / fps
    if loop and len(times) > 1 and times[-1] >= end - 1e-9:
        times = times[:-1]
    return times


# --- interpolation -------------------------------------------------------------------------------


def slerp_unit(b0: np.ndarray, b1: np.ndarray, a: float) -> np.ndarray:
    """(..., 3) unit vectors a of the way along the great circle from b0 to b1.

    Nearly equal inputs blend linearly (then renormalize); inputs more than OPPOSITE_DEG apart
    have no trustworthy great circle and give the nearer one (b0 for a < 0.5, else b1); a zero
    input (gutter beyond the padding) gives the other, and two zeros give zero.
    """
    b0 = np.asarray(b0, np.float64)
    b1 = np.asarray(b1, np.float64)
    n0, n1 = np.linalg.norm(b0, axis=-1), np.linalg.norm(b1, axis=-1)
    u0, u1 = unit(b0), unit(b1)
    c = np.clip(np.einsum("...d,...d->...", u0, u1), -1.0, 1.0)
    theta = np.arccos(c)
    s = np.sin(theta)
    safe = s > 1e-6
    w0 = np.where(safe, np.sin((1 - a) * theta) / np.where(safe, s, 1.0), 1 - a)
    w1 = np.where(safe, np.sin(a * theta) / np.where(safe, s, 1.0), a)
    out = unit(w0[..., None] * u0 + w1[..., None] * u1)
    opposite = c < np.cos(np.radians(OPPOSITE_DEG))
    out = np.where(opposite[..., None], u0 if a < 0.5 else u1, out)
    out = np.where((n0 == 0)[..., None], u1, out)
    return np.where((n1 == 0)[..., None] & (n0 > 0)[..., None], u0, out)


def interpolate_maps(m0: Maps, m1: Maps, a: float) -> Maps:
    """Maps a of the way from m0 to m1: F and stderr linearly, B by `slerp_unit`.

    a = 0 and a = 1 return m0 and m1 themselves (a keyframe's time gives its maps bit for bit).
    stderr blends linearly: keyframes share their sample directions (same seed, same texel),
    so their errors correlate positively and the linear blend bounds the blend's error.
    """
    if m0.coverage.shape != m1.coverage.shape or not np.array_equal(m0.coverage, m1.coverage):
        raise InputError("keyframe maps cover different texels: they are not bakes of one atlas")
    if a == 0:
        return m0
    if a == 1:
        return m1
    F = ((1 - a) * m0.F.astype(np.float64) + a * m1.F).astype(np.float32)
    stderr = ((1 - a) * m0.stderr.astype(np.float64) + a * m1.stderr).astype(np.float32)
    B = slerp_unit(m0.B, m1.B, a).astype(np.float32)
    return Maps(F, B, stderr, m0.coverage)


def interpolation_error(predicted: Maps, reference: Maps) -> dict:
    """F absolute error (mean, 99th percentile, max) over covered texels and B angle error in
    degrees (median, 95th percentile) where both F > B_MIN_F; `noise` is the reference's mean
    standard error of F, the floor under F_mae for uncorrelated samples."""
    covered = reference.coverage & predicted.coverage
    d = np.abs(predicted.F[covered].astype(np.float64) - reference.F[covered])
    both = covered & (predicted.F > B_MIN_F) & (reference.F > B_MIN_F)
    cos = np.clip(np.einsum("nd,nd->n", unit(predicted.B[both].astype(np.float64)),
                            unit(reference.B[both].astype(np.float64))), -1.0, 1.0)
    angle = np.degrees(np.arccos(cos))
    out = {"texels": int(covered.sum()),
           "F_mae": float(d.mean()) if d.size else 0.0,
           "F_p99": float(np.percentile(d, 99)) if d.size else 0.0,
           "F_max": float(d.max()) if d.size else 0.0,
           "B_median_deg": float(np.median(angle)) if angle.size else 0.0,
           "B_p95_deg": float(np.percentile(angle, 95)) if angle.size else 0.0,
           "noise": float(reference.stderr[covered].mean()) if d.size else 0.0}
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in out.items()}


def format_segments(segments: list) -> str:
    """A table of mid-point interpolation errors, one row per segment."""
    rows = [f"{'segment (s)':>21}  {'F MAE':>8}  {'F p99':>8}  {'B median':>9}  {'noise':>8}"]
    for s in segments:
        rows.append(f"{s['from']:9.4g} -> {s['to']:<9.4g}  {s['F_mae']:8.5f}  {s['F_p99']:8.5f}  "
                    f"{s['B_median_deg']:8.3f}°  {s['noise']:8.5f}")
    return "\n".join(rows)


def map_stats(maps: Maps) -> dict:
    F = maps.F[maps.coverage]
    if not F.size:
        return {"texels": 0}
    return {"texels": int(F.size), "F_mean": round(float(F.mean()), 6), "F_min": round(float(F.min()), 6),
            "F_max": round(float(F.max()), 6), "stderr_mean": round(float(maps.stderr[maps.coverage].mean()), 6)}


# --- sources of poses -----------------------------------------------------------------------------


class GltfSource:
    """Poses of one glTF animation clip."""

    continuous = True

    def __init__(self, path: str, animation: str | None = None):
        from .gltf_anim import read_gltf

        self.anim = read_gltf(path)
        self.clip = self.anim.clip(animation)
        self.inputs = [os.fspath(path)]
        self.start, self.end = self.clip.start, self.clip.end

    def rest(self) -> RawMesh:
        return self.anim.rest()

    def pose(self, t: float) -> Pose:
        return self.anim.pose(t, self.clip)

    def describe(self) -> dict:
        return {"kind": "gltf", "animation": self.clip.name, "index": self.clip.index,
                "animations": [c.name for c in self.anim.clips]}


class FileSource:
    """Poses given as mesh files of one topology, one file per keyframe time."""

    continuous = False

    def __init__(self, paths, times):
        from .gltf_anim import check_same_topology, read_mesh_file

        if times is None or len(times) != len(paths):
            raise ConfigError(f"{len(paths)} pose files need --times with {len(paths)} times"
                              + (f", got {len(times)}" if times is not None else ""))
        self.raws = [read_mesh_file(p) for p in paths]
        for raw in self.raws[1:]:
            check_same_topology(self.raws[0], raw)
        self.times = [float(t) for t in times]
        if len(set(self.times)) != len(self.times):
            raise ConfigError(f"--times must be distinct, got {', '.join(f'{t:g}' for t in self.times)}")
        self.inputs = [os.fspath(p) for p in paths]
        self.start, self.end = min(self.times), max(self.times)

    def rest(self) -> RawMesh:
        return self.raws[0]

    def pose(self, t: float) -> Pose:
        if t not in self.times:
            raise ConfigError(f"pose files define poses only at --times; no pose at t = {t:g}")
        raw = self.raws[self.times.index(t)]
        return Pose(raw.vertices, raw.normals)

    def describe(self) -> dict:
        return {"kind": "files", "files": self.inputs}


def open_source(inputs, animation: str | None = None, times=None):
    """A glTF/GLB animation (one input) or pose files (several, `times` one per file)."""
    inputs = [os.fspath(p) for p in inputs]
    if not inputs:
        raise InputError("no input given")
    if len(inputs) == 1:
        if os.path.splitext(inputs[0])[1].lower() not in (".gltf", ".glb"):
            raise InputError(f"{inputs[0]}: one input must be a glTF/GLB with an animation; give one mesh "
                             "file per keyframe (with --times) for pose files")
        return GltfSource(inputs[0], animation)
    if animation is not None:
        raise ConfigError("--animation applies to one glTF/GLB input, not to pose files")
    return FileSource(inputs, times)


# --- the bake -----------------------------------------------------------------------------------------


@dataclass
class Keyframe:
    time: float
    maps: Maps
    reused_from: float | None = None  # time of the earlier pose whose maps these are
    inserted: bool = False  # added by --max-error
    seconds: float = 0.0
    rays: int = 0


@dataclass
class AnimBake:
    layout: RestLayout
    atlas: object
    texels: Texels
    keyframes: list
    segments: list = field(default_factory=list)
    files: dict = field(default_factory=dict)
    manifest: dict = field(default_factory=dict)


class PoseBaker:
    """Bakes poses on one layout and texel set; a pose equal to one baked before reuses its maps."""

    def __init__(self, source, layout: RestLayout, atlas, texels: Texels, settings, progress=None):
        self.source, self.layout, self.atlas, self.texels = source, layout, atlas, texels
        self.settings, self.progress = settings, progress
        self.tolerance = POSE_TOLERANCE_REL * max(layout.mesh.radius, 1e-300)
        self.baked: list[tuple[float, Mesh, Maps]] = []
        self.rays = 0

    def bake(self, t: float) -> Keyframe:
        mesh = posed_mesh(self.layout, self.source.pose(t))
        for t0, other, maps in self.baked:
            if same_pose(mesh, other, self.tolerance):
                return Keyframe(t, maps, reused_from=t0)
        start = time.perf_counter()
        if self.progress is not None:
            self.progress.note(f"baking the pose at t = {t:g}")
        maps, rays = self._trace(mesh)
        self.baked.append((t, mesh, maps))
        self.rays += rays
        return Keyframe(t, maps, seconds=time.perf_counter() - start, rays=rays)

    def _trace(self, mesh: Mesh) -> tuple[Maps, int]:
        from .dilate import dilate
        from .pipeline import compute_gl_maps, compute_maps

        texels = texels_at_pose(self.texels, mesh)
        if self.settings.method == "gl":
            maps, info = compute_gl_maps(mesh, self.atlas, texels, self.settings, self.progress)
        else:
            maps, info = compute_maps(mesh, texels, self.settings, self.progress)
        return dilate(maps, self.settings.padding), int(info.get("rays", 0))


def bake_keyframes(source, outdir: str, settings, times=None, keyframes: int = 8, check_error: bool = False,
                   max_error: float | None = None, error_metric: str = "F_mae", max_keyframes: int | None = None,
                   loop: bool = False, progress=None) -> AnimBake:
    """Bake `source` (GltfSource or FileSource) at keyframes on one atlas and write the maps.

    times : keyframe times, or None for `keyframes` evenly spaced over the animation.
    check_error : also bake the mid-point of every segment and measure interpolation error there.
    max_error : insert each over-threshold mid-point (of `error_metric`) as a keyframe, and check
        the new segments, until none exceeds it or there are `max_keyframes` (default 4 x the
        initial count).
    """
    from .pipeline import atlas_cache, check_memory, prepare_outdir, unwrap_options
    from .raster import rasterize
    from .unwrap import make_atlas

    if settings.method == "both":
        raise ConfigError("bake-anim: --method both is not supported; choose rt or gl")
    if getattr(settings, "per_vertex", False):
        raise ConfigError("bake-anim bakes maps on one atlas; --per-vertex is not supported")
    if error_metric not in ERROR_METRICS:
        raise ConfigError(f"error metric must be one of {', '.join(ERROR_METRICS)}; got {error_metric!r}")
    check_error = check_error or max_error is not None
    if check_error and not source.continuous:
        raise ConfigError("--check-error and --max-error need poses between keyframes; pose files only "
                          "define the keyframes (give a glTF/GLB animation)")
    check_memory(settings)
    prepare_outdir(outdir)
    seconds = {}
    t0 = time.perf_counter()
    layout = rest_layout(source.rest())
    atlas = make_atlas(layout.mesh, settings.uv, settings.resolution, progress, unwrap_options(settings),
                       atlas_cache(settings))
    seconds["unwrap"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    texels = rasterize(layout.mesh, atlas, settings.resolution, settings.supersample)
    seconds["raster"] = time.perf_counter() - t0
    if times is None:
        times = source.times if not source.continuous else keyframe_times(source.start, source.end, keyframes, loop)
    times = sorted({float(t) for t in times})
    period = (source.start, source.end)
    baker = PoseBaker(source, layout, atlas, texels, settings, progress)
    t0 = time.perf_counter()
    keys = [baker.bake(t) for t in times]
    seconds["keyframes"] = time.perf_counter() - t0
    segments = []
    if check_error:
        t0 = time.perf_counter()
        cap = max_keyframes if max_keyframes is not None else 4 * len(keys)
        keys, segments = refine(keys, baker, loop, period, max_error, error_metric, cap)
        seconds["check_error"] = time.perf_counter() - t0
    name = settings.name or os.path.splitext(os.path.basename(source.inputs[0]))[0]
    t0 = time.perf_counter()
    files, manifest = write_keyframes(outdir, name, source, settings, layout, atlas, texels, keys, segments,
                                      loop, period, baker, dict(check_error=check_error, max_error=max_error,
                                                                error_metric=error_metric))
    seconds["write"] = time.perf_counter() - t0
    manifest["seconds"] = {k: round(v, 4) for k, v in seconds.items()}
    from .manifest import write_manifest

    write_manifest(files["manifest"], manifest)
    return AnimBake(layout, atlas, texels, keys, segments, files, manifest)


def segment_pairs(keys: list, loop: bool, period: tuple) -> list[tuple[int, int, float]]:
    """(i, j, mid-point time) of each stretch between neighbouring keyframes (and, looping, from
    the last back round to the first when there is a gap)."""
    pairs = [(i, i + 1, 0.5 * (keys[i].time + keys[i + 1].time)) for i in range(len(keys) - 1)]
    if loop and len(keys) > 1:
        length = period[1] - period[0]
        gap = keys[0].time + length - keys[-1].time
        if gap > 1e-12 * max(1.0, abs(length)):
            mid = keys[-1].time + 0.5 * gap
            pairs.append((len(keys) - 1, 0, mid - length if mid >= period[1] else mid))
    return pairs


def refine(keys: list, baker: PoseBaker, loop: bool, period: tuple, max_error, metric: str, cap: int):
    """Measure interpolation error at every segment's mid-point; with `max_error`, turn the
    mid-points that exceed it into keyframes (worst first, up to `cap` keyframes) and repeat.

    Returns (keyframes sorted by time, segment reports of the final keyframes)."""
    measured: dict[tuple[float, float], tuple[Keyframe, dict]] = {}
    while True:
        reports = []
        for i, j, mid in segment_pairs(keys, loop, period):
            span = (keys[i].time, keys[j].time)
            if span not in measured:
                ref = baker.bake(mid)
                err = interpolation_error(interpolate_maps(keys[i].maps, keys[j].maps, 0.5), ref.maps)
                measured[span] = (ref, err)
            ref, err = measured[span]
            reports.append({"from": keys[i].time, "to": keys[j].time, "mid": mid,
                            "mid_reused_from": ref.reused_from, **err})
        if max_error is None:
            return keys, reports
        over = sorted((r for r in reports if r[metric] > max_error), key=lambda r: -r[metric])
        room = cap - len(keys)
        if not over or room <= 0:
            if over:
                log.warning("--max-error %g: %d segment(s) still exceed it at the cap of %d keyframes",
                            max_error, len(over), cap)
            return keys, reports
        for r in over[:room]:
            ref, _ = measured[(r["from"], r["to"])]
            keys.append(Keyframe(r["mid"], ref.maps, ref.reused_from, inserted=True, seconds=ref.seconds,
                                 rays=ref.rays))
        keys.sort(key=lambda k: k.time)


def write_keyframes(outdir, name, source, settings, layout, atlas, texels, keys, segments, loop, period, baker,
                    options):
    """Write every keyframe's maps, the shared meshes; return (files, manifest dict)."""
    from . import __version__
    from .manifest import sha256_file, versions
    from .pipeline import write_maps, write_meshes

    files = {}
    entries = []
    index_of = {k.time: i for i, k in enumerate(keys)}
    for i, key in enumerate(keys):
        kf = write_maps(outdir, name, key.maps, prefix=f"k{i:03d}_")
        files.update({f"k{i:03d}_{k}": v for k, v in kf.items()})
        entries.append({"index": i, "time": key.time, "files": {k: os.path.basename(v) for k, v in kf.items()},
                        "reused_from": index_of.get(key.reused_from) if key.reused_from is not None else None,
                        "reused_from_time": key.reused_from, "inserted": key.inserted,
                        "seconds": round(key.seconds, 4), "rays": key.rays, "stats": map_stats(key.maps)})
    files.update(write_meshes(outdir, name, layout.mesh, atlas, files["k000_F_png"]))
    files["manifest"] = os.path.join(outdir, f"{name}_keyframes.json")
    # a keyframe may reuse a keyframe or a checked mid-point that stayed a mid-point
    reused = [{"keyframe": e["index"], "time": e["time"], "reuses_keyframe": e["reused_from"],
               "reuses_time": e["reused_from_time"]} for e in entries if e["reused_from_time"] is not None]
    worst = {m: max((s[m] for s in segments), default=None) for m in ("F_mae", "F_p99", "B_median_deg")}
    manifest = {
        "aobake_version": __version__,
        "versions": versions(),
        "inputs": [{"path": p, "sha256": sha256_file(p)} for p in source.inputs if os.path.isfile(p)],
        "source": source.describe(),
        "name": name,
        "start": period[0], "end": period[1], "loop": bool(loop),
        "settings": settings.to_dict(),
        "atlas": {"source": atlas.source, "vertices": int(len(atlas.uv)), "utilization": round(atlas.utilization(), 4)},
        "counts": {"triangles": int(len(layout.mesh.faces)), "points": int(len(texels)),
                   "keyframes": len(keys), "poses_baked": len(baker.baked), "rays": baker.rays},
        "times": [k.time for k in keys],
        "keyframes": entries,
        "reused": reused,
        "pose_tolerance": baker.tolerance,
        "error": dict(options, segments=segments, worst=worst) if options["check_error"] else None,
        "files": {k: os.path.basename(v) for k, v in files.items() if not k.startswith("k")},
    }
    return files, manifest


# --- reading keyframes back -------------------------------------------------------------------------


@dataclass
class KeyframeSet:
    """A NAME_keyframes.json and its keyframes' maps, read on demand."""

    path: str
    manifest: dict
    times: np.ndarray
    _maps: dict = field(default_factory=dict)

    @property
    def loop(self) -> bool:
        return bool(self.manifest.get("loop", False))

    @property
    def period(self) -> tuple[float, float]:
        return float(self.manifest["start"]), float(self.manifest["end"])

    def maps(self, i: int) -> Maps:
        if i not in self._maps:
            if len(self._maps) >= 4:  # sequences walk forward: a few recent keyframes suffice
                self._maps.pop(next(iter(self._maps)))
            entry = self.manifest["keyframes"][i]["files"]
            folder = os.path.dirname(self.path)
            self._maps[i] = read_maps(os.path.join(folder, entry["ao_exr"]), os.path.join(folder, entry["stderr_exr"]))
        return self._maps[i]

    def at(self, t: float, loop: bool | None = None) -> Maps:
        """Maps interpolated at time t (loop: None = as baked)."""
        loop = self.loop if loop is None else loop
        i, j, a = segment(self.times, t, loop, self.period)
        return self.maps(i) if i == j else interpolate_maps(self.maps(i), self.maps(j), a)


def read_keyframes(path: str) -> KeyframeSet:
    from .manifest import read_manifest

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such file")
    try:
        manifest = read_manifest(path)
        times = np.array([float(k["time"]) for k in manifest["keyframes"]])
        for k in manifest["keyframes"]:
            k["files"]["ao_exr"], k["files"]["stderr_exr"]  # noqa: B018 - fail here, not mid-sequence
        float(manifest["start"]), float(manifest["end"])
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a keyframes manifest ({type(exc).__name__}: {exc})") from None
    if not len(times) or np.any(np.diff(times) <= 0):
        raise InputError(f"{path}: keyframe times must be present and increasing")
    return KeyframeSet(path, manifest, times)


def read_maps(ao_path: str, stderr_path: str) -> Maps:
    """Maps from NAME_ao.exr (R, G, B = B, A = F, coverage) and NAME_stderr.exr."""
    from .images import read_image

    ao, names = read_image(ao_path)
    if tuple(names[:5]) != ("R", "G", "B", "A", "coverage"):
        raise InputError(f"{ao_path}: channels {names} are not an aobake AO map (R, G, B, A, coverage)")
    err, _ = read_image(stderr_path)
    if err.shape[:2] != ao.shape[:2]:
        raise InputError(f"{stderr_path}: size {err.shape[:2]} differs from {ao_path}'s {ao.shape[:2]}")
    return Maps(ao[..., 3].copy(), ao[..., :3].copy(), err[..., 0].copy(), ao[..., 4] > 0.5)


def write_ao_exr(path: str, maps: Maps) -> None:
    """NAME_ao.exr layout (R, G, B = B, A = F, coverage)."""
    from .images import write_exr
    from .pipeline import AO_CHANNELS

    ao = np.concatenate([maps.B, maps.F[..., None], maps.coverage[..., None]], axis=-1)
    write_exr(path, ao, AO_CHANNELS)
