"""Settings to click: the options of a command made from a settings class's declarations
(aobake.config), their values turned back into settings, and the options every cluster
command shares. The click type of each option follows the setting's declared kind."""

from __future__ import annotations

import dataclasses
from typing import Any

import click

from ..cluster import check_address, parse_cluster
from ..config import ADAPTIVE_MAX_SAMPLES, GROUPS, TERRAIN_GROUPS, BakeSettings, Spec, TerrainOptions, declared
from ..exchange.configfile import load_config
from .errors import UserError

ORDER = {BakeSettings: GROUPS, TerrainOptions: TERRAIN_GROUPS}  # the order --help lists a family's groups


class DeclaredInt(click.IntRange):
    """An int option whose --help shows the declared range; the value is checked by the settings
    (one message for the command line and config files), not by click."""

    name = "integer"

    def convert(self, value, param, ctx):
        return click.INT.convert(value, param, ctx)


class DeclaredFloat(click.FloatRange):
    """A float option whose --help shows the declared range, checked by the settings."""

    name = "float"

    def convert(self, value, param, ctx):
        return click.FLOAT.convert(value, param, ctx)


def setting_options(cls, command: str):
    """The options of every setting of `cls` that `command` takes, grouped as the family's groups
    are ordered (bake: essentials first, speed last)."""

    def decorate(func):
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        chosen = [(name, spec) for name, spec in declared(cls).items()
                  if spec.commands is None or command in spec.commands]
        chosen.sort(key=lambda item: ORDER[cls].index(item[1].group))
        for name, spec in reversed(chosen):
            func = setting_option(name, spec, defaults[name], command)(func)
        return func

    return decorate


def _number_type(spec: Spec):
    """int / float, showing the declared range in --help where it has finite ends."""
    if spec.kind == "int":
        return DeclaredInt(spec.lo, spec.hi)
    r = spec.range
    assert r is not None
    lo = r.lo if r.lo != float("-inf") else None
    hi = r.hi if r.hi != float("inf") else None
    if lo is None and hi is None:
        return float
    return DeclaredFloat(lo, hi, min_open=r.lo_open, max_open=r.hi_open)


def setting_option(name: str, spec: Spec, default, command: str):
    """One click option for the setting `name`, its type from the declared kind."""
    help_text = dict(spec.help_by_command).get(command, spec.help)
    shown = dict(spec.shown_by_command).get(command, spec.shown_default)
    if shown is not None and spec.kind != "flag":  # a flag is off unless given
        help_text += f"  [default: {shown}]"
    flags = spec.flags(name)
    if spec.kind == "flag":
        return click.option(*flags, is_flag=True, help=help_text)
    decls = [*flags, name]
    kw: dict[str, Any] = {"help": help_text}
    if spec.kind in ("texts", "paths"):
        return click.option(*decls, multiple=True, default=(), metavar=spec.metavar, **kw)
    if spec.kind == "choice":
        choices = dict(spec.choices_by_command).get(command, spec.choices or ())
        return click.option(*decls, type=click.Choice(choices), default=default, show_default=True, **kw)
    if spec.kind == "int":
        return click.option(*decls, type=_number_type(spec), default=default, show_default=True, **kw)
    if spec.kind == "real":  # a default people read as a number is shown as one
        shows_value = default is not None and shown is None
        return click.option(*decls, type=_number_type(spec), default=default if shows_value else None,
                            show_default=shows_value or None, metavar=spec.metavar, **kw)
    path = {"folder": click.Path(file_okay=False), "file": click.Path(dir_okay=False)}.get(spec.kind, str)
    return click.option(*decls, type=path, default=None, metavar=spec.metavar, **kw)


def option_values(opts: dict, cls=BakeSettings) -> dict:
    """Command-line option values renamed to the fields of `cls` (off-switches inverted, lists as
    tuples); an option left out takes the declared default (--max-distance: unlimited)."""
    values = dict(opts)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for name, spec in declared(cls).items():
        param = spec.invert[2:].replace("-", "_") if spec.invert else None
        if param in values:
            values[name] = not values.pop(param)
        if spec.multiple and name in values:
            values[name] = tuple(values[name])
        if name in values and values[name] is None:
            values[name] = defaults[name]
    return values


def settings_from_options(opts: dict, cls=BakeSettings):
    """Settings of `cls` from command-line options; a bad value is a SettingError naming the field
    (the CLI says it as the flag typed)."""
    return cls(**option_values(opts, cls))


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
        if opts.get("target_error") is not None and "samples" not in explicit_options(ctx, opts):
            # --samples is the adaptive plan's cap; its fixed-count default would stop p99 0.01 short
            opts = {**opts, "samples": ADAPTIVE_MAX_SAMPLES}
        return list(meshes), settings_from_options(opts)

    given = explicit_options(ctx, opts)
    assets = load_config(config, overrides=given)
    if len(assets) != 1:
        raise UserError(f"{config}: holds {len(assets)} assets; `aobake bake --config` takes one "
                        "(use `aobake batch` for several)")
    asset = assets[0]
    if asset.scene:
        raise UserError(f"{config}: scene assets are baked by `aobake batch` or `aobake demo`")
    # the asset's name is set after the overrides (configfile._asset): --name given wins again here
    settings = asset.settings.replace(name=given["name"] if "name" in given else asset.name)
    return (list(meshes) or list(asset.inputs)), settings


SCHEDULER_HELP = {  # what the workers must see, per command
    "bake": "with --tiles: the workers trace the tiles of this one bake, the rest runs here",
    "batch": "the workers must see the inputs and BUILD at the same paths",
    "terrain": "the workers sample, polygonise and density-AO the blocks, the density sent with each task; "
               "RT and the files run here",
}


def cluster_options(func=None, *, command: str = "bake"):
    """--scheduler and --cluster: run on Dask (the optional extra; imported only when given); the
    --tls-* files of a tls:// scheduler. `command` picks the --scheduler help."""
    if func is None:
        return lambda f: cluster_options(f, command=command)
    for flag, what in (("--tls-key", "private key"), ("--tls-cert", "certificate"), ("--tls-ca", "CA certificate")):
        func = click.option(flag, default=None, type=click.Path(dir_okay=False),
                            help=f"With a tls:// scheduler: this client's {what} file (PEM). "
                                 "[default: the Dask config's distributed.comm.tls]")(func)
    func = click.option("--cluster", default=None, metavar="local:N",
                        help="Start a local Dask cluster of N worker processes for this run.")(func)
    return click.option("--scheduler", default=None, metavar="ADDRESS",
                        help=f"A running Dask scheduler (tcp://host:8786) whose workers do the work "
                             f"({SCHEDULER_HELP[command]}; see the scale-out guide).")(func)


def check_cluster_options(scheduler, cluster, tiles=None, tiled: bool = False, tls=()) -> bool:
    """Whether the run goes to Dask; bad combinations are UserErrors (before any cluster starts).
    `tls`: the --tls-ca, --tls-cert, --tls-key files given (None where not)."""
    if scheduler is not None and cluster is not None:
        raise UserError("give --scheduler ADDRESS or --cluster local:N, not both")
    given = [flag for flag, value in zip(("--tls-ca", "--tls-cert", "--tls-key"), tls) if value is not None]
    if given and scheduler is None:
        raise UserError(f"{given[0]} is a file for a tls:// scheduler: give --scheduler tls://HOST:PORT "
                        f"({'--cluster starts its own, with its own certificates' if cluster else 'none given'})")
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
