"""Ray origins on the near side of nearby geometry: each lift off the surface checked by a ray.  [edge: embreex]

surface.ray_origins lifts a surface point twice: onto the smooth surface its vertex normals
describe (the shadow-terminator offset), then 1e-5 x the scene radius along the face normal.
At a resting contact either lift can end behind the other object. An icosphere standing on
one vertex had the origins of the six faces round that vertex pushed through the floor, and
their downward rays saw the open space under it (F = 1 where F is about 0.01); a box's bottom,
coplanar with the floor, was lifted through it.

So every lift is checked, in two stages, in the frame of trace.OcclusionScene:
(1) a ray from just past the origin back along the lift, in a scene of the mesh as it is (the
trace's own scene when it has one), stopping SHRINK_REL x the radius short of the surface point:
geometry the lift passes through is hit; the point's own face is beyond the ray's end.
(2) what (1) cannot see, a face within SHRINK_REL x radius of the point's plane that faces the
other way (the box's bottom on the floor, coplanar with it: the two faces tie at distance 0), is
found among the faces whose plane is another face's, turned round (opposite_coplanar_faces): the
segment from the point to the origin is traced in a scene of those faces only, each moved back
along its own normal by SHRINK_REL x radius, so the point's own face is behind the segment's start
and the other face across it. Candidates, first clear wins: the full lift, the face-normal lift
alone, a tenth of it. A point that none clears is in contact: its F is 0 (the limit of two facing
surfaces as the gap between them closes), with no rays.

Faces that are reversed duplicates of each other (a double-sided sheet modelled as two
triangles on the same corners) stay out of the second stage: they are one sheet seen from its
two sides, not two objects in contact. Closed shells thinner than SHRINK_REL x the radius read
as contact.
"""

from __future__ import annotations

import numpy as np

from ..mesh import Mesh
from ..sampling import mix64
from ..surface import OFFSET_REL, ORIGIN_CHUNK, Lifts, Texels, lift_parts, lift_points
from ..topology import weld_index

SHRINK_REL = 1e-6  # x radius: 8 float32 ulps of recentred coordinates, a tenth of the smallest lift
FALLBACK_LIFTS = (1.0, 0.1)  # face-normal lifts tried after the full one, in units of the standard lift


def reversed_duplicate_faces(mesh: Mesh) -> np.ndarray:
    """(F,) bool: faces whose three corner positions are another face's in the opposite winding
    (and faces with a repeated corner, which have no area to hit)."""
    f = weld_index(mesh.vertices)[mesh.faces]
    corners = np.sort(f, axis=1)
    n = int(corners[:, 2].max()) + 1 if len(f) else 1
    # the winding: corners in ascending cyclic order (a rotation of the sorted three) or not
    ascending = ((f[:, 0] < f[:, 1]).astype(np.int8) + (f[:, 1] < f[:, 2]) + (f[:, 2] < f[:, 0])) == 2
    if n < 1 << 20:  # corners and winding in one int64: a sorted 1-D search, not np.unique over rows
        code = (corners[:, 0] * n + corners[:, 1]) * n + corners[:, 2]
        keys = np.sort(code * 2 + ascending)
        partner = code * 2 + ~ascending
        found = keys[np.minimum(np.searchsorted(keys, partner), len(keys) - 1)] == partner
    else:
        rows = np.column_stack([corners, ascending])
        _, ids = np.unique(np.concatenate([rows, np.column_stack([corners, ~ascending])]), axis=0,
                           return_inverse=True)
        ids = ids.reshape(-1)
        found = np.isin(ids[len(f):], ids[:len(f)])
    return found | (corners[:, 0] == corners[:, 1]) | (corners[:, 1] == corners[:, 2])


