"""`aobake bake-anim` and `interpolate`: an animated model baked at keyframes on one atlas, and
the maps at any time read back from its NAME_keyframes.json."""

from __future__ import annotations

import math
import os

import click

from ..anim.bake import bake_keyframes
from ..anim.frames import write_at_time, write_frames
from ..anim.keyfile import read_keyframes, write_keyframe_bake
from ..anim.keyframes import format_segments
from ..anim.sources import open_source
from ..config import BakeSettings
from .errors import Command, ImageCommand, UserError, session
from .options import setting_options, settings_from_options
from .outputs import Claim, check_bake_outputs, check_outputs


def parse_times(text: str | None):
    """--times '0,0.5,1' -> [0.0, 0.5, 1.0] (None when not given)."""
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--times: {text!r} is not a comma-separated list of numbers") from None


@click.command("bake-anim", cls=Command)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--output", "-o", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created if missing).")
@click.option("--animation", default=None, help="glTF animation, by name or index. [default: the first]")
@click.option("--keyframes", "-k", "keyframe_count", type=int, default=None,
              help="K keyframes evenly spaced over the animation. [default: 8]")
@click.option("--times", default=None,
              help="Keyframe times in seconds, comma-separated (one per file with pose files).")
@click.option("--check-error", is_flag=True,
              help="Also bake each segment's mid-point and report the interpolation error there.")
@click.option("--max-error", type=float, default=None,
              help="Insert mid-points as keyframes where the error exceeds this, until none does (implies "
                   "--check-error).")
@click.option("--error-metric", type=click.Choice(["F_mae", "F_p99"]), default="F_mae", show_default=True,
              help="What --max-error bounds: F's mean or 99th-percentile absolute error over the atlas.")
@click.option("--max-keyframes", type=int, default=None, help="Cap for --max-error. [default: 4 x the initial count]")
@click.option("--loop", is_flag=True, help="The animation loops: keyframes over [start, end), the last blends into "
                                           "the first.")
@setting_options(BakeSettings, "bake-anim")
def bake_anim(inputs, outdir, animation, keyframe_count, times, check_error, max_error, error_metric, max_keyframes,
              loop, **opts):
    """Bake an animated model at keyframes on one atlas: INPUT is a glTF/GLB with a morph-target or
    skinned animation, or several mesh files of one topology (one per keyframe, with --times).

    Writes NAME_kNNN_ao.exr (and the PNGs, stderr; NAME_kNNN_Bt.* with --bent-space tangent|both,
    in each pose's MikkTSpace frames) per keyframe, the rest pose as NAME.glb/.obj
    and NAME_keyframes.json (times, files, settings, statistics, reused poses, errors).
    """
    if keyframe_count is not None and times is not None:
        raise UserError("give --keyframes or --times, not both")
    settings = settings_from_options(opts)
    time_list = parse_times(times)
    check_bake_outputs(list(inputs), settings, outdir, manifest="_keyframes.json")
    source = open_source(list(inputs), animation, time_list)
    result = write_keyframe_bake(outdir, bake_keyframes(
        source, settings, times=time_list, keyframes=keyframe_count or 8, check_error=check_error,
        max_error=max_error, error_metric=error_metric, max_keyframes=max_keyframes, loop=loop,
        progress=session().progress))
    m = result.manifest
    if not settings.quiet:
        reused = ", ".join(f"k{r['keyframe']:03d}" for r in m["reused"]) or "none"
        click.echo(f"{m['counts']['keyframes']} keyframes, {m['counts']['poses_baked']} poses baked "
                   f"(reused: {reused}); " + ", ".join(f"{k} {v:.2f}s" for k, v in m["seconds"].items()), err=True)
        if result.bake.segments:
            click.echo(format_segments(result.bake.segments), err=True)
    for path in result.files.values():
        click.echo(path)


@click.command(cls=ImageCommand)
@click.argument("manifest", type=click.Path(dir_okay=False))
@click.option("--time", "-t", "at_time", type=float, default=None, help="Interpolate at this time (seconds).")
@click.option("--fps", type=float, default=None, help="Interpolate every 1/FPS seconds over the animation.")
@click.option("--output", "-o", required=True, type=click.Path(),
              help="STEM_ao.exr (or OUT.exr) with --time; a folder with --fps (NAME_fNNNN_ao.exr).")
@click.option("--loop/--no-loop", default=None, help="Wrap times into the animation. [default: as baked]")
@click.option("--quiet", "-q", is_flag=True, help="No info messages; only the written path.")
def interpolate(manifest, at_time, fps, output, loop, quiet):
    """Maps at any time from a NAME_keyframes.json: F linear, B (and the tangent-space Bt of
    keyframes baked --bent-space tangent|both) along the great circle between the neighbouring
    keyframes; times outside the keys clamp (or wrap with --loop).

    Writes the NAME_ao.exr layout (R, G, B = B, A = F, coverage), STEM_Bt.exr/.png where the
    keyframes have Bt, and STEM_frames.json (NAME_frames.json with --fps) naming the keyframes:
    `aobake preview` shows the frames on the keyframes' mesh, a folder of frames as a strip.
    """
    if (at_time is None) == (fps is None):
        raise UserError("give exactly one of --time T or --fps N")
    if at_time is not None and not math.isfinite(at_time):
        raise UserError(f"--time must be a finite number of seconds, got {at_time}")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise UserError(f"--fps must be a positive finite number, got {fps}")
    keys = read_keyframes(manifest)  # checks the name, every keyframe file and the times first
    check_interpolate_outputs(manifest, keys, output, at_time is not None)
    if at_time is not None:
        click.echo(write_at_time(keys, output, at_time, loop))
        return
    count, (start, end) = write_frames(keys, output, fps, loop)
    if not quiet:
        click.echo(f"{count} frames at {fps:g} fps over [{start:g}, {end:g}] s", err=True)
    click.echo(output)


def check_interpolate_outputs(manifest, keys, output, one: bool) -> None:
    """Refuse an output that would replace the keyframe manifest or a keyframe map
    (`-o A/NAME_k000_ao.exr`), or that lands in another bake's folder. New frames may go beside
    the keyframes they come from: their STEM_frames.json names that bake, and `preview` of the
    folder shows them on its mesh."""
    folder = os.path.dirname(os.fspath(manifest))
    inputs = [manifest, *(os.path.join(folder, f) for f in keyframe_files(keys.manifest))]
    keyframes = os.path.basename(os.fspath(manifest))
    if one:
        check_outputs(inputs, files=[output], claims=[Claim(os.path.dirname(os.fspath(output)) or ".", (),
                                                            (keyframes,))])
    else:
        check_outputs(inputs, claims=[Claim(output, (f"{keys.manifest.get('name', 'anim')}_f",), (keyframes,))])


def keyframe_files(manifest: dict) -> list[str]:
    """The file names a keyframe manifest lists (its keyframes' maps and its checksums)."""
    names = list((manifest.get("checksums") or {}) if isinstance(manifest.get("checksums"), dict) else ())
    for key in manifest.get("keyframes") or ():
        if isinstance(key, dict):
            names += [v for v in (key.get("files") or {}).values() if isinstance(v, str)] \
                if isinstance(key.get("files"), dict) else []
    return [n for n in names if isinstance(n, str) and n and "/" not in n]
