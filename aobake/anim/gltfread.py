"""Reading a glTF's animated scene: nodes, primitives, skins and clips into an `AnimatedGltf`.

The structure comes from pygltflib and the accessors from `aobake.exchange.gltffile.GltfFile`; the
evaluation at a time (morphs, skins, node animation) lives in `aobake.anim.rig`.
"""

from __future__ import annotations

import struct

import numpy as np

from ..errors import InputError
from ..exchange.gltffile import GltfFile
from ..exchange.gltfspec import item
from .rig import AnimatedGltf, Clip, Primitive, Sampler, trs_matrix

TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN = 4, 5, 6  # glTF primitive modes


def read_gltf(path: str) -> AnimatedGltf:
    """Read a glTF/GLB's default scene, its triangle primitives, skins and animations.

    Every index the file holds (nodes, children, meshes, skins, joints, accessors, samplers) is
    checked before use, and whatever else a malformed file trips is an InputError naming it."""
    try:
        return _read_gltf(path)
    except (IndexError, KeyError, TypeError, ValueError, AttributeError, OverflowError, struct.error) as exc:
        raise InputError(f"{path}: malformed glTF ({type(exc).__name__}: {' '.join(str(exc).split())})") from None


def _read_gltf(path: str) -> AnimatedGltf:
    g = GltfFile(path)
    doc = g.doc
    nodes = doc.nodes or []
    n_nodes = len(nodes)
    parents = np.full(n_nodes, -1, dtype=np.int64)
    scene = item(g.path, doc.scenes, doc.scene or 0, "scene") if doc.scenes else None
    roots = (scene.nodes or []) if scene is not None else [n for n in range(n_nodes)]
    for r in roots:
        item(g.path, nodes, r, "scene node")
    order, seen, stack = [], set(), list(reversed(roots))
    while stack:  # depth first, parents before children
        n = stack.pop()
        if n in seen:
            raise InputError(f"{g.path}: node {n} is reached twice (the node graph is not a tree)")
        seen.add(n)
        order.append(n)
        for c in reversed(nodes[n].children or []):
            item(g.path, nodes, c, f"node {n}: child")
            parents[c] = n
            stack.append(c)
    local: list[np.ndarray] = []
    trs: list[tuple | None] = []
    for node in doc.nodes:
        if node.matrix is not None:
            local.append(np.asarray(node.matrix, np.float64).reshape(4, 4).T)  # column-major
            trs.append(None)
        else:
            x = (np.asarray(node.translation or [0, 0, 0], np.float64),
                 np.asarray(node.rotation or [0, 0, 0, 1], np.float64),
                 np.asarray(node.scale or [1, 1, 1], np.float64))
            local.append(trs_matrix(*x))
            trs.append(x)
    primitives, default_weights, skins = [], {}, {}
    raw_nodes = g.raw.get("nodes", [])
    for n in order:
        node = doc.nodes[n]
        if node.mesh is None:
            continue
        mesh = item(g.path, doc.meshes, node.mesh, f"node {n}: mesh")
        raw_prims = g.raw["meshes"][node.mesh].get("primitives", [])
        prims = [_read_primitive(g, n, p, raw_prims[k].get("attributes", {})) for k, p in enumerate(mesh.primitives)]
        present = [p for p in prims if p is not None]
        primitives += present
        n_targets = max([len(p.target_positions) for p in present] + [0])
        if n_targets:
            w = raw_nodes[n].get("weights") if n < len(raw_nodes) else None
            w = w if w is not None else (mesh.weights or [])
            default_weights[n] = np.pad(np.asarray(w, np.float64), (0, max(0, n_targets - len(w))))[:n_targets]
        if node.skin is not None:
            skins[n] = _read_skin(g, node.skin)
            for p in present:
                j = p.joints
                if j is not None and len(j) and (j.min() < 0 or j.max() >= len(skins[n][0])):
                    raise InputError(f"{g.path}: node {n}: JOINTS_0 index out of range (skin {node.skin} has "
                                     f"{len(skins[n][0])} joints)")
    if not primitives:
        raise InputError(f"{g.path}: no triangles in the default scene")
    anim = AnimatedGltf(g.path, parents, order, local, trs, primitives, skins, default_weights)
    anim.clips = [_read_clip(g, i, a) for i, a in enumerate(doc.animations or [])]
    return anim


