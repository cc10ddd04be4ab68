"""Maps at any time from a NAME_keyframes.json (`aobake interpolate`): F linear, B along the
great circle between the neighbouring keyframes, written in the NAME_ao.exr layout."""

from __future__ import annotations

import math
import os

from ..errors import ConfigError
from ..exchange.bakedir import write_ao_exr
from ..exchange.folder import output_files, prepare_outdir
from .keyfile import KeyframeSet
from .keyframes import frame_times

MAX_FRAMES = 100_000  # an hour at 24 fps, plenty; a bound on what --fps may ask for


def write_at_time(keys: KeyframeSet, path: str, t: float, loop: bool | None = None) -> str:
    """PATH (a NAME_ao.exr layout) holding the maps at time `t`; returns the path."""
    maps = keys.at(t, loop)
    with output_files() as out:
        write_ao_exr(out.path(path), maps)
    return path


def write_frames(keys: KeyframeSet, folder: str, fps: float, loop: bool | None = None) -> tuple:
    """FOLDER/NAME_fNNNN_ao.exr every 1/fps seconds over the animation, all or none.
    Returns (frame count, (start, end) seconds)."""
    wrap = keys.loop if loop is None else loop
    start, end = keys.period
    count = math.floor((end - start) * fps + 1e-9) + 1
    if count > MAX_FRAMES:
        raise ConfigError(f"--fps {fps:g} over [{start:g}, {end:g}] s makes {count:,} frames; at most {MAX_FRAMES:,}")
    prepare_outdir(folder)
    name = keys.manifest.get("name", "anim")
    frames = frame_times(start, end, fps, wrap)
    with output_files() as out:
        out.folder(folder)
        for n, t in enumerate(frames):
            write_ao_exr(out.path(os.path.join(folder, f"{name}_f{n:04d}_ao.exr")), keys.at(float(t), loop))
    return len(frames), (start, end)
