"""What each command reads, for the one output check (aobake.paths.check_outputs): the user's
files are never written, so every command lists its inputs (a mesh with the files it names,
occluders, sources, cages, env maps, configs, the pack-into texture) and its planned outputs,
and the check refuses, before any work, an output that would replace one of them or land in
another bake's folder."""

from __future__ import annotations

import os
import re

from ..exchange.gltfasset import is_gltf, referenced_files
from ..highlow import source_paths
from ..paths import Claim, check_outputs
from ..pipeline import output_name

_MTLLIB = re.compile(rb"^[ \t]*mtllib[ \t]+(.+?)[ \t]*\r?$", re.M)
_MTL_MAP = re.compile(r"^\s*(?:map_\w+|bump|disp|decal|refl|norm)\s+(.+?)\s*$", re.M | re.I)
MAX_SCAN_BYTES = 1 << 30  # larger OBJs: only their first GiB is searched for mtllib


def named_files(path) -> list[str]:
    """The files a mesh names beside it: a glTF's buffers and images, an OBJ's MTL libraries and
    their texture maps (the last word of a map_* line). Unreadable files name none (the reader
    reports them)."""
    path = os.fspath(path)
    if is_gltf(path):
        return referenced_files(path)
    if not path.lower().endswith(".obj") or not os.path.isfile(path):
        return []
    folder = os.path.dirname(path)
    try:
        with open(path, "rb") as f:
            text = f.read(MAX_SCAN_BYTES)
    except OSError:
        return []
    out = []
    for match in _MTLLIB.finditer(text):
        for mtl in match.group(1).decode("utf-8", "replace").split():
            mtl_path = os.path.join(folder, mtl)
            out.append(mtl_path)
            out += _mtl_maps(mtl_path)
    return out


def _mtl_maps(mtl_path: str) -> list[str]:
    if not os.path.isfile(mtl_path) or os.path.getsize(mtl_path) > 64 << 20:
        return []
    try:
        with open(mtl_path, encoding="utf-8", errors="replace") as f:
            text = f.read()
    except OSError:
        return []
    folder = os.path.dirname(mtl_path)
    return [os.path.join(folder, m.group(1).split()[-1]) for m in _MTL_MAP.finditer(text) if m.group(1).split()]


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


__all__ = ["Claim", "bake_inputs", "check_bake_outputs", "check_outputs", "folder_files", "mesh_inputs",
           "named_files"]
