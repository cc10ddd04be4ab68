"""glTF animation: a glTF's morph targets, skins and node animations evaluated at a time.

trimesh reads a glTF's rest pose only, so the animation is evaluated here;
`aobake.anim.gltfread` reads the scene with pygltflib. Every pose keeps the rest pose's vertex
and face layout - the flattened concatenation of every triangle primitive under the default
scene, in node traversal order - so one atlas serves every pose.

Rest pose: morph weights 0, the nodes' own transforms, no skinning (the bind shape placed by its
node), which is what trimesh (and so `aobake.exchange.meshfile.read_mesh`) reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..maps import unit
from ..sampling import quaternion_matrix


@dataclass(frozen=True)
class RawMesh:
    """Flattened triangles as a file holds them, before validation (see keyframes.rest_layout).

    vertices : (V, 3) float64
    faces : (F, 3) int64
    normals : (V, 3) float64 or None
    uv : (V, 2) float64 or None
        OBJ convention (v = 0 at the image's bottom): glTF's v is flipped on reading.
    source : str
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    uv: np.ndarray | None
    source: str


@dataclass(frozen=True)
class Pose:
    """Vertex positions (V, 3) float64 and normals (V, 3) float64 or None, in the RawMesh layout."""

    positions: np.ndarray
    normals: np.ndarray | None


@dataclass(frozen=True)
class Sampler:
    """One animation sampler: key `times` (n,), `values` (n, k) - (3n, k) for CUBICSPLINE, as
    in-tangent, value, out-tangent per key - and its interpolation."""

    times: np.ndarray
    values: np.ndarray
    interpolation: str
    rotation: bool = False  # quaternions: slerp (LINEAR) and renormalization

    def at(self, t: float) -> np.ndarray:
        """(k,) value at time t; times outside the keys hold the first or last value."""
        times, n = self.times, len(self.times)
        cubic = self.interpolation == "CUBICSPLINE"
        value = (lambda i: self.values[3 * i + 1]) if cubic else (lambda i: self.values[i])
        if n == 1 or t <= times[0]:
            return unit(value(0)) if self.rotation else value(0).copy()
        if t >= times[-1]:
            return unit(value(n - 1)) if self.rotation else value(n - 1).copy()
        i = int(np.searchsorted(times, t, side="right")) - 1
        dt = times[i + 1] - times[i]
        s = (t - times[i]) / dt
        if self.interpolation == "STEP":
            out = value(i).copy()
        elif cubic:  # glTF spec, appendix C: Hermite spline with tangents scaled by the key gap
            s2, s3 = s * s, s * s * s
            out = ((2 * s3 - 3 * s2 + 1) * value(i) + (s3 - 2 * s2 + s) * dt * self.values[3 * i + 2]
                   + (-2 * s3 + 3 * s2) * value(i + 1) + (s3 - s2) * dt * self.values[3 * (i + 1)])
        elif self.rotation:
            return slerp_quaternion(value(i), value(i + 1), s)
        else:
            out = (1 - s) * value(i) + s * value(i + 1)
        return unit(out) if self.rotation else out


def slerp_quaternion(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """(4,) unit quaternion on the shorter arc from q0 to q1 (x, y, z, w order) at fraction s."""
    q0, q1 = unit(q0), unit(q1)
    d = float(np.dot(q0, q1))
    if d < 0:  # q and -q are one rotation: take the shorter way round
        q1, d = -q1, -d
    if d > 1 - 1e-12:  # nearly equal: the arc is a line to float64 precision
        return unit((1 - s) * q0 + s * q1)
    theta = np.arccos(d)
    return unit((np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta))


def trs_matrix(t, r, s) -> np.ndarray:
    """(4, 4) T * R * S from translation (3,), quaternion (x, y, z, w) and scale (3,)."""
    rot = quaternion_matrix(unit(np.asarray(r, np.float64)))
    m = np.eye(4)
    m[:3, :3] = rot * np.asarray(s, np.float64)[None, :]
    m[:3, 3] = t
    return m



@dataclass(frozen=True)
class Primitive:
    """One triangle primitive of a mesh instance (a node), local coordinates.

    positions (n, 3), normals (n, 3) or None, uvs {set n: (n, 2)} (TEXCOORD_n, OBJ convention),
    faces (m, 3) int64,
    target_positions (T, n, 3), target_normals (T, n, 3) or None,
    joints (n, 4) int64 or None, weights (n, 4) float64 or None.
    """

    node: int
    positions: np.ndarray
    normals: np.ndarray | None
    uvs: dict
    faces: np.ndarray
    target_positions: np.ndarray
    target_normals: np.ndarray | None
    joints: np.ndarray | None
    weights: np.ndarray | None


@dataclass(frozen=True)
class Clip:
    """An animation: channels (node, path, Sampler) and its time range [start, end]."""

    name: str
    index: int
    channels: tuple
    start: float
    end: float


@dataclass
class AnimatedGltf:
    """A glTF scene's triangles with what moves them. Build with `aobake.anim.gltfread.read_gltf`."""

    path: str
    parents: np.ndarray  # (nodes,) int64, -1 for scene roots and nodes outside the scene
    order: list  # nodes of the default scene, parents before children
    local: list  # (4, 4) default local matrix per node
    trs: list  # (t, r, s) default per node, or None where the node has a matrix (not animatable)
    primitives: list
    skins: dict  # node -> (joints (J,) int64, inverse bind matrices (J, 4, 4))
    default_weights: dict  # node -> (T,) morph weights when no animation drives them
    clips: list = field(default_factory=list)

    @property
    def layout(self) -> tuple[int, int]:
        """(vertices, faces) of the flattened mesh."""
        return (sum(len(p.positions) for p in self.primitives), sum(len(p.faces) for p in self.primitives))

    def clip(self, name: str | None) -> Clip:
        """The animation called `name` (or numbered so); None: the first."""
        if not self.clips:
            raise InputError(f"{self.path}: has no animation (bake it with `aobake bake`)")
        if name is None:
            return self.clips[0]
        for c in self.clips:
            if c.name == name or str(c.index) == str(name):
                return c
        names = ", ".join(repr(c.name) for c in self.clips)
        raise InputError(f"{self.path}: no animation {name!r}; it has {names}")

    def rest(self, uv_set: int = 0) -> RawMesh:
        """Morph weights 0, default node transforms, no skinning; TEXCOORD_uv_set as the UVs (None
        where a primitive lacks it)."""
        world = self.world_matrices(self.local)
        parts = [place(p.positions, p.normals, world[p.node]) for p in self.primitives]
        return self._flatten(parts, uv_set)

    def pose(self, t: float, clip: Clip | None) -> Pose:
        """Positions (and normals where the file has them) at time t of `clip` (None: rest
        transforms and default weights)."""
        local, weights = self._animated(t, clip)
        world = self.world_matrices(local)
        joint_mats = {node: world[joints] @ ibm for node, (joints, ibm) in self.skins.items()}
        parts = []
        for p in self.primitives:
            w = weights.get(p.node)
            pos, nrm = morph(p.positions, p.normals, p.target_positions, p.target_normals, w)
            if p.node in joint_mats and p.joints is not None:
                # glTF: a skinned mesh ignores its node's transform; the joints place it
                parts.append(linear_blend_skinning(pos, nrm, p.joints, p.weights, joint_mats[p.node]))
            else:
                parts.append(place(pos, nrm, world[p.node]))
        raw = self._flatten(parts, None)
        return Pose(raw.vertices, raw.normals)

    def world_matrices(self, local: list) -> np.ndarray:
        """(nodes, 4, 4) world matrices of every node (identity for nodes outside the scene)."""
        world = np.tile(np.eye(4), (len(local), 1, 1))
        for n in self.order:
            parent = self.parents[n]
            world[n] = local[n] if parent < 0 else world[parent] @ local[n]
        return world

    def _animated(self, t: float, clip: Clip | None):
        trs = [None if x is None else list(x) for x in self.trs]
        weights = {n: w.copy() for n, w in self.default_weights.items()}
        for node, path, sampler in (clip.channels if clip is not None else ()):
            value = sampler.at(t)
            if path == "weights":
                if node in weights:
                    k = min(len(value), len(weights[node]))
                    weights[node][:k] = value[:k]
            elif trs[node] is not None:
                trs[node][("translation", "rotation", "scale").index(path)] = value
        local = [self.local[n] if x is None else trs_matrix(*x) for n, x in enumerate(trs)]
        return local, weights

    def _flatten(self, parts, uv_set: int | None) -> RawMesh:
        offsets = np.cumsum([0] + [len(p.positions) for p in self.primitives[:-1]])
        vertices = np.concatenate([q[0] for q in parts])
        has_normals = all(q[1] is not None for q in parts)
        normals = np.concatenate([q[1] for q in parts]) if has_normals else None
        faces = np.concatenate([_wind(p, q[2]) + o for p, q, o in zip(self.primitives, parts, offsets)])
        uv = None
        if uv_set is not None and all(uv_set in p.uvs for p in self.primitives):
            uv = np.concatenate([p.uvs[uv_set] for p in self.primitives])
        return RawMesh(vertices, faces, normals, uv, self.path)


def _wind(p: Primitive, flip: bool) -> np.ndarray:
    return p.faces[:, ::-1] if flip else p.faces


def place(positions, normals, matrix):
    """(positions, normals, flipped) under a node's world matrix (normals by inverse transpose)."""
    pos = positions @ matrix[:3, :3].T + matrix[:3, 3]
    nrm = None if normals is None else unit(normals @ np.linalg.inv(matrix[:3, :3]))
    return pos, nrm, bool(np.linalg.det(matrix[:3, :3]) < 0)  # a mirroring node flips winding


def morph(positions, normals, target_positions, target_normals, weights):
    """Base + sum_i w_i * target_i for positions, and for normals (renormalized) when the file has
    normal targets. positions (n, 3), targets (T, n, 3), weights (T,) or None."""
    if weights is None or len(target_positions) == 0:
        return positions, normals
    w = np.asarray(weights, np.float64)[: len(target_positions)]
    pos = positions + np.einsum("t,tnd->nd", w, target_positions[: len(w)])
    if normals is not None and target_normals is not None:
        normals = unit(normals + np.einsum("t,tnd->nd", w, target_normals[: len(w)]))
    return pos, normals


def linear_blend_skinning(positions, normals, joints, weights, joint_matrices):
    """(positions, normals, flipped): sum_k w_k * M[j_k] applied to each vertex.

    positions (n, 3); joints (n, 4) int64; weights (n, 4); joint_matrices (J, 4, 4) = world of
    each joint times its inverse bind matrix. Weights are divided by their sum (exporters round
    them; the glTF spec asks for a sum of 1). Normals go through the blended matrix's cofactor
    (its inverse transpose up to a positive factor when it does not mirror).
    """
    total = weights.sum(axis=1, keepdims=True)
    w = weights / np.where(total > 0, total, 1.0)
    m = np.einsum("nk,nkij->nij", w, joint_matrices[joints])  # (n, 4, 4)
    pos = np.einsum("nij,nj->ni", m[:, :3, :3], positions) + m[:, :3, 3]
    nrm = None
    if normals is not None:
        a = m[:, :3, :3]
        cof = np.stack([np.cross(a[:, 1], a[:, 2]), np.cross(a[:, 2], a[:, 0]), np.cross(a[:, 0], a[:, 1])], axis=1)
        sign = np.sign(np.linalg.det(a))[:, None]
        nrm = unit(sign * np.einsum("nij,nj->ni", cof, normals))  # rows r1 x r2, ...: det * A^-T
    return pos, nrm, False
