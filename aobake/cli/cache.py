"""`aobake cache info` and `aobake cache clear`: the on-disk cache's folder, cap and use, and
removing its entries. The numbers come from aobake.cache; this module only prints them."""

from __future__ import annotations

import click

from ..cache import Cache, default_cache_dir, format_size
from ..config import BakeSettings, declared
from .errors import Group, ImageCommand
from .options import setting_option

_cache_dir = setting_option("cache_dir", declared(BakeSettings)["cache_dir"], None, "cache")  # bake's own --cache-dir


def _entries(n: int, kind: str | None = None) -> str:
    """'1 entry', '3 atlas entries'."""
    return f"{n} {kind + ' ' if kind else ''}{'entry' if n == 1 else 'entries'}"


@click.group(cls=Group)
def cache():
    """The on-disk cache of unwrapped atlases and --denoise's filter designs.

    Bakes keep it under a size cap, $AOBAKE_CACHE_SIZE (500M, 2G; 0: no disk cache), 2G unless
    set: after each store the least recently used entries are removed until it fits.
    """


@cache.command(cls=ImageCommand)
@_cache_dir
def info(cache_dir):
    """Print the cache's folder, its cap, and per kind of entry their number and size."""
    usage = Cache(cache_dir or default_cache_dir()).usage()
    cap = "0 (off: bakes neither read nor write it)" if usage.max_bytes == 0 else format_size(usage.max_bytes)
    width = max(map(len, ["folder", *usage.kinds]))
    click.echo(f"{'folder':<{width}}  {usage.root}")
    click.echo(f"{'cap':<{width}}  {cap} ({usage.cap_from})")
    for kind, (n, size) in usage.kinds.items():
        click.echo(f"{kind:<{width}}  {format_size(size)} in {_entries(n)}")
    click.echo(f"{'total':<{width}}  {format_size(usage.size)} in {_entries(usage.entries)}")


@cache.command(cls=ImageCommand)
@_cache_dir
@click.option("--kind", metavar="KIND",
              help="Remove only this kind's entries (atlas, raster, denoise: see cache info).")
def clear(cache_dir, kind):
    """Remove the cache's entries (all, or one --kind) and say how much that freed."""
    store = Cache(cache_dir or default_cache_dir())
    count, freed = store.clear(kind)
    click.echo(f"removed {_entries(count, kind)} ({format_size(freed)}) from {store.root}")
