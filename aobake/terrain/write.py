"""The files of a terrain bake: the only place that knows their names and layout.

| file | content |
|---|---|
| NAME.ply | with --ao rt (default) or both: binary PLY; position, normal, gray = F, `ao`, `bent_x/y/z`; RT |
| NAME.glb | the same: the mesh, COLOR_0 = (F, F, F), `_BENT_NORMAL` = B |
| NAME_density.ply, NAME_density.glb | with --ao density or both: the same for the density estimator |
| NAME_preview.png | unless --no-preview: F x key light from three views, a labelled row per estimator |
| NAME_manifest.json | version, source density, lattice, settings, counts, seconds, F statistics, comparison |

A file's name says its estimator, whatever --ao is: NAME.* always hold RT, NAME_density.* the
density estimate.
"""

from __future__ import annotations

import os

import numpy as np

from ._deps import OutputFolder, aobake_version, output_folder, versions, write_glb, write_ply
from .preview import write_terrain_preview

PREFIXES = {"rt": "", "density": "density_"}  # estimator -> output key prefix (NAME.*, NAME_density.*)


def file_names(name: str, methods) -> dict:
    """Output keys -> file names for the estimators baked (`methods`: 'rt' and/or 'density')."""
    files = {"manifest": f"{name}_manifest.json"}
    if "rt" in methods:
        files.update(ply=f"{name}.ply", glb=f"{name}.glb")
    if "density" in methods:
        files.update(density_ply=f"{name}_density.ply", density_glb=f"{name}_density.glb")
    return files


def write_terrain_folder(outdir: str, name: str, result, preview: bool = True,
                         manifest_extra: dict | None = None) -> dict:
    """Write a TerrainResult (and with `preview` NAME_preview.png) into `outdir` all or nothing
    (exchange.folder): staged, moved up when complete, the manifest last. Returns output key ->
    final path."""
    with output_folder(outdir) as out:
        files = _write_terrain_files(out, name, result, manifest_extra)
        if preview:
            files["preview"] = write_terrain_preview(out.path(f"{name}_preview.png"), result)
    return out.final(files)


def _write_terrain_files(out: OutputFolder, name: str, result, manifest_extra: dict | None) -> dict:
    """The meshes and the manifest (written last) of a TerrainResult into `out`; returns output
    key -> staged path."""
    names = file_names(name, result.ao)
    files = {k: out.path(v) for k, v in names.items()}
    mesh = result.mesh
    for method, ao in result.ao.items():
        prefix = PREFIXES[method]
        write_ply(files[f"{prefix}ply"], mesh.vertices, mesh.normals, mesh.faces, ao.F, ao.B)
        write_glb(files[f"{prefix}glb"], mesh.vertices, mesh.normals, mesh.faces,
                  attributes={"COLOR_0": np.repeat(ao.F[:, None], 3, axis=1), "_BENT_NORMAL": ao.B})
    manifest = make_manifest(result, {k: os.path.basename(v) for k, v in files.items()})
    manifest.update(manifest_extra or {})
    out.write_manifest(names["manifest"], manifest, checksums=False)
    return files


def make_manifest(result, files: dict) -> dict:
    def stats(ao):
        F = ao.F.astype(np.float64)
        out = {"mean": float(F.mean()), "min": float(F.min()), "max": float(F.max()),
               "seconds": round(ao.seconds, 4), **ao.work}
        if ao.stderr is not None:
            out["stderr_mean"] = float(ao.stderr.mean())
        return out

    return {"aobake_version": aobake_version(), "versions": versions(), "mode": "terrain",
            "density": result.source, "lattice": result.lattice.to_dict(),
            "sign_convention": "rock where density > 0; normals and faces face the air (-grad d)",
            "settings": result.settings.to_dict(), "density_pattern": result.pattern,
            "counts": result.counts, "seconds": {k: round(v, 4) for k, v in result.seconds.items()},
            "F": {method: stats(ao) for method, ao in result.ao.items()},
            "primary": result.primary.method, "comparison": result.comparison, "files": files}
