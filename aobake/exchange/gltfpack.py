"""`--pack-into orm` of a glTF asset: F in the R channel of each material's metallicRoughness
texture (glTF's ORM layout: occlusion R, roughness G, metallic B), per material.

For each input image a baked material's `metallicRoughnessTexture` samples, a new image: its
pixels as stored (G, B and any alpha byte for byte, at the input's size and bit depth) with R =
F, F sampled bilinearly at each texel's centre through the baked UV set. Materials without a
metallicRoughness texture share one new image, R = F and G = B = 1, so that roughness and
metallic stay their factors (glTF multiplies the factor by the texture's channel). Each image is
written beside NAME.glb (NAME_ORM_<image>.png, NAME_ORM.png) and embedded in it; the material's
`occlusionTexture` and `metallicRoughnessTexture` name it. The input's images are only read.

Packing needs the metallicRoughness texture on the UV set baked into, without a
KHR_texture_transform: otherwise F's texels are not its texels, and the bake is refused before
it starts (`pack_problem`).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from urllib.parse import unquote

import numpy as np

from ..errors import InputError
from .gltfasset import Flat, GltfAsset
from .images import PNG_COLOUR_TYPES, decode_image, png_bytes


@dataclass(frozen=True)
class PackedImage:
    """One new ORM image of NAME.glb.

    name : file name beside the GLB (and the image's name inside it)
    png : the PNG file's bytes
    materials : material indices that point at it; None: every material without a
        metallicRoughnessTexture (the R = F, G = B = 1 image)
    sampler : the input texture's sampler index to keep, or None (aobake's linear clamp)
    image : the input image it was made from, or None
    """

    name: str
    png: bytes
    materials: tuple | None
    sampler: int | None
    image: int | None


def baked_set(flat: Flat, new_set: bool) -> int:
    """The TEXCOORD set the bake's F lies on in NAME.glb (exchange.gltfwrite.write_asset_glb's)."""
    from .gltfwrite import next_free_set

    return next_free_set(flat.asset) if new_set else int(flat.uv_set or 0)


def _material_label(doc: dict, index: int) -> str:
    name = doc.get("materials", [])[index].get("name")
    return f"material {index}{f' ({name})' if name else ''}"


def mr_textures(asset: GltfAsset) -> dict[int, dict]:
    """{material index: its metallicRoughnessTexture info} of the materials baked pieces use."""
    doc = asset.doc
    used = sorted({p.material for p in asset.pieces if p.material is not None})
    out = {}
    for m in used:
        info = doc["materials"][m].get("pbrMetallicRoughness", {}).get("metallicRoughnessTexture")
        if info is not None:
            out[m] = info
    return out


def pack_problem(asset: GltfAsset, tex_coord: int) -> str | None:
    """Why F cannot go into R of some material's metallicRoughness texture, or None. Decodes
    each image (a format OpenImageIO cannot read is named now, not after the bake)."""
    doc = asset.doc
    for m, info in mr_textures(asset).items():
        label = _material_label(doc, m)
        if info.get("texCoord", 0) != tex_coord:
            return (f"{label}: its metallicRoughnessTexture uses TEXCOORD_{info.get('texCoord', 0)} and the bake "
                    f"TEXCOORD_{tex_coord}, so F's texels are not that texture's (bake with --uv-set "
                    f"{info.get('texCoord', 0)}, or give --pack-into a texture of your own)")
        if "KHR_texture_transform" in info.get("extensions", {}):
            return f"{label}: its metallicRoughnessTexture has a KHR_texture_transform: F's texels are not its texels"
        texture = doc.get("textures", [])[info["index"]]
        if texture.get("source") is None:
            return f"{label}: its metallicRoughnessTexture has no image aobake can decode (only an extension's source)"
        try:
            stored_pixels(asset, texture["source"])
        except InputError as exc:
            return str(exc).split(": ", 1)[-1]
    return None


def image_bytes(asset: GltfAsset, index: int) -> bytes:
    """The encoded bytes of image `index` of the asset (a URI beside it, a data URI, or a bufferView)."""
    image = asset.doc["images"][index]
    if image.get("bufferView") is not None:
        view = asset.doc["bufferViews"][image["bufferView"]]
        start = view.get("byteOffset", 0)
        return bytes(asset.buffers[view["buffer"]][start:start + view["byteLength"]])
    from .gltfwrite import _image_bytes

    return _image_bytes(asset, image.get("uri", ""))[0]


def stored_pixels(asset: GltfAsset, index: int) -> np.ndarray:
    """(h, w, c) image `index` as stored: uint8 or uint16, alpha unassociated, no colour change."""
    data = image_bytes(asset, index)
    label = f"image {index} ({unquote(asset.doc['images'][index].get('uri', '')) or 'embedded'})"
    with tempfile.TemporaryDirectory(prefix="aobake-orm-") as folder:
        path = os.path.join(folder, "image")
        with open(path, "wb") as f:
            f.write(data)
        return decode_image(path, f"{asset.path}: {label}", None, unassociated_alpha=True)[0]


def sample_F(F: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height, width) F (R, R; row 0 the top, as glTF's v) sampled bilinearly at the centres of
    a width x height image's texels over the same [0, 1]^2 (edges clamped): F itself at R x R."""
    r_h, r_w = F.shape
    x = np.clip((np.arange(width) + 0.5) * r_w / width - 0.5, 0, r_w - 1)
    y = np.clip((np.arange(height) + 0.5) * r_h / height - 0.5, 0, r_h - 1)
    x0, y0 = np.minimum(np.floor(x).astype(int), r_w - 2), np.minimum(np.floor(y).astype(int), r_h - 2)
    fx, fy = (x - x0)[None, :], (y - y0)[:, None]
    F = np.asarray(F, dtype=np.float64)
    top = F[y0][:, x0] * (1 - fx) + F[y0][:, x0 + 1] * fx
    bottom = F[y0 + 1][:, x0] * (1 - fx) + F[y0 + 1][:, x0 + 1] * fx
    return np.clip(top * (1 - fy) + bottom * fy, 0.0, 1.0)


