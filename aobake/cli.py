"""Command line: parses, calls the library, reports. AobakeError -> one line on stderr, exit 2."""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
import re
import sys
from collections import Counter
from contextvars import ContextVar

import click

from ._version import __version__
from .anim.bake import bake_keyframes
from .anim.keyfile import keyframe_poser, read_keyframes, write_keyframe_bake
from .anim.keyframes import format_segments, frame_times
from .anim.sources import open_source
from .batch import bake_folder, format_summary, process_asset, run_batch
from .compare import check_thresholds, compare_maps, format_table, write_heatmap, write_report
from .config import GROUPS, BakeSettings, Spec, specs
from .distributed import TlsFiles, bake_tiled, check_address, connect, parse_cluster
from .distributed import run_batch as run_dask_batch
from .env.shade import check_exposure, shade_files
from .errors import AobakeError, ConfigError
from .exchange.atomic import transaction
from .exchange.bakedir import prepare_outdir, read_ao_exr, read_obj_atlas, write_ao_exr, write_bake
from .exchange.configfile import load_config
from .exchange.engines import read_pack_texture
from .paths import check_name
from .preview.sheet import KEYFRAME_MAP, Row, find_bake, write_image, write_sheet
from .preview.views import PreviewInputs
from .progress import Progress
from .scenes import demo_scene
from .terrain import DensityAOSettings, TerrainSettings, bake_terrain, load_volume, parse_bounds, write_terrain
from .terrain import preset as make_preset
from .terrain.bake import format_comparison
from .terrain.demo import demo_terrain
from .terrain.preview import write_terrain_preview


class UserError(click.ClickException):
    exit_code = 2


class Terminated(KeyboardInterrupt):
    """SIGTERM (what `timeout`, batch systems and process managers send), raised like Ctrl-C so
    that the same clean-up runs: temporaries removed, queued work cancelled."""


def _terminate(signum, frame):
    raise Terminated()


