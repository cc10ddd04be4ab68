"""The Embree scene of a mesh, and the one per-process cache of them.  [edge: embreex]

The adapter owns the backend (trimesh's ray_pyembree): callers use OcclusionScene's methods,
never embreex's. Building a scene is not free: embreex copies vertices and faces in a Python
loop (about 1.3 us a triangle here: 0.09 s for the bunny's 69,451, about 1.3 s for a million)
before Embree builds its BVH, so `shared_scene` keeps the last SCENE_CACHE_SIZE scenes of this
process by their mesh's content: texture sets, UDIM tiles, a bake's preview and reference, a
Dask worker's tiles and a library user's re-bakes of one mesh build it once.
"""

from __future__ import annotations

import math
import threading
from collections import Counter, OrderedDict
from dataclasses import dataclass

import numpy as np

from .errors import BackendUnavailable
from .mesh import Mesh
from .occlusion.clearance import ClearanceScene
from .surface import OFFSET_REL

UNSCALED_RADII = 2.0**20  # scenes of radius 2^-20 ... 2^20 trace in their own units (see frame_scale)
# Embree's robust (watertight) triangle test costs a third of the OCCLUDED rate here (bunny, one
# thread: 5.6 -> 7.6 Mrays/s). Without it, rays that graze an edge within float32 rounding can
# pass between its two triangles: 1 in 10^7 of the AO rays of the shared meshes at 256 rays per
# texel (Cornell box 4 of 13 M, teapot 1 of 10 M, bunny, spot and fandisk none), one ray at one
# texel each time, far under the estimator's noise. Rays aimed exactly at vertices and edges do leak
# (8% of them on an icosphere), so single first-hit queries whose miss is a visible hole (the
# high-to-low projection) ask for the robust test.
ROBUST_OCCLUSION = False


@dataclass(frozen=True)
class Hits:
    """First hits of n rays.

    face : (n,) int64           mesh face hit, -1 for a miss
    bary : (n, 3) float32       barycentrics of the hit point in its face (1 - u - v, u, v)
    distance : (n,) float32     ray parameter of the hit (unit directions: the distance)
    geo_normal : (n, 3) float32 unnormalized geometric normal of the face hit (Embree's Ng)
    """

    face: np.ndarray
    bary: np.ndarray
    distance: np.ndarray
    geo_normal: np.ndarray




def frame_scale(radius: float) -> float:
    """The power of two recentred coordinates are multiplied by before they become float32.

    1 for radii within [1 / UNSCALED_RADII, UNSCALED_RADII], else 2^-round(log2 radius), which
    brings the radius to about 1. Embree multiplies float32 coordinates together: they overflowed
    for spot scaled by 1.7e14 (F off by 0.05 on average) and sank into denormals at 1.7e-12;
    a power of two scales exactly, so F is the same bit for bit at every scale float64 holds.
    """
    if 1.0 / UNSCALED_RADII <= radius <= UNSCALED_RADII:
        return 1.0
    return float(2.0 ** -round(math.log2(radius)))


