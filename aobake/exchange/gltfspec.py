"""glTF read as the specification says, before trimesh reads it.  [pure: json, struct, numpy]

trimesh 5.2 reads every accessor as its raw component type: quantized positions
(KHR_mesh_quantization, `normalized: true`) came out as integers, a 0.5-unit cube 16,384 units
wide, and a scene mixing it with float geometry baked F = 0.9999 instead of 0.9174. It never
looks at `extensionsRequired` either, so Draco and meshopt files baked silently, though a loader
must refuse what it cannot decode (glTF 2.0, 3.12: "If a required extension is not supported,
the asset must not be loaded").

So a .gltf or .glb is checked first: an extension it requires that aobake does not honour stops
it with one line naming the extension; and when a mesh attribute is stored as integers (normalized
or not), its accessors are decoded here, as section 3.11 maps them (unsigned c / (2^n - 1),
signed max(c / (2^(n-1) - 1), -1)), into float32, and trimesh reads the rewritten file.
"""

from __future__ import annotations

import base64
import json
import os
import struct
from urllib.parse import unquote

import numpy as np

from ..errors import InputError
from ..paths import check_regular

FLOAT = 5126
COMPONENTS = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
# what aobake honours when a file requires it: the geometry does not depend on these (materials,
# textures, lights, metadata), or it is decoded here (quantization)
HONOURED = ("KHR_mesh_quantization", "KHR_texture_transform", "KHR_lights_punctual", "KHR_texture_basisu",
            "EXT_texture_webp", "EXT_texture_avif", "KHR_xmp_json_ld", "KHR_materials_variants")
HONOURED_PREFIXES = ("KHR_materials_",)
DECODED_ATTRIBUTES = ("POSITION", "NORMAL", "TANGENT", "TEXCOORD_")  # float in trimesh's eyes
GLB_MAGIC, GLB_JSON, GLB_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942


def honoured(extension: str) -> bool:
    return extension in HONOURED or extension.startswith(HONOURED_PREFIXES)


def required_extension_problem(doc: dict) -> str | None:
    """Why the file must not be loaded (an extension it requires and aobake does not honour), or None."""
    for ext in doc.get("extensionsRequired", []) or []:
        if not honoured(str(ext)):
            what = {"KHR_draco_mesh_compression": "Draco-compressed geometry",
                    "EXT_meshopt_compression": "meshopt-compressed buffers",
                    "KHR_meshopt_compression": "meshopt-compressed buffers",
                    "EXT_mesh_gpu_instancing": "GPU instances of its meshes"}.get(str(ext), "data")
            return (f"requires glTF extension {ext} ({what}), which aobake cannot decode; "
                    "export the file without it")
    return None


