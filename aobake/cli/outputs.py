"""What each command reads, for the one output check (aobake.exchange.claims.check_outputs): the user's
files are never written, so every command lists its inputs (a mesh with the files it names,
occluders, sources, cages, env maps, configs, the pack-into texture) and its planned outputs,
and the check refuses, before any work, an output that would replace one of them or land in
another bake's folder."""

from __future__ import annotations

import os

from ..exchange.claims import Claim, check_outputs
from ..exchange.references import named_files
from ..highlow import source_paths
from ..pipeline import output_name


def mesh_inputs(paths) -> list[str]:
    """Each mesh path and the files it names."""
    out = []
    for path in paths:
        out += [os.fspath(path), *named_files(path)]
    return out


def bake_inputs(meshes, settings, extra=()) -> list[str]:
    """Every file a bake of `meshes` with `settings` reads: the meshes and what they name, the
    sources of a high-to-low bake, the cage, the occluders, the pack-into texture, and `extra`
    (its config)."""
    try:
        sources = source_paths(meshes, settings)
    except Exception:  # a rule that does not fit: the bake says so
        sources = []
    paths = [*meshes, *sources, *([settings.cage] if settings.cage else []), *settings.occluders]
    return [*mesh_inputs(paths), *([settings.pack_into] if settings.pack_into else []),
            *(os.fspath(p) for p in extra if p)]


def check_bake_outputs(meshes, settings, outdir, extra=(), more_names=(), manifest="_manifest.json") -> str:
    """Refuse a bake whose folder `outdir` would replace one of its inputs or is another bake's;
    returns its NAME. `more_names`: other bakes written into the same folder (demo's terrain);
    `manifest`: the end of the manifest's name ('_keyframes.json' for bake-anim)."""
    name = output_name(settings, list(meshes))
    claims = [Claim.bake(outdir, name, manifest), *(Claim.bake(outdir, n) for n in more_names)]
    check_outputs(bake_inputs(meshes, settings, extra), claims=claims)
    return name


def folder_files(folder) -> list[str]:
    """The files of a folder read as a whole (a bake folder given to preview)."""
    try:
        return [os.path.join(folder, f) for f in os.listdir(folder)]
    except OSError:
        return []


__all__ = ["Claim", "bake_inputs", "check_bake_outputs", "check_outputs", "folder_files", "mesh_inputs"]
