"""Command line: parses, calls the library, reports. AobakeError -> one line on stderr, exit 2."""

from __future__ import annotations

import functools
import logging
import math
import os
import sys

import click

from . import __version__
from .config import SAMPLERS, UV_MODES, WEIGHTINGS, BakeSettings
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
        click.option("--name", default=None, help="Output name prefix. [default: the first mesh's stem]"),
        click.option("--quiet", "-q", is_flag=True, help="No progress or info messages."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def settings_from_options(opts: dict) -> BakeSettings:
    md = opts.pop("max_distance", None)
    return BakeSettings(max_distance=math.inf if md is None else md, **opts)


@main.command()
@click.argument("meshes", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--output", "-o", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created if missing).")
@bake_options
@report_errors
def bake(meshes, outdir, **opts):
    """Bake F and B for MESH... (OBJ, PLY, STL, OFF, glTF/GLB) into OUTDIR.

    Several meshes form one scene: they all occlude each other and are baked into one atlas.
    Writes NAME_ao.exr (RGB = bent normal B, A = F), NAME_F.png, NAME_B.png, NAME_stderr.exr,
    NAME.obj, NAME.glb (F as occlusionTexture) and NAME_manifest.json.
    """
    from .pipeline import bake as run_bake
    from .progress import Progress

    _setup_logging(opts["quiet"])
    settings = settings_from_options(dict(opts))
    result = run_bake(list(meshes), outdir, settings, Progress(enabled=None if not settings.quiet else False))
    _report(result, settings.quiet)


def _report(result, quiet: bool) -> None:
    if quiet:
        return
    m = result.manifest
    f = m["F"] or {}
    click.echo(f"baked {m['counts']['texels_covered']} texels, {m['counts']['rays']} rays; "
               f"F mean {f.get('mean', float('nan')):.4f}; "
               + ", ".join(f"{k} {v:.2f}s" for k, v in m["seconds"].items()), err=True)
    for path in result.files.values():
        click.echo(os.path.relpath(path))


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
    click.echo(f"pictures: {os.path.relpath(result.files['F_png'])} (F), "
               f"{os.path.relpath(result.files['B_png'])} (B); open {os.path.relpath(result.files['glb'])} "
               "in any glTF viewer")


if __name__ == "__main__":  # pragma: no cover
    main()