def orm_pixels(stored: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(h, w, 3 or 4) the stored pixels with R = F: gray becomes G = B = gray, an alpha is kept."""
    h, w, c = stored.shape
    top = np.iinfo(stored.dtype).max
    out = np.empty((h, w, 4 if c in (2, 4) else 3), dtype=stored.dtype)
    if c in (1, 2):
        out[..., 1] = out[..., 2] = stored[..., 0]
    else:
        out[..., 1:3] = stored[..., 1:3]
    if out.shape[2] == 4:
        out[..., 3] = stored[..., -1]
    out[..., 0] = np.round(sample_F(F, w, h) * top).astype(stored.dtype)
    return out


def encode_png(pixels: np.ndarray) -> bytes:
    """PNG bytes of (h, w, c) uint8 or uint16 pixels (exchange.images.png_bytes: IHDR, IDAT, IEND)."""
    h, w, c = pixels.shape
    depth = 8 * pixels.dtype.itemsize
    rows = np.ascontiguousarray(pixels.astype(">u2" if depth == 16 else np.uint8)).reshape(h, -1).view(np.uint8)
    return png_bytes(rows, w, h, depth, PNG_COLOUR_TYPES[c], c * depth // 8)


def packed_images(asset: GltfAsset, F: np.ndarray, name: str) -> list[PackedImage]:
    """The new ORM images of an asset whose F (R, R) is `F` (pack_problem has said yes)."""
    doc = asset.doc
    groups: dict = {}
    for m, info in mr_textures(asset).items():
        texture = doc["textures"][info["index"]]
        groups.setdefault((texture["source"], texture.get("sampler")), []).append(m)
    out = []
    bare = any(p.material is None for p in asset.pieces) or any(
        "metallicRoughnessTexture" not in m.get("pbrMetallicRoughness", {}) for m in doc.get("materials", []))
    if bare:
        white = np.full(F.shape + (3,), 65535, np.uint16)
        out.append(PackedImage(f"{name}_ORM.png", encode_png(orm_pixels(white, F)), None, None, None))
    seen: dict = {}
    for (image, sampler), materials in groups.items():
        pixels = orm_pixels(stored_pixels(asset, image), F)
        seen[image] = seen.get(image, -1) + 1  # one image under two samplers: two files
        file = f"{name}_ORM_{image}{f'_{seen[image]}' if seen[image] else ''}.png"
        out.append(PackedImage(file, encode_png(pixels), tuple(materials), sampler, image))
    return out
