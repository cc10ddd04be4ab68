"""NAME.glb: positions, normals, atlas UVs, the baked F as the glTF occlusionTexture; per-vertex
attributes for per-vertex bakes."""

from __future__ import annotations

import json
import struct

import numpy as np

from .atomic import write_bytes


def write_glb(path: str, positions: np.ndarray, normals: np.ndarray, faces: np.ndarray,
              uv: np.ndarray | None = None, occlusion_png: bytes | None = None,
              attributes: dict[str, np.ndarray] | None = None) -> None:
    """Binary glTF 2.0: one mesh, optional TEXCOORD_0 (uv given in OBJ convention, flipped to
    glTF's top-left origin) and an embedded PNG used as `occlusionTexture`.

    attributes : extra vertex attributes, name -> (V, k) float32 (e.g. COLOR_0, _BENT_NORMAL).
    """
    blob = bytearray()
    views, accessors = [], []

    def add_view(data: bytes, target: int | None = None) -> int:
        while len(blob) % 4:
            blob.append(0)
        view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
        if target:
            view["target"] = target
        blob.extend(data)
        views.append(view)
        return len(views) - 1

    def add_accessor(array: np.ndarray, kind: str, component: int, target: int, bounds=False) -> int:
        view = add_view(np.ascontiguousarray(array).tobytes(), target)
        acc = {"bufferView": view, "componentType": component, "count": int(len(array)), "type": kind}
        if bounds:
            acc["min"] = array.min(axis=0).tolist()
            acc["max"] = array.max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    f32, vec = 5126, {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}
    attrs = {
        "POSITION": add_accessor(positions.astype(np.float32), "VEC3", f32, 34962, bounds=True),
        "NORMAL": add_accessor(normals.astype(np.float32), "VEC3", f32, 34962),
    }
    if uv is not None:
        gl_uv = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32)
        attrs["TEXCOORD_0"] = add_accessor(gl_uv, "VEC2", f32, 34962)
    for name, values in (attributes or {}).items():
        values = np.asarray(values, dtype=np.float32).reshape(len(positions), -1)
        attrs[name] = add_accessor(values, vec[values.shape[1]], f32, 34962)
    indices = add_accessor(faces.astype(np.uint32).reshape(-1), "SCALAR", 5125, 34963)
    material = {"name": "aobake", "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1],
                                                            "metallicFactor": 0.0, "roughnessFactor": 1.0}}
    doc = {"asset": {"version": "2.0", "generator": "aobake"}, "scene": 0,
           "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "name": "aobake"}],
           "meshes": [{"primitives": [{"attributes": attrs, "indices": indices, "material": 0}]}],
           "materials": [material]}
    if occlusion_png is not None and uv is not None:
        image_view = add_view(occlusion_png)
        doc["images"] = [{"bufferView": image_view, "mimeType": "image/png"}]
        doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}]
        doc["textures"] = [{"source": 0, "sampler": 0}]
        material["occlusionTexture"] = {"index": 0, "texCoord": 0}
    while len(blob) % 4:
        blob.append(0)
    doc["accessors"], doc["bufferViews"] = accessors, views
    doc["buffers"] = [{"byteLength": len(blob)}]
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + bytes(blob)
    write_bytes(path, struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