def opposite_coplanar_faces(mesh: Mesh, tol: float) -> np.ndarray:
    """(F,) bool: faces whose plane is, within `tol` (object units) in offset and 1e-5 in normal,
    the plane of another face facing the other way. Planes are binned (normal to 1e-5, offset to
    2 tol, on two grids half a bin apart, so planes closer than tol share a bin in one of them);
    faces of a bin holding both orientations are marked."""
    n = mesh.face_normals()
    if not len(n):
        return np.zeros(0, dtype=bool)
    offset = np.einsum("fd,fd->f", n, mesh.vertices[mesh.faces[:, 0]] - mesh.center)
    # one of each pair of opposite normals is "up" (a plane through 0 splits them); flip the others
    up = n @ np.array([1.0, 3.1e-3, 1.7e-6]) >= 0
    sign = np.where(up, 1.0, -1.0)
    normal_bin = np.round(sign[:, None] * n * 1e5).astype(np.int64)
    out = np.zeros(len(n), dtype=bool)
    for shift in (0.0, 0.5):
        offset_bin = np.floor(sign * offset / (2.0 * tol) + shift).astype(np.int64)
        key = mix64(mix64(mix64(normal_bin[:, 0].astype(np.uint64)) ^ normal_bin[:, 1].astype(np.uint64))
                    ^ normal_bin[:, 2].astype(np.uint64)) ^ offset_bin.astype(np.uint64)
        _, group = np.unique(key, return_inverse=True)
        group = group.reshape(-1)
        both = (np.bincount(group, weights=up) > 0) & (np.bincount(group, weights=~up) > 0)
        out |= both[group]
    return out


class ClearanceScene:
    """The scenes that check lifts, in the frame of trace.OcclusionScene: (x - center) * scale.

    mesh_scene : an embreex scene of exactly the mesh's faces in this frame (the trace's own),
        or None: one is built on first use.
    """

    def __init__(self, mesh: Mesh, center: np.ndarray, radius: float, scale: float = 1.0, mesh_scene=None):
        self.center = np.asarray(center, dtype=np.float64)
        self.radius = float(radius)
        self.scale = float(scale)
        self.shrink = SHRINK_REL * self.radius * self.scale  # in the scene's frame
        self._mesh = mesh
        self._mesh_scene = mesh_scene
        self._pairs: np.ndarray | None = None
        self._scenes: dict[int, object] = {}

    @property
    def pair_faces(self) -> np.ndarray:
        """(F,) bool: the second stage's faces: opposite_coplanar_faces within 2 shrinks (object
        units), less the reversed duplicates (found on first use)."""
        if self._pairs is None:
            pairs = opposite_coplanar_faces(self._mesh, 2.0 * SHRINK_REL * self.radius)
            if pairs.any():
                pairs &= ~reversed_duplicate_faces(self._mesh)
            self._pairs = pairs
        return self._pairs

    def _whole(self):
        """The first stage's scene: the mesh as it is."""
        if self._mesh_scene is None:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            mesh = self._mesh
            self._mesh_scene = rtcore_scene.EmbreeScene(robust=True)  # a lift must not slip between two triangles
            TriangleMesh(self._mesh_scene, ((mesh.vertices - self.center) * self.scale).astype(np.float32),
                         mesh.faces.astype(np.int32))
        return self._mesh_scene

    def _scene(self, side: int):
        """The second stage's faces moved by -side x shrink along their normals: behind points lifted to `side`."""
        if side not in self._scenes:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            mesh = self._mesh
            faces = mesh.faces[self.pair_faces]
            normals = mesh.face_normals()[self.pair_faces]
            tri = (mesh.vertices[faces] - self.center) * self.scale - (side * self.shrink) * normals[:, None, :]
            scene = rtcore_scene.EmbreeScene(robust=True)
            TriangleMesh(scene, np.ascontiguousarray(tri, dtype=np.float32))
            self._scenes[side] = scene
        return self._scenes[side]

    def clear(self, start: np.ndarray, end: np.ndarray, side: np.ndarray) -> np.ndarray:
        """(n,) bool: lifts start -> end (float32, the scene's frame) that cross no geometry: nothing
        between one shrink past `end` and one shrink short of `start` (the mesh as it is), and no
        opposite coplanar face at `start` (the second stage). side : (n,) +1 or -1, the side of its
        face each point is lifted to."""
        out = np.ones(len(start), dtype=bool)
        if not len(self._mesh.faces) or not len(start):
            return out
        d = end.astype(np.float64) - start.astype(np.float64)
        length = np.linalg.norm(d, axis=1)
        u = d / np.maximum(length, 1e-300)[:, None]
        back = np.ascontiguousarray(-u, dtype=np.float32)
        # first stage: from one shrink past the origin back towards the point, stopping one shrink
        # short of it (float32 rounding of the own face's distance is far below a shrink)
        hit = self._whole().run((end.astype(np.float64) + self.shrink * u).astype(np.float32), back,
                                dists=length.astype(np.float32), query="OCCLUDED")
        out &= hit == -1  # embreex: 0 = occluded, -1 = clear
        if self.pair_faces.any():
            direction = np.ascontiguousarray(u, dtype=np.float32)
            tfar = (length + self.shrink).astype(np.float32)
            for s in (1, -1):
                sel = np.flatnonzero((side == s) & out)
                if len(sel):
                    hit = self._scene(s).run(np.ascontiguousarray(start[sel]), direction[sel],
                                             dists=np.ascontiguousarray(tfar[sel]), query="OCCLUDED")
                    out[sel] = hit == -1
        return out


