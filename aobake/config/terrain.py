"""TerrainOptions: every option of `aobake terrain`, each declared once, and the rules between
them (TERRAIN_RULES). aobake.terrain turns them into a density and its TerrainSettings."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import Field
from .declare import FINITE, Rule, check_settings, setting

TERRAIN_PRESETS = ("flat", "planet", "noise", "pit")  # aobake.terrain.density.PRESETS
TERRAIN_AO = ("rt", "density", "both")  # aobake.terrain.bake.AO_METHODS
SOFT_DECISIONS = ("smooth", "inside", "hard")  # aobake.terrain.ao.SOFT_DECISIONS
TERRAIN_GROUPS = ("source", "ao", "output", "speed")


@dataclass(frozen=True)
class TerrainOptions:
    """What `aobake terrain` bakes: the density (a volume or a preset), its lattice, the AO
    estimators and the outputs; ranges as aobake.terrain checks them."""

    volume: str | None = setting(None, "Density grid FILE.npy: a 3-D array indexed [i, j, k] = (x, y, z), rock where "
                                 "positive (give --bounds).", "source", kind="file")
    bounds: str | None = setting(None, "With --volume: the positions of its first and last samples. With --preset: "
                                 "the box to polygonise.", "source", metavar="x0,y0,z0,x1,y1,z1",
                                 shown_default="the preset's own")
    preset: str | None = setting(None, "flat: d = -y; planet: d = 1 - |p|; noise: flat plus noise octaves; pit: flat "
                                 "ground with a hemispherical pit of radius 0.5 (F = 1/2 at its bottom).", "source",
                                 choices=TERRAIN_PRESETS)
    octaves: int | None = setting(None, "Noise octaves added to the preset, amplitude halving as frequency doubles.",
                                  "source", lo=0, hi=16, shown_default="8 for noise, else 0")
    seed: int = setting(0, "Seeds the noise and both estimators.", "source", lo=0, hi=2**63 - 1)
    warp: float = setting(0.0, "Amplitude of the low-frequency warp of the noise coordinates (organic shapes).",
                          "source", range=FINITE)
    resolution: int | None = setting(None, "Presets: cells along the bounds' longest side.", "source",
                                     lo=2, hi=1 << 12, shown_default="96")
    block: int = setting(32, "Cells per block side: blocks are sampled, polygonised and density-AO'd one at a time "
                         "(or as Dask tasks) and welded without seams.", "source", lo=2, hi=256)
    ao: str = setting("rt", "rt: Embree on the polygonised mesh (as --per-vertex bakes), in NAME.ply/.glb; "
                      "density: sampled from the density (GPU Gems 3, ch. 1: faster per ray on a GPU, slower and "
                      "biased here), in NAME_density.ply/.glb; both: each, and the comparison.", "ao",
                      choices=TERRAIN_AO)
    samples: int = setting(64, "rt: rays per surface point (about 6 points per vertex); density: rays per vertex.",
                           "ao", lo=1, hi=1 << 16, short="-s")
    steps: int = setting(24, "Density AO: samples per ray, spaced geometrically from half a cell to the lattice's "
                         "diagonal.", "ao", lo=1, hi=1024)
    soft: str = setting("smooth", "Density AO's decision per sample: a smoothstep centred on the surface, one inside "
                        "the rock, or inside/outside.", "ao", choices=SOFT_DECISIONS)
    texture: bool = setting(False, "Also bake maps of the polygonised mesh with the atlas pipeline (NAME_tex_*).",
                            "output")
    texture_resolution: int = setting(512, "Map size for --texture.", "output", lo=16, hi=16384)
    preview: bool = setting(True, "Skip NAME_preview.png (the terrain shaded by F x key light from three views, a "
                            "labelled row per estimator).", "output", invert="--no-preview")
    name: str | None = setting(None, "Output name prefix.", "output", kind="name",
                               shown_default="the preset, or the volume's stem")
    threads: int = setting(0, "RT trace threads, 0 = all cores.", "speed", lo=0, hi=4096, short="-j")

    def __post_init__(self) -> None:
        check_settings(self, TERRAIN_RULES)


def _for_preset_only(o: TerrainOptions) -> list:
    """The preset-only options given with a volume."""
    return [k for k, on in (("octaves", o.octaves is not None), ("resolution", o.resolution is not None),
                            ("warp", bool(o.warp))) if on]


def _listed(names: list) -> tuple:
    parts: list = []
    for name in names:
        parts += [", "] if parts else []
        parts.append(Field(name))
    return tuple(parts)


TERRAIN_RULES = (
    Rule(lambda o: (o.volume is None) == (o.preset is None),
         lambda o: ("give --volume FILE.npy (with --bounds) or --preset NAME, one of them",)),
    Rule(lambda o: o.volume is not None and o.bounds is None,
         lambda o: ("--volume needs --bounds x0,y0,z0,x1,y1,z1 (its first and last samples)",)),
    Rule(lambda o: o.volume is not None and bool(_for_preset_only(o)),
         lambda o: (*_listed(_for_preset_only(o)), ": only for --preset (a volume keeps its own samples)")),
)
