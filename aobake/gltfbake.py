"""A glTF/GLB input baked as an asset: loaded as its own document (exchange.gltfasset), its UV
set chosen by --uv-set and checked, so that NAME.glb can be the input plus AO (exchange.gltfwrite).

The set is usable when every baked primitive has it and its UVs do not overlap (unwrap.uv_problem;
UVs outside [0, 1] are wrapped as REPEAT reads them, and under --uv keep overlaps are baked by the
mean of their faces). When it is not and --uv auto unwraps, the atlas becomes a new TEXCOORD set
of the output and the user is told so as a warning: the AO then no longer shares the UVs of the
asset's textures, which is worth knowing.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from .config import BakeSettings
from .errors import InputError
from .exchange.gltfasset import Flat, Piece, flatten, is_gltf, read_asset
from .exchange.gltfcorners import world_frames
from .exchange.gltfwrite import check_images, next_free_set
from .mesh import warn_if_inverted
from .texsets import TexSet, select
from .unwrap import uv_problem

log = logging.getLogger("aobake")

NAMED = 6  # primitives named in a message


def asset_input(inputs, settings: BakeSettings) -> str | None:
    """The input that is baked as an asset (one .gltf or .glb, a texture bake), or None."""
    if len(inputs) != 1 or settings.per_vertex or not is_gltf(inputs[0]):
        if settings.uv_set:
            log.warning("--uv-set %d applies to a single glTF/GLB input baked into maps; this bake uses the "
                        "files' own UVs (TEXCOORD_0 of a glTF) or unwraps", settings.uv_set)
        return None
    return os.fspath(inputs[0])


def named(doc: dict, pieces: list[Piece]) -> str:
    labels = [p.label(doc) for p in pieces[:NAMED]]
    return ", ".join(labels) + (f" and {len(pieces) - NAMED} more" if len(pieces) > NAMED else "")


def set_problem(flat: Flat, uv_set: int, resolution: int, keep: bool = False, strict: bool = False) -> str | None:
    """Why TEXCOORD_uv_set of the asset cannot be baked into (with the numbers), or None."""
    asset = flat.asset
    lacking = asset.lacking(uv_set)
    if lacking:
        sets = sorted({k for p in asset.pieces for k in p.uvs})
        have = ", ".join(f"TEXCOORD_{k}" for k in sets) or "no TEXCOORD set"
        return (f"missing on {len(lacking)} of {len(asset.pieces)} primitives ({named(asset.doc, lacking)}; "
                f"the file has {have})")
    # under keep, faces without UV area are counted by a warning and left unbaked, as for any
    # mesh (unwrap.make_atlas's rule); only a set with no area at all is refused
    return uv_problem(flat.mesh, resolution, flat_ok=keep, reuse_ok=keep and not strict, wrap_ok=not strict)


def load_asset(path: str, settings: BakeSettings) -> tuple[Flat, list[TexSet] | None]:
    """The asset at `path` flattened on TEXCOORD_(settings.uv_set), and its texture sets
    (texture_sets), its set checked: InputError under --uv keep when it is unusable, a warning
    under --uv auto (the new set it becomes). The sets are the bake's: computed once (FlightHelmet:
    0.33 s)."""
    flat = flatten(read_asset(path), settings.uv_set)
    check_images(flat.asset)  # before the bake: the GLB embeds them
    warn_if_inverted(flat.mesh)
    sets = texture_sets(flat, settings)
    return checked_set(flat, path, settings, sets), sets


def checked_set(flat: Flat, path: str, settings: BakeSettings, sets: list[TexSet] | None = None) -> Flat:
    """`flat` once TEXCOORD_(settings.uv_set) is checked (load_asset's rule, and bake-anim's on its
    rest pose): InputError naming `path` under --uv keep when the set is unusable, a warning
    under --uv auto (the new set it becomes). `sets`: the asset's texture sets, which check their
    own UVs (texsets.select), or None for one set."""
    if settings.uv == "xatlas" or sets is not None:
        return flat
    problem = set_problem(flat, settings.uv_set, settings.resolution, settings.uv == "keep", settings.strict_uv)
    if problem is None:
        return flat
    if settings.uv == "keep":
        raise InputError(f"{path}: --uv keep: TEXCOORD_{settings.uv_set} {problem}")
    log.warning("%s: TEXCOORD_%d is unusable for the bake: %s. Unwrapping a new atlas, written to %s.glb as "
                "TEXCOORD_%d, which occlusionTexture.texCoord names; the asset's own sets are kept as they were",
                path, settings.uv_set, problem, settings.name or os.path.splitext(os.path.basename(path))[0],
                next_free_set(flat.asset))
    warn_instances(flat)
    return flat


def texture_sets(flat: Flat, settings: BakeSettings) -> list[TexSet] | None:
    """The texture sets of an asset bake (texsets.select over its materials: a TexSet's label is
    the glTF material index, -1 for faces without one), or None for one set."""
    doc = flat.asset.doc
    piece_material = np.array([-1 if p.material is None else p.material for p in flat.asset.pieces], dtype=np.int64)
    names = [m.get("name") for m in doc.get("materials", [])]
    return select(flat.mesh, piece_material[flat.face_piece], names, settings,
                  f"{flat.asset.path} (TEXCOORD_{settings.uv_set})")


def rest_flat(path: str, mesh, source: np.ndarray, uv_set: int = 0) -> Flat | None:
    """The asset at `path` mapped onto a bake-anim rest layout (anim.keyframes.RestLayout: `mesh`
    and `source`, the rest pose's vertex of each mesh vertex; mesh.uv TEXCOORD_uv_set, None where a
    primitive lacks it), or None when the animation reader saw other primitives than the asset
    reader (the GLB then falls back to the flattened mesh).

    Both readers walk the default scene depth first, parents first, and lay the triangle
    primitives end to end in that order, so a rest-pose vertex is piece-by-piece the same."""
    asset = read_asset(path)
    counts = np.array([len(p.positions) for p in asset.pieces])
    starts = np.concatenate([[0], np.cumsum(counts)])
    if starts[-1] <= int(source.max()):
        return None
    vertex_piece = np.searchsorted(starts, source, side="right") - 1
    vertex_local = source - starts[vertex_piece]
    face_vertex_piece = vertex_piece[mesh.faces]
    if not (face_vertex_piece == face_vertex_piece[:, :1]).all():
        return None
    face_piece = face_vertex_piece[:, 0]
    face_tri = np.full(len(mesh.faces), -1, dtype=np.int64)
    local = vertex_local[mesh.faces]
    for p, piece in enumerate(asset.pieces):  # each face's triangle: the one on the same file vertices
        mine = np.flatnonzero(face_piece == p)
        if not len(mine):
            continue
        key = {tuple(sorted(t)): i for i, t in enumerate(piece.triangles.tolist())}
        face_tri[mine] = [key.get(tuple(sorted(t)), -1) for t in local[mine].tolist()]
    if (face_tri < 0).any():
        return None
    return Flat(asset, mesh, face_piece, face_tri, vertex_piece, vertex_local, uv_set if mesh.uv is not None else None)


def asset_tangents(flat: Flat, atlas, tangents: np.ndarray) -> np.ndarray:
    """(F, 3, 4) the corner tangents tangent-space B is expressed in for an asset: the asset's own
    TANGENT where it has one, the one NAME.glb adds elsewhere (exchange.gltfcorners.world_frames);
    `tangents` (the atlas's MikkTSpace) where the GLB has none."""
    return world_frames(flat, atlas.uv, atlas.faces, atlas.source != "mesh", tangents)


def asset_parts(flat: Flat) -> tuple:
    """mesh_parts' (labels (F,) int64, names) of an asset's mesh: one part per node instancing a
    mesh (named by the node, else 'node N'), as --self-occlusion same-mesh groups a glTF."""
    nodes = np.array([p.node for p in flat.asset.pieces])[flat.face_piece]
    used, labels = np.unique(nodes, return_inverse=True)
    doc_nodes = flat.asset.doc.get("nodes", [])
    names = tuple(str(doc_nodes[n].get("name") or f"node {n}") for n in used)
    return labels.reshape(-1).astype(np.int64), names


def warn_instances(flat: Flat) -> None:
    """A primitive several nodes instance holds one set of UVs: the new atlas charts each instance,
    but the output can carry the first one's only."""
    asset = flat.asset
    seen: dict = {}
    for piece in asset.pieces:
        seen.setdefault((piece.mesh, piece.primitive), []).append(piece)
    repeated = [v for v in seen.values() if len(v) > 1]
    if repeated:
        log.warning("%s: %d primitives are instanced by more than one node (%s); each primitive has one UV set, "
                    "so the output maps each one's AO as its first instance has it", asset.path, len(repeated),
                    named(asset.doc, [v[1] for v in repeated]))
