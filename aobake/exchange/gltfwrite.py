"""NAME.glb of a glTF input: the input document itself, edited with pygltflib, plus the AO.

Everything the file holds stays as it is: nodes, names, hierarchy, transforms, meshes and
primitives, materials (textures, factors, extensions), skins, animations, morph targets,
cameras, extras. Added: the baked F as an image and texture, `occlusionTexture {index,
texCoord}` on every material (texCoord names the UV set that was baked), and, on primitives
that need it, a new TEXCOORD set (aobake's atlas; TEXCOORD_0 and the other sets are kept) and
a TANGENT (only where the primitive has none). The buffers become the GLB's one binary chunk;
images the input referenced by URI are embedded byte for byte. The input is only read.
"""

from __future__ import annotations

import base64
import json
import logging
import os
from urllib.parse import unquote

import numpy as np

from ..errors import InputError
from ..paths import check_regular
from .atomic import write_bytes
from .gltfasset import Flat, GltfAsset
from .gltfcorners import CornerData, corner_data, split_corners
from .gltfspec import COMPONENTS, FLOAT, decode_accessor

log = logging.getLogger("aobake")

ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
UNSIGNED_SHORT, UNSIGNED_INT = 5123, 5125
LINEAR, LINEAR_MIPMAP_LINEAR, CLAMP_TO_EDGE, REPEAT = 9729, 9987, 33071, 10497
TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}
MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".webp": "image/webp",
        ".ktx2": "image/ktx2", ".avif": "image/avif"}


class _Blob:
    """The GLB's one buffer: the input's buffers end to end, then what is appended."""

    def __init__(self, gltf, buffers):
        import pygltflib

        self.gltf, self.data = gltf, bytearray()
        starts = []
        for data in buffers:
            starts.append(len(self.data))
            self.data.extend(data)
            self._align()
        for view in gltf.bufferViews:
            view.byteOffset = (view.byteOffset or 0) + starts[view.buffer]
            view.buffer = 0
        self._pygltflib = pygltflib

    def _align(self):
        self.data.extend(b"\0" * (-len(self.data) % 4))

    def view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        self._align()
        self.gltf.bufferViews.append(self._pygltflib.BufferView(buffer=0, byteOffset=len(self.data),
                                                                byteLength=len(data), target=target,
                                                                byteStride=stride))
        self.data.extend(data)
        return len(self.gltf.bufferViews) - 1

    def accessor(self, values: np.ndarray, component: int, target: int, normalized: bool = False,
                 bounds: bool = False) -> int:
        """An accessor of (n, k) values already in `component`'s dtype; vertex attributes padded
        to 4-byte elements (glTF 2.0, 3.6.2.4)."""
        values = np.ascontiguousarray(values.reshape(len(values), -1))
        n, width = values.shape
        size = values.itemsize * width
        stride = None
        data = values.tobytes()
        if target == ARRAY_BUFFER and size % 4:
            stride = size + (-size % 4)
            rows = np.zeros((n, stride), np.uint8)
            rows[:, :size] = values.view(np.uint8).reshape(n, size)
            data = rows.tobytes()
        acc = self._pygltflib.Accessor(bufferView=self.view(data, target, stride), componentType=component, count=n,
                                       type=TYPES[width], normalized=normalized or None)
        if bounds and n:
            lo, hi = values.min(axis=0), values.max(axis=0)
            acc.min, acc.max = [v.item() for v in lo], [v.item() for v in hi]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def stored_values(doc: dict, buffers, index: int, path: str) -> tuple[np.ndarray, int, bool]:
    """(values (n, k) in the accessor's own component dtype, componentType, normalized) of
    accessor `index`, sparse substitutions applied."""
    acc = doc["accessors"][index]
    component, normalized = acc["componentType"], bool(acc.get("normalized"))
    dtype = np.dtype(COMPONENTS[component])
    values = decode_accessor(doc, buffers, index, path, keep_integers=True)
    if normalized and dtype.kind in "iu":  # back to the stored integers: c = round(value * max)
        values = np.round(values * np.iinfo(dtype).max)
    return values.astype(dtype), component, normalized


