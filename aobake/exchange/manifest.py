"""JSON sidecar of a bake: inputs' hashes, settings, versions, counts, timings, statistics."""

from __future__ import annotations

import hashlib
import json
import os
import platform
from importlib.metadata import PackageNotFoundError, version

from .._version import __version__
from ..atlas import Atlas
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


def bake_manifest(result, seconds: dict, files: dict) -> dict:
    """NAME_manifest.json of a map bake."""
    maps, atlas = result.maps, result.atlas
    covered = maps.coverage
    F = maps.F[covered]
    return {
        **manifest_header(result.inputs, result.settings),
        "atlas": atlas_summary(atlas),
        "counts": {"triangles": int(len(result.mesh.faces)), "texels_covered": int(covered.sum()),
                   "points": int(result.n_points), "rays": int(result.info.get("rays", 0)),
                   **({"texels_missed": int((result.misses >= 1).sum())}
                      if getattr(result, "misses", None) is not None else {})},
        "trace": result.info,
        "seconds": {k: round(v, 4) for k, v in seconds.items()},
        "F": {"mean": float(F.mean()), "min": float(F.min()), "max": float(F.max())} if F.size else None,
        "stderr_mean": float(maps.stderr[covered].mean()) if F.size else None,
        "files": {k: os.path.basename(v) for k, v in files.items()},
    }


def vertex_manifest(result, seconds: dict, files: dict) -> dict:
    """NAME_manifest.json of a per-vertex bake."""
    F, mesh = result.F, result.mesh
    header = manifest_header(result.inputs, result.settings)
    return {"aobake_version": header.pop("aobake_version"), "versions": header.pop("versions"),
            "mode": "per-vertex", **header,
            "counts": {"triangles": int(len(mesh.faces)), "vertices": int(len(mesh.vertices)),
                       "points": int(len(result.points)), "rays": int(result.info["rays"]),
                       "points_skipped_unoccludable": result.points_skipped},
            "seconds": {k: round(v, 4) for k, v in seconds.items()},
            "F": {"mean": float(F.mean()), "min": float(F.min()), "max": float(F.max())},
            "stderr_mean": float(result.stderr.mean()),
            **({"scene": result.info["scene"]} if "scene" in result.info else {}),  # the occluding scene
            "files": {k: os.path.basename(v) for k, v in files.items()}}


def atlas_summary(atlas: Atlas) -> dict:
    """The atlas's source, vertices, utilization and, with --texel-density, each mesh's texels per
    scene unit (aobake.unwrap.weights.density_report)."""
    summary = {"source": atlas.source, "vertices": int(len(atlas.uv)), "utilization": round(atlas.utilization(), 4)}
    if "texel_density" in atlas.stats:
        summary["texel_density"] = atlas.stats["texel_density"]
    return summary
