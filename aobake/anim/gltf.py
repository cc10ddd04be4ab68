"""glTF files as pygltflib reads them, with their accessors decoded into numpy (pygltflib leaves
them as bytes): component types, normalized integers, strides, embedded and external buffers."""

from __future__ import annotations

import base64
import json
import os
import struct

import numpy as np

from ..errors import InputError
from ..exchange.gltfspec import decode_accessor, item, required_extension_problem
from ..paths import check_regular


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
        """(count, width) values of an accessor (exchange.gltfspec.decode_accessor): normalized
        integers mapped to [0, 1] or [-1, 1] as float64, plain integers kept as int64."""
        return decode_accessor(self.raw, _Buffers(self), index, self.path, keep_integers=True)


class _Buffers:
    """A GltfFile's buffers, indexed as decode_accessor reads them (loaded on first use)."""

    def __init__(self, gltf: GltfFile):
        self.gltf = gltf

    def __getitem__(self, index: int) -> bytes:
        return self.gltf.buffer(index)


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
