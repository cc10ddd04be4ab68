"""The terrain part of `aobake demo`: a small noise terrain baked both ways, written, and
pictured, so crevices can be seen darkening."""

from __future__ import annotations

import os

from .bake import TerrainSettings, bake_terrain
from .density import preset
from .preview import write_terrain_preview
from .write import write_terrain

DEMO_NAME = "terrain"


def demo_terrain(outdir: str, resolution: int = 48, samples: int = 32, seed: int = 0) -> dict:
    """Bake the noise preset (8 octaves, a little warp) at `resolution` cells across with both
    estimators into OUTDIR/terrain.{ply,glb}, terrain_density.*, terrain_manifest.json and
    terrain_preview.png (RT views above density views). Returns output key -> path and the
    comparison under 'comparison'."""
    result = bake_terrain(preset("noise", seed=seed, warp=0.3),
                          TerrainSettings(ao="both", samples=samples, resolution=resolution, seed=seed))
    files = write_terrain(outdir, DEMO_NAME, result)
    files["preview"] = write_terrain_preview(os.path.join(outdir, f"{DEMO_NAME}_preview.png"), result)
    return {"files": files, "comparison": result.comparison}
