"""Write small glTF files by hand (JSON + binary, no glTF library), for tests of the reader."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

FLOAT, UBYTE, USHORT, UINT, SHORT, BYTE = 5126, 5121, 5123, 5125, 5122, 5120
TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
DTYPES = {FLOAT: "<f4", UBYTE: "u1", USHORT: "<u2", UINT: "<u4", SHORT: "<i2", BYTE: "i1"}


def quat(axis, degrees) -> list:
    """(x, y, z, w) rotation by `degrees` about `axis`."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    h = np.radians(degrees) / 2
    return [*(np.sin(h) * axis), float(np.cos(h))]


class GltfBuilder:
    def __init__(self):
        self.doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": []}], "nodes": [],
                    "meshes": [], "accessors": [], "bufferViews": [], "buffers": []}
        self.blob = bytearray()

    def _align(self):
        while len(self.blob) % 4:
            self.blob.append(0)

    def view(self, data: bytes, stride: int | None = None, lead: int = 0) -> int:
        """A bufferView over `data`, placed after `lead` bytes of junk that belong to no view."""
        self._align()
        self.blob.extend(b"\xab" * lead)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if stride:
            view["byteStride"] = stride
        self.blob.extend(data)
        self.doc["bufferViews"].append(view)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, array, component: int = FLOAT, normalized: bool = False, width: int | None = None) -> int:
        array = np.asarray(array)
        width = width or (1 if array.ndim == 1 else array.shape[-1])
        data = np.ascontiguousarray(array.astype(DTYPES[component])).tobytes()
        return self._accessor(self.view(data), 0, component, len(array), width, normalized)

    def padded_accessor(self, array, component: int, normalized: bool = False) -> int:
        """A vertex attribute accessor with each element padded to 4 bytes (byteStride), as glTF
        requires of attributes (KHR_mesh_quantization's BYTE VEC3 normals: stride 4)."""
        array = np.asarray(array)
        rows = np.ascontiguousarray(array.astype(DTYPES[component]))
        size = rows.itemsize * rows.shape[1]
        stride = size + (-size % 4)
        data = np.zeros((len(rows), stride), np.uint8)
        data[:, :size] = rows.view(np.uint8).reshape(len(rows), size)
        return self._accessor(self.view(data.tobytes(), stride=stride), 0, component, len(rows), rows.shape[1],
                              normalized)

    def _accessor(self, view, offset, component, count, width, normalized=False, **extra) -> int:
        acc = {"componentType": component, "count": int(count), "type": TYPES[width], **extra}
        if view is not None:
            acc["bufferView"] = view
            if offset:
                acc["byteOffset"] = offset
        if normalized:
            acc["normalized"] = True
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def interleaved(self, arrays, lead: int = 8) -> list[int]:
        """float32 arrays (n, k_i) interleaved in one strided bufferView; one accessor each."""
        arrays = [np.asarray(a, "<f4") for a in arrays]
        n = len(arrays[0])
        row = np.concatenate(arrays, axis=1)
        stride = row.shape[1] * 4
        view = self.view(row.tobytes(), stride=stride, lead=lead)
        out, offset = [], 0
        for a in arrays:
            out.append(self._accessor(view, offset, FLOAT, n, a.shape[1]))
            offset += a.shape[1] * 4
        return out

    def sparse(self, count: int, indices, values) -> int:
        """A VEC3 float accessor of zeros with `values` (m, 3) at `indices` (m,) (no bufferView)."""
        iv = self.view(np.asarray(indices, "<u2").tobytes())
        vv = self.view(np.asarray(values, "<f4").tobytes())
        sparse = {"count": len(indices), "indices": {"bufferView": iv, "componentType": USHORT},
                  "values": {"bufferView": vv}}
        return self._accessor(None, 0, FLOAT, count, 3, sparse=sparse)

    def mesh(self, positions, faces, normals=None, targets=(), weights=None, joints=None, skin_weights=None,
             uv=None, mode: int | None = None) -> int:
        attrs = {"POSITION": self.accessor(positions)}
        if normals is not None:
            attrs["NORMAL"] = self.accessor(normals)
        if uv is not None:
            attrs["TEXCOORD_0"] = self.accessor(uv)
        if joints is not None:
            attrs["JOINTS_0"] = self.accessor(joints, UBYTE)
            attrs["WEIGHTS_0"] = self.accessor(skin_weights)
        prim = {"attributes": attrs}
        if faces is not None:
            prim["indices"] = self.accessor(np.asarray(faces).reshape(-1), UINT)
        if mode is not None:
            prim["mode"] = mode
        if targets:
            prim["targets"] = [t if isinstance(t, dict) else {"POSITION": self.accessor(t)} for t in targets]
        mesh = {"primitives": [prim]}
        if weights is not None:
            mesh["weights"] = list(weights)
        self.doc["meshes"].append(mesh)
        return len(self.doc["meshes"]) - 1

    def node(self, root: bool = True, **fields) -> int:
        self.doc["nodes"].append({k: v for k, v in fields.items() if v is not None})
        index = len(self.doc["nodes"]) - 1
        if root:
            self.doc["scenes"][0]["nodes"].append(index)
        return index

    def skin(self, joints, inverse_bind) -> int:
        ibm = np.asarray(inverse_bind, float).transpose(0, 2, 1).reshape(len(joints), 16)  # column-major
        self.doc.setdefault("skins", []).append({"joints": list(joints), "inverseBindMatrices": self.accessor(ibm)})
        return len(self.doc["skins"]) - 1

    def animation(self, channels, name: str | None = None) -> int:
        """channels: (node, path, times, values, interpolation)."""
        anim = {"channels": [], "samplers": []}
        if name:
            anim["name"] = name
        for node, path, times, values, interp in channels:
            values = np.asarray(values, float)
            values = values.reshape(-1) if path == "weights" else values
            anim["samplers"].append({"input": self.accessor(np.asarray(times, float)),
                                     "output": self.accessor(values), "interpolation": interp})
            anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": node, "path": path}})
        self.doc.setdefault("animations", []).append(anim)
        return len(self.doc["animations"]) - 1

    def write(self, path, how: str = "glb") -> Path:
        """how: 'glb', 'bin' (.gltf beside an external .bin) or 'data' (.gltf with a data URI)."""
        path = Path(path)
        self._align()
        doc = json.loads(json.dumps(self.doc))
        blob = bytes(self.blob)
        if how == "glb":
            doc["buffers"] = [{"byteLength": len(blob)}]
            text = json.dumps(doc).encode()
            text += b" " * (-len(text) % 4)
            body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
            path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
        elif how == "bin":
            bin_path = path.with_suffix(".bin")
            bin_path.write_bytes(blob)
            doc["buffers"] = [{"byteLength": len(blob), "uri": bin_path.name}]
            path.write_text(json.dumps(doc))
        else:
            uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
            doc["buffers"] = [{"byteLength": len(blob), "uri": uri}]
            path.write_text(json.dumps(doc))
        return path
