"""NAME.glb: positions, normals, atlas UVs (and MikkTSpace tangents), the baked F as the glTF
occlusionTexture; per-vertex attributes for per-vertex bakes. Built with pygltflib."""

from __future__ import annotations

import numpy as np

from .atomic import write_bytes

FLOAT, UNSIGNED_INT = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
LINEAR, LINEAR_MIPMAP_LINEAR, CLAMP_TO_EDGE, REPEAT = 9729, 9987, 33071, 10497
TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}


class _Buffer:
    """One binary buffer of a GLB: aligned views and accessors appended to a pygltflib document."""

    def __init__(self, doc):
        self.doc, self.blob = doc, bytearray()

    def view(self, data: bytes, target: int | None = None) -> int:
        import pygltflib

        self.blob.extend(b"\0" * (-len(self.blob) % 4))
        self.doc.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data),
                                                         target=target))
        self.blob.extend(data)
        return len(self.doc.bufferViews) - 1

    def accessor(self, array: np.ndarray, component: int, target: int, bounds: bool = False) -> int:
        """An accessor of (n,) or (n, k) values (float32 or uint32 already)."""
        import pygltflib

        width = 1 if array.ndim == 1 else array.shape[1]
        acc = pygltflib.Accessor(bufferView=self.view(np.ascontiguousarray(array).tobytes(), target),
                                 componentType=component, count=int(len(array)), type=TYPES[width])
        if bounds:
            acc.min, acc.max = array.min(axis=0).tolist(), array.max(axis=0).tolist()
        self.doc.accessors.append(acc)
        return len(self.doc.accessors) - 1


def to_gltf_uv(uv: np.ndarray) -> np.ndarray:
    """(V, 2) float32 TEXCOORD_0 of OBJ-convention UVs: v flipped to glTF's top-left origin."""
    uv = np.asarray(uv, dtype=np.float64)
    return np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32)


def from_gltf_uv(gl_uv: np.ndarray) -> np.ndarray:
    """(V, 2) float32 OBJ-convention UVs of a TEXCOORD_0, flipped back in float32 as glTF readers
    (Blender's importer) do: what MikkTSpace sees when a client computes tangents from the file."""
    gl_uv = np.asarray(gl_uv, dtype=np.float32)
    return np.column_stack([gl_uv[:, 0], np.float32(1.0) - gl_uv[:, 1]])


def write_glb(path: str, positions: np.ndarray, normals: np.ndarray, faces: np.ndarray,
              uv: np.ndarray | None = None, occlusion_png: bytes | None = None,
              attributes: dict[str, np.ndarray] | None = None, tangents: np.ndarray | None = None,
              materials: list | None = None) -> None:
    """Binary glTF 2.0: one mesh, optional TEXCOORD_0 (uv (V, 2) in OBJ convention, flipped to
    glTF's top-left origin), TANGENT (V, 4: unit xyz, w = handedness) and an embedded PNG used
    as `occlusionTexture` (the glTF reads F from its R channel).

    positions, normals : (V, 3); faces : (F, 3) indices.
    attributes : extra vertex attributes, name -> (V, k) float32 (e.g. COLOR_0, _BENT_NORMAL).
    materials : instead of one material with `occlusion_png`, one primitive per material over
        the same vertices: [(name, (F,) bool its faces, its PNG or None for no occlusionTexture)]
        (texture sets).
    """
    import pygltflib

    doc = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator="aobake"), scene=0,
                          scenes=[pygltflib.Scene(nodes=[0])], nodes=[pygltflib.Node(mesh=0, name="aobake")])
    buf = _Buffer(doc)
    attrs = pygltflib.Attributes(
        POSITION=buf.accessor(positions.astype(np.float32), FLOAT, ARRAY_BUFFER, bounds=True),
        NORMAL=buf.accessor(normals.astype(np.float32), FLOAT, ARRAY_BUFFER))
    if tangents is not None:
        attrs.TANGENT = buf.accessor(np.asarray(tangents, dtype=np.float32), FLOAT, ARRAY_BUFFER)
    if uv is not None:
        attrs.TEXCOORD_0 = buf.accessor(to_gltf_uv(uv), FLOAT, ARRAY_BUFFER)
    for name, values in (attributes or {}).items():
        values = np.asarray(values, dtype=np.float32).reshape(len(positions), -1)
        setattr(attrs, name, buf.accessor(values, FLOAT, ARRAY_BUFFER))
    if materials is None:
        materials = [("aobake", np.ones(len(faces), dtype=bool), occlusion_png)]
    doc.meshes = [pygltflib.Mesh(primitives=[])]
    pngs = [png for _, _, png in materials if png is not None and uv is not None]
    if pngs:
        # UVs outside [0, 1] were baked where a REPEAT sampler reads them (aobake.raster): sample so
        wraps = REPEAT if uv is not None and (uv.min() < 0 or uv.max() > 1) else CLAMP_TO_EDGE
        doc.samplers = [pygltflib.Sampler(magFilter=LINEAR, minFilter=LINEAR_MIPMAP_LINEAR, wrapS=wraps, wrapT=wraps)]
    for name, mine, png in materials:
        indices = buf.accessor(faces[mine].astype(np.uint32).reshape(-1), UNSIGNED_INT, ELEMENT_ARRAY_BUFFER)
        material = pygltflib.Material(name=name, pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
            baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0, roughnessFactor=1.0))
        if png is not None and uv is not None:
            doc.images.append(pygltflib.Image(bufferView=buf.view(png), mimeType="image/png"))
            doc.textures.append(pygltflib.Texture(source=len(doc.images) - 1, sampler=0))
            material.occlusionTexture = pygltflib.OcclusionTextureInfo(index=len(doc.textures) - 1, texCoord=0)
        doc.materials.append(material)
        doc.meshes[0].primitives.append(pygltflib.Primitive(attributes=attrs, indices=indices,
                                                            material=len(doc.materials) - 1))
    buf.blob.extend(b"\0" * (-len(buf.blob) % 4))
    doc.buffers = [pygltflib.Buffer(byteLength=len(buf.blob))]
    doc.set_binary_blob(bytes(buf.blob))
    write_bytes(path, b"".join(doc.save_to_bytes()))