def report_errors(func):
    """Every way a command can fail ends in one line on stderr and an exit code, never a traceback:
    AobakeError (bad input, settings, output) -> 2; anything else -> 2 with its type named (a
    bug: AOBAKE_DEBUG=1 shows the traceback); Ctrl-C -> 130, SIGTERM -> 143, after the clean-up."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        previous = _honour_sigterm()
        try:
            return func(*args, **kwargs)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except AobakeError as exc:
            raise UserError(_one_line(str(exc))) from None
        except Terminated:
            click.echo("aobake: terminated", err=True)
            sys.exit(143)
        except KeyboardInterrupt:
            click.echo("aobake: interrupted", err=True)
            sys.exit(130)
        except (SystemExit, GeneratorExit):
            raise
        except RecursionError:
            raise UserError("input nested too deeply (recursion limit)") from None
        except MemoryError:
            raise UserError("out of memory (the input or the settings ask for more than this machine has)") from None
        except Exception as exc:
            if os.environ.get("AOBAKE_DEBUG"):
                raise
            raise UserError(_one_line(f"unexpected {type(exc).__name__}: {exc} (AOBAKE_DEBUG=1 shows where)")) \
                from None
        finally:
            _restore_sigterm(previous)

    return wrapper


def _one_line(text: str) -> str:
    """A message as one line (a library's multi-line error text joined)."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip()) or "error"


def _honour_sigterm():
    """SIGTERM raises Terminated in the main thread (elsewhere signals cannot be set); returns the
    handler it replaced (None off the main thread)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _terminate)


def _restore_sigterm(previous) -> None:
    import signal

    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


class _WarningFormatter(logging.Formatter):
    def format(self, record):
        level = "warning: " if record.levelno >= logging.WARNING else ""
        return f"aobake: {level}{record.getMessage()}"


class _StderrHandler(logging.StreamHandler):
    """Writes to sys.stderr as it is at each message: while progress bars are drawn, rich's
    stand-in, which prints the line above the bars instead of through them."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    def emit(self, record) -> None:
        self.stream = sys.stderr
        super().emit(record)


def _setup_logging(quiet: bool) -> None:
    log = logging.getLogger("aobake")
    log.handlers.clear()
    handler = _StderrHandler()
    handler.setFormatter(_WarningFormatter())
    log.addHandler(handler)
    log.setLevel(logging.WARNING if quiet else logging.INFO)
    log.propagate = False


_ARGV: ContextVar[tuple[str, ...]] = ContextVar("aobake_argv", default=())  # the arguments as typed


def typed_flag(opts, argv=None) -> str | None:
    """Which of a parameter's spellings (`opts`: '--resolution', '-r') the command line used."""
    argv = _ARGV.get() if argv is None else argv
    for token in argv:
        if token == "--":
            break
        for opt in opts:
            if token == opt or token.startswith(opt + "="):
                return opt
            if not opt.startswith("--") and not token.startswith("--") and token.startswith(opt):
                return opt  # '-r512
    return None


def usage_line(exc: click.UsageError, argv) -> str:
    """A click usage error as one line: 'aobake bake: --resolution: 'x' is not a valid integer (...)'."""
    ctx = exc.ctx
    where = ctx.command_path if ctx is not None else "aobake"
    if isinstance(exc, click.BadParameter) and exc.param is not None and not isinstance(exc, click.MissingParameter):
        param = exc.param
        flag = typed_flag([*param.opts, *param.secondary_opts], argv) or (
            param.opts[0] if isinstance(param, click.Option) else (param.human_readable_name or "argument"))
        message = f"{flag}: {exc.message}"
    else:
        message = exc.format_message()
    message = " ".join(message.split()).rstrip(".")
    return f"{where}: {message} (see {where} --help)"


class Aobake(click.Group):
    """The `aobake` group: usage errors are one line on stderr naming the flag as typed, exit 2."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        argv = tuple(sys.argv[1:] if args is None else args)
        token = _ARGV.set(argv)
        try:
            rv = super().main(list(argv), prog_name or "aobake", complete_var, standalone_mode=False, **extra)
        except click.UsageError as exc:
            click.echo(usage_line(exc, argv), err=True)
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            exc.show()
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("aborted", err=True)
            sys.exit(1)
        finally:
            _ARGV.reset(token)
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(cls=Aobake, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="aobake")
def main():
    """aobake: bake ambient occlusion (accessibility F) and bent normals (B) into texture maps.

    Start with `aobake bake MESH -o OUTDIR`; `aobake COMMAND --help` documents each command.
    """


def bake_options(command: str):
    """The options of every setting `command` takes, made from the BakeSettings declarations
    (aobake.config.specs), grouped as GROUPS orders them: essentials first, speed last."""

    def decorate(func):
        defaults = {f.name: f.default for f in dataclasses.fields(BakeSettings)}
        chosen = [(name, spec) for name, spec in specs().items() if spec.commands is None or command in spec.commands]
        chosen.sort(key=lambda item: GROUPS.index(item[1].group))
        for name, spec in reversed(chosen):
            func = setting_option(name, spec, defaults[name], command)(func)
        return func

    return decorate


COMMAND_DEFAULTS = {("demo", "name"): "demo", ("bake-anim", "name"): "the input's stem"}  # (command, setting)


def setting_option(name: str, spec: Spec, default, command: str):
    """One click option for the setting `name`."""
    help_text = spec.help
    shown = COMMAND_DEFAULTS.get((command, name), spec.shown_default)
    if shown is not None and not isinstance(default, bool):  # a flag is off unless given
        help_text += f"  [default: {shown}]"
    if isinstance(default, bool):
        flag = spec.invert or f"--{name.replace('_', '-')}"
        return click.option(flag, *([spec.short] if spec.short else []), is_flag=True, help=help_text)
    decls = [spec.flag or f"--{name.replace('_', '-')}", *([spec.short] if spec.short else []), name]
    if spec.multiple:
        return click.option(*decls, multiple=True, default=(), metavar=spec.metavar, help=help_text)
    if spec.choices is not None:
        choices = dict(spec.choices_by_command).get(command, spec.choices)
        return click.option(*decls, type=click.Choice(choices), default=default, show_default=True, help=help_text)
    if spec.lo is not None:
        return click.option(*decls, type=int, default=default, show_default=True, help=help_text)
    if name == "cache_dir":
        return click.option(*decls, type=click.Path(file_okay=False), default=None, help=help_text)
    if spec.real and default is not None:
        return click.option(*decls, type=float, default=default, show_default=True, metavar=spec.metavar,
                            help=help_text)
    kind = float if name in ("max_distance", "target_error") or spec.real else str
    return click.option(*decls, type=kind, default=None, metavar=spec.metavar, help=help_text)


def option_values(opts: dict) -> dict:
    """Command-line option values renamed to BakeSettings fields (off-switches inverted)."""
    values = dict(opts)
    if "max_distance" in values:
        md = values.pop("max_distance")
        values["max_distance"] = math.inf if md is None else md
    for name, spec in specs().items():
        param = spec.invert[2:].replace("-", "_") if spec.invert else None
        if param in values:
            values[name] = not values.pop(param)
        if spec.multiple and name in values:
            values[name] = tuple(values[name])
    return values


def settings_from_options(opts: dict) -> BakeSettings:
    """BakeSettings from command-line options; a bad value is an error naming the flag as typed."""
    try:
        return BakeSettings(**option_values(opts))
    except ConfigError as exc:
        raise ConfigError(flag_names(str(exc))) from None


def setting_flags(name: str, spec: Spec) -> list[str]:
    """The command-line spellings of a setting: ['--resolution', '-r'], ['--no-cache']."""
    if spec.invert:
        return [spec.invert]
    return [spec.flag or f"--{name.replace('_', '-')}", *([spec.short] if spec.short else [])]


def flag_names(message: str, argv=None) -> str:
    """A settings error as the command line says it: max_distance -> --max-distance, resolution ->
    -r when the user typed -r. A setting the user did not type keeps its plain name unless it is a
    key (with an underscore) that reads as nothing else."""
    for name, spec in specs().items():
        flags = setting_flags(name, spec)
        typed = typed_flag(flags, argv)
        if typed is None and "_" not in name and not message.startswith(name + " "):
            continue
        message = re.sub(rf"(?<![\w-]){name}(?![\w-])", typed or flags[0], message)
    return message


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
    """--scheduler and --cluster: run on Dask (the optional extra; imported only when given); the
    --tls-* files of a tls:// scheduler."""
    for flag, what in (("--tls-key", "private key"), ("--tls-cert", "certificate"), ("--tls-ca", "CA certificate")):
        func = click.option(flag, default=None, type=click.Path(dir_okay=False),
                            help=f"With a tls:// scheduler: this client's {what} file (PEM). "
                                 "[default: the Dask config's distributed.comm.tls]")(func)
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
        parse_cluster(cluster)
    if scheduler is not None:
        check_address(scheduler)
    return distributed


@main.command()
@click.argument("meshes", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--output", "-o", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created if missing).")
@click.option("--config", "-c", type=click.Path(dir_okay=False),
              help="A TOML config with one asset (see configs/default.toml); options given here override it.")
@bake_options("bake")
@click.option("--tiles", type=click.IntRange(1, 1 << 20), default=None,
              help="Split the texels into N tiles traced by Dask workers (with --scheduler or --cluster); "
                   "the maps are bit-identical to an untiled bake's.")
@cluster_options
@click.pass_context
@report_errors
def bake(ctx, meshes, outdir, config, tiles, scheduler, cluster, tls_ca, tls_cert, tls_key, **opts):
    """Bake F and B for MESH... (OBJ, PLY, STL, OFF, glTF/GLB) into OUTDIR.

    Several meshes form one scene: they all occlude each other and are baked into one atlas.
    Writes NAME_ao.exr (RGB = bent normal B, A = F), NAME_F.png, NAME_B.png, NAME_stderr.exr,
    NAME.obj, NAME.glb (F as occlusionTexture, MikkTSpace TANGENT) and NAME_manifest.json; with
    --bent-space tangent|both NAME_Bt.exr/.png (B in NAME.glb's tangent frames), with --preset
    the files of an engine's material slots (README, engines).
    """
    _setup_logging(opts["quiet"])
    distributed = check_cluster_options(scheduler, cluster, tiles, tiled=True)
    meshes, settings = settings_for_bake(ctx, meshes, config, opts)
    if settings.pack_into is not None:
        read_pack_texture(settings.pack_into)  # a bad texture fails now, not after the trace
    progress = Progress(enabled=None if not settings.quiet else False)
    if distributed:
        with connect(scheduler, cluster, TlsFiles(tls_ca, tls_cert, tls_key)) as client:
            result = write_bake(outdir, bake_tiled(client, meshes, settings, tiles, progress))
    else:
        result = bake_folder(meshes, outdir, settings, progress)
    _report(result, settings.quiet)
    if settings.method == "both":  # a TextureBake with GL beside RT (per-vertex bakes are RT only)
        click.echo(format_table(compare_maps(result.bake.maps, result.bake.gl_maps), "rt", "gl"))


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
        click.echo(os.fspath(path))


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
    95th percentile) where both F > 0.05.

    Exit status: 0 when every threshold given (--max-f-mae, --max-f-p99, --max-b-angle-deg) holds,
    1 when one does not, 2 on bad input. Without thresholds it only reports, and exits 0 however
    far apart the bakes are.

    The heat map (--heatmap) shows |F_A - F_B| per texel, dark violet (0) to yellow (0.1 and
    above; viridis),
    with a legend along its bottom edge; texels outside either bake's charts are dark grey.
    """
    maps_a, maps_b = read_ao_exr(a), read_ao_exr(b)
    report = compare_maps(maps_a, maps_b)
    failures = check_thresholds(report, max_f_mae=max_f_mae, max_f_p99=max_f_p99,
                                    max_b_angle_deg=max_b_angle_deg)
    report["failures"] = failures
    with transaction() as tx:  # both outputs or neither
        if json_out:
            write_report(tx.path(json_out), report)
        if heatmap:
            write_heatmap(tx.path(heatmap), maps_a, maps_b)
    click.echo(format_table(report, os.path.basename(a), os.path.basename(b)))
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
def batch(configs, build, force, dry_run, quiet, scheduler, cluster, tls_ca, tls_cert, tls_key):
    """Bake every asset of the TOML CONFIG files into BUILD, skipping those that are up to date.

    An asset is up to date when the hash of its inputs' bytes, its effective settings and the
    aobake version equals the one in its manifest and all its outputs exist; its mesh is then
    not even loaded. Files whose bytes do not change are not rewritten. A failing asset does not
    stop the others; the exit code is 1 when any failed. With --scheduler or --cluster each
    asset is a Dask task, baked by a worker into the shared BUILD folder.
    """
    _setup_logging(quiet)
    distributed = check_cluster_options(scheduler, cluster)
    assets = [a for path in configs for a in load_config(path)]
    dupes = sorted(name for name, n in Counter(a.name for a in assets).items() if n > 1)
    if dupes:
        raise UserError(f"asset names must be unique across configs: {', '.join(dupes)}")
    echo = (lambda m: None) if quiet else (lambda m: click.echo(f"aobake: {m}", err=True))
    if distributed:
        with connect(scheduler, cluster, TlsFiles(tls_ca, tls_cert, tls_key)) as client:
            rows = run_dask_batch(client, assets, build, force=force, dry_run=dry_run, echo=echo)
    elif dry_run:
        rows = run_batch(assets, build, force=force, dry_run=True, echo=echo)
    else:  # run_batch's loop, with an overall line (assets done, ETA) above each asset's stages
        progress = Progress(enabled=None if not quiet else False)
        progress.overall("assets", len(assets), "assets")
        rows = []
        try:
            for asset in assets:
                rows.append(process_asset(asset, build, force=force, progress=progress, echo=echo))
                progress.overall_advance()
        finally:
            progress.overall_finish()
    click.echo(format_summary(rows))
    sys.exit(1 if any(r.status == "failed" for r in rows) else 0)


@main.command()
@click.option("--output", "-o", "outdir", default=os.path.join("build", "demo"), show_default=True,
              type=click.Path(file_okay=False), help="Output folder.")
@click.option("--terrain/--no-terrain", default=True, show_default=True,
              help="Also a small noise terrain with its per-vertex AO by ray tracing and by density sampling "
                   "(terrain_preview.png: RT row above the density row).")
@bake_options("demo")
@report_errors
def demo(outdir, terrain, **opts):
    """Bake the built-in procedural scene (objects on a ground plane) and write a preview; and a small
    terrain from a density function, its AO both ray traced and sampled from the density."""
    _setup_logging(opts["quiet"])
    opts["name"] = opts["name"] or "demo"
    settings = settings_from_options(dict(opts))
    result = bake_folder([], outdir, settings, Progress(enabled=None if not settings.quiet else False),
                         mesh=demo_scene())
    _report(result, settings.quiet)
    demo_bake = result.bake  # a TextureBake: demo takes no --per-vertex
    shot = os.path.join(outdir, f"{demo_bake.name}_preview.png")
    write_image(shot, [Row("", PreviewInputs(demo_bake.name, demo_bake.mesh, demo_bake.atlas, demo_bake.maps))])
    b_png = result.files.get("B_png") or result.files["Bt_png"]
    click.echo(f"pictures: {shot} (the scene shaded by F x a key light), "
               f"{result.files['F_png']} (F), "
               f"{b_png} (B); open {result.files['glb']} "
               "in a glTF viewer that renders occlusion (README: your first bake)")
    if terrain:
        t = demo_terrain(outdir)
        click.echo(f"terrain: {t['files']['preview']} (crevices darkening: RT row above the density row)")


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
@bake_options("bake-anim")
@report_errors
def bake_anim(inputs, outdir, animation, keyframe_count, times, check_error, max_error, error_metric, max_keyframes,
              loop, **opts):
    """Bake an animated model at keyframes on one atlas: INPUT is a glTF/GLB with a morph-target or
    skinned animation, or several mesh files of one topology (one per keyframe, with --times).

    Writes NAME_kNNN_ao.exr (and the PNGs, stderr; NAME_kNNN_Bt.* with --bent-space tangent|both,
    in each pose's MikkTSpace frames) per keyframe, the rest pose as NAME.glb/.obj
    and NAME_keyframes.json (times, files, settings, statistics, reused poses, errors).
    """
    _setup_logging(opts["quiet"])
    if keyframe_count is not None and times is not None:
        raise UserError("give --keyframes or --times, not both")
    settings = settings_from_options(dict(opts))
    time_list = _parse_times(times)
    source = open_source(list(inputs), animation, time_list)
    progress = Progress(enabled=None if not settings.quiet else False)
    result = write_keyframe_bake(outdir, bake_keyframes(
        source, settings, times=time_list, keyframes=keyframe_count or 8, check_error=check_error,
        max_error=max_error, error_metric=error_metric, max_keyframes=max_keyframes, loop=loop, progress=progress))
    m = result.manifest
    if not settings.quiet:
        reused = ", ".join(f"k{r['keyframe']:03d}" for r in m["reused"]) or "none"
        click.echo(f"{m['counts']['keyframes']} keyframes, {m['counts']['poses_baked']} poses baked "
                   f"(reused: {reused}); " + ", ".join(f"{k} {v:.2f}s" for k, v in m["seconds"].items()), err=True)
        if result.bake.segments:
            click.echo(format_segments(result.bake.segments), err=True)
    for path in result.files.values():
        click.echo(path)


@main.command()
@click.argument("manifest", type=click.Path(dir_okay=False))
@click.option("--time", "-t", "at_time", type=float, default=None, help="Interpolate at this time (seconds).")
@click.option("--fps", type=float, default=None, help="Interpolate every 1/FPS seconds over the animation.")
@click.option("--output", "-o", required=True, type=click.Path(),
              help="OUT.exr with --time; a folder with --fps (NAME_fNNNN_ao.exr).")
@click.option("--loop/--no-loop", default=None, help="Wrap times into the animation. [default: as baked]")
@click.option("--quiet", "-q", is_flag=True, help="No info messages; only the written path.")
@report_errors
def interpolate(manifest, at_time, fps, output, loop, quiet):
    """Maps at any time from a NAME_keyframes.json: F linear, B along the great circle between
    the neighbouring keyframes; times outside the keys clamp (or wrap with --loop).

    Writes the NAME_ao.exr layout (R, G, B = B, A = F, coverage).
    """
    _setup_logging(quiet)
    if (at_time is None) == (fps is None):
        raise UserError("give exactly one of --time T or --fps N")
    if at_time is not None and not math.isfinite(at_time):
        raise UserError(f"--time must be a finite number of seconds, got {at_time}")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise UserError(f"--fps must be a positive finite number, got {fps}")
    keys = read_keyframes(manifest)  # checks the name, every keyframe file and the times first
    if at_time is not None:
        write_ao_exr(output, keys.at(at_time, loop))
        click.echo(os.fspath(output))
        return
    wrap = keys.loop if loop is None else loop
    start, end = keys.period
    count = math.floor((end - start) * fps + 1e-9) + 1
    if count > MAX_FRAMES:
        raise UserError(f"--fps {fps:g} over [{start:g}, {end:g}] s makes {count:,} frames; at most {MAX_FRAMES:,}")
    prepare_outdir(output)
    name = keys.manifest.get("name", "anim")
    frames = frame_times(start, end, fps, wrap)
    with transaction() as tx:  # all frames or none
        tx.folder(output)
        for n, t in enumerate(frames):
            write_ao_exr(tx.path(os.path.join(output, f"{name}_f{n:04d}_ao.exr")), keys.at(float(t), loop))
    if not quiet:
        click.echo(f"{len(frames)} frames at {fps:g} fps over [{start:g}, {end:g}] s", err=True)
    click.echo(os.fspath(output))


MAX_FRAMES = 100_000  # an hour at 24 fps, plenty; a bound on what --fps may ask for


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
@click.option("--quiet", "-q", is_flag=True, help="No progress or info messages; only the written paths.")
@report_errors
def shade(ao_exr, env_path, output, png, exposure, reference, reference_samples, reference_texels, json_out,
          threads, save_env_mips, quiet):
    """Light a bake by an environment map: per texel radiance = F x env(B, level(F)), from a
    prefiltered mip chain of the map (see README, environment lighting).

    With --reference, also the same by Monte Carlo integration over the unoccluded directions,
    and the approximation's relative error (mean, median, p95 of luminance).
    """
    _setup_logging(quiet)
    result = shade_files(ao_exr, env_path, output, png, exposure, reference, reference_samples,
                         reference_texels or None, json_out, threads, save_env_mips,
                         Progress(enabled=None if not quiet else False))
    report = result["report"]
    if report is not None and not quiet:
        e = report["luminance"]
        click.echo(f"approximation vs reference ({report['reference_texels']} texels, "
                   f"{report['reference_samples']} rays each): relative error mean {e['rel_mean']:.4f}, "
                   f"median {e['rel_median']:.4f}, p95 {e['rel_p95']:.4f}; reference noise "
                   f"{e['reference_rel_stderr_mean']:.4f}", err=True)
    for path in result["files"].values():
        click.echo(os.fspath(path))


@main.command()
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--env", "env_path", type=click.Path(dir_okay=False),
              help="Lat-long environment map (.hdr or .exr): adds a row lit by F x env(B, level(F)).")
@click.option("--output", "-o", required=True, type=click.Path(dir_okay=False), help="SHEET.png")
@click.option("--name", default=None,
              help="Which bake of OUTDIR: NAME of NAME_ao.exr, NAME_keyframes.json (or one keyframe, "
                   "NAME_kNNN) or NAME.ply.  [default: the only one]")
@click.option("--size", type=click.IntRange(64, 2048), default=320, show_default=True, help="Panel size in pixels.")
@click.option("--exposure", type=float, default=0.0, show_default=True,
              help="EV added to the automatic exposure of the lit views.")
@click.option("--quiet", "-q", is_flag=True, help="No progress or info messages; only the written path.")
@report_errors
def preview(outdir, env_path, output, name, size, exposure, quiet):
    """Contact sheet of a bake in OUTDIR: the model from three views shaded by F (times a key
    light, no display gamma: gray = F on a lit face) and lit by --env, next to the F and B maps.

    Any bake folder: one row for `aobake bake`; RT above GL for --method both; a row per
    keyframe of `aobake bake-anim` (posed by the animation when its file is still there; --name
    NAME_kNNN shows one keyframe); the per-vertex values of --per-vertex. Rendered offscreen with
    OpenGL (EGL), else ray cast with Embree.
    """
    _setup_logging(quiet)
    check_exposure(exposure)
    if name is not None:
        check_name(name, "--name", UserError)
    found, kind = find_bake(outdir, name)
    poser = None
    if kind in ("keyframes", "keyframe"):
        key = KEYFRAME_MAP.match(found)
        base = key["name"] if kind == "keyframe" and key is not None else found
        mesh, _ = read_obj_atlas(os.path.join(outdir, f"{base}.obj"))
        poser = keyframe_poser(os.path.join(outdir, f"{base}_keyframes.json"), mesh)
    result = write_sheet(outdir, output, env_path, found, size, exposure, poser,
                         Progress(enabled=None if not quiet else False))
    if not quiet:
        click.echo(f"{result['name']} ({result['kind']}, {result['rows']} row{'s' * (result['rows'] > 1)}): "
                   f"rendered by {result['renderer']}", err=True)
    click.echo(os.fspath(result["path"]))


@main.command()
@click.option("--output", "-o", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created if missing).")
@click.option("--volume", type=click.Path(dir_okay=False),
              help="Density grid FILE.npy: a 3-D array indexed [i, j, k] = (x, y, z), rock where positive "
                   "(give --bounds).")
@click.option("--bounds", default=None, metavar="x0,y0,z0,x1,y1,z1",
              help="With --volume: the positions of its first and last samples. With --preset: the box "
                   "to polygonise. [default: the preset's own]")
@click.option("--preset", type=click.Choice(("flat", "planet", "noise", "pit")), default=None,
              help="flat: d = -y; planet: d = 1 - |p|; noise: flat plus noise octaves; pit: flat ground with a "
                   "hemispherical pit of radius 0.5 (F = 1/2 at its bottom).")
@click.option("--octaves", type=click.IntRange(0, 16), default=None,
              help="Noise octaves added to the preset, amplitude halving as frequency doubles. "
                   "[default: 8 for noise, else 0]")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the noise and both estimators.")
@click.option("--warp", type=float, default=0.0, show_default=True,
              help="Amplitude of the low-frequency warp of the noise coordinates (organic shapes).")
@click.option("--resolution", type=int, default=None,
              help="Presets: cells along the bounds' longest side. [default: 96]")
@click.option("--block", type=int, default=32, show_default=True,
              help="Cells per block side: blocks are sampled, polygonised and density-AO'd one at a time "
                   "(or as Dask tasks) and welded without seams.")
@click.option("--ao", "ao_method", type=click.Choice(("rt", "density", "both")), default="density",
              show_default=True,
              help="rt: Embree on the polygonised mesh (as --per-vertex bakes); density: sampled from the density "
                   "(GPU Gems 3, ch. 1); both: each, and the comparison.")
@click.option("--samples", "-s", type=int, default=64, show_default=True,
              help="rt: rays per surface point (about 6 points per vertex); density: rays per vertex.")
@click.option("--steps", type=int, default=24, show_default=True,
              help="Density AO: samples per ray, spaced geometrically from half a cell to the lattice's diagonal.")
@click.option("--soft", type=click.Choice(("smooth", "inside", "hard")), default="smooth", show_default=True,
              help="Density AO's decision per sample: a smoothstep centred on the surface, one inside the rock, "
                   "or inside/outside.")
@click.option("--texture", is_flag=True,
              help="Also bake maps of the polygonised mesh with the atlas pipeline (NAME_tex_*).")
@click.option("--texture-resolution", type=int, default=512, show_default=True, help="Map size for --texture.")
@click.option("--preview", is_flag=True, help="Also NAME_preview.png: the terrain shaded by F (a row per estimator).")
@click.option("--name", default=None, help="Output name prefix. [default: the preset, or the volume's stem]")
@click.option("--threads", "-j", type=int, default=0, show_default=True, help="RT trace threads, 0 = all cores.")
@cluster_options
@click.option("--quiet", "-q", is_flag=True, help="No info messages.")
@report_errors
def terrain(outdir, volume, bounds, preset, octaves, seed, warp, resolution, block, ao_method, samples, steps,
            soft, texture, texture_resolution, preview, name, threads, scheduler, cluster, tls_ca, tls_cert, tls_key,
            quiet):
    """Terrain from a density (rock where d > 0): marching cubes in blocks, AO per vertex.

    Give --volume FILE.npy --bounds ..., or --preset. Writes NAME.ply (ao, bent_x/y/z), NAME.glb
    (COLOR_0 = F, _BENT_NORMAL = B) and NAME_manifest.json; with --ao both, NAME.* hold RT and
    NAME_density.* the density estimate, and the comparison is printed and kept in the manifest.
    """
    _setup_logging(quiet)
    if (volume is None) == (preset is None):
        raise UserError("give --volume FILE.npy (with --bounds) or --preset NAME, one of them")
    box = parse_bounds(bounds) if bounds is not None else None
    if volume is not None:
        if box is None:
            raise UserError("--volume needs --bounds x0,y0,z0,x1,y1,z1 (its first and last samples)")
        given = [opt for opt, value in (("--octaves", octaves), ("--resolution", resolution)) if value is not None]
        if warp:
            given.append("--warp")
        if given:
            raise UserError(f"{', '.join(given)}: only for --preset (a volume keeps its own samples)")
        density = load_volume(volume, box)
        box = None
        default_name = os.path.splitext(os.path.basename(volume))[0]
    else:
        density = make_preset(preset, octaves=octaves, seed=seed, warp=warp)
        default_name = preset
    if texture and not 16 <= texture_resolution <= 16384:
        raise UserError(f"--texture-resolution must be in [16, 16384], got {texture_resolution}")
    density_settings = dataclasses.replace(DensityAOSettings(), steps=steps, soft=soft)
    settings = TerrainSettings(ao=ao_method, samples=samples, block=block, resolution=resolution or 96, seed=seed,
                               threads=threads, density=density_settings)
    name = check_name(name or default_name, "--name", UserError)
    prepare_outdir(outdir)
    if check_cluster_options(scheduler, cluster):
        with connect(scheduler, cluster, TlsFiles(tls_ca, tls_cert, tls_key)) as client:
            result = bake_terrain(density, settings, bounds=box, client=client)
    else:
        result = bake_terrain(density, settings, bounds=box)
    with transaction() as tx:  # all or nothing, as a bake folder: staged, moved up when complete
        stage = tx.staging(outdir)
        files = write_terrain(stage, name, result)
        if preview:
            files["preview"] = write_terrain_preview(os.path.join(stage, f"{name}_preview.png"), result)
        manifests = [f for f in files.values() if str(f).endswith("_manifest.json")]
        for f in manifests:
            tx.last(f)
    files = {k: os.path.join(outdir, os.path.basename(v)) for k, v in files.items()}
    if not quiet:
        c = result.counts
        means = ", ".join(f"{m} F mean {a.F.mean():.4f} in {a.seconds:.2f}s" for m, a in result.ao.items())
        click.echo(f"terrain: {c['vertices']} vertices, {c['faces']} faces from {c['blocks_with_surface']} of "
                   f"{c['blocks']} blocks; {means}", err=True)
    if result.comparison is not None:
        click.echo(format_comparison(result.comparison))
    if texture:  # the atlas pipeline on the polygonised mesh, written as NAME_tex_*
        maps = bake_folder([], outdir, BakeSettings(name=f"{name}_tex", samples=samples, resolution=texture_resolution,
                                                    seed=seed, threads=threads, quiet=True), mesh=result.mesh)
        files.update({f"tex_{k}": v for k, v in maps.files.items()})
    for path in files.values():
        click.echo(os.path.relpath(path))


if __name__ == "__main__":  # pragma: no cover
    main()