def write_asset_glb(path: str, flat: Flat, atlas_uv: np.ndarray, atlas_faces: np.ndarray,
                    new_set: bool, occlusion_png: bytes | dict, tangents: bool, name: str = "aobake",
                    packed: tuple = ()) -> dict:
    """Write the round-tripped GLB. Returns {'texCoord': the baked set, 'new_set': bool,
    'tangents_added': primitives given a TANGENT, 'split': primitives whose vertices were split}.

    atlas_uv (W, 2) OBJ convention and atlas_faces (F, 3): the bake's atlas over flat.mesh;
    new_set: it is aobake's (written as a new TEXCOORD set), else it is TEXCOORD_flat.uv_set.
    tangents: add a MikkTSpace TANGENT where a primitive with NORMAL has none.
    occlusion_png: F as one PNG for every material, or texture sets' {material index (None for
    primitives without one) -> (set name, PNG)}: each material points at its own map.
    packed: --pack-into orm's images (exchange.gltfpack.PackedImage), wired by _wire_packed.
    """
    import pygltflib

    asset = flat.asset
    gltf = pygltflib.GLTF2.from_json(json.dumps(asset.doc))
    blob = _Blob(gltf, asset.buffers)
    changes = corner_data(flat, atlas_uv, atlas_faces, new_set, tangents)
    tex_coord = next_free_set(asset) if new_set else int(flat.uv_set or 0)
    for change in changes:
        if change.changes:
            _rewrite_primitive(gltf, asset, blob, change, tex_coord)
    _required_bounds(gltf, asset)
    _embed_images(gltf, asset, blob)
    # UVs outside [0, 1] were baked where a REPEAT sampler reads them (aobake.raster): sample so
    wraps = REPEAT if len(atlas_uv) and (atlas_uv.min() < 0 or atlas_uv.max() > 1) else CLAMP_TO_EDGE
    if isinstance(occlusion_png, dict):  # texture sets: {material index (None: none) -> (set name, PNG)}
        textures = {m: _add_texture(gltf, blob, png, f"{name}_{label}_F", wraps)
                    for m, (label, png) in occlusion_png.items()}
        _wire_materials(gltf, asset, textures, tex_coord)
    else:
        _wire_materials(gltf, asset, _add_texture(gltf, blob, occlusion_png, f"{name}_F", wraps), tex_coord)
    _wire_packed(gltf, blob, packed, tex_coord)
    gltf.asset.generator = "aobake"
    blob._align()
    gltf.buffers = [pygltflib.Buffer(byteLength=len(blob.data))]
    gltf.set_binary_blob(bytes(blob.data))
    write_bytes(path, b"".join(gltf.save_to_bytes()))
    return {"texCoord": tex_coord, "new_set": new_set,
            "tangents_added": sum(c.tangent is not None for c in changes),
            "split": sum(c.changes for c in changes)}


def next_free_set(asset: GltfAsset) -> int:
    """The first TEXCOORD index no baked primitive uses: one set number for every material."""
    return max((max(p.uvs) + 1 for p in asset.pieces if p.uvs), default=0)


def _rewrite_primitive(gltf, asset: GltfAsset, blob: _Blob, change: CornerData, tex_coord: int) -> None:
    """Split the primitive at its new corners' values and copy each attribute along the split."""
    piece = change.piece
    source, triangles, values = split_corners(piece.triangles, change.uv, change.tangent)
    prim = gltf.meshes[piece.mesh].primitives[piece.primitive]
    doc, path = asset.doc, asset.path

    def gathered(index: int, bounds: bool) -> int:
        stored, component, normalized = stored_values(doc, asset.buffers, index, path)
        return blob.accessor(stored[source], component, ARRAY_BUFFER, normalized, bounds)

    attrs = doc["meshes"][piece.mesh]["primitives"][piece.primitive]["attributes"]
    for key, index in attrs.items():
        setattr(prim.attributes, key, gathered(index, key == "POSITION"))
    if prim.targets:
        prim.targets = [{k: gathered(i, k == "POSITION") for k, i in target.items()} for target in prim.targets]
    new = list(values)
    if change.uv is not None:
        uv = new.pop(0)
        for n in range(tex_coord + 1):  # sets must be contiguous from 0: a missing one takes the atlas too
            if n == tex_coord or f"TEXCOORD_{n}" not in attrs:
                setattr(prim.attributes, f"TEXCOORD_{n}", blob.accessor(uv, FLOAT, ARRAY_BUFFER))
    if change.tangent is not None:
        prim.attributes.TANGENT = blob.accessor(new.pop(0), FLOAT, ARRAY_BUFFER)
    big = len(source) > 65535
    indices = triangles.reshape(-1).astype("<u4" if big else "<u2")
    prim.indices = blob.accessor(indices, UNSIGNED_INT if big else UNSIGNED_SHORT, ELEMENT_ARRAY_BUFFER)
    prim.mode = 4