class OcclusionScene:
    """An Embree scene of a mesh, recentred: embree works in float32, so coordinates are made
    relative to the bounding-box centre to keep their low bits, and scaled by `scale`
    (frame_scale) so that their products stay in float32's range. Ray origins given to it are in
    this frame, (x - center) * scale, as surface.ray_origins(..., scene.scale) makes them.

    The baked mesh `mesh` frames the scene (its centre, radius and scale: where rays start and how
    far they are lifted); what occludes may be other triangles:

    parts : list of (vertices (V, 3) float64, faces (T, 3) int64), or None
        The triangles that occlude (world space); None: the mesh's own. One Embree geometry each.
    ground : float or None
        Height of a solid ground half-space y <= ground (world space), tested exactly.
    robust : Embree's watertight triangle test (see ROBUST_OCCLUSION).
    """

    def __init__(self, mesh: Mesh, parts=None, ground: float | None = None, robust: bool = ROBUST_OCCLUSION):
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise BackendUnavailable(f"embreex is not installed ({exc}); run `make install`") from None
        self.center = mesh.center
        self.radius = max(mesh.radius, 1e-300)
        self.scale = frame_scale(self.radius)
        self.scene = rtcore_scene.EmbreeScene(robust=robust)
        self.triangles = 0
        self.whole_mesh = parts is None  # its triangles are exactly the mesh's: it can check the lifts
        for part_vertices, part_faces in ([(mesh.vertices, mesh.faces)] if parts is None else parts):
            if len(part_faces):
                vertices = ((part_vertices - self.center) * self.scale).astype(np.float32)
                TriangleMesh(self.scene, vertices, part_faces.astype(np.int32))
                self.triangles += len(part_faces)
        # the ground's height in this frame
        self.ground = None if ground is None else (float(ground) - float(self.center[1])) * self.scale
        self._clearance: ClearanceScene | None = None

    def clearance(self, mesh: Mesh) -> ClearanceScene:
        """The scene that checks ray-origin lifts (aobake.occlusion.clearance), built on first use and kept
        with this scene (a worker tracing many tiles builds it once)."""
        if self._clearance is None:
            self._clearance = ClearanceScene(mesh, self.center, self.radius, self.scale,
                                             self.scene if self.whole_mesh else None)
        return self._clearance

    def frame(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) float32: object-space points in this scene's frame, (x - center) * scale."""
        return ((np.asarray(points, dtype=np.float64) - self.center) * self.scale).astype(np.float32)

    def unoccluded(self, origins: np.ndarray, directions: np.ndarray, tfar: float,
                   ignore_backfaces: bool = False) -> np.ndarray:
        """(n,) bool: rays (float32 origins in this scene's frame) that reach tfar (scene units) without a hit.

        ignore_backfaces : a triangle met from its back passes the ray (hit_distance); without
            it, one OCCLUDED query, which cannot tell the sides apart but is faster.
        """
        if ignore_backfaces:
            return ~np.isfinite(self.hit_distance(origins, directions, tfar, ignore_backfaces=True))
        if self.triangles:
            dists = None if math.isinf(tfar) else np.full(len(origins), tfar * self.scale, dtype=np.float32)
            hit = self.scene.run(origins, directions, dists=dists, query="OCCLUDED")
            clear = hit == -1  # embreex: 0 = occluded, -1 = clear
        else:
            clear = np.ones(len(origins), dtype=bool)
        if self.ground is not None:
            clear &= ~(self.ground_distance(origins, directions) < tfar * self.scale)
        return clear

    def hit_distance(self, origins: np.ndarray, directions: np.ndarray, tfar: float,
                     ignore_backfaces: bool = False) -> np.ndarray:
        """(n,) float64 distance (scene units) along each ray (float32 origins in this scene's
        frame) to the first occluding surface closer than tfar (scene units); inf where none is.

        With ignore_backfaces, a hit on a triangle's back (the ray runs along its winding's
        normal, Embree's Ng) is passed: the ray is traced again from a lift (OFFSET_REL x radius)
        past it, with what is left of tfar, until it meets a front face, tfar or nothing. Each
        pass leaves one triangle behind (a ray crosses a plane once), so a ray still going after
        as many passes as the scene has triangles can only be re-hitting one through float32
        rounding: it counts as blocked there, never as open.
        """
        n = len(origins)
        out = np.full(n, np.inf)  # in this frame's units until the end
        far = tfar * self.scale
        if self.triangles:
            step = OFFSET_REL * self.radius * self.scale
            d64 = directions.astype(np.float64)
            travelled = np.zeros(n)
            active = np.arange(n)
            o = origins
            for _ in range(self.triangles + 2):
                left = far - travelled[active]
                dists = None if math.isinf(far) else left.astype(np.float32)
                r = self.scene.run(np.ascontiguousarray(o, dtype=np.float32), directions[active], dists=dists,
                                   query="INTERSECT", output=1)
                hit = r["primID"] != -1
                t = r["tfar"].astype(np.float64)
                back = np.zeros(len(active), dtype=bool)
                if ignore_backfaces:
                    back = hit & (np.einsum("nd,nd->n", r["Ng"].astype(np.float64), d64[active]) > 0)
                front = hit & ~back
                out[active[front]] = travelled[active[front]] + t[front]
                again = active[back]
                travelled[again] += t[back] + step
                again = again[travelled[again] < far]
                if not len(again):
                    break
                active = again
                o = origins[active].astype(np.float64) + travelled[active, None] * d64[active]
            else:
                out[active] = travelled[active]
        if self.ground is not None:
            out = np.minimum(out, self.ground_distance(origins, directions))
        out[out >= far] = np.inf
        return out / self.scale

    def ground_distance(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(n,) float64 distance (this frame's units) to the ground half-space y <= ground: 0 from
        inside it (it is solid, not a triangle, so ignore_backfaces does not open it),
        (y - ground) / -d_y for rays from above heading down, inf otherwise."""
        assert self.ground is not None
        y = origins[:, 1].astype(np.float64) - self.ground
        dy = directions[:, 1].astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where((y >= 0) & (dy < 0), y / -dy, np.inf)
        t[y < 0] = 0.0
        return t

    def first_hits(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """The nearest surface along each ray: origins (n, 3) in this scene's frame (see `frame`),
        directions (n, 3); both float32. Distances are in scene units."""
        hit = self.scene.run(np.ascontiguousarray(origins, dtype=np.float32),
                             np.ascontiguousarray(directions, dtype=np.float32), output=1)
        u, v = np.asarray(hit["u"]), np.asarray(hit["v"])
        return Hits(np.asarray(hit["primID"]).astype(np.int64), np.column_stack([1 - u - v, u, v]),
                    np.asarray(hit["tfar"]) / np.float32(self.scale), np.asarray(hit["Ng"]))


SCENE_CACHE_SIZE = 2  # scenes kept per process: a bake's mesh and one more (a batch rarely interleaves more)
_SCENES: OrderedDict[tuple[str, bool], OcclusionScene] = OrderedDict()  # most recent last
_SCENES_LOCK = threading.Lock()  # threads (a Dask worker's tasks) build a scene once, not once each
SCENE_BUILDS: Counter = Counter()  # mesh key -> scenes built in this process (the tests read it)


def mesh_key(mesh: Mesh) -> str:
    """Content hash of what an Embree scene is built from (vertices and faces), once per Mesh."""
    return mesh.geometry_key


def shared_scene(mesh: Mesh, robust: bool = ROBUST_OCCLUSION, key: str | None = None) -> tuple[OcclusionScene, bool]:
    """(this process's OcclusionScene of the whole `mesh`, whether it was built now). Kept by
    the mesh's content (mesh_key, or `key` when the caller has it), so an equal mesh loaded
    again finds it too; at most SCENE_CACHE_SIZE are kept, the least recently used dropped.
    A scene is read-only once built (Embree's queries are thread-safe), so sharing it changes
    no result."""
    key = key or mesh_key(mesh)
    with _SCENES_LOCK:
        scene = _SCENES.get((key, robust))
        built = scene is None
        if scene is None:
            scene = _SCENES[key, robust] = OcclusionScene(mesh, robust=robust)
            SCENE_BUILDS[key] += 1
            while len(_SCENES) > SCENE_CACHE_SIZE:
                _SCENES.popitem(last=False)
        _SCENES.move_to_end((key, robust))
        return scene, built


def forget_scenes() -> None:
    """Drop every kept scene (memory; a benchmark's cold start)."""
    with _SCENES_LOCK:
        _SCENES.clear()
