"""Terrain: an isosurface of a density function (rock where d > 0), polygonised by marching
cubes in blocks, with per-vertex F and B by ray tracing and from the density itself (the
lecture's third technique; GPU Gems 3, ch. 1).

    from aobake.terrain import bake_terrain, preset, write_terrain_folder
    result = bake_terrain(preset("noise", seed=3), TerrainSettings(ao="both"))
    write_terrain_folder("out", "hills", result)

Modules: density [pure], grid (a sampled volume) [pure], polygonise (scikit-image), ao [pure],
bake (the flow, returns data), job (the command's options to a density and settings), write (the
files), preview (pictures), scale (Dask tasks), demo; _deps is the one place that imports the rest of aobake.
"""

from .ao import DensityAOSettings
from .bake import TerrainResult, TerrainSettings, bake_terrain, compare_vertex_ao, load_volume, parse_bounds
from .density import PRESETS, Flat, Noisy, Pit, Planet, preset
from .grid import Grid
from .job import TerrainJob, terrain_job
from .write import write_terrain_folder

__all__ = ["DensityAOSettings", "TerrainResult", "TerrainSettings", "bake_terrain", "compare_vertex_ao",
           "load_volume", "parse_bounds", "PRESETS", "Flat", "Grid", "Noisy", "Pit", "Planet", "preset",
           "TerrainJob", "terrain_job", "write_terrain_folder"]
