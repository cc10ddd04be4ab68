"""Texel density: how many texels a scene unit of surface gets, for the asset and per mesh name.

`--texel-density D` is the asset's density, D texels per scene unit (a 1 x 1 unit square covers
about D x D texels); `--texel-density NAME=D` is the density of the meshes (or, for texture sets,
the materials) whose name matches NAME, a shell pattern (fnmatch: `Water*`, `floor_?`). The
config key `texel_density` takes a number (the asset's), a table {NAME = D, "*" = D} ("*" is the
asset's) or the command line's list of strings. The settings keep the list of strings; `parse`
reads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fnmatch import fnmatchcase

MAX_DENSITY = 1e30  # texels per scene unit; scenes are guaranteed from 1e-30 to 1e30 across


@dataclass(frozen=True)
class Density:
    """A parsed --texel-density list.

    asset : the asset's texels per scene unit, or None (the resolution decides it)
    named : ((pattern, texels per scene unit), ...) in the order given
    """

    asset: float | None = None
    named: tuple[tuple[str, float], ...] = ()

    def for_name(self, name: str) -> float | None:
        """The density of a mesh or material called `name`: an exact pattern first, then the first
        matching pattern in the order given, else the asset's (None when neither is given)."""
        for pattern, value in self.named:
            if pattern == name:
                return value
        for pattern, value in self.named:
            if fnmatchcase(name, pattern):
                return value
        return self.asset


def entry_problem(entry: str) -> str | None:
    """Why one --texel-density entry ('D' or 'NAME=D') is not one, or None."""
    name, _, value = entry.rpartition("=")
    if "=" in entry and not name.strip():
        return f"{entry!r} has no name before '='"
    try:
        d = float(value)
    except ValueError:
        return f"{entry!r} is not D or NAME=D with D a number of texels per scene unit"
    if not (math.isfinite(d) and 0 < d <= MAX_DENSITY):
        return f"{entry!r}: D must be a number of texels per scene unit in (0, {MAX_DENSITY:g}]"
    return None


def parse(entries: tuple[str, ...]) -> Density:
    """The Density of checked entries (entry_problem None for each); a later asset value wins."""
    asset = None
    named = []
    for entry in entries:
        name, _, value = entry.rpartition("=")
        if "=" in entry and name.strip() != "*":
            named.append((name.strip(), float(value)))
        else:
            asset = float(value)
    return Density(asset, tuple(named))


def from_config(value) -> object:
    """The config key's value as the settings' list of strings: a number (the asset's density) or a
    table {NAME: D} become entries; anything else passes on to the setting's own check."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (repr(float(value)),)
    if isinstance(value, dict):
        out = []
        for name, d in value.items():
            ok = isinstance(d, (int, float)) and not isinstance(d, bool)
            out.append(f"{name}={float(d)!r}" if ok else f"{name}={d!r}")
        return tuple(out)
    return value
