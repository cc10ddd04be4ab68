"""What a bake computes: `TextureBake` (maps on an atlas) and `VertexBake` (values per vertex),
plain data that `aobake.pipeline.bake` returns and `aobake.exchange.bakedir.write_bake` writes."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .atlas import Atlas
from .config import BakeSettings
from .exchange.gltfasset import Flat
from .maps import Maps
from .mesh import Mesh
from .projection import Projection
from .surface import Texels


@dataclass
class TextureBake:
    """What a texture bake computed, ready for `exchange.bakedir.write_bake`.

    name : str                      NAME of the output files
    inputs : list                   the mesh paths (recorded in the manifest)
    settings : BakeSettings
    mesh : Mesh                     the baked scene (the target of a high-to-low bake)
    atlas : Atlas
    texels : Texels                 the bake's surface points
    maps : Maps                     F (R, R), B (R, R, 3), stderr, coverage
    info : dict                     trace (or GL) figures for the manifest
    seconds : dict                  stage timings
    gl_maps : Maps or None          with method 'both': the GL bake beside the ray-traced one
    tangents : (F, 3, 4) float32 or None  MikkTSpace per atlas face corner (NAME.glb's TANGENT)
    asset : Flat or None            a glTF input as its document, flattened into `mesh` (gltfbake)
    Bt, gl_Bt : (R, R, 3) float32 or None  tangent-space B of maps / gl_maps (OpenGL convention),
                                    when settings.bent_space or a preset asks for it
    misses : (R, R) float32 or None high-to-low bakes: fraction of each texel's points whose
                                    projection ray found no source (NAME_misses.png)
    projection : Projection or None high-to-low bakes: the source points traced (keyed by the
                                    target's texels, which `texels` holds), hits and heights
    extra : dict                    merged into the manifest ('projection'; tiled bakes: 'distributed')
    """

    name: str
    inputs: list
    settings: BakeSettings
    mesh: Mesh
    atlas: Atlas
    texels: Texels
    maps: Maps
    info: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    gl_maps: Maps | None = None
    tangents: np.ndarray | None = None
    Bt: np.ndarray | None = None
    gl_Bt: np.ndarray | None = None
    asset: Flat | None = None  # a glTF input baked as an asset: NAME.glb is the input plus AO
    misses: np.ndarray | None = None
    projection: Projection | None = None
    extra: dict = field(default_factory=dict)
    tiles: dict = field(default_factory=dict)  # UDIM bakes: {tile number: TextureBake} (bake_udim)
    sets: dict = field(default_factory=dict)  # texture sets: {set name: TextureBake} (bake_sets)
    set_faces: dict = field(default_factory=dict)  # texture sets: {set name: (F,) bool faces}
    point_count: int | None = None  # a texture set's points, its texels dropped once baked (without_points)

    @property
    def n_points(self) -> int:
        """The surface points traced (texels, or sub-texel points with --supersample)."""
        return len(self.texels) if self.point_count is None else self.point_count

    def without_points(self) -> TextureBake:
        """This bake with its surface points dropped and their count kept: a texture set's, once
        baked, so that memory holds one set's working set at a time (pipeline.bake_sets); what
        the writer needs (maps, Bt, the atlas) stays."""
        none = np.zeros(0, dtype=np.int64)  # an index array: a slice would keep views of the whole arrays
        return dataclasses.replace(self, texels=self.texels.subset(none), point_count=self.n_points)


@dataclass
class VertexBake:
    """What a per-vertex bake computed (area-weighted over each vertex's surroundings).

    name, inputs, settings, mesh, info, seconds, extra : as TextureBake's
    points : Texels                 the traced surface points (3 per face)
    F : (V,) float64, B : (V, 3) float64, stderr : (V,) float64   per mesh vertex
    points_skipped : int            points skipped as unoccludable
    """

    name: str
    inputs: list
    settings: BakeSettings
    mesh: Mesh
    points: Texels
    F: np.ndarray
    B: np.ndarray
    stderr: np.ndarray
    info: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    points_skipped: int = 0
    extra: dict = field(default_factory=dict)