def _read_primitive(g: GltfFile, node: int, p, attributes: dict) -> Primitive | None:
    """The primitive `p` of `node` (pygltflib's; `attributes` its JSON attributes, where every
    TEXCOORD_n is, not only the sets pygltflib names), or None when it has no triangles."""
    mode = TRIANGLES if p.mode is None else p.mode
    if mode not in (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN) or p.attributes.POSITION is None:
        return None  # points and lines have no surface to bake
    positions = g.accessor(p.attributes.POSITION).astype(np.float64)
    n = len(positions)
    normals = g.accessor(p.attributes.NORMAL).astype(np.float64) if p.attributes.NORMAL is not None else None
    uvs = {}
    for key, index in attributes.items():  # every set, as exchange.gltfasset reads them: --uv-set picks one
        if key.startswith("TEXCOORD_") and key[9:].isdigit():
            st = g.accessor(index).astype(np.float64)
            uvs[int(key[9:])] = np.column_stack([st[:, 0], 1.0 - st[:, 1]])  # glTF's origin is top-left; ours OBJ's
    index = g.accessor(p.indices).reshape(-1) if p.indices is not None else np.arange(n)
    faces = _triangles(index.astype(np.int64), mode)
    if len(faces) and (faces.min() < 0 or faces.max() >= n):
        raise InputError(f"{g.path}: node {node}: face indices out of range")
    targets = p.targets or []
    tpos = np.stack([_target(g, t, "POSITION", n) for t in targets]) if targets else np.zeros((0, n, 3))
    tnrm = None
    if targets and normals is not None:
        tnrm = np.stack([_target(g, t, "NORMAL", n) for t in targets])
    joints = weights = None
    if p.attributes.JOINTS_0 is not None and p.attributes.WEIGHTS_0 is not None:
        joints = g.accessor(p.attributes.JOINTS_0).astype(np.int64)
        weights = g.accessor(p.attributes.WEIGHTS_0).astype(np.float64)
    return Primitive(node, positions, normals, uvs, faces, tpos, tnrm, joints, weights)


def _target(g: GltfFile, target: dict, key: str, n: int) -> np.ndarray:
    index = target.get(key) if isinstance(target, dict) else getattr(target, key, None)
    return np.zeros((n, 3)) if index is None else g.accessor(index).astype(np.float64)


def _triangles(index: np.ndarray, mode: int) -> np.ndarray:
    if mode == TRIANGLES:
        return index[: len(index) // 3 * 3].reshape(-1, 3)
    k = np.arange(max(0, len(index) - 2))
    if mode == TRIANGLE_FAN:
        return np.stack([np.full_like(k, index[0]), index[k + 1], index[k + 2]], axis=1)
    # strips alternate winding: odd triangles swap their first two corners to stay counter-clockwise
    even = (k % 2) == 0
    a = np.where(even, index[k], index[k + 1])
    b = np.where(even, index[k + 1], index[k])
    return np.stack([a, b, index[k + 2]], axis=1)


def _read_skin(g: GltfFile, index: int):
    skin = item(g.path, g.doc.skins, index, "skin")
    for j in skin.joints or []:
        item(g.path, g.doc.nodes, j, f"skin {index}: joint")
    joints = np.asarray(skin.joints or [], dtype=np.int64)
    if skin.inverseBindMatrices is None:
        ibm = np.tile(np.eye(4), (len(joints), 1, 1))
    else:
        ibm = g.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
    if len(ibm) < len(joints):
        raise InputError(f"{g.path}: skin {index} has {len(joints)} joints but {len(ibm)} inverse bind matrices")
    return joints, ibm[: len(joints)]


def _read_clip(g: GltfFile, index: int, a) -> Clip:
    channels, start, end = [], np.inf, -np.inf
    for c in a.channels:
        target = c.target
        if target.node is None or target.path not in ("translation", "rotation", "scale", "weights"):
            continue  # e.g. KHR_animation_pointer targets: nothing we bake moves
        item(g.path, g.doc.nodes, target.node, f"animation {a.name or index}: target node")
        s = item(g.path, a.samplers, c.sampler, f"animation {a.name or index}: sampler")
        times = g.accessor(s.input).reshape(-1).astype(np.float64)
        values = g.accessor(s.output).astype(np.float64)
        interp = s.interpolation or "LINEAR"
        if interp not in ("LINEAR", "STEP", "CUBICSPLINE"):
            raise InputError(f"{g.path}: animation {a.name or index}: unknown interpolation {interp!r}")
        per_key = 3 if interp == "CUBICSPLINE" else 1
        if target.path == "weights":  # a flat list: keys x targets
            values = values.reshape(len(times) * per_key, -1)
        if len(times) == 0 or len(values) != len(times) * per_key:
            raise InputError(f"{g.path}: animation {a.name or index}: sampler {c.sampler} has "
                             f"{len(times)} times and {len(values)} values")
        if not np.isfinite(times).all() or not np.isfinite(values).all():
            raise InputError(f"{g.path}: animation {a.name or index}: sampler {c.sampler} holds NaN or "
                             "infinite times or values")
        if not np.all(np.diff(times) > 0):
            raise InputError(f"{g.path}: animation {a.name or index}: key times do not increase")
        channels.append((int(target.node), target.path, Sampler(times, values, interp, target.path == "rotation")))
        start, end = min(start, times[0]), max(end, times[-1])
    if not channels:
        raise InputError(f"{g.path}: animation {a.name or index} moves nothing")
    return Clip(a.name or f"animation{index}", index, tuple(channels), float(start), float(end))
