"""Maps at any time from a NAME_keyframes.json (`aobake interpolate`): F linear, B (and the
tangent-space Bt, where the keyframes have it) along the great circle between the neighbouring
keyframes, written in the NAME_ao.exr layout, with STEM_frames.json beside them naming the
keyframes they come from (so that `aobake preview` shows them on the keyframes' mesh).

| file | content |
|---|---|
| STEM_ao.exr (or OUT.exr) | R, G, B = B, A = F, coverage, as NAME_ao.exr |
| STEM_Bt.exr, STEM_Bt.png | with keyframes baked --bent-space tangent/both: Bt as NAME_Bt.* |
| STEM_frames.json | kind, name, keyframes (path from this folder), loop, fps, frames [{index, time, files}] |
"""

from __future__ import annotations

import math
import os

import numpy as np

from .._version import __version__
from ..errors import ConfigError, InputError
from ..exchange.bakedir import BT_CHANNELS, write_ao_exr
from ..exchange.folder import OutputFiles, output_files, prepare_outdir
from ..exchange.images import write_exr, write_png16
from ..exchange.manifest import read_manifest, write_manifest
from .keyfile import KeyframeSet
from .keyframes import frame_times

MAX_FRAMES = 100_000  # an hour at 24 fps, plenty; a bound on what --fps may ask for
FRAMES_SUFFIX = "_frames.json"
FRAMES_KIND = "interpolated frames"


def frame_stem(path: str) -> str:
    """STEM of an output path: out/Fox_t0.3_ao.exr -> out/Fox_t0.3, out/x.exr -> out/x."""
    for suffix in ("_ao.exr", ".exr"):
        if path.endswith(suffix) and len(os.path.basename(path)) > len(suffix):
            return path[: -len(suffix)]
    return path


def _write_frame(out: OutputFiles, keys: KeyframeSet, ao_path: str, t: float, loop: bool | None) -> dict:
    """The files of one frame (under their temporary names); returns {key: basename}."""
    write_ao_exr(out.path(ao_path), keys.at(t, loop))
    files = {"ao_exr": os.path.basename(ao_path)}
    if keys.has_tangent:
        stem = frame_stem(ao_path)
        bt = np.ascontiguousarray(keys.tangent_at(t, loop))
        write_exr(out.path(f"{stem}_Bt.exr"), bt, BT_CHANNELS)
        write_png16(out.path(f"{stem}_Bt.png"), 0.5 + 0.5 * bt)
        files.update(Bt_exr=os.path.basename(f"{stem}_Bt.exr"), Bt_png=os.path.basename(f"{stem}_Bt.png"))
    return files


def _frames_manifest(keys: KeyframeSet, folder: str, frames: list, loop: bool | None, fps: float | None) -> dict:
    return {"aobake_version": __version__, "kind": FRAMES_KIND, "name": keys.manifest.get("name", "anim"),
            "keyframes": os.path.relpath(os.path.abspath(keys.path), os.path.abspath(folder or ".")),
            "loop": keys.loop if loop is None else bool(loop), "fps": fps, "frames": frames}


def write_at_time(keys: KeyframeSet, path: str, t: float, loop: bool | None = None) -> str:
    """PATH (a NAME_ao.exr layout) holding the maps at time `t`, STEM_Bt.* where the keyframes
    have Bt, and STEM_frames.json; all or none. Returns the path."""
    folder = os.path.dirname(path)
    with output_files() as out:
        out.folder(folder or ".")
        files = _write_frame(out, keys, path, t, loop)
        manifest = _frames_manifest(keys, folder, [{"index": 0, "time": float(t), "files": files}], loop, None)
        write_manifest(out.path(frame_stem(path) + FRAMES_SUFFIX, last=True), manifest)
    return path


def write_frames(keys: KeyframeSet, folder: str, fps: float, loop: bool | None = None) -> tuple:
    """FOLDER/NAME_fNNNN_ao.exr (and _Bt.*) every 1/fps seconds over the animation and
    FOLDER/NAME_frames.json, all or none. Returns (frame count, (start, end) seconds)."""
    wrap = keys.loop if loop is None else loop
    start, end = keys.period
    count = math.floor((end - start) * fps + 1e-9) + 1
    if count > MAX_FRAMES:
        raise ConfigError(f"--fps {fps:g} over [{start:g}, {end:g}] s makes {count:,} frames; at most {MAX_FRAMES:,}")
    prepare_outdir(folder)
    name = keys.manifest.get("name", "anim")
    times = frame_times(start, end, fps, wrap)
    with output_files() as out:
        out.folder(folder)
        frames = [{"index": n, "time": float(t),
                   "files": _write_frame(out, keys, os.path.join(folder, f"{name}_f{n:04d}_ao.exr"), float(t), loop)}
                  for n, t in enumerate(times)]
        write_manifest(out.path(os.path.join(folder, f"{name}{FRAMES_SUFFIX}"), last=True),
                       _frames_manifest(keys, folder, frames, loop, fps))
    return len(times), (start, end)


def read_frame_set(path: str) -> dict:
    """A STEM_frames.json, checked: its keyframes path (resolved against its folder, under the key
    'keyframes_path') and each frame's time and NAME_ao.exr (a name inside its folder)."""
    try:
        manifest = read_manifest(path)
        if manifest.get("kind") != FRAMES_KIND:
            raise ValueError(f"kind is {manifest.get('kind')!r}, not {FRAMES_KIND!r}")
        folder = os.path.dirname(path)
        frames = [(int(f["index"]), float(f["time"]), dict(f["files"])) for f in manifest["frames"]]
        for _, t, files in frames:
            if not math.isfinite(t) or os.path.basename(files["ao_exr"]) != files["ao_exr"]:
                raise ValueError(f"frame at {t}: bad time or file name {files['ao_exr']!r}")
        keyframes = os.path.normpath(os.path.join(folder, str(manifest["keyframes"])))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{path}: not an aobake frames manifest ({type(exc).__name__}: {exc})") from None
    return {**manifest, "keyframes_path": keyframes, "frames": frames}