def read_container(path: str) -> tuple[dict, bytes | None]:
    """(JSON document, the GLB binary chunk or None) of a .gltf or .glb; InputError on bad bytes."""
    with open(path, "rb") as f:
        data = f.read()
    glb_blob = None
    if data[:4] == b"glTF":
        try:
            _, _, length = struct.unpack_from("<III", data, 0)
            json_len, kind = struct.unpack_from("<II", data, 12)
            if kind != GLB_JSON:
                raise ValueError("first chunk is not JSON")
            text = data[20:20 + json_len]
            offset = 20 + json_len
            if offset + 8 <= min(length, len(data)):
                bin_len, kind = struct.unpack_from("<II", data, offset)
                if kind == GLB_BIN:
                    glb_blob = data[offset + 8:offset + 8 + bin_len]
        except (struct.error, ValueError) as exc:
            raise InputError(f"{path}: not a readable GLB ({exc})") from None
    else:
        text = data
    try:
        doc = json.loads(text.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: glTF JSON is not readable ({type(exc).__name__})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: glTF JSON is not an object")
    return doc, glb_blob


def _buffers(path: str, doc: dict, glb_blob: bytes | None) -> list[bytes]:
    return [load_buffer(path, doc, glb_blob, i) for i in range(len(doc.get("buffers", [])))]


def load_buffer(path: str, doc: dict, glb_blob: bytes | None, index: int) -> bytes:
    """The bytes of buffer `index` of the glTF at `path`: the GLB binary chunk, a data URI or a
    file beside it (a regular file only). InputError naming the file for anything unreadable."""
    buf = item(path, doc.get("buffers"), index, "buffer")
    uri = buf.get("uri")
    if uri is None:
        if glb_blob is None:
            raise InputError(f"{path}: buffer {index} has no uri and the file no binary chunk")
        data = glb_blob
    elif uri.startswith("data:"):
        data = base64.b64decode(uri.split(",", 1)[1])
    else:
        name = os.path.join(os.path.dirname(path), unquote(uri))
        try:
            check_regular(name)
        except InputError as exc:
            reason = str(exc).split(": ", 1)[-1]
            raise InputError(f"{path}: cannot read buffer {uri} ({reason})") from None
        try:
            with open(name, "rb") as f:
                data = f.read()
        except OSError as exc:
            raise InputError(f"{path}: cannot read buffer {uri} ({exc.strerror or exc})") from None
    if len(data) < (buf.get("byteLength") or 0):
        raise InputError(f"{path}: buffer {index} holds {len(data)} bytes, fewer than its byteLength "
                         f"{buf.get('byteLength')}")
    return bytes(data)


MAX_ACCESSOR_VALUES = 1 << 28  # count x width of one accessor: a bound on what a file may make us allocate


def item(path: str, seq, index, what: str):
    """seq[index] for an index read from a glTF, or InputError naming the file and what is wrong."""
    n = len(seq) if seq is not None else 0
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n:
        raise InputError(f"{path}: {what} index {index!r} out of range (the file has {n})")
    return seq[index]


def decode_accessor(doc: dict, buffers, index: int, path: str = "glTF", keep_integers: bool = False) -> np.ndarray:
    """(count, width) values of accessor `index` of the glTF JSON `doc`: normalized integers mapped
    as the spec says (float64), other integers as int64 with keep_integers, else float64; sparse
    substitutions applied. buffers[i] gives buffer i's bytes (a list, or a loader indexed alike).
    Raises InputError naming `path` for anything out of range."""
    acc = item(path, doc.get("accessors"), index, "accessor")
    kind, component = acc.get("type"), acc.get("componentType")
    if kind not in WIDTHS or component not in COMPONENTS:
        raise InputError(f"{path}: accessor {index}: unknown type {kind!r} or component type {component!r}")
    width = WIDTHS[kind]
    dtype = np.dtype(COMPONENTS[component])
    count = acc.get("count")
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count * width <= MAX_ACCESSOR_VALUES:
        raise InputError(f"{path}: accessor {index}: count {count!r} out of range "
                         f"(at most {MAX_ACCESSOR_VALUES // width:,} {kind} values)")
    size = dtype.itemsize * width
    if acc.get("bufferView") is None:  # all zeros, maybe with sparse substitutions
        values = np.zeros((count, width), dtype=dtype)
    else:
        view = item(path, doc.get("bufferViews"), acc["bufferView"], "bufferView")
        raw = _view_bytes(path, doc, buffers, acc["bufferView"], acc.get("byteOffset") or 0, count, size,
                          view.get("byteStride") or size)
        values = raw.view(dtype).reshape(count, width)
    sparse = acc.get("sparse")
    if sparse and sparse.get("count"):
        values = values.copy()
        n = sparse["count"]
        if isinstance(n, bool) or not isinstance(n, int) or not 0 < n <= count:
            raise InputError(f"{path}: accessor {index}: sparse count {n!r} out of range")
        idx, val = sparse["indices"], sparse["values"]
        if idx.get("componentType") not in COMPONENTS:
            raise InputError(f"{path}: accessor {index}: unknown sparse index type {idx.get('componentType')!r}")
        idx_dtype = np.dtype(COMPONENTS[idx["componentType"]])
        where = _view_bytes(path, doc, buffers, idx.get("bufferView"), idx.get("byteOffset") or 0, n,
                            idx_dtype.itemsize, idx_dtype.itemsize).view(idx_dtype).reshape(-1).astype(np.int64)
        if where.min() < 0 or where.max() >= count:
            raise InputError(f"{path}: accessor {index}: sparse indices out of range")
        sub = _view_bytes(path, doc, buffers, val.get("bufferView"), val.get("byteOffset") or 0, n, size, size)
        values[where] = sub.view(dtype).reshape(n, width)
    if acc.get("normalized") and dtype.kind in "iu":
        # unsigned c / max, signed max(c / max, -1)
        out = values.astype(np.float64) / float(np.iinfo(dtype).max)
        return np.maximum(out, -1.0) if dtype.kind == "i" else out
    return values.astype(np.int64 if keep_integers and dtype.kind in "iu" else np.float64)


def _view_bytes(path: str, doc: dict, buffers, view_index, offset: int, count: int, size: int,
                stride: int) -> np.ndarray:
    """(count, size) uint8: `count` elements of `size` bytes, `stride` apart, from a bufferView."""
    view = item(path, doc.get("bufferViews"), view_index, "bufferView")
    item(path, doc.get("buffers"), view.get("buffer"), "buffer")
    data = buffers[view["buffer"]]
    length = view.get("byteLength") or 0
    if min(offset, view.get("byteOffset") or 0, length, size, stride) < 0 or stride < size:
        raise InputError(f"{path}: bufferView {view_index}: negative offset, length or stride")
    start = (view.get("byteOffset") or 0) + offset
    end = start + (count - 1) * stride + size if count else start
    if end > (view.get("byteOffset") or 0) + length or end > len(data):
        raise InputError(f"{path}: accessor reads past the end of bufferView {view_index}")
    buf = np.frombuffer(data, dtype=np.uint8)
    rows = start + stride * np.arange(count)[:, None] + np.arange(size)[None, :]
    return np.ascontiguousarray(buf[rows])


def integer_attribute_accessors(doc: dict) -> list[int]:
    """Accessors of mesh attributes (and morph targets) trimesh cannot read as they are: stored
    as integers where trimesh needs floats, or sparse (trimesh reads only the base values: the
    Khronos SimpleSparseAccessor baked as a flat strip 1 unit tall instead of 4)."""
    found = set()
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            for attrs in [prim.get("attributes", {})] + list(prim.get("targets", [])):
                for name, index in attrs.items():
                    acc = doc["accessors"][index]
                    if name.startswith(DECODED_ATTRIBUTES) and (acc["componentType"] != FLOAT or acc.get("sparse")):
                        found.add(int(index))
    return sorted(found)


def spec_glb(path: str) -> bytes | None:
    """The file as a GLB trimesh reads as the spec says, or None when it can be read as it is.

    Raises InputError naming the file for a required extension aobake does not honour, or for
    bytes that are not glTF.
    """
    doc, glb_blob = read_container(path)
    problem = required_extension_problem(doc)
    if problem:
        raise InputError(f"{path}: {problem}")
    try:
        todo = integer_attribute_accessors(doc)
        bare = textured_without_material(doc)
    except (KeyError, IndexError, TypeError, AttributeError) as exc:
        raise InputError(f"{path}: mesh attributes name accessors that do not exist ({exc})") from None
    if not todo and not bare:
        return None
    buffers = _buffers(path, doc, glb_blob)
    try:
        decoded = {i: decode_accessor(doc, buffers, i, path).astype(np.float32) for i in todo}
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: cannot decode a quantized accessor ({type(exc).__name__}: {exc})") from None
    return _rewritten_glb(doc, buffers, decoded, bare)


def textured_without_material(doc: dict) -> list[tuple[int, int]]:
    """(mesh, primitive) pairs with TEXCOORD_0 but no material: trimesh drops their texture
    coordinates, though a primitive without one has the default material (glTF 2.0, 3.9.6)."""
    return [(m, p) for m, mesh in enumerate(doc.get("meshes", [])) for p, prim in enumerate(mesh.get("primitives", []))
            if "TEXCOORD_0" in prim.get("attributes", {}) and "material" not in prim]


def _rewritten_glb(doc: dict, buffers: list[bytes], decoded: dict[int, np.ndarray],
                   bare: list[tuple[int, int]] | None = None) -> bytes:
    """One GLB: the original buffers laid end to end in its binary chunk, then the decoded
    accessors as float32 views; every bufferView re-pointed into the one buffer; the `bare`
    primitives given the default material explicitly."""
    doc = json.loads(json.dumps(doc))
    if bare:
        doc.setdefault("materials", []).append({"name": "default"})
        for m, p in bare:
            doc["meshes"][m]["primitives"][p]["material"] = len(doc["materials"]) - 1
    blob = bytearray()
    starts = []
    for data in buffers:
        starts.append(len(blob))
        blob.extend(data)
        blob.extend(b"\0" * (-len(blob) % 4))
    for view in doc.get("bufferViews", []):
        view["byteOffset"] = view.get("byteOffset", 0) + starts[view["buffer"]]
        view["buffer"] = 0
    for index, values in decoded.items():
        acc = doc["accessors"][index]
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": int(values.nbytes)})
        blob.extend(np.ascontiguousarray(values, dtype="<f4").tobytes())
        acc.update(bufferView=len(doc["bufferViews"]) - 1, byteOffset=0, componentType=FLOAT)
        for key in ("normalized", "sparse"):
            acc.pop(key, None)
        if len(values):
            acc["min"], acc["max"] = values.min(axis=0).tolist(), values.max(axis=0).tolist()
    doc["buffers"] = [{"byteLength": len(blob)}]
    used = [e for e in doc.get("extensionsUsed", []) if e != "KHR_mesh_quantization"]
    required = [e for e in doc.get("extensionsRequired", []) if e != "KHR_mesh_quantization"]
    for key, value in (("extensionsUsed", used), ("extensionsRequired", required)):
        if value:
            doc[key] = value
        else:
            doc.pop(key, None)
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), GLB_JSON) + text + struct.pack("<II", len(blob), GLB_BIN) + bytes(blob)
    return struct.pack("<III", GLB_MAGIC, 2, 12 + len(body)) + body
