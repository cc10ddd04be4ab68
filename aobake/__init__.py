"""aobake: offline ambient-occlusion baker (accessibility F and bent normal B).

The public API: `bake(inputs, settings)` computes the maps of a scene and returns them
(a `TextureBake`, or a `VertexBake` per vertex; nothing written); `write_bake(outdir, result)` writes a bake folder;
`read_mesh(paths)` reads mesh files as one `Mesh`; `BakeSettings` holds every option and
`Maps` the baked F, B and standard error.
"""

from ._version import __version__
from .bakes import TextureBake, VertexBake
from .config import BakeSettings
from .exchange.bakedir import write_bake
from .exchange.meshfile import read_mesh
from .maps import Maps
from .mesh import Mesh
from .pipeline import bake

__all__ = ["BakeSettings", "Maps", "Mesh", "TextureBake", "VertexBake", "__version__", "bake", "read_mesh",
           "write_bake"]
