"""aobake: offline ambient-occlusion baker (accessibility F and bent normal B).

The public API: `bake(inputs, settings)` computes the maps of a scene and returns them
(a `TextureBake`, or a `VertexBake` per vertex; nothing written); `write_bake(outdir, result)` writes a bake folder;
`read_mesh(paths)` reads mesh files as one `Mesh`; `BakeSettings` holds every option and
`Maps` the baked F, B and standard error.

The names load on first use: `import aobake.cli` must not first import numpy and the pipeline,
so that the command line can take Ctrl-C from its first line (aobake.cli.signals).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ._version import __version__

if TYPE_CHECKING:
    from .bakes import TextureBake, VertexBake
    from .config import BakeSettings
    from .exchange.bakedir import write_bake
    from .exchange.meshfile import read_mesh
    from .maps import Maps
    from .mesh import Mesh
    from .pipeline import bake

_API = {"BakeSettings": ("config", "BakeSettings"), "write_bake": ("exchange.bakedir", "write_bake"),
        "Maps": ("maps", "Maps"), "Mesh": ("mesh", "Mesh"), "read_mesh": ("exchange.meshfile", "read_mesh"),
        "TextureBake": ("bakes", "TextureBake"), "VertexBake": ("bakes", "VertexBake"), "bake": ("pipeline", "bake")}


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'aobake' has no attribute {name!r}")
    module, attr = _API[name]
    value = getattr(importlib.import_module(f".{module}", __name__), attr)
    globals()[name] = value
    return value

__all__ = ["BakeSettings", "Maps", "Mesh", "TextureBake", "VertexBake", "__version__", "bake", "read_mesh",
           "write_bake"]
