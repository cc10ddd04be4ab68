"""Interpolated frames in a folder (`aobake interpolate`'s STEM_frames.json and its maps): which
bake they belong to, and their rows, shown on the keyframes' mesh (NAME.obj beside the
NAME_keyframes.json the frames name)."""

from __future__ import annotations

import logging
import os

import numpy as np

from ..anim.frames import FRAMES_SUFFIX, frame_stem, read_frame_set
from ..errors import InputError
from ..exchange.bakedir import BT_CHANNELS
from ..exchange.images import read_image
from ..exchange.manifest import read_manifest

log = logging.getLogger("aobake")

STRIP_MAX = 8  # frames in a strip: evenly chosen from a longer sequence


def frame_sets(outdir: str, files: list[str]) -> dict[str, dict]:
    """{STEM: read_frame_set} of the STEM_frames.json files among `files` (names in outdir)."""
    return {f[: -len(FRAMES_SUFFIX)]: read_frame_set(os.path.join(outdir, f))
            for f in sorted(files) if f.endswith(FRAMES_SUFFIX)}


def framed_files(sets: dict[str, dict]) -> set[str]:
    """The file names the frame sets list (not bakes of their own)."""
    return {name for m in sets.values() for _, _, files in m["frames"] for name in files.values()}


def belongs_to(outdir: str, manifest: dict, keyframe_bakes: set[str]) -> bool:
    """Whether a frame set's keyframes are a bake of `outdir` itself (then its frames are that
    bake's, not a bake to pick by --name)."""
    path = manifest["keyframes_path"]
    return (os.path.abspath(os.path.dirname(path)) == os.path.abspath(outdir)
            and os.path.basename(path)[: -len("_keyframes.json")] in keyframe_bakes)


def set_kind(manifest: dict) -> str:
    """'frames' for a sequence (--fps), 'frame' for one interpolated time (--time)."""
    return "frame" if manifest.get("fps") is None and len(manifest["frames"]) == 1 else "frames"


def lookup(outdir: str, sets: dict[str, dict], name: str) -> tuple[str, dict, list] | None:
    """(kind, set manifest, [frames]) that NAME names: a set's STEM, or one frame's map stem."""
    if name in sets:
        return set_kind(sets[name]), sets[name], sets[name]["frames"]
    for m in sets.values():
        for frame in m["frames"]:
            if frame_stem(frame[2]["ao_exr"]) == name:
                return "frame", m, [frame]
    return None


def keyframes_of(manifest: dict) -> tuple[str, str]:
    """(NAME_keyframes.json, NAME.obj) the frames were interpolated from."""
    path = manifest["keyframes_path"]
    return path, os.path.join(os.path.dirname(path), f"{manifest['name']}.obj")


def pick(frames: list, most: int = STRIP_MAX) -> list:
    """At most `most` frames, evenly spaced and with the first and the last."""
    if len(frames) <= most:
        return frames
    return [frames[i] for i in np.unique(np.round(np.linspace(0, len(frames) - 1, most)).astype(int))]


def read_tangent(path: str, shape: tuple) -> np.ndarray:
    """(R, R, 3) NAME_Bt.exr, checked to be a tangent-space B of this size."""
    bt, names = read_image(path)
    if tuple(names[:3]) != BT_CHANNELS or bt.shape[:2] != shape:
        raise InputError(f"{path}: not this bake's tangent-space B (channels {', '.join(names)}, "
                         f"{bt.shape[1]} x {bt.shape[0]})")
    return bt[..., :3]


def frame_entries(outdir: str, name: str) -> tuple[str, str, str, dict, list]:
    """(kind, NAME_keyframes.json, NAME.obj, the keyframes' settings, [(label, t, ao path, Bt
    path or None)]) of the frame or frames NAME names; Bt where the keyframes were baked with
    --bent-space tangent (which writes no object-space B picture)."""
    sets = frame_sets(outdir, os.listdir(outdir))
    found = lookup(outdir, sets, name)
    if found is None:
        raise InputError(f"{outdir}: no frame named {name!r} here")
    kind, manifest, frames = found
    keyframes, obj = keyframes_of(manifest)
    if not os.path.isfile(keyframes):
        raise InputError(f"{keyframes}: no such file (the keyframes these frames were interpolated from)")
    try:
        settings = read_manifest(keyframes).get("settings", {})
    except (OSError, ValueError, AttributeError) as exc:
        raise InputError(f"{keyframes}: not a keyframes manifest ({type(exc).__name__}: {exc})") from None
    tangent = settings.get("bent_space") == "tangent"
    chosen = pick(frames) if kind == "frames" else frames
    if len(chosen) < len(frames):
        log.info("preview: %d of %d frames, evenly spaced", len(chosen), len(frames))
    entries = []
    for index, t, files in chosen:
        label = f"f{index:04d} t={t:.3g}s" if kind == "frames" else f"t={t:.3g}s from {os.path.basename(keyframes)}"
        bt = os.path.join(outdir, files["Bt_exr"]) if tangent and "Bt_exr" in files else None
        entries.append((label, t, os.path.join(outdir, files["ao_exr"]), bt))
    return kind, keyframes, obj, settings, entries
