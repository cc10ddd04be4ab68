"""Animated bakes: sources of poses (a glTF animation, or mesh files of one topology), the
keyframe bake on one atlas, and keyframe manifests read back for interpolation.

The shell around `aobake.keyframes` (pure): the only part that traces, reads and writes files.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError, InputError
from .gltf_anim import Pose, RawMesh
from .keyframes import (
    ERROR_METRICS,
    POSE_TOLERANCE_REL,
    RestLayout,
    interpolate_maps,
    interpolation_error,
    keyframe_times,
    map_stats,
    posed_mesh,
    rest_layout,
    same_pose,
    segment,
    segment_pairs,
    texels_at_pose,
)
from .maps import Maps
from .mesh import Mesh
from .raster import Texels

log = logging.getLogger("aobake")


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


def read_mesh_file(path: str) -> RawMesh:
    """One mesh file's flattened triangles as stored (no welding, no dropping): the layout pose
    files are compared by. Validation happens once, on the rest pose (keyframes.rest_layout)."""
    from .mesh import _unit, concat_pieces, read_pieces

    path = os.fspath(path)
    vertices, faces, normals, uv = concat_pieces(read_pieces(path))
    return RawMesh(vertices, faces, None if normals is None else _unit(normals), uv, path)


def check_same_topology(first: RawMesh, other: RawMesh) -> None:
    """InputError naming `other` when its vertex count or faces differ from `first`'s."""
    if len(other.vertices) != len(first.vertices) or other.faces.shape != first.faces.shape:
        raise InputError(f"{other.source}: topology differs from {first.source} ({len(other.vertices)} vertices, "
                         f"{len(other.faces)} faces; expected {len(first.vertices)} and {len(first.faces)})")
    if not np.array_equal(other.faces, first.faces):
        bad = int(np.any(other.faces != first.faces, axis=1).sum())
        raise InputError(f"{other.source}: topology differs from {first.source} ({bad} faces index other vertices)")
    if (other.normals is None) != (first.normals is None):
        raise InputError(f"{other.source}: has {'no ' if other.normals is None else ''}vertex normals, "
                         f"unlike {first.source}")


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




def refine(keys: list, baker: PoseBaker, loop: bool, period: tuple, max_error, metric: str, cap: int):
    """Measure interpolation error at every segment's mid-point; with `max_error`, turn the
    mid-points that exceed it into keyframes (worst first, up to `cap` keyframes) and repeat.

    Returns (keyframes sorted by time, segment reports of the final keyframes)."""
    measured: dict[tuple[float, float], tuple[Keyframe, dict]] = {}
    while True:
        reports = []
        for i, j, mid in segment_pairs([k.time for k in keys], loop, period):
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
