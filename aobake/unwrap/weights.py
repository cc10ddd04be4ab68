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

With an asset D the atlas is packed at the smallest of -r halved that reaches the densest
mesh's density (fitted_unwrap), and the maps are written at it.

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
from ..exchange.objasset import face_objects
from ..mesh import Mesh
from ..topology import unique_rows
from .split import face_areas, fitted_density

log = logging.getLogger("aobake")

# the least weight, against the largest: xatlas unwraps in float32 with absolute tolerances (see
# unwrap_frame), and a mesh scaled below 1/256 of the frame lost faces to them (1e-6: all of a
# floor's); 1/256 of the hero's texels per unit length is a 65,536th of its texels per unit area
MIN_WEIGHT = 1 / 256
MIN_RESOLUTION = 16  # an asset's D lowers the atlas's resolution no further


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
        names = (asset_names(self.flat) if self.flat is not None
                 else file_names(self.inputs, mesh.vertices[mesh.faces]) if self.inputs else None)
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


def file_names(paths, corners: np.ndarray | None = None) -> FaceNames:
    """FaceNames of the mesh read from `paths` (exchange.meshfile.mesh_parts, file by file): a file,
    named by its stem, or one mesh node of a glTF, named by the node and then the file's stem.
    With the mesh's (F, 3, 3) `corners`, an OBJ's faces are split further by their `o`/`g`
    objects (exchange.objasset.face_objects), named by the object and then the file's stem."""
    labels: list = []
    names: list = []
    for path in paths:
        own, parts = mesh_parts([path])
        stem = os.path.splitext(os.path.basename(os.fspath(path)))[0]
        labels.append(own + len(names))
        names += [(n, stem) if n != stem else (n,) for n in parts]
    part = np.concatenate(labels).astype(np.int64)
    if corners is None or len(corners) != len(part):
        return FaceNames(part, tuple(names))
    objects, object_names = face_objects(paths, corners)
    if (objects < 0).all():
        return FaceNames(part, tuple(names))
    pairs, split = unique_rows(np.stack([part, objects + 1], axis=1), return_inverse=True)  # -1: no object
    return FaceNames(split.astype(np.int64),
                     tuple((*object_names[o - 1], *names[p]) if o > 0 else names[p] for p, o in pairs.tolist()))


def named_density(density: Density, names: tuple[str, ...]) -> float | None:
    """The density a NAME=D entry gives a mesh answering to `names` (the first name any pattern
    matches decides), or None: no pattern matches."""
    only_named = Density(None, density.named)
    for name in names:
        d = only_named.for_name(name)
        if d is not None:
            return d
    return None


def wanted_densities(mesh: Mesh, density: Density, names: FaceNames | None, resolution: int,
                     padding: int) -> np.ndarray:
    """(F,) float64 the texels per scene unit each face asks for: its mesh's NAME=D, else the
    asset's D, else the density of the unweighted atlas at `resolution` (xatlas's estimate)."""
    ref = density.asset if density.asset is not None else fitted_density(
        float(face_areas(mesh).sum()), resolution, padding)
    if names is None or not density.named:
        return np.full(len(mesh.faces), ref)
    per_mesh = np.array([named_density(density, n) or ref for n in names.names], np.float64)
    return per_mesh[names.labels]


def face_weights(wanted: np.ndarray) -> np.ndarray | None:
    """(F,) float64 each face's atlas weight, its wanted density over the largest (only ratios
    matter: the atlas fills its resolution), at least MIN_WEIGHT; None when every face wants one
    density (the atlas is then the unweighted one, byte for byte)."""
    if len(wanted) == 0 or np.all(wanted == wanted[0]):
        return None
    weights = wanted / wanted.max()
    if weights.min() < MIN_WEIGHT:
        log.warning("--texel-density: densities below 1/%d of the largest are raised to 1/%d of it (xatlas would "
                    "lose their faces)", round(1 / MIN_WEIGHT), round(1 / MIN_WEIGHT))
    return np.maximum(weights, MIN_WEIGHT)


