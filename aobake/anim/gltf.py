"""glTF files as pygltflib reads them, with their accessors decoded into numpy (pygltflib leaves
them as bytes): component types, normalized integers, strides, embedded and external buffers."""

from __future__ import annotations

import base64
import json
import os
import struct

import numpy as np

from ..errors import InputError
from ..exchange.gltfspec import required_extension_problem
from ..paths import check_regular

COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}


WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
MAX_ACCESSOR_VALUES = 1 << 28  # count x width of one accessor: a bound on what a file may make us allocate


def item(path: str, seq, index, what: str):
    """seq[index] for an index read from a glTF, or InputError naming the file and what is wrong."""
    n = len(seq) if seq is not None else 0
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n:
        raise InputError(f"{path}: {what} index {index!r} out of range (the file has {n})")
    return seq[index]


class GltfFile:
    """A glTF (.gltf with external or data-URI buffers, or .glb) with its accessors decoded."""

    def __init__(self, path: str):
        import pygltflib

        self.path = check_regular(os.fspath(path))
        try:
            self.doc = pygltflib.GLTF2().load(self.path)
        except Exception as exc:  # pygltflib raises anything from KeyError to struct.error on bad bytes
            raise InputError(f"{self.path}: cannot read glTF ({type(exc).__name__}: {exc})") from None
        if self.doc is None:
            raise InputError(f"{self.path}: cannot read glTF")
        self.raw = _raw_json(self.path)  # pygltflib drops node.weights
        problem = required_extension_problem(self.raw)
        if problem:
            raise InputError(f"{self.path}: {problem}")
        self._buffers: dict[int, bytes] = {}

    def buffer(self, index: int) -> bytes:
        if index not in self._buffers:
            buf = item(self.path, self.doc.buffers, index, "buffer")
            if buf.uri is None:
                data = self.doc.binary_blob()
                if data is None:
                    raise InputError(f"{self.path}: buffer {index} has no uri and the file no binary chunk")
            elif buf.uri.startswith("data:"):
                data = base64.b64decode(buf.uri.split(",", 1)[1])
            else:
                from urllib.parse import unquote

                name = os.path.join(os.path.dirname(self.path), unquote(buf.uri))
                try:
                    check_regular(name)
                except InputError as exc:
                    reason = str(exc).split(": ", 1)[-1]
                    raise InputError(f"{self.path}: cannot read buffer {buf.uri} ({reason})") from None
                try:
                    with open(name, "rb") as f:
                        data = f.read()
                except OSError as exc:
                    raise InputError(f"{self.path}: cannot read buffer {buf.uri} ({exc.strerror or exc})") from None
            if len(data) < buf.byteLength:
                raise InputError(f"{self.path}: buffer {index} holds {len(data)} bytes, "
                                 f"fewer than its byteLength {buf.byteLength}")
            self._buffers[index] = data
        return self._buffers[index]

    def accessor(self, index: int) -> np.ndarray:
        """(count, width) float64 values of an accessor (normalized integers mapped to [0, 1] or
        [-1, 1], plain integers kept as int64)."""
        acc = item(self.path, self.doc.accessors, index, "accessor")
        if acc.type not in WIDTH or acc.componentType not in COMPONENT:
            raise InputError(f"{self.path}: accessor {index}: unknown type {acc.type!r} or component type "
                             f"{acc.componentType!r}")
        width = WIDTH[acc.type]
        dtype = np.dtype(COMPONENT[acc.componentType]).newbyteorder("<")
        count = acc.count
        if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count * width <= MAX_ACCESSOR_VALUES:
            raise InputError(f"{self.path}: accessor {index}: count {count!r} out of range "
                             f"(at most {MAX_ACCESSOR_VALUES // width:,} {acc.type} values)")
        if acc.bufferView is None:  # all zeros, maybe with sparse substitutions
            values = np.zeros((acc.count, width), dtype=dtype)
        else:
            values = self._strided(acc, width, dtype)
        if acc.sparse is not None and acc.sparse.count:
            values = values.copy()
            s = acc.sparse
            idx_dtype = np.dtype(COMPONENT[s.indices.componentType]).newbyteorder("<")
            if not isinstance(s.count, int) or not 0 < s.count <= acc.count:
                raise InputError(f"{self.path}: accessor {index}: sparse count {s.count!r} out of range")
            idx = self._view_bytes(s.indices.bufferView, s.indices.byteOffset or 0, s.count, idx_dtype.itemsize,
                                   idx_dtype.itemsize).view(idx_dtype).reshape(-1).astype(np.int64)
            if idx.min() < 0 or idx.max() >= acc.count:
                raise InputError(f"{self.path}: accessor {index}: sparse indices out of range")
            size = dtype.itemsize * width
            sub = self._view_bytes(s.values.bufferView, s.values.byteOffset or 0, s.count, size, size)
            values[idx] = sub.view(dtype).reshape(s.count, width)
        if acc.normalized and dtype.kind in "iu":
            return _normalized(values, dtype)
        return values.astype(np.int64 if dtype.kind in "iu" else np.float64)

    def _strided(self, acc, width: int, dtype: np.dtype) -> np.ndarray:
        view = item(self.path, self.doc.bufferViews, acc.bufferView, "bufferView")
        size = dtype.itemsize * width
        stride = view.byteStride or size
        raw = self._view_bytes(acc.bufferView, acc.byteOffset or 0, acc.count, size, stride)
        return raw.view(dtype).reshape(acc.count, width)

    def _view_bytes(self, view_index: int, offset: int, count: int, size: int, stride: int) -> np.ndarray:
        """(count, size) uint8: `count` elements of `size` bytes, `stride` apart, from a bufferView."""
        view = item(self.path, self.doc.bufferViews, view_index, "bufferView")
        data = self.buffer(view.buffer)
        if min(offset, view.byteOffset or 0, view.byteLength or 0, size, stride) < 0 or stride < size:
            raise InputError(f"{self.path}: bufferView {view_index}: negative offset, length or stride")
        start = (view.byteOffset or 0) + offset
        end = start + (count - 1) * stride + size if count else start
        if end > (view.byteOffset or 0) + view.byteLength or end > len(data):
            raise InputError(f"{self.path}: accessor reads past the end of bufferView {view_index}")
        buf = np.frombuffer(data, dtype=np.uint8)
        rows = start + stride * np.arange(count)[:, None] + np.arange(size)[None, :]
        return np.ascontiguousarray(buf[rows])


def _normalized(values: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """glTF's normalized integers: unsigned c / max, signed max(c / max, -1)."""
    top = float(np.iinfo(dtype).max)
    out = values.astype(np.float64) / top
    return np.maximum(out, -1.0) if dtype.kind == "i" else out


def _raw_json(path: str) -> dict:
    with open(path, "rb") as f:
        data = f.read()
    if data[:4] == b"glTF":
        length, kind = struct.unpack_from("<II", data, 12)
        if kind != 0x4E4F534A:  # 'JSON'
            raise InputError(f"{path}: first GLB chunk is not JSON")
        data = data[20:20 + length]
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: glTF JSON is not readable ({exc})") from None