def _required_bounds(gltf, asset: GltfAsset) -> None:
    """min and max on the accessors glTF requires them of (POSITION, morph target POSITION,
    animation sampler input) where the input left them out: the output would otherwise fail the
    validator through no change of aobake's. Accessors this writer adds carry their own."""
    wanted = [acc.get("POSITION") for m in asset.doc.get("meshes", []) for p in m.get("primitives", [])
              for acc in [p.get("attributes", {})] + list(p.get("targets", []))]
    wanted += [s.get("input") for a in asset.doc.get("animations", []) for s in a.get("samplers", [])]
    for index in sorted({i for i in wanted if isinstance(i, int) and 0 <= i < len(asset.doc.get("accessors", []))}):
        acc = gltf.accessors[index]
        if not (acc.min and acc.max) and acc.count:
            values = stored_values(asset.doc, asset.buffers, index, asset.path)[0]
            acc.min, acc.max = [v.item() for v in values.min(0)], [v.item() for v in values.max(0)]


def _image_bytes(asset: GltfAsset, uri: str) -> tuple[bytes, str | None]:
    """(bytes, MIME type from a data URI or None) of an image URI; InputError naming the file."""
    if uri.startswith("data:"):
        head, _, data = uri.partition(",")
        mime = head[5:].split(";")[0] or None
        return (base64.b64decode(data) if ";base64" in head else unquote(data).encode()), mime
    name = os.path.join(os.path.dirname(asset.path), unquote(uri))
    try:
        check_regular(name)
        with open(name, "rb") as f:
            return f.read(), None
    except (InputError, OSError) as exc:
        reason = str(exc).split(": ", 1)[-1]
        raise InputError(f"{asset.path}: cannot read image {uri} ({reason})") from None


def check_images(asset: GltfAsset) -> None:
    """InputError naming the first image URI of the asset that is not a readable regular file."""
    for image in asset.doc.get("images", []):
        uri = image.get("uri")
        if uri and not uri.startswith("data:"):
            _image_bytes(asset, uri)


def _embed_images(gltf, asset: GltfAsset, blob: _Blob) -> None:
    """Images referenced by URI move into the binary chunk, their bytes unchanged."""
    for image in gltf.images or []:
        if image.uri is None:
            continue
        data, mime = _image_bytes(asset, image.uri)
        image.mimeType = image.mimeType or mime or MIME.get(os.path.splitext(unquote(image.uri))[1].lower(),
                                                            "image/png")
        image.bufferView = blob.view(data)
        image.uri = None


def _add_texture(gltf, blob: _Blob, png: bytes, name: str, wraps: int = CLAMP_TO_EDGE) -> int:
    """The AO image, a linear sampler (wrapping as `wraps` says) and a texture over them; the
    texture's index."""
    import pygltflib

    gltf.images.append(pygltflib.Image(bufferView=blob.view(png), mimeType="image/png", name=name))
    gltf.samplers.append(pygltflib.Sampler(magFilter=LINEAR, minFilter=LINEAR_MIPMAP_LINEAR, wrapS=wraps,
                                           wrapT=wraps))
    gltf.textures.append(pygltflib.Texture(source=len(gltf.images) - 1, sampler=len(gltf.samplers) - 1, name=name))
    return len(gltf.textures) - 1


