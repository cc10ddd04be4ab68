"""The files a mesh names beside it, for the output check (exchange.claims): a glTF's buffers
and images, an OBJ's MTL libraries and their texture maps. Read only as far as needed to find
the names; unreadable files name none (the mesh reader reports them)."""

from __future__ import annotations

import os
import re

from .gltfasset import is_gltf, referenced_files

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
