"""The keyframe bake: poses of a source baked on one atlas, interpolation error checked at
mid-points (and mid-points inserted as keyframes where it is too large).

The shell around `aobake.anim.keyframes` (pure) that traces and returns an `AnimBake`;
`aobake.anim.keyfile.write_keyframe_bake` writes it.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..atlas import Atlas
from ..dilate import dilate
from ..errors import ConfigError
from ..exchange.gltfasset import Flat
from ..exchange.gltfwrite import check_images
from ..gl.bake import compute_gl_maps
from ..gltfbake import asset_input, checked_set, load_asset, rest_flat
from ..maps import Maps
from ..mesh import Mesh
from ..occlusion.occluders import scene_occluders
from ..paths import check_name
from ..pipeline import check_memory, compute_rt_maps, prepare, tangent_space_B, wants_tangent_space
from ..progress import NULL_PROGRESS, Stopwatch
from ..surface import Texels
from ..tangent.bent import atlas_tangents
from ..unwrap import Weighting
from .keyframes import (
    ERROR_METRICS,
    POSE_TOLERANCE_REL,
    RestLayout,
    interpolate_maps,
    interpolation_error,
    keyframe_times,
    posed_mesh,
    rest_layout,
    same_pose,
    segment_pairs,
    texels_at_pose,
)
from .sources import source_parts

log = logging.getLogger("aobake")


@dataclass
class Keyframe:
    time: float
    maps: Maps
    reused_from: float | None = None  # time of the earlier pose whose maps these are
    inserted: bool = False  # added by --max-error
    seconds: float = 0.0
    rays: int = 0
    Bt: np.ndarray | None = None  # tangent-space B in the posed mesh's MikkTSpace frames (OpenGL convention)
    scene: dict | None = None  # the occluding scene's account of this pose's trace (culled triangles)


@dataclass
class AnimBake:
    """What a keyframe bake computed, ready for `anim.keyfile.write_keyframe_bake`.

    name : str                  NAME of the output files
    source : GltfSource or FileSource
    settings : BakeSettings
    layout : RestLayout         the rest pose every keyframe is baked on
    atlas : Atlas
    texels : Texels             the rest pose's texel points
    keyframes : list of Keyframe, by time
    segments : list of dict     interpolation error at each segment's mid-point (when checked)
    loop : bool
    period : (start, end)       the animation's time span
    options : dict              check_error, max_error, error_metric (for the manifest)
    tangents : (F, 3, 4) float32  MikkTSpace of the rest pose (NAME.glb's TANGENT)
    poses_baked, rays : int     poses traced (reuses aside) and their rays
    pose_tolerance : float      how close two poses must be to share maps
    seconds : dict              stage timings
    flat : Flat or None         the glTF asset on the rest layout (NAME.glb is it plus AO), or None
    """

    name: str
    source: object
    settings: object
    layout: RestLayout
    atlas: Atlas
    texels: Texels
    keyframes: list
    segments: list
    loop: bool
    period: tuple
    options: dict
    tangents: np.ndarray
    poses_baked: int
    rays: int
    pose_tolerance: float
    seconds: dict = field(default_factory=dict)
    flat: Flat | None = None


class PoseBaker:
    """Bakes poses on one layout and texel set; a pose equal to one baked before reuses its maps."""

    def __init__(self, source, layout: RestLayout, texels: Texels, settings, progress=NULL_PROGRESS,
                 atlas: Atlas | None = None, occluders=None):
        """atlas : the layout's Atlas; needed for tangent-space maps (--bent-space tangent/both).
        occluders : static occluders, the ground and same-mesh groups (aobake.occlusion.occluders), or None."""
        if atlas is None and wants_tangent_space(settings):
            raise ValueError("PoseBaker: tangent-space maps need the atlas")
        self.source, self.layout, self.texels, self.atlas = source, layout, texels, atlas
        self.settings, self.progress = settings, progress
        self.occluders = occluders
        self.tolerance = POSE_TOLERANCE_REL * max(layout.mesh.radius, 1e-300)
        self.baked: list[tuple[float, Mesh, Maps, np.ndarray | None]] = []
        self.rays = 0

    def bake(self, t: float) -> Keyframe:
        try:
            mesh = posed_mesh(self.layout, self.source.pose(t))
            for t0, other, maps, Bt in self.baked:
                if same_pose(mesh, other, self.tolerance):
                    return Keyframe(t, maps, reused_from=t0, Bt=Bt)
            start = time.perf_counter()
            maps, info, Bt = self._trace(mesh)
            rays = int(info.get("rays", 0))
            self.baked.append((t, mesh, maps, Bt))
            self.rays += rays
            return Keyframe(t, maps, seconds=time.perf_counter() - start, rays=rays, Bt=Bt,
                            scene=info.get("scene"))
        finally:
            self.progress.overall_advance(1)

    def _trace(self, mesh: Mesh) -> tuple[Maps, dict, np.ndarray | None]:
        """The pose's maps, the trace's info (rays, the occluding scene), and its tangent-space B
        when the settings ask for it: in the MikkTSpace frames of the posed mesh (its positions and
        normals, the atlas's UVs), the frames a skinned or morphed mesh carries in an engine (up to
        how it deforms tangents)."""
        texels = texels_at_pose(self.texels, mesh)
        compute = compute_gl_maps if self.settings.method == "gl" else compute_rt_maps  # one Backend signature
        maps, info = compute(mesh, texels, self.settings, self.progress, self.occluders)
        maps = dilate(maps, self.settings.padding)
        Bt = None
        if wants_tangent_space(self.settings):
            assert self.atlas is not None
            Bt = tangent_space_B(mesh, self.atlas, texels, maps, atlas_tangents(mesh, self.atlas), self.settings)
        return maps, info, Bt


def bake_keyframes(source, settings, times=None, keyframes: int = 8, check_error: bool = False,
                   max_error: float | None = None, error_metric: str = "F_mae", max_keyframes: int | None = None,
                   loop: bool = False, progress=NULL_PROGRESS) -> AnimBake:
    """Bake `source` (GltfSource or FileSource) at keyframes on one atlas; nothing is written.

    times : keyframe times, or None for `keyframes` evenly spaced over the animation.
    check_error : also bake the mid-point of every segment and measure interpolation error there.
    max_error : insert each over-threshold mid-point (of `error_metric`) as a keyframe, and check
        the new segments, until none exceeds it or there are `max_keyframes` (default 4 x the
        initial count).
    """
    if settings.method == "both":
        raise ConfigError("bake-anim: --method both is not supported; choose rt or gl")
    if getattr(settings, "per_vertex", False):
        raise ConfigError("bake-anim bakes maps on one atlas; --per-vertex is not supported")
    if settings.projects:
        raise ConfigError("bake-anim: high-to-low projection (--from, --from-rule) is not supported for keyframes "
                          "(a source animated with the target); bake each pose with `aobake bake LOW --from HIGH`")
    if settings.texture_sets == "material":
        raise ConfigError("bake-anim bakes every keyframe on one atlas; --texture-sets material is not supported "
                          "(bake each pose with `aobake bake`, or give --texture-sets single)")
    if error_metric not in ERROR_METRICS:
        raise ConfigError(f"error metric must be one of {', '.join(ERROR_METRICS)}; got {error_metric!r}")
    check_error = check_error or max_error is not None
    if check_error and not source.continuous:
        raise ConfigError("--check-error and --max-error need poses between keyframes; pose files only "
                          "define the keyframes (give a glTF/GLB animation)")
    check_memory(settings)
    name = check_name(settings.name or os.path.splitext(os.path.basename(source.inputs[0]))[0], "the output name",
                      ConfigError)
    watch = Stopwatch()
    with watch("unwrap"):  # the rest layout's validation counts with the unwrap
        layout = rest_layout(source.rest(settings.uv_set))
        flat = rest_asset(source, layout, settings)
    weighting = Weighting.of(settings.texel_density, source.inputs[:1], flat)  # the rest pose's file names its meshes
    atlas, texels = prepare(layout.mesh, settings, progress, watch, weighting=weighting)
    settings = settings.replace(resolution=texels.resolution)  # an asset's --texel-density may lower it, as in bake
    if times is None:
        times = source.times if not source.continuous else keyframe_times(source.start, source.end, keyframes, loop)
    times = sorted({float(t) for t in times})
    period = (source.start, source.end)
    parts = source_parts(source) if settings.self_occlusion == "same-mesh" else None
    occluders = scene_occluders(settings, layout.mesh, parts)  # the ground: the rest pose's lowest y
    baker = PoseBaker(source, layout, texels, settings, progress, atlas=atlas, occluders=occluders)
    # the overall line counts poses: keyframes, then (checking the error) one mid-point per segment
    progress.overall("keyframes", len(times) * (2 if check_error else 1), "poses")
    try:
        with watch("keyframes"):
            keys = [baker.bake(t) for t in times]
        warn_unmarked_loop(keys, source, loop)
        segments: list = []
        if check_error:
            with watch("check_error"):
                cap = max_keyframes if max_keyframes is not None else 4 * len(keys)
                keys, segments = refine(keys, baker, loop, period, max_error, error_metric, cap)
    finally:
        progress.overall_finish()
    options = dict(check_error=check_error, max_error=max_error, error_metric=error_metric)
    return AnimBake(name, source, settings, layout, atlas, texels, keys, segments, loop, period, options,
                    atlas_tangents(layout.mesh, atlas), len(baker.baked), baker.rays, baker.tolerance,
                    watch.seconds, flat)


def rest_asset(source, layout: RestLayout, settings) -> Flat | None:
    """The glTF asset on the rest layout (gltfbake.rest_flat), TEXCOORD_(--uv-set) checked as
    `aobake bake` checks it (gltfbake.checked_set: under --uv keep an unusable set is the one-line
    InputError bake gives, under --uv auto a warning and a new set); its images checked before the
    bake (NAME.glb embeds them). None for pose files (bake's warning where --uv-set is given) and
    for a glTF the two readers see differently (checked as bake loads it; NAME.glb is then the
    flattened mesh)."""
    path = asset_input(source.inputs, settings)
    if path is None:
        return None
    single = settings.replace(texture_sets="single")  # every keyframe on one atlas: the set is checked as one
    flat = rest_flat(path, layout.mesh, layout.source, settings.uv_set)
    if flat is None:
        load_asset(path, single)
        return None
    check_images(flat.asset)
    return checked_set(flat, path, single)


def warn_unmarked_loop(keys: list, source, loop: bool) -> None:
    """Warn when a clip baked without --loop ends on its first pose: it loops, and the last
    keyframe only repeats the first (reused, not traced) where --loop would spend it inside the clip."""
    if loop or len(keys) < 2 or not source.continuous:
        return
    last = keys[-1]
    if last.time == source.end and last.reused_from == keys[0].time:
        log.warning("the clip ends on its first pose (it loops): the keyframe at t = %g repeats the one at "
                    "t = %g; bake with --loop to place every keyframe inside [start, end)", last.time, keys[0].time)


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
                                 rays=ref.rays, Bt=ref.Bt, scene=ref.scene))
        keys.sort(key=lambda k: k.time)
