"""Command line: parses, calls the library, reports. AobakeError -> one line on stderr, exit 2."""

from __future__ import annotations

import functools
import logging
import math
import os
import sys

import click

from . import __version__
from .config import ACCUMS, METHODS, SAMPLERS, STOPPING_RULES, UV_MODES, WEIGHTINGS, BakeSettings
from .errors import AobakeError


class UserError(click.ClickException):
    exit_code = 2


def report_errors(func):
    """Turn library errors into clean exits: AobakeError -> 2, Ctrl-C -> 130."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except AobakeError as exc:
            raise UserError(str(exc)) from None
        except KeyboardInterrupt:
            click.echo("aobake: interrupted", err=True)
            sys.exit(130)

    return wrapper


class _WarningFormatter(logging.Formatter):
    def format(self, record):
        level = "warning: " if record.levelno >= logging.WARNING else ""
        return f"aobake: {level}{record.getMessage()}"


def _setup_logging(quiet: bool) -> None:
    log = logging.getLogger("aobake")
    log.handlers.clear()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_WarningFormatter())
    log.addHandler(handler)
    log.setLevel(logging.WARNING if quiet else logging.INFO)
    log.propagate = False


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="aobake")
def main():
    """aobake: bake ambient occlusion (accessibility F) and bent normals (B) into texture maps.

    Start with `aobake bake MESH -o OUTDIR`; `aobake COMMAND --help` documents each command.
    """


def bake_options(func):
    """Options shared by every command that bakes."""
    options = [
        click.option("--resolution", "-r", type=int, default=1024, show_default=True,
                     help="Output maps are RESOLUTION x RESOLUTION texels."),
        click.option("--samples", "-s", type=int, default=256, show_default=True,
                     help="Rays per surface point (per sub-texel point with --supersample)."),
        click.option("--weighting", type=click.Choice(WEIGHTINGS), default="cosine", show_default=True,
                     help="cosine: F is the cosine-weighted unoccluded fraction (as Cycles bakes AO); "
                          "uniform: the plain fraction of the hemisphere."),
        click.option("--max-distance", type=float, default=None,
                     help="Occluders farther than this (scene units) are ignored. [default: unlimited]"),
        click.option("--target-error", type=float, default=None,
                     help="Adaptive sampling: stop each point once the standard error of its F is below this; "
                          "--samples is then the maximum. [default: off, fixed --samples]"),
        click.option("--min-samples", type=int, default=32, show_default=True,
                     help="Adaptive sampling: rays every point gets before it may stop."),
        click.option("--stopping", type=click.Choice(STOPPING_RULES), default="qmc", show_default=True,
                     help="Adaptive sampling's error estimate: qmc, the spread of 2 independently shifted Sobol "
                          "replicates per point, pooled per texel row into a measured ratio to the binomial "
                          "variance (all-agreeing points keep the binomial guard); binomial, "
                          "sqrt(p(1-p)/n), which overstates Sobol's error several times."),
        click.option("--denoise", is_flag=True,
                     help="Denoise F, B and the stderr map over the surface (neighbours found in 3-D, same part of "
                          "the mesh; never the gutter or another part). NAME_stderr.exr then holds the denoised "
                          "error estimate."),
        click.option("--sampler", type=click.Choice(SAMPLERS), default="sobol", show_default=True,
                     help="Hemisphere point set; sobol converges fastest (see README, performance)."),
        click.option("--seed", type=int, default=0, show_default=True,
                     help="Same seed, same maps, bit for bit."),
        click.option("--padding", type=int, default=16, show_default=True,
                     help="Texels of gutter fill around each chart (0 = none)."),
        click.option("--supersample", type=int, default=1, show_default=True,
                     help="K: average K x K points per texel (anti-aliasing of F)."),
        click.option("--uv", type=click.Choice(UV_MODES), default="auto", show_default=True,
                     help="auto: keep the mesh's UVs when they lie in [0,1] without overlap, else unwrap; "
                          "keep: the mesh's UVs or an error; xatlas: always unwrap."),
        click.option("--threads", "-j", type=int, default=0, show_default=True,
                     help="Trace threads, 0 = all cores. Never changes the result."),
        click.option("--atlas-padding", type=int, default=2, show_default=True,
                     help="xatlas: texels between charts at the bake resolution."),
        click.option("--atlas-piece-faces", type=int, default=4096, show_default=True,
                     help="xatlas: large meshes are charted in spatial pieces of about this many faces "
                          "(charting time grows faster than the face count)."),
        click.option("--atlas-max-iterations", type=int, default=1, show_default=True,
                     help="xatlas: chart refinement iterations."),
        click.option("--atlas-brute-force", is_flag=True, help="xatlas: brute-force packing (slower, tighter)."),
        click.option("--cache-dir", type=click.Path(file_okay=False), default=None,
                     help="Atlas cache folder. [default: $AOBAKE_CACHE or ~/.cache/aobake]"),
        click.option("--no-cache", is_flag=True, help="Neither read nor write the atlas cache."),
        click.option("--method", type=click.Choice(METHODS), default="rt", show_default=True,
                     help="rt: Embree ray tracing; gl: shadow maps from many directional lights, "
                          "accumulated in float32 (GPU or Mesa llvmpipe); both: each, plus NAME_gl_* and a "
                          "comparison."),
        click.option("--lights", type=int, default=512, show_default=True,
                     help="GL bake: directional lights (spherical Fibonacci set, rotated by --seed)."),
        click.option("--shadow-resolution", type=int, default=2048, show_default=True,
                     help="GL bake: depth-map size per light."),
        click.option("--accum", type=click.Choice(ACCUMS), default="float32", show_default=True,
                     help="GL bake: accumulation target precision (float16 only to show its drift)."),
        click.option("--pcf", type=int, default=0, show_default=True,
                     help="GL bake: percentage-closer filtering radius in shadow-map texels (0 = off)."),
        click.option("--name", default=None, help="Output name prefix. [default: the first mesh's stem]"),
        click.option("--per-vertex", is_flag=True,
                     help="Store F and B per vertex (NAME.glb COLOR_0 and _BENT_NORMAL, NAME.ply) instead of maps: "
                          "enough for well-tessellated meshes, no atlas."),
        click.option("--no-bent-normal", is_flag=True,
                     help="Skip B: NAME_ao.exr's RGB holds the shading normal (saves the direction sums)."),
        click.option("--quiet", "-q", is_flag=True, help="No progress or info messages."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def option_values(opts: dict) -> dict:
    """Command-line option values renamed to BakeSettings fields."""
    values = dict(opts)
    if "max_distance" in values:
        md = values.pop("max_distance")
        values["max_distance"] = math.inf if md is None else md
    if "no_cache" in values:
        values["use_cache"] = not values.pop("no_cache")
    if "no_bent_normal" in values:
        values["bent_normal"] = not values.pop("no_bent_normal")
    return values


def settings_from_options(opts: dict) -> BakeSettings:
    return BakeSettings(**option_values(opts))


def explicit_options(ctx: click.Context, opts: dict) -> dict:
    """Only the options given on the command line (they override config-file values)."""
    from click.core import ParameterSource

    given = {k: v for k, v in opts.items()
             if ctx.get_parameter_source(k) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)}
    return option_values(given)


def settings_for_bake(ctx: click.Context, meshes, config, opts: dict):
    """(mesh paths, settings) from the command line, or a one-asset config file it overrides."""
    if config is None:
        if not meshes:
            raise UserError("give MESH files or --config FILE")
        return list(meshes), settings_from_options(opts)
    from .config import load_config

    given = explicit_options(ctx, opts)
    assets = load_config(config, overrides=given)
    if len(assets) != 1:
        raise UserError(f"{config}: holds {len(assets)} assets; `aobake bake --config` takes one "
                        "(use `aobake batch` for several)")
    asset = assets[0]
    if asset.scene:
        raise UserError(f"{config}: scene assets are baked by `aobake batch` or `aobake demo`")
    settings = asset.settings if "name" in given else asset.settings.replace(name=asset.name)
    return (list(meshes) or list(asset.inputs)), settings


def cluster_options(func):
    """--scheduler and --cluster: run on Dask (the optional extra; imported only when given)."""
    func = click.option("--cluster", default=None, metavar="local:N",
                        help="Start a local Dask cluster of N worker processes for this run.")(func)
    return click.option("--scheduler", default=None, metavar="ADDRESS",
                        help="A running Dask scheduler (tcp://host:8786) whose workers do the work "
                             "(for batch they must see the inputs and BUILD at the same paths; see README, "
                             "scale out).")(func)


def check_cluster_options(scheduler, cluster, tiles=None, tiled: bool = False) -> bool:
    """Whether the run goes to Dask; bad combinations are UserErrors (before any cluster starts)."""
    if scheduler is not None and cluster is not None:
        raise UserError("give --scheduler ADDRESS or --cluster local:N, not both")
    distributed = scheduler is not None or cluster is not None
    if tiled and tiles is not None and not distributed:
        raise UserError("--tiles N traces tiles on a Dask cluster: give --scheduler ADDRESS or --cluster local:N too")
    if tiled and distributed and tiles is None:
        raise UserError("--scheduler/--cluster split one bake into tiles: give --tiles N too")
    if cluster is not None:
        from .distributed import parse_cluster

        parse_cluster(cluster)
    return distributed


@main.command()
@click.argument("meshes", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--output", "-o", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created if missing).")
@click.option("--config", "-c", type=click.Path(dir_okay=False),
              help="A TOML config with one asset (see configs/default.toml); options given here override it.")
@click.option("--tiles", type=click.IntRange(1, 1 << 20), default=None,
              help="Split the texels into N tiles traced by Dask workers (with --scheduler or --cluster); "
                   "the maps are bit-identical to an untiled bake's.")
@cluster_options
@bake_options
@click.pass_context
@report_errors
def bake(ctx, meshes, outdir, config, tiles, scheduler, cluster, **opts):
    """Bake F and B for MESH... (OBJ, PLY, STL, OFF, glTF/GLB) into OUTDIR.

    Several meshes form one scene: they all occlude each other and are baked into one atlas.
    Writes NAME_ao.exr (RGB = bent normal B, A = F), NAME_F.png, NAME_B.png, NAME_stderr.exr,
    NAME.obj, NAME.glb (F as occlusionTexture) and NAME_manifest.json.
    """
    from .pipeline import bake as run_bake
    from .progress import Progress

    _setup_logging(opts["quiet"])
    distributed = check_cluster_options(scheduler, cluster, tiles, tiled=True)
    meshes, settings = settings_for_bake(ctx, meshes, config, opts)
    progress = Progress(enabled=None if not settings.quiet else False)
    if distributed:
        from .distributed import bake_tiled, connect

        with connect(scheduler, cluster) as client:
            result = bake_tiled(client, meshes, outdir, settings, tiles, progress)
    else:
        result = run_bake(meshes, outdir, settings, progress)
    _report(result, settings.quiet)
    if result.gl_maps is not None:
        from .compare import compare_maps, format_table

        click.echo(format_table(compare_maps(result.maps, result.gl_maps), "rt", "gl"))


def _report(result, quiet: bool) -> None:
    if quiet:
        return
    m = result.manifest
    f = m["F"] or {}
    what = (f"{m['counts']['vertices']} vertices" if "vertices" in m["counts"]
            else f"{m['counts']['texels_covered']} texels")
    click.echo(f"baked {what}, {m['counts']['rays']} rays; "
               f"F mean {f.get('mean', float('nan')):.4f}; "
               + ", ".join(f"{k} {v:.2f}s" for k, v in m["seconds"].items()), err=True)
    for path in result.files.values():
        click.echo(os.path.relpath(path))


@main.command()
@click.argument("a", type=click.Path(dir_okay=False))
@click.argument("b", type=click.Path(dir_okay=False))
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Write the statistics as JSON.")
@click.option("--heatmap", type=click.Path(dir_okay=False), help="Write a heat-map PNG of |F_A - F_B|.")
@click.option("--max-f-mae", type=float, help="Fail (exit 1) when F's mean absolute difference exceeds this.")
@click.option("--max-f-p99", type=float, help="Fail (exit 1) when F's 99th-percentile difference exceeds this.")
@click.option("--max-b-angle-deg", type=float, help="Fail (exit 1) when B's median angle (degrees) exceeds this.")
@report_errors
def compare(a, b, json_out, heatmap, max_f_mae, max_f_p99, max_b_angle_deg):
    """Compare two bakes (NAME_ao.exr files) over the texels both cover.

    F: mean, RMS, 99th-percentile and max absolute difference; B: angle error (mean, median,
    95th percentile) where both F > 0.05. Exit 0 within the thresholds, 1 outside, 2 on bad input.
    """
    from . import compare as cmp

    maps_a, maps_b = cmp.read_ao_exr(a), cmp.read_ao_exr(b)
    report = cmp.compare_maps(maps_a, maps_b)
    failures = cmp.check_thresholds(report, max_f_mae=max_f_mae, max_f_p99=max_f_p99,
                                    max_b_angle_deg=max_b_angle_deg)
    report["failures"] = failures
    if json_out:
        cmp.write_report(json_out, report)
    if heatmap:
        cmp.write_heatmap(heatmap, maps_a, maps_b)
    click.echo(cmp.format_table(report, os.path.basename(a), os.path.basename(b)))
    for failure in failures:
        click.echo(f"aobake: compare: {failure}", err=True)
    sys.exit(1 if failures else 0)


@main.command()
@click.argument("configs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--output", "-o", "build", default="build", show_default=True, type=click.Path(file_okay=False),
              help="Build folder: each asset bakes into BUILD/NAME/.")
@click.option("--force", is_flag=True, help="Bake every asset, up to date or not.")
@click.option("--dry-run", is_flag=True, help="Only say what would be baked and why.")
@click.option("--quiet", "-q", is_flag=True, help="Only the summary table.")
@cluster_options
@report_errors
def batch(configs, build, force, dry_run, quiet, scheduler, cluster):
    """Bake every asset of the TOML CONFIG files into BUILD, skipping those that are up to date.

    An asset is up to date when the hash of its inputs' bytes, its effective settings and the
    aobake version equals the one in its manifest and all its outputs exist; its mesh is then
    not even loaded. Files whose bytes do not change are not rewritten. A failing asset does not
    stop the others; the exit code is 1 when any failed. With --scheduler or --cluster each
    asset is a Dask task, baked by a worker into the shared BUILD folder.
    """
    from .batch import format_summary, run_batch
    from .config import load_config

    _setup_logging(quiet)
    distributed = check_cluster_options(scheduler, cluster)
    assets = [a for path in configs for a in load_config(path)]
    names = [a.name for a in assets]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise UserError(f"asset names must be unique across configs: {', '.join(dupes)}")
    echo = (lambda m: None) if quiet else (lambda m: click.echo(f"aobake: {m}", err=True))
    if distributed:
        from .distributed import connect
        from .distributed import run_batch as run_dask_batch

        with connect(scheduler, cluster) as client:
            rows = run_dask_batch(client, assets, build, force=force, dry_run=dry_run, echo=echo)
    else:
        rows = run_batch(assets, build, force=force, dry_run=dry_run, echo=echo)
    click.echo(format_summary(rows))
    sys.exit(1 if any(r.status == "failed" for r in rows) else 0)


@main.command()
@click.option("--output", "-o", "outdir", default=os.path.join("build", "demo"), show_default=True,
              type=click.Path(file_okay=False), help="Output folder.")
@bake_options
@report_errors
def demo(outdir, **opts):
    """Bake the built-in procedural scene (objects on a ground plane) and write a preview."""
    from .pipeline import bake as run_bake
    from .progress import Progress
    from .scenes import demo_scene

    _setup_logging(opts["quiet"])
    opts["name"] = opts["name"] or "demo"
    settings = settings_from_options(dict(opts))
    result = run_bake([], outdir, settings, Progress(enabled=None if not settings.quiet else False),
                      mesh=demo_scene())
    _report(result, settings.quiet)
    from .preview import write_preview

    shot = write_preview(os.path.join(outdir, "demo_preview.png"), result.mesh, result.atlas, result.maps)
    click.echo(f"pictures: {os.path.relpath(shot)} (the scene shaded by F), "
               f"{os.path.relpath(result.files['F_png'])} (F), "
               f"{os.path.relpath(result.files['B_png'])} (B); open {os.path.relpath(result.files['glb'])} "
               "in any glTF viewer")


def _parse_times(text: str | None):
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--times: {text!r} is not a comma-separated list of numbers") from None


@main.command("bake-anim")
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
@bake_options
@report_errors
def bake_anim(inputs, outdir, animation, keyframe_count, times, check_error, max_error, error_metric, max_keyframes,
              loop, **opts):
    """Bake an animated model at keyframes on one atlas: INPUT is a glTF/GLB with a morph-target or
    skinned animation, or several mesh files of one topology (one per keyframe, with --times).

    Writes NAME_kNNN_ao.exr (and the PNGs, stderr) per keyframe, the rest pose as NAME.glb/.obj
    and NAME_keyframes.json (times, files, settings, statistics, reused poses, errors).
    """
    from .animation import bake_keyframes, open_source
    from .keyframes import format_segments
    from .progress import Progress

    _setup_logging(opts["quiet"])
    if keyframe_count is not None and times is not None:
        raise UserError("give --keyframes or --times, not both")
    settings = settings_from_options(dict(opts))
    time_list = _parse_times(times)
    source = open_source(list(inputs), animation, time_list)
    progress = Progress(enabled=None if not settings.quiet else False)
    result = bake_keyframes(source, outdir, settings, times=time_list, keyframes=keyframe_count or 8,
                            check_error=check_error, max_error=max_error, error_metric=error_metric,
                            max_keyframes=max_keyframes, loop=loop, progress=progress)
    m = result.manifest
    if not settings.quiet:
        reused = ", ".join(f"k{r['keyframe']:03d}" for r in m["reused"]) or "none"
        click.echo(f"{m['counts']['keyframes']} keyframes, {m['counts']['poses_baked']} poses baked "
                   f"(reused: {reused}); " + ", ".join(f"{k} {v:.2f}s" for k, v in m["seconds"].items()), err=True)
        if result.segments:
            click.echo(format_segments(result.segments), err=True)
    click.echo(os.path.relpath(result.files["manifest"]))
    click.echo(os.path.relpath(result.files["glb"]))


@main.command()
@click.argument("manifest", type=click.Path(dir_okay=False))
@click.option("--time", "-t", "at_time", type=float, default=None, help="Interpolate at this time (seconds).")
@click.option("--fps", type=float, default=None, help="Interpolate every 1/FPS seconds over the animation.")
@click.option("--output", "-o", required=True, type=click.Path(),
              help="OUT.exr with --time; a folder with --fps (NAME_fNNNN_ao.exr).")
@click.option("--loop/--no-loop", default=None, help="Wrap times into the animation. [default: as baked]")
@click.option("--quiet", "-q", is_flag=True)
@report_errors
def interpolate(manifest, at_time, fps, output, loop, quiet):
    """Maps at any time from a NAME_keyframes.json: F linear, B along the great circle between
    the neighbouring keyframes; times outside the keys clamp (or wrap with --loop).

    Writes the NAME_ao.exr layout (R, G, B = B, A = F, coverage).
    """
    from .animation import read_keyframes, write_ao_exr
    from .keyframes import frame_times
    from .pipeline import prepare_outdir

    _setup_logging(quiet)
    if (at_time is None) == (fps is None):
        raise UserError("give exactly one of --time T or --fps N")
    keys = read_keyframes(manifest)
    if at_time is not None:
        write_ao_exr(output, keys.at(at_time, loop))
        click.echo(os.path.relpath(output))
        return
    wrap = keys.loop if loop is None else loop
    prepare_outdir(output)
    name = keys.manifest.get("name", "anim")
    frames = frame_times(*keys.period, fps, wrap)
    for n, t in enumerate(frames):
        write_ao_exr(os.path.join(output, f"{name}_f{n:04d}_ao.exr"), keys.at(float(t), loop))
    if not quiet:
        click.echo(f"{len(frames)} frames at {fps:g} fps over [{keys.period[0]:g}, {keys.period[1]:g}] s", err=True)
    click.echo(os.path.relpath(output))


@main.command()
@click.argument("ao_exr", type=click.Path(dir_okay=False))
@click.option("--env", "env_path", required=True, type=click.Path(dir_okay=False),
              help="Lat-long environment map (.hdr or .exr, OpenEXR LATLONG convention).")
@click.option("--output", "-o", required=True, type=click.Path(dir_okay=False),
              help="LIT.exr: linear radiance per texel of a white diffuse surface.")
@click.option("--png", type=click.Path(dir_okay=False), help="Also LIT.png (sRGB, scaled by 2^EXPOSURE).")
@click.option("--exposure", type=float, default=0.0, show_default=True, help="EV for the PNG.")
@click.option("--reference", is_flag=True,
              help="Also the Monte Carlo reference per texel (LIT_reference.exr) and the approximation's "
                   "error (LIT_error.json); needs NAME.obj and NAME_manifest.json beside NAME_ao.exr.")
@click.option("--reference-samples", type=click.IntRange(2, 1 << 16), default=1024, show_default=True,
              help="Rays per surface point for --reference (half cosine-, half luminance-distributed).")
@click.option("--reference-texels", type=click.IntRange(0, None), default=16384, show_default=True,
              help="Texels estimated by --reference, evenly spread (0 = every covered texel).")
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Where to write the error report.")
@click.option("--threads", "-j", type=int, default=0, show_default=True, help="Reference trace threads, 0 = all.")
@click.option("--save-env-mips", type=click.Path(dir_okay=False),
              help="Also write the prefiltered chain as a MIP-mapped lat-long EXR (for the README's shader).")
@click.option("--quiet", "-q", is_flag=True)
@report_errors
def shade(ao_exr, env_path, output, png, exposure, reference, reference_samples, reference_texels, json_out,
          threads, save_env_mips, quiet):
    """Light a bake by an environment map: per texel radiance = F x env(B, level(F)), from a
    prefiltered mip chain of the map (see README, environment lighting).

    With --reference, also the same by Monte Carlo integration over the unoccluded directions,
    and the approximation's relative error (mean, median, p95 of luminance).
    """
    from .envref import shade_files

    _setup_logging(quiet)
    result = shade_files(ao_exr, env_path, output, png, exposure, reference, reference_samples,
                         reference_texels or None, json_out, threads, save_env_mips)
    report = result["report"]
    if report is not None and not quiet:
        e = report["luminance"]
        click.echo(f"approximation vs reference ({report['reference_texels']} texels, "
                   f"{report['reference_samples']} rays each): relative error mean {e['rel_mean']:.4f}, "
                   f"median {e['rel_median']:.4f}, p95 {e['rel_p95']:.4f}; reference noise "
                   f"{e['reference_rel_stderr_mean']:.4f}", err=True)
    for path in result["files"].values():
        click.echo(os.path.relpath(path))


@main.command()
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--env", "env_path", type=click.Path(dir_okay=False),
              help="Lat-long environment map (.hdr or .exr): adds a row lit by F x env(B, level(F)).")
@click.option("--output", "-o", required=True, type=click.Path(dir_okay=False), help="SHEET.png")
@click.option("--name", default=None, help="Which bake of OUTDIR (NAME_ao.exr). [default: the only one]")
@click.option("--size", type=click.IntRange(64, 2048), default=320, show_default=True, help="Panel size in pixels.")
@click.option("--exposure", type=float, default=0.0, show_default=True,
              help="EV added to the automatic exposure of the lit views.")
@click.option("--quiet", "-q", is_flag=True)
@report_errors
def preview(outdir, env_path, output, name, size, exposure, quiet):
    """Contact sheet of a bake in OUTDIR: the model from three views shaded by F (and lit by
    --env), next to the F and B maps. Rendered offscreen with OpenGL (EGL), else ray cast."""
    from .contact import write_sheet

    _setup_logging(quiet)
    result = write_sheet(outdir, output, env_path, name, size, exposure)
    if not quiet:
        click.echo(f"{result['name']}: rendered by {result['renderer']}", err=True)
    click.echo(os.path.relpath(result["path"]))


if __name__ == "__main__":  # pragma: no cover
    main()
