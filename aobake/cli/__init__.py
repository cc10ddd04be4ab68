"""Command line: each command parses its arguments, calls the library and reports.

errors: the one exit point (AobakeError -> one line on stderr, exit 2; signals; logging);
options: settings to click, from the declarations in aobake.config; one module per command
family: bake (bake, demo, batch), anim (bake-anim, interpolate), env (shade, preview), compare,
terrain.
"""

from __future__ import annotations

import click

from .._version import __version__
from .anim import bake_anim, interpolate
from .bake import bake, batch, demo
from .compare import compare
from .env import preview, shade
from .errors import Group, Session
from .terrain import terrain


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="aobake")
@click.pass_context
def main(ctx):
    """aobake: bake ambient occlusion (accessibility F) and bent normals (B) into texture maps.

    Start with `aobake bake MESH -o OUTDIR`; `aobake COMMAND --help` documents each command.
    """
    ctx.ensure_object(Session)  # the run's progress and logging, set up once by its command


for command in (bake, compare, batch, demo, bake_anim, interpolate, shade, preview, terrain):
    main.add_command(command)

__all__ = ["main"]
