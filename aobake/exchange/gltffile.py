"""glTF files as pygltflib reads them, with their accessors decoded into numpy (pygltflib leaves
them as bytes): component types, normalized integers, strides, embedded and external buffers."""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from ..paths import check_regular
from .gltfspec import decode_accessor, load_buffer, read_container, required_extension_problem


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
        self.raw, self._blob = read_container(self.path)  # pygltflib drops node.weights
        problem = required_extension_problem(self.raw)
        if problem:
            raise InputError(f"{self.path}: {problem}")
        self._buffers: dict[int, bytes] = {}

    def buffer(self, index: int) -> bytes:
        """The bytes of buffer `index` (exchange.gltfspec.load_buffer), read on first use."""
        if index not in self._buffers:
            self._buffers[index] = load_buffer(self.path, self.raw, self._blob, index)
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
