"""Sources of poses for keyframe bakes: a glTF animation clip, or mesh files of one topology
(one per keyframe time)."""

from __future__ import annotations

import os

import numpy as np

from ..errors import ConfigError, InputError
from ..exchange.gltfspec import read_container
from ..exchange.meshfile import concat_pieces, mesh_parts, read_pieces
from ..maps import unit
from ..topology import degenerate_faces
from .gltfread import read_gltf
from .rig import Pose, RawMesh


class GltfSource:
    """Poses of one glTF animation clip."""

    continuous = True

    def __init__(self, path: str, animation: str | None = None):
        self.anim = read_gltf(path)
        self.clip = self.anim.clip(animation)
        self.inputs = [os.fspath(path)]
        self.start, self.end = self.clip.start, self.clip.end

    def rest(self, uv_set: int = 0) -> RawMesh:
        """The rest pose, TEXCOORD_uv_set its UVs (--uv-set, as `aobake bake` reads a glTF)."""
        return self.anim.rest(uv_set)

    def pose(self, t: float) -> Pose:
        return self.anim.pose(t, self.clip)

    def describe(self) -> dict:
        return {"kind": "gltf", "animation": self.clip.name, "index": self.clip.index,
                "animations": [c.name for c in self.anim.clips]}


class FileSource:
    """Poses given as mesh files of one topology, one file per keyframe time."""

    continuous = False

    def __init__(self, paths, times):
        if times is None or len(times) != len(paths):
            raise ConfigError(f"{len(paths)} pose files need --times with {len(paths)} times"
                              + (f", got {len(times)}" if times is not None else ""))
        self.raws = [read_mesh_file(p) for p in paths]
        for raw in self.raws[1:]:
            check_same_topology(self.raws[0], raw)
        self.times = [float(t) for t in times]
        if len(set(self.times)) != len(self.times):
            raise ConfigError(f"--times must be distinct, got {', '.join(f'{t:g}' for t in self.times)}")
        self.inputs = [os.fspath(p) for p in paths]
        self.start, self.end = min(self.times), max(self.times)

    def rest(self, uv_set: int = 0) -> RawMesh:
        """The first file's pose; its UVs are the file's own (`aobake bake` takes --uv-set from
        one glTF input only, and says so)."""
        return self.raws[0]

    def pose(self, t: float) -> Pose:
        if t not in self.times:
            raise ConfigError(f"pose files define poses only at --times; no pose at t = {t:g}")
        raw = self.raws[self.times.index(t)]
        return Pose(raw.vertices, raw.normals)

    def describe(self) -> dict:
        return {"kind": "files", "files": self.inputs}


def open_source(inputs, animation: str | None = None, times=None):
    """A glTF/GLB animation (one input) or pose files (several, `times` one per file)."""
    inputs = [os.fspath(p) for p in inputs]
    if not inputs:
        raise InputError("no input given")
    if len(inputs) == 1:
        if os.path.splitext(inputs[0])[1].lower() not in (".gltf", ".glb"):
            raise InputError(f"{inputs[0]}: one input must be a glTF/GLB with an animation; give one mesh "
                             "file per keyframe (with --times) for pose files")
        return GltfSource(inputs[0], animation)
    if animation is not None:
        raise ConfigError("--animation applies to one glTF/GLB input, not to pose files")
    return FileSource(inputs, times)


def read_mesh_file(path: str) -> RawMesh:
    """One mesh file's flattened triangles as stored (no welding, no dropping): the layout pose
    files are compared by. Validation happens once, on the rest pose (keyframes.rest_layout)."""
    path = os.fspath(path)
    vertices, faces, normals, uv = concat_pieces(read_pieces(path))
    return RawMesh(vertices, faces, None if normals is None else unit(normals), uv, path)


def check_same_topology(first: RawMesh, other: RawMesh) -> None:
    """InputError naming `other` when its vertex count or faces differ from `first`'s."""
    if len(other.vertices) != len(first.vertices) or other.faces.shape != first.faces.shape:
        raise InputError(f"{other.source}: topology differs from {first.source} ({len(other.vertices)} vertices, "
                         f"{len(other.faces)} faces; expected {len(first.vertices)} and {len(first.faces)})")
    if not np.array_equal(other.faces, first.faces):
        bad = int(np.any(other.faces != first.faces, axis=1).sum())
        raise InputError(f"{other.source}: topology differs from {first.source} ({bad} faces index other vertices)")
    if (other.normals is None) != (first.normals is None):
        raise InputError(f"{other.source}: has {'no ' if other.normals is None else ''}vertex normals, "
                         f"unlike {first.source}")


def source_parts(source) -> tuple[np.ndarray, tuple]:
    """(labels (F,), names) of the input meshes of the rest layout's faces, for 'same-mesh': a
    glTF's mesh nodes (in the order its primitives are flattened, degenerate faces dropped as
    keyframes.rest_layout drops them), or the parts of the first pose file (exchange.meshfile.mesh_parts)."""
    if not isinstance(source, GltfSource):
        return mesh_parts(source.inputs[:1])
    raw = source.rest()
    keep = ~degenerate_faces(np.asarray(raw.vertices, np.float64), np.asarray(raw.faces, np.int64))
    prims = source.anim.primitives
    node = np.repeat([p.node for p in prims], [len(p.faces) for p in prims])[keep]
    used, labels = np.unique(node, return_inverse=True)
    nodes = read_container(source.anim.path)[0].get("nodes", [])
    names = tuple(str(nodes[n].get("name") or f"node{n}") if n < len(nodes) else f"node{n}" for n in used)
    return labels.reshape(-1).astype(np.int64), names
