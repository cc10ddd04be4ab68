"""The `terrain` command's options (aobake.config.TerrainOptions) turned into what bake_terrain
takes: the density (a volume read from its file, or a preset), the bounds, the TerrainSettings
and the output name."""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

from ._deps import Field, SettingError, TerrainOptions, name_problem
from .ao import DensityAOSettings
from .bake import TerrainSettings, load_volume, parse_bounds
from .density import preset

DEFAULT_RESOLUTION = 96  # a preset's cells along its bounds' longest side


@dataclass(frozen=True)
class TerrainJob:
    """density : an aobake.terrain.density object; bounds : (2, 3) box of a preset, or None (a
    volume keeps its own lattice, or the preset's own box); name : the output prefix."""

    density: object
    bounds: object
    settings: TerrainSettings
    name: str


def terrain_job(o: TerrainOptions) -> TerrainJob:
    """The density, bounds, settings and name of a terrain bake; errors name the option."""
    box = parse_bounds(o.bounds) if o.bounds is not None else None
    if o.volume is not None:
        density = load_volume(o.volume, box)
        box, stem = None, os.path.splitext(os.path.basename(o.volume))[0]
    else:
        assert o.preset is not None  # TerrainOptions: a volume or a preset
        density, stem = preset(o.preset, octaves=o.octaves, seed=o.seed, warp=o.warp), o.preset
    name = o.name or stem
    if name_problem(name) is not None:  # a volume's stem
        raise SettingError(Field("name"), f" {name_problem(name)}", owner=TerrainOptions)
    settings = TerrainSettings(ao=o.ao, samples=o.samples, block=o.block, resolution=o.resolution or DEFAULT_RESOLUTION,
                               seed=o.seed, threads=o.threads,
                               density=replace(DensityAOSettings(), steps=o.steps, soft=o.soft))
    return TerrainJob(density, box, settings, name)


__all__ = ["TerrainJob", "terrain_job"]
