"""The terrain part of `aobake demo`: a small noise terrain baked both ways, written, and
pictured, so crevices can be seen darkening."""

from __future__ import annotations

from .bake import TerrainSettings, bake_terrain
from .density import Flat, Noisy
from .write import write_terrain_folder

DEMO_NAME = "terrain"
# rougher than the noise preset (6 octaves of twice its amplitude, warped), so that the crevices,
# overhangs and valley floors darken visibly in a small picture
DEMO_DENSITY: dict = dict(octaves=6, amplitude=0.7, frequency=0.6, warp=0.6)
DEMO_BOUNDS = ((-2.0, -1.2, -2.0), (2.0, 1.2, 2.0))


def demo_terrain(outdir: str, resolution: int = 48, samples: int = 32, seed: int = 0) -> dict:
    """Bake a warped noise terrain at `resolution` cells across with both estimators into
    OUTDIR/terrain.{ply,glb}, terrain_density.*, terrain_manifest.json and terrain_preview.png
    (RT views above density views). Returns {'files': output key -> path, 'comparison': ...}."""
    result = bake_terrain(Noisy(base=Flat(), seed=seed, **DEMO_DENSITY),
                          TerrainSettings(ao="both", samples=samples, resolution=resolution, seed=seed),
                          bounds=DEMO_BOUNDS)
    files = write_terrain_folder(outdir, DEMO_NAME, result, preview=True)
    return {"files": files, "comparison": result.comparison}
