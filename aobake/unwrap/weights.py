"""Atlas weighting: each mesh's share of an unwrapped atlas by its texel density (--texel-density).

Unity's "Scale In Lightmap" is the precedent: a flat floor or water plane, by area most of a
scene, should not take most of the atlas from the hero object. `--texel-density NAME=D` gives the
meshes whose name matches NAME (aobake.config.density) D texels per scene unit, relative to the
asset's density D_asset (`--texel-density D`, "*" in a table): a mesh's charts are scaled by
D / D_asset before xatlas charts and packs them (xatlas packs all charts at one density), and the
atlas still fills -r, so the densities set ratios. Without an asset D, D_asset is the density the
unweighted atlas has at -r (about R * sqrt(0.75 / total area), xatlas's own estimate): unnamed
meshes keep their share's weight 1 and `Floor=25` in a scene whose atlas gives 100 texels per
unit puts the floor at a quarter the density of the rest.

A mesh's names, tried in this order, each against the patterns as Density.for_name does: the
glTF node's name, its mesh's name, then the input file's stem (an OBJ, PLY or STL file is one
mesh, named by its stem). The first name that any NAME pattern matches decides.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np

from ..atlas import Atlas, uv_double_areas
from ..config.density import Density, parse
from ..exchange.meshfile import mesh_parts
from ..mesh import Mesh
from .split import face_areas, fitted_density

log = logging.getLogger("aobake")

# the least weight, against the largest: xatlas unwraps in float32 with absolute tolerances (see
# unwrap_frame), and a mesh scaled below 1/256 of the frame lost faces to them (1e-6: all of a
# floor's); 1/256 of the hero's texels per unit length is a 65,536th of its texels per unit area
MIN_WEIGHT = 1 / 256


@dataclass(frozen=True)
class FaceNames:
    """The meshes of a scene: labels (F,) int64 the mesh of each face; names, per mesh, the names
    it answers to (node, mesh, file stem), the first the one the manifest reports."""

    labels: np.ndarray
    names: tuple[tuple[str, ...], ...]


@dataclass(frozen=True)
class Weighting:
    """What weights an atlas: the parsed --texel-density and where the scene's mesh names come from
    (the input files, or the glTF asset loaded once: aobake.exchange.gltfasset.Flat). The names
    are read only when asked for (an unwrap with NAME=D entries, or the manifest's report)."""

    density: Density
    inputs: tuple = ()
    flat: object = None

    @classmethod
    def of(cls, entries: tuple, inputs, flat=None) -> Weighting | None:
        """The weighting of --texel-density `entries` (checked), or None when there are none."""
        return cls(parse(tuple(entries)), tuple(inputs or ()), flat) if entries else None

    def face_names(self, mesh: Mesh) -> FaceNames | None:
        """The scene's meshes, face by face, or None (no inputs, or names that do not fit `mesh`)."""
        names = asset_names(self.flat) if self.flat is not None else file_names(self.inputs) if self.inputs else None
        if names is not None and len(names.labels) != len(mesh.faces):
            log.warning("--texel-density: %d faces named, the mesh has %d; meshes are not weighted",
                        len(names.labels), len(mesh.faces))
            return None
        return names


def asset_names(flat) -> FaceNames:
    """FaceNames of a glTF asset's mesh (aobake.exchange.gltfasset.Flat): one mesh per node
    instancing a mesh, named by the node ('node N' without a name), its mesh and the file's stem."""
    asset = flat.asset
    nodes = np.array([p.node for p in asset.pieces])[flat.face_piece]
    used, labels = np.unique(nodes, return_inverse=True)
    doc_nodes, doc_meshes = asset.doc.get("nodes", []), asset.doc.get("meshes", [])
    stem = os.path.splitext(os.path.basename(str(asset.path)))[0]
    names = []
    for n in used:
        node = doc_nodes[int(n)]
        mesh = doc_meshes[node["mesh"]] if isinstance(node.get("mesh"), int) else {}
        own = [str(node.get("name") or f"node {int(n)}")] + ([str(mesh["name"])] if mesh.get("name") else [])
        names.append((*own, stem))
    return FaceNames(labels.reshape(-1).astype(np.int64), tuple(names))


def file_names(paths) -> FaceNames:
    """FaceNames of the mesh read from `paths` (exchange.meshfile.mesh_parts, file by file): a file,
    named by its stem, or one mesh node of a glTF, named by the node and then the file's stem."""
    labels: list = []
    names: list = []
    for path in paths:
        own, parts = mesh_parts([path])
        stem = os.path.splitext(os.path.basename(os.fspath(path)))[0]
        labels.append(own + len(names))
        names += [(n, stem) if n != stem else (n,) for n in parts]
    return FaceNames(np.concatenate(labels).astype(np.int64), tuple(names))


def named_density(density: Density, names: tuple[str, ...]) -> float | None:
    """The density a NAME=D entry gives a mesh answering to `names` (the first name any pattern
    matches decides), or None: no pattern matches."""
    only_named = Density(None, density.named)
    for name in names:
        d = only_named.for_name(name)
        if d is not None:
            return d
    return None


def face_weights(mesh: Mesh, density: Density, names: FaceNames | None, resolution: int,
                 padding: int) -> np.ndarray | None:
    """(F,) float64 each face's atlas weight, D_mesh / D_asset scaled so the largest is 1 (only
    ratios matter: the atlas fills the resolution) and at least MIN_WEIGHT, or None when every
    face has one weight (the atlas is then the unweighted one, byte for byte)."""
    if names is None or not density.named:
        return None
    ref = density.asset if density.asset is not None else fitted_density(
        float(face_areas(mesh).sum()), resolution, padding)
    per_mesh = np.array([named_density(density, n) or ref for n in names.names], np.float64) / ref
    weights = per_mesh[names.labels]
    if len(weights) == 0 or np.all(weights == weights[0]):
        return None
    weights = weights / weights.max()
    if weights.min() < MIN_WEIGHT:
        log.warning("--texel-density: densities below 1/%d of the largest are raised to 1/%d of it (xatlas would "
                    "lose their faces)", round(1 / MIN_WEIGHT), round(1 / MIN_WEIGHT))
    return np.maximum(weights, MIN_WEIGHT)


def density_report(mesh: Mesh, atlas: Atlas, names: FaceNames | None, resolution: int) -> dict:
    """{mesh name: achieved texels per scene unit}, the median over the mesh's faces with area of
    resolution * sqrt(UV area / surface area); meshes sharing a name are one. Empty without names."""
    if names is None:
        return {}
    area = face_areas(mesh)
    uv_area = uv_double_areas(atlas.uv, atlas.faces) / 2
    solid = area > 0
    texels = np.zeros(len(area))
    texels[solid] = resolution * np.sqrt(uv_area[solid] / area[solid])
    by_name: dict = {}
    for k, n in enumerate(names.names):
        by_name.setdefault(n[0], []).append(k)
    report = {}
    for name, parts in by_name.items():
        faces = np.isin(names.labels, parts) & solid
        if faces.any():
            report[name] = round(float(np.median(texels[faces])), 4)
    return report