def first_clear(clearance: ClearanceScene, start: np.ndarray, candidates, side: np.ndarray):
    """Each point's first candidate origin whose lift from `start` is clear.

    start : (n, 3) float32 surface points in the scene's frame; candidates : sequence of (n, 3) float32
    origins, preferred first; side : (n,) +1 or -1.
    Returns (origins (n, 3) float32, contact (n,) bool: no candidate is clear; their origin is
    the last candidate, and they are not to be traced).
    """
    origins = np.array(candidates[-1], dtype=np.float32)
    todo = np.arange(len(start))
    for cand in candidates:
        if not len(todo):
            break
        ok = clearance.clear(start[todo], cand[todo], side[todo])
        origins[todo[ok]] = cand[todo[ok]]
        todo = todo[~ok]
    contact = np.zeros(len(start), dtype=bool)
    contact[todo] = True
    return origins, contact


def cleared_origins(mesh: Mesh, texels: Texels, clearance: ClearanceScene,
                    lifts: Lifts | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(origins (n, 3) float32 in the clearance scene's frame, contact (n,) bool): ray_origins'
    origins where the lift to them crosses no geometry, else the first clear of the face-normal
    lifts FALLBACK_LIFTS x OFFSET_REL x radius; `contact` marks points none of them clears, which
    must not be traced (their F is 0).

    lifts : the points' lift_points in the clearance scene's frame, when the caller has them.
    """
    center, scale = clearance.center, clearance.scale
    lifts = lifts or lift_points(mesh, texels, center, clearance.radius, scale)
    origins = lifts.origin.copy()
    contact = np.zeros(len(texels), dtype=bool)
    failed = np.flatnonzero(~clearance.clear(lifts.start, lifts.origin, lifts.side))
    lift_length = OFFSET_REL * clearance.radius
    for s in range(0, len(failed), ORIGIN_CHUNK):
        idx = failed[s:s + ORIGIN_CHUNK]
        begin, lift_dir, _ = lift_parts(mesh, texels.face[idx], texels.bary[idx], texels.position[idx],
                                        texels.normal[idx], texels.geo_normal[idx], lift_length)
        fallbacks = [((begin - center + k * lift_length * lift_dir) * scale).astype(np.float32) for k in FALLBACK_LIFTS]
        origins[idx], contact[idx] = first_clear(clearance, lifts.start[idx], fallbacks, lifts.side[idx])
    return origins, contact
