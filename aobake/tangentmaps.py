"""Tangent-space bent normals: B in the MikkTSpace frame an engine rebuilds from NAME.glb.

The frame of a texel is the one a glTF client (and Blender's baker) builds per pixel from the
mesh's MikkTSpace TANGENT and its NORMAL: T and N interpolated with barycentrics, bitangent
sign · (N × T), and the exact inverse of [T B N] taking object space to tangent space
(`aobake.tangents`). The tangents are computed on exactly the float32 data NAME.glb carries
(positions, normals, and the UVs after the glTF v flip and back), so a client that recomputes
MikkTSpace from the file gets the TANGENT it reads, and the same frames.

Maps here are in the OpenGL convention (+Y along the bitangent, glTF's and Blender's);
`to_convention` flips green for DirectX-convention engines.
"""

from __future__ import annotations

import numpy as np

from .atlas import Atlas
from .exchange.glb import from_gltf_uv, to_gltf_uv
from .exchange.images import fill_holes
from .maps import Maps, unit
from .mesh import Mesh
from .surface import Texels
from .tangents import CONVENTIONS, TangentFrames, mean_frames, mikktspace, object_to_tangent, texel_frames

NEUTRAL = np.array([0.0, 0.0, 1.0], dtype=np.float32)  # "no bend": texels no chart reaches
BLOCK = 1 << 20  # points per block of frame evaluation (bounds the temporaries at 4096²)


def atlas_tangents(mesh: Mesh, atlas: Atlas) -> np.ndarray:
    """MikkTSpace tangents per atlas face corner, (F, 3, 4) float32 (xyz unit, w = ±1).

    Computed on what NAME.glb stores: float32 positions and normals of the atlas vertices and
    their UVs as a glTF reader turns them back into OBJ's v-up convention (1 - (1 - v) in
    float32). w is therefore the handedness glTF wants (bitangent = w · N × T points along +v
    of the image, "up"), as Blender's glTF exporter writes it.

    A corner whose MikkTSpace group summed to a zero tangent (every face of it degenerate in
    UV space) gets a unit tangent orthogonal to its normal instead, w = +1: glTF requires unit
    tangents, and the texel frames use what the file holds.
    """
    positions = mesh.vertices[atlas.vmapping].astype(np.float32)
    normals = mesh.normals[atlas.vmapping].astype(np.float32)
    tangents = mikktspace(positions, normals, glb_uv(atlas.uv), atlas.faces)
    zero = ~(np.abs(tangents[..., :3]).max(axis=-1) > 0)
    if zero.any():
        n = normals[atlas.faces][zero].astype(np.float64)
        axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]  # the axis least along n
        t = np.cross(n, axis)
        tangents[zero] = np.column_stack([unit(t), np.ones(len(t))]).astype(np.float32)
    return tangents


def glb_uv(uv: np.ndarray) -> np.ndarray:
    """(V, 2) float32: the UVs a glTF reader gets back from NAME.glb, in OBJ convention."""
    return from_gltf_uv(to_gltf_uv(uv))


def texel_tangent_frames(texels: Texels, corner_tangents: np.ndarray, corner_normals: np.ndarray,
                         coverage: np.ndarray) -> TangentFrames:
    """The MikkTSpace frame of every covered output texel, in the order of np.flatnonzero(coverage).

    corner_tangents (F, 3, 4) and corner_normals (F, 3, 3) per atlas face corner; a texel with
    several points (supersampling) gets their mean frame (`tangents.mean_frames`). Points are
    evaluated in blocks so a 4096² bake does not hold (n, 3, 4) float64 temporaries at once.
    """
    covered = np.flatnonzero(coverage.reshape(-1))
    slot = np.searchsorted(covered, texels.texel)  # every point's texel is covered
    n = len(covered)
    sums = np.zeros((7, n))  # tangent xyz, normal xyz, sign
    for start in range(0, len(texels), BLOCK):
        part = slice(start, start + BLOCK)
        frames = texel_frames(corner_tangents, corner_normals, texels.face[part], texels.bary[part])
        columns = (*frames.tangent.T, *frames.normal.T, frames.sign)
        for k, values in enumerate(columns):
            sums[k] += np.bincount(slot[part], weights=values, minlength=n)
    count = np.maximum(np.bincount(slot, minlength=n), 1)
    pooled = TangentFrames(sums[0:3].T / count[:, None], np.zeros((n, 3)), sums[3:6].T / count[:, None], sums[6])
    return mean_frames(pooled, np.arange(n), n)  # one pooled frame per texel: B = sign · N̄ × T̄


def bent_tangent(maps: Maps, texels: Texels, corner_tangents: np.ndarray, corner_normals: np.ndarray,
                 padding: int) -> np.ndarray:
    """The tangent-space bent normal, (R, R, 3) float32 unit, OpenGL convention.

    Covered texels: object_to_tangent(B, frame). Gutter texels have no frame of their own: they
    are filled from the charts like B (push-pull, renormalised) within `padding` texels, and hold
    the neutral (0, 0, 1) beyond (0.5, 0.5, 1 in a PNG: "no bend", where B's gutter holds 0).
    """
    R = maps.resolution
    coverage = maps.coverage
    out = np.tile(NEUTRAL, (R * R, 1))
    if coverage.any():
        frames = texel_tangent_frames(texels, corner_tangents, corner_normals, coverage)
        flat = coverage.reshape(-1)
        out[flat] = object_to_tangent(maps.B.reshape(-1, 3)[flat], frames).astype(np.float32)
    out = out.reshape(R, R, 3)
    if padding <= 0 or coverage.all() or not coverage.any():
        return out
    from scipy.ndimage import distance_transform_cdt

    filled = unit(fill_holes(out, coverage))
    near = distance_transform_cdt(~coverage, metric="chessboard") <= padding
    gutter = near & ~coverage
    out[gutter] = filled[gutter]
    return out


def to_convention(bt: np.ndarray, convention: str) -> np.ndarray:
    """An OpenGL-convention tangent-space map (..., 3) in `convention`: 'directx' flips green."""
    if convention not in CONVENTIONS:
        raise ValueError(f"normal map convention {convention!r}: expected one of {', '.join(CONVENTIONS)}")
    if convention == "opengl":
        return bt
    return bt * np.array([1.0, -1.0, 1.0], dtype=np.float32)

