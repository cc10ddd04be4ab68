"""Command line: each command parses its arguments, calls the library and reports.

errors: the one exit point (AobakeError -> one line on stderr, exit 2; signals; logging);
options: settings to click, from the declarations in aobake.config; one module per command
family: bake (bake, demo, batch), anim (bake-anim, interpolate), env (shade, preview), compare,
terrain, cache (info, clear).
"""

from __future__ import annotations

from . import signals

_DEFERRED = signals.defer()  # a signal while the modules below load is raised once the command starts

import click  # noqa: E402

from .._version import __version__  # noqa: E402
from .anim import bake_anim, interpolate  # noqa: E402
from .bake import bake, batch, demo  # noqa: E402
from .cache import cache  # noqa: E402
from .compare import compare  # noqa: E402
from .env import preview, shade  # noqa: E402
from .errors import Group, Session  # noqa: E402
from .terrain import terrain  # noqa: E402


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="aobake")
@click.pass_context
def main(ctx):
    """aobake: bake ambient occlusion (accessibility F) and bent normals (B) into texture maps.

    Start with `aobake bake MESH -o OUTDIR`; `aobake COMMAND --help` documents each command.
    """
    ctx.ensure_object(Session)  # the run's progress and logging, set up once by its command


signals.restore(_DEFERRED)  # the signals recorded meanwhile stay PENDING

for command in (bake, compare, batch, demo, bake_anim, interpolate, shade, preview, terrain, cache):
    main.add_command(command)

__all__ = ["main"]
