"""Tangent-space bent normals: B in the MikkTSpace frame an engine rebuilds from NAME.glb.

The frame of a texel is the one a glTF client (and Blender's baker) builds per pixel from the
mesh's MikkTSpace TANGENT and its NORMAL: T and N interpolated with barycentrics, bitangent
sign · (N × T), and the exact inverse of [T B N] taking object space to tangent space
(`object_to_tangent`). The tangents are computed on exactly the float32 data NAME.glb carries
(positions, normals, and the UVs after the glTF v flip and back), so a client that recomputes
MikkTSpace from the file gets the TANGENT it reads, and the same frames.

Maps here are in the OpenGL convention (+Y along the bitangent, glTF's and Blender's);
`to_convention` flips green for DirectX-convention engines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..atlas import Atlas
from ..exchange.glb import from_gltf_uv, to_gltf_uv
from ..exchange.images import fill_holes
from ..maps import Maps, unit
from ..mesh import Mesh
from ..surface import Texels
from .mikktspace import mikktspace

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


# --- per-texel frames: the MikkTSpace per-pixel-bitangent convention -------------------------------

CONVENTIONS = ("opengl", "directx")  # tangent-space normal maps: Y+ (glTF, Blender) or G flipped


@dataclass(frozen=True)
class TangentFrames:
    """Tangent frames at surface points: the columns of the matrix M = [T B N] that takes a
    tangent-space vector t to object space as normalize(M t).

    tangent, bitangent, normal : (n, 3) float64
        Not unit in general (see `texel_frames`); bitangent = sign · cross(normal, tangent).
    sign : (n,) float64
        Handedness ±1.
    """

    tangent: np.ndarray
    bitangent: np.ndarray
    normal: np.ndarray
    sign: np.ndarray

    def __len__(self) -> int:
        return len(self.tangent)

    def take(self, index) -> TangentFrames:
        """The frames at `index` (an int or bool array over the n points)."""
        return TangentFrames(self.tangent[index], self.bitangent[index], self.normal[index], self.sign[index])


def texel_frames(corner_tangents, corner_normals, face, bary, *, orthonormalize: bool = False) -> TangentFrames:
    """Tangent frames at points given by (face, barycentrics).

    corner_tangents : (F, 3, 4), from `mikktspace` (or the TANGENT of each face's vertices)
    corner_normals : (F, 3, 3) shading normals at the corners, the ones given to `mikktspace`
        (for an aobake Atlas: mesh.normals[atlas.vmapping][atlas.faces])
    face : (n,) int, bary : (n, 3) barycentrics of the points in their faces

    orthonormalize=False (default), the MikkTSpace convention: T = Σ b_i T_i and N = Σ b_i N_i
    are NOT renormalised, B = sign · cross(N, T) per point (sign: that of Σ b_i w_i, +1 at 0),
    and `object_to_tangent` applies the exact inverse of [T B N]. This is what mikktspace.h asks
    of a baker, what Blender's bake (RE_bake_normal_world_to_tangent) does and what Cycles' normal
    map node undoes, so a map baked here renders unchanged there; glTF renderers that normalise
    T, B and N per pixel (the Khronos sample viewer) differ from it only to the order of the
    variation of the vertex frames across a triangle.

    orthonormalize=True: Gram–Schmidt against the normal, N' = N/|N|,
    T' = normalize(T - (T·N')N'), B' = sign · cross(N', T'): an orthonormal frame whose inverse
    is its transpose. Interpolated T is not orthogonal to interpolated N where vertex normals
    vary across a face; this option removes that skew rather than reproducing it, so its maps
    are off from a MikkTSpace renderer by about the skew angle.

    Either way tangent_to_object(object_to_tangent(b)) == b for unit b. Frames whose matrix is
    singular (a zero tangent, a tangent along the normal) fall back to an orthonormal frame
    about the normal (Duff et al. 2017), so every point gets some frame.
    """
    face = np.asarray(face, dtype=np.int64)
    bary = np.asarray(bary, dtype=np.float64)
    ct = np.asarray(corner_tangents, dtype=np.float64)[face]  # (n, 3, 4)
    cn = np.asarray(corner_normals, dtype=np.float64)[face]  # (n, 3, 3)
    t = np.einsum("nk,nkd->nd", bary, ct[..., :3])
    n = np.einsum("nk,nkd->nd", bary, cn)
    sign = np.where(np.einsum("nk,nk->n", bary, ct[..., 3]) < 0, -1.0, 1.0)
    if orthonormalize:
        n = unit(n)
        t = unit(t - np.einsum("nd,nd->n", t, n)[:, None] * n)
    return _frames(t, n, sign)


def mean_frames(frames: TangentFrames, index, size: int) -> TangentFrames:
    """Frames averaged over groups of points, e.g. the sub-texel points of each output texel.

    index : (n,) int, the group of each point (aobake: Texels.texel); size : number of groups.
    Returns `size` frames: T and N averaged (they are linear in barycentrics, so for points of one
    face this is the frame at their mean barycentric), B = sign · cross(N̄, T̄), the sign of the
    mean handedness. A group without points gets the singular-frame fallback about +z; use only
    covered groups.
    """
    index = np.asarray(index, dtype=np.int64)
    count = np.maximum(np.bincount(index, minlength=size), 1)[:, None]

    def mean(v):
        return np.stack([np.bincount(index, weights=v[:, k], minlength=size) for k in range(3)], 1) / count

    n = mean(frames.normal)
    empty = np.bincount(index, minlength=size) == 0
    n[empty] = [0.0, 0.0, 1.0]
    sign = np.where(np.bincount(index, weights=frames.sign, minlength=size) < 0, -1.0, 1.0)
    return _frames(mean(frames.tangent), n, sign)


def _frames(t, n, sign) -> TangentFrames:
    """Frames from tangents and normals (n, 3) and signs (n,); singular ones replaced."""
    b = sign[:, None] * np.cross(n, t)
    singular = ~(np.abs(_det(t, b, n)) > 1e-12 * _norm(t) * _norm(b) * _norm(n)) | ~(_norm(t) > 0)
    if singular.any():
        nu = unit(n[singular])
        t0, b0 = _onb(nu)
        t[singular], b[singular], n[singular] = t0, sign[singular, None] * b0, nu
    return TangentFrames(t, b, n, sign)


def object_to_tangent(vectors, frames: TangentFrames, convention: str = "opengl") -> np.ndarray:
    """Object-space unit vectors (n, 3), e.g. bent normals B, to tangent space (n, 3) unit.

    normalize(M⁻¹ v) with M = [T B N]: mikktspace.h's "exact inverse of the pixel shader",
    computed by its rows cross(B, N), cross(N, T), cross(T, B) and the sign of det M.
    convention 'opengl': +Y along the bitangent (glTF, Blender); 'directx': Y flipped (green
    channel inverted), as DirectX-convention engines read normal maps.
    """
    flip = _convention_flip(convention)
    v = np.asarray(vectors, dtype=np.float64)
    t, b, n = frames.tangent, frames.bitangent, frames.normal
    row0, row1, row2 = np.cross(b, n), np.cross(n, t), np.cross(t, b)
    det_sign = np.where(np.einsum("nd,nd->n", t, row0) < 0, -1.0, 1.0)
    out = det_sign[:, None] * np.stack([np.einsum("nd,nd->n", v, r) for r in (row0, row1, row2)], axis=1)
    out = unit(out)
    out[:, 1] *= flip
    return out


def tangent_to_object(vectors, frames: TangentFrames, convention: str = "opengl") -> np.ndarray:
    """Tangent-space unit vectors (n, 3) to object space (n, 3) unit: normalize(x T + y B + z N),
    what a MikkTSpace renderer does with a sampled normal map (y flipped first for 'directx')."""
    flip = _convention_flip(convention)
    v = np.array(vectors, dtype=np.float64)
    v[:, 1] *= flip
    out = v[:, 0:1] * frames.tangent + v[:, 1:2] * frames.bitangent + v[:, 2:3] * frames.normal
    return unit(out)


def _convention_flip(convention: str) -> float:
    if convention not in CONVENTIONS:
        raise ValueError(f"normal map convention {convention!r}: expected one of {', '.join(CONVENTIONS)}")
    return 1.0 if convention == "opengl" else -1.0


def _det(t, b, n) -> np.ndarray:
    return np.einsum("nd,nd->n", t, np.cross(b, n))


def _norm(v) -> np.ndarray:
    return np.linalg.norm(v, axis=-1)



def _onb(n):
    """Orthonormal tangent and bitangent about unit normals n (n, 3) (Duff et al. 2017)."""
    s = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (s + n[:, 2])
    bb = n[:, 0] * n[:, 1] * a
    t = np.stack([1 + s * n[:, 0] ** 2 * a, s * bb, -s * n[:, 0]], axis=1)
    b = np.stack([bb, s + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, b