def face_texels(mesh: Mesh, atlas: Atlas, resolution: int) -> np.ndarray:
    """(F,) float64 texels per scene unit of each face at `resolution` (0 for faces without area):
    resolution * sqrt(UV area / surface area)."""
    area = face_areas(mesh)
    solid = area > 0
    texels = np.zeros(len(area))
    texels[solid] = resolution * np.sqrt(uv_double_areas(atlas.uv, atlas.faces)[solid] / 2 / area[solid])
    return texels


def estimated_resolution(mesh: Mesh, wanted: np.ndarray, weights: np.ndarray | None, resolution: int,
                         padding: int) -> int:
    """The smallest of `resolution`, its half, its quarter, ... (not below MIN_RESOLUTION) at which
    xatlas's estimate gives the faces of weight 1 their wanted density, the largest (faces of
    weight w get w times theirs: what they want, or more where MIN_WEIGHT raised them)."""
    w2 = 1.0 if weights is None else weights**2
    weighted = float((face_areas(mesh) * w2).sum())
    r = resolution
    while r // 2 >= MIN_RESOLUTION and fitted_density(weighted, r // 2, padding) >= float(wanted.max()):
        r //= 2
    return r


def reached(mesh: Mesh, atlas: Atlas, wanted: np.ndarray, resolution: int) -> float:
    """Achieved over wanted density of the densest faces (weight 1; all faces share one packing
    scale): the median over them; 1 or more where the atlas at `resolution` reaches it."""
    top = (wanted == wanted.max()) & (face_areas(mesh) > 0)
    if not top.any():
        return 1.0
    return float(np.median(face_texels(mesh, atlas, resolution)[top]) / wanted.max())


def fitted_unwrap(unwrap, mesh: Mesh, wanted: np.ndarray, weights: np.ndarray | None,
                  resolution: int, padding: int) -> tuple[Atlas, int]:
    """(atlas, its resolution): the unwrap (`unwrap(r) -> Atlas`, packed for r²) at the smallest of
    `resolution` halved that reaches the wanted densities. It starts from xatlas's estimate
    (estimated_resolution), tries one halving more where the atlas has twice what is wanted, and
    doubles (unwrapping again, so gutters are right at the size written) while it falls short;
    at `resolution` itself a shortfall is a warning."""
    r = estimated_resolution(mesh, wanted, weights, resolution, padding)
    atlas = unwrap(r)
    q = reached(mesh, atlas, wanted, r)
    if q >= 2 and r // 2 >= MIN_RESOLUTION:
        lower = unwrap(r // 2)
        if reached(mesh, lower, wanted, r // 2) >= 1:
            return lower, r // 2
    while q < 1 and r < resolution:
        r = min(2 * r, resolution)
        atlas = unwrap(r)
        q = reached(mesh, atlas, wanted, r)
    if q < 1:
        log.warning("--texel-density: %.4g texels per scene unit wanted, %.4g reached at -r %d", float(wanted.max()),
                    q * float(wanted.max()), resolution)
    return atlas, r


def density_report(mesh: Mesh, atlas: Atlas, names: FaceNames | None, resolution: int) -> dict:
    """{mesh name: achieved texels per scene unit}, the median over the mesh's faces with area of
    face_texels at `resolution`; meshes sharing a name are one. Empty without names."""
    if names is None:
        return {}
    texels = face_texels(mesh, atlas, resolution)
    solid = face_areas(mesh) > 0
    by_name: dict = {}
    for k, n in enumerate(names.names):
        by_name.setdefault(n[0], []).append(k)
    report = {}
    for name, parts in by_name.items():
        faces = np.isin(names.labels, parts) & solid
        if faces.any():
            report[name] = round(float(np.median(texels[faces])), 4)
    return report