def _wire_materials(gltf, asset: GltfAsset, texture: int | dict, tex_coord: int) -> None:
    """occlusionTexture on every material of a baked primitive (`texture`: one index, or
    {material index (None: the default) -> texture index}, texture sets, where only those
    materials get theirs); baked primitives with no material (the default one) get one material
    that is the default plus the occlusion. Primitives outside the baked scene that share a
    material with baked ones keep that material as it was (keep_unbaked_materials)."""
    import pygltflib

    bare = [(p.mesh, p.primitive) for p in asset.pieces if p.material is None]
    if bare:
        gltf.materials.append(pygltflib.Material(name="aobake_default"))
        for m, p in bare:
            gltf.meshes[m].primitives[p].material = len(gltf.materials) - 1
    baked = {p.material for p in asset.pieces if p.material is not None}
    baked |= {len(gltf.materials) - 1} if bare else set()
    keep_unbaked_materials(gltf, asset, baked)
    replaced = [m.name or f"material {i}" for i, m in enumerate(gltf.materials)
                if i in baked and m.occlusionTexture is not None]
    if replaced:  # their own occlusion map stays in the file (its texture may serve metallicRoughness too)
        log.info("%s: occlusionTexture of %s now points at the baked F", asset.path, ", ".join(replaced))
    by_material = dict(texture) if isinstance(texture, dict) else {i: texture for i in baked}
    if bare and None in by_material:
        by_material[len(gltf.materials) - 1] = by_material.pop(None)
    for i, material in enumerate(gltf.materials):
        if i in baked and by_material.get(i) is not None:
            material.occlusionTexture = pygltflib.OcclusionTextureInfo(index=by_material[i], texCoord=tex_coord)


def keep_unbaked_materials(gltf, asset: GltfAsset, baked: set) -> None:
    """Point primitives the bake did not see (meshes outside the default scene) at a copy of
    their material as it was, where the material is also a baked one's: the AO and its UV set
    are the baked primitives', so on the others the occlusionTexture would read a set they lack
    (or texels that are not theirs). The baked primitives keep the material's index."""
    import pygltflib

    seen = {(p.mesh, p.primitive) for p in asset.pieces}
    copies: dict[int, int] = {}
    for m, mesh in enumerate(gltf.meshes):
        for k, prim in enumerate(mesh.primitives):
            if (m, k) in seen or prim.material is None or prim.material not in baked:
                continue
            if prim.material not in copies:
                original = gltf.materials[prim.material]
                gltf.materials.append(pygltflib.Material.from_dict(original.to_dict()))
                copies[prim.material] = len(gltf.materials) - 1
            prim.material = copies[prim.material]
    if copies:
        log.info("%s: %d materials are shared with primitives outside the baked scene; those keep a copy of the "
                 "material without the baked AO", asset.path, len(copies))


def _wire_packed(gltf, blob: _Blob, packed, tex_coord: int) -> None:
    """--pack-into orm: each new ORM image (exchange.gltfpack) embedded, and the materials it is
    for pointing both occlusionTexture and metallicRoughnessTexture at it (the latter keeping its
    texCoord, extensions and extras). The image for materials without a metallicRoughness texture
    goes first, before the others give theirs one."""
    import pygltflib

    for image in sorted(packed, key=lambda p: p.materials is not None):
        targets = image.materials if image.materials is not None else [
            i for i, m in enumerate(gltf.materials)
            if m.pbrMetallicRoughness is None or m.pbrMetallicRoughness.metallicRoughnessTexture is None]
        if image.sampler is None:
            texture = _add_texture(gltf, blob, image.png, image.name)
        else:
            gltf.images.append(pygltflib.Image(bufferView=blob.view(image.png), mimeType="image/png", name=image.name))
            gltf.textures.append(pygltflib.Texture(source=len(gltf.images) - 1, sampler=image.sampler, name=image.name))
            texture = len(gltf.textures) - 1
        for i in targets:
            material = gltf.materials[i]
            material.occlusionTexture = pygltflib.OcclusionTextureInfo(index=texture, texCoord=tex_coord)
            pbr = material.pbrMetallicRoughness or pygltflib.PbrMetallicRoughness()
            if pbr.metallicRoughnessTexture is None:
                pbr.metallicRoughnessTexture = pygltflib.TextureInfo(index=texture, texCoord=tex_coord)
            else:
                pbr.metallicRoughnessTexture.index = texture
            material.pbrMetallicRoughness = pbr
