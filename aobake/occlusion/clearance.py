"""Ray origins on the near side of nearby geometry: each lift off the surface checked by a ray.  [edge: embreex]

surface.ray_origins lifts a surface point twice: onto the smooth surface its vertex normals
describe (the shadow-terminator offset), then 1e-5 x the scene radius along the face normal.
At a resting contact either lift can end behind the other object. An icosphere standing on
one vertex had the origins of the six faces round that vertex pushed through the floor, and
their downward rays saw the open space under it (F = 1 where F is about 0.01); a box's bottom,
coplanar with the floor, was lifted through it.

So every lift is checked by one ray along it, from the surface point to the origin, in a
clearance scene: the mesh with every triangle moved back along its own normal by SHRINK_REL x
the radius. The point's own face is then behind the ray's start and cannot be hit; geometry the
lift passes through is hit, and so is a face coplanar with the own face that faces the other way
(the box's bottom on the floor, which a segment starting on the surface could not otherwise tell
from a clear lift: the two faces tie at distance 0). Candidates, first clear wins: the full lift,
the face-normal lift alone, a tenth of it. A point that none clears is in contact: its F is 0
(the limit of two facing surfaces as the gap between them closes), with no rays.

Faces that are reversed duplicates of each other (a double-sided sheet modelled as two
triangles on the same corners) stay out of the clearance scene: they are one sheet seen from
its two sides, not two objects in contact. Closed shells thinner than SHRINK_REL x the radius
read as contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import Mesh, weld_index
from ..surface import OFFSET_REL, ORIGIN_CHUNK, Texels, lift_parts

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


class ClearanceScene:
    """Embree scenes of the mesh with every triangle moved back by SHRINK_REL x radius (one scene
    per lift side, built on first use), in the frame of trace.OcclusionScene: (x - center) * scale."""

    def __init__(self, mesh: Mesh, center: np.ndarray, radius: float, scale: float = 1.0):
        self.center = np.asarray(center, dtype=np.float64)
        self.radius = float(radius)
        self.scale = float(scale)
        self.shrink = SHRINK_REL * self.radius * self.scale  # in the scene's frame
        self._mesh = mesh
        self._keep: np.ndarray | None = None
        self._scenes: dict[int, object] = {}

    @property
    def keep(self) -> np.ndarray:
        """(F,) bool: the faces in the scene, all but the reversed duplicates (found on first use)."""
        if self._keep is None:
            self._keep = ~reversed_duplicate_faces(self._mesh)
        return self._keep

    def _scene(self, side: int):
        """Scene whose triangles moved by -side x shrink along their normals: behind points lifted to `side`."""
        if side not in self._scenes:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            mesh = self._mesh
            faces = mesh.faces[self.keep]
            normals = mesh.face_normals()[self.keep]
            tri = (mesh.vertices[faces] - self.center) * self.scale - (side * self.shrink) * normals[:, None, :]
            scene = rtcore_scene.EmbreeScene(robust=True)  # a lift must not slip between two triangles
            TriangleMesh(scene, np.ascontiguousarray(tri, dtype=np.float32))
            self._scenes[side] = scene
        return self._scenes[side]

    def clear(self, start: np.ndarray, end: np.ndarray, side: np.ndarray) -> np.ndarray:
        """(n,) bool: segments start -> end (float32, the scene's frame) that reach one shrink past `end`
        without a hit. side : (n,) +1 or -1, the side of its face each point is lifted to."""
        out = np.ones(len(start), dtype=bool)
        if not self.keep.any():
            return out
        d = end.astype(np.float64) - start.astype(np.float64)
        length = np.linalg.norm(d, axis=1)
        direction = (d / np.maximum(length, 1e-300)[:, None]).astype(np.float32)
        tfar = (length + self.shrink).astype(np.float32)
        for s in (1, -1):
            sel = np.flatnonzero(side == s)
            if len(sel):
                hit = self._scene(s).run(np.ascontiguousarray(start[sel]), np.ascontiguousarray(direction[sel]),
                                         dists=np.ascontiguousarray(tfar[sel]), query="OCCLUDED")
                out[sel] = hit == -1  # embreex: 0 = occluded, -1 = clear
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


@dataclass(frozen=True)
class Lifts:
    """The preferred ray origin of each point and what its check needs, in a scene's frame.

    origin : (n, 3) float32  surface.ray_origins' origins (smooth-surface lift + face-normal lift)
    start : (n, 3) float32   the surface points the lifts start from (moved off their edges)
    side : (n,) int8         +1 or -1: the side of its face each point is lifted to
    """

    origin: np.ndarray
    start: np.ndarray
    side: np.ndarray


def lift_points(mesh: Mesh, texels: Texels, center: np.ndarray, radius: float, scale: float = 1.0) -> Lifts:
    """The Lifts of the texels' points in the frame (x - center) * scale; the origins are
    surface.ray_origins' to the bit."""
    n = len(texels)
    origin = np.empty((n, 3), dtype=np.float32)
    start = np.empty((n, 3), dtype=np.float32)
    side = np.empty(n, dtype=np.int8)
    lift_length = OFFSET_REL * radius
    for s in range(0, n, ORIGIN_CHUNK):  # the (n, 3, 3) temporaries stay bounded
        sl = slice(s, min(s + ORIGIN_CHUNK, n))
        begin, lift_dir, smooth = lift_parts(mesh, texels.face[sl], texels.bary[sl], texels.position[sl],
                                             texels.normal[sl], texels.geo_normal[sl], lift_length)
        origin[sl] = ((smooth - center + lift_length * lift_dir) * scale).astype(np.float32)
        start[sl] = ((begin - center) * scale).astype(np.float32)
        side[sl] = np.where(np.einsum("nd,nd->n", lift_dir, texels.geo_normal[sl]) < 0, -1, 1)
    return Lifts(origin, start, side)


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
    for s in range(0, len(failed), ORIGIN_CHUNK):
        idx = failed[s:s + ORIGIN_CHUNK]
        lift_length = OFFSET_REL * clearance.radius
        begin, lift_dir, _ = lift_parts(mesh, texels.face[idx], texels.bary[idx], texels.position[idx],
                                        texels.normal[idx], texels.geo_normal[idx], lift_length)
        fallbacks = [((begin - center + k * lift_length * lift_dir) * scale).astype(np.float32) for k in FALLBACK_LIFTS]
        origins[idx], contact[idx] = first_clear(clearance, lifts.start[idx], fallbacks, lifts.side[idx])
    return origins, contact
