"""JSON sidecar of a bake: inputs' hashes, settings, versions, counts, timings, statistics."""

from __future__ import annotations

import hashlib
import json
import os
import platform
from importlib.metadata import PackageNotFoundError, version

from .._version import __version__
from .atomic import write_text


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def versions() -> dict:
    """Versions of aobake, Python and every backend that is importable."""
    out: dict[str, str | None] = {"aobake": __version__, "python": platform.python_version()}
    for name, module in (("numpy", "numpy"), ("embreex", "embreex"), ("trimesh", "trimesh"),
                         ("xatlas", "xatlas"), ("OpenImageIO", "OpenImageIO"), ("moderngl", "moderngl")):
        try:
            out[name] = version(module)
        except PackageNotFoundError:
            out[name] = None
    return out


def manifest_header(inputs, settings) -> dict:
    """The fields every manifest starts with: versions, the inputs with their hashes, the settings."""
    return {"aobake_version": __version__, "versions": versions(),
            "inputs": [{"path": str(p), "sha256": sha256_file(p)} for p in inputs if os.path.isfile(p)],
            "settings": settings.to_dict()}


def write_manifest(path: str, data: dict) -> None:
    write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def read_manifest(path: str) -> dict:
    with open(path, encoding="utf-8") as f:
        return json.load(f)
