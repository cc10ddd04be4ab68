"""Embree occlusion tracing of texel points -> per-point sums.  [edge: embreex]"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .adaptive import binomial_rounds, nested_rounds
from .errors import BackendUnavailable
from .maps import PointSums
from .mesh import Mesh
from .occlusion.clearance import ClearanceScene, cleared_origins
from .occlusion.occluders import OccludingSet, SceneOccluders, describe, falloff_weight, occluding_sets
from .planes import scene_split
from .progress import NULL_PROGRESS
from .sampling import hemisphere_directions
from .surface import OFFSET_REL, Texels, lift_points, repeat_rows

RAYS_PER_CHUNK = 1 << 18  # measured: embreex throughput is flat from 1e4 rays per call up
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


@dataclass(frozen=True)
class TraceStats:
    rays: int
    seconds: float
    embree_seconds: float  # summed over threads: time inside scene.run()
    threads: int
    contact_points: int = 0  # points whose every lift crossed geometry: F = 0, not traced (aobake.occlusion.clearance)
    scene: dict | None = None  # the occluding scene's account (aobake.occlusion.occluders.describe), when it has one
    # the nested rule's per-point error standard deviations (n,): the plan's and the one measured
    # after the last round (aobake.adaptive); None for fixed counts and the binomial rule
    predicted_error: np.ndarray | None = None
    estimated_error: np.ndarray | None = None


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


def occluding_scene(mesh: Mesh, occ: SceneOccluders | None, oset: OccludingSet) -> OcclusionScene:
    """The Embree scene of one OccludingSet: its baked faces of `mesh`, its kept occluder faces
    and the ground, framed by `mesh` (the mesh whose texels are baked). The high-to-low bake
    (aobake.projection) passes other meshes as `parts` to OcclusionScene the same way."""
    parts = [(mesh.vertices, mesh.faces[oset.baked_faces])]
    if occ is not None and len(oset.occluder_faces):
        # only the vertices the kept faces use: a culled scene's vertex buffer stays small too
        used, local = np.unique(occ.faces[oset.occluder_faces], return_inverse=True)
        parts.append((occ.vertices[used], local.reshape(-1, 3)))
    return OcclusionScene(mesh, parts, oset.ground)


def trace(mesh: Mesh, texels: Texels, settings, progress=NULL_PROGRESS, scene: OcclusionScene | None = None,
          occluders: SceneOccluders | None = None):
    """Trace rays for every point; returns (PointSums, TraceStats).

    Fixed budget: `settings.samples` rays per point. With `settings.target_error`, adaptive:
    `settings.min_samples` rays for every point, then (Sobol, stopping 'qmc') one round to each
    point's planned count (aobake.adaptive), or (binomial) rounds that double the count of the
    points whose binomial error is still above the target; at most `settings.samples`.
    A point's rays depend only on (seed, point pixel, sample index) and its count only on its
    band of fine-grid rows, so the result is bit-identical for any thread count, chunking or
    tiling. Ray origins are surface.ray_origins' checked against nearby geometry
    (aobake.occlusion.clearance); points in contact get F = 0 (every sample counted blocked) without rays.

    occluders : the occluding scene beyond the mesh (aobake.occlusion.occluders): occluder meshes, the
        ground, same-mesh groups; traced by trace_occluded. `settings` decide the rest:
        ignore_backfaces, falloff (clear then sums 1 - w per ray, float64) and spread_angle.
    """
    if occluders is not None and scene is None:
        return trace_occluded(mesh, texels, settings, progress, occluders)
    # the lifts are checked (aobake.occlusion.clearance) on a worker as the first round traces; moved points trace again
    split = scene_split(mesh, texels.face, texels.normal) if scene is None else None
    scene = scene or OcclusionScene(mesh)
    clearance = scene.clearance(mesh)
    lifts = lift_points(mesh, texels, clearance.center, clearance.radius, clearance.scale)
    adaptive = settings.target_error is not None
    nested = adaptive and settings.stopping == "qmc" and settings.sampler == "sobol" and settings.samples >= 2
    first_round = min(settings.min_samples, settings.samples) if adaptive else settings.samples
    if nested:  # the pilot's F(n / 2) needs an even count
        first_round = max(2, first_round - first_round % 2)
    progress.start("trace", len(texels) * first_round)
    errors: tuple = (None, None)
    t0 = time.perf_counter()
    pool = ThreadPoolExecutor(max_workers=settings.threads or os.cpu_count() or 1)
    try:
        checking = pool.submit(cleared_origins, mesh, texels, clearance, lifts)
        state = _TraceState(scene, texels, settings, lifts.origin, nested)
        if split is not None:  # points that only part of the mesh can occlude (aobake.planes): the same sums
            state.which, state.scenes = split[0], (scene, *(OcclusionScene(mesh, parts) for parts in split[1]))
        state.run_round(pool, np.arange(len(texels)), first_round, progress)
        origins, contact = checking.result()
        redo = state.move_origins(origins, contact)
        progress.total += len(redo) * first_round
        state.run_round(pool, redo, first_round, progress)
        active = np.flatnonzero(~contact)
        if nested:
            errors = nested_rounds(state, pool, active, first_round, progress)
        elif adaptive:
            binomial_rounds(state, pool, active, first_round, progress)
    finally:
        # on Ctrl-C, drop the queued chunks instead of tracing them all before exiting
        pool.shutdown(wait=True, cancel_futures=True)
    seconds = time.perf_counter() - t0
    progress.finish()
    sums = PointSums(state.clear, state.total, state.direction, texels.normal)
    n_contact = int(contact.sum())  # their totals are `samples`, none traced
    rays = int(state.total.sum()) - n_contact * settings.samples
    return sums, TraceStats(rays, seconds, float(sum(state.embree_time)), state.threads, n_contact,
                            predicted_error=errors[0], estimated_error=errors[1])


def trace_occluded(mesh: Mesh, texels: Texels, settings, progress, occ: SceneOccluders):
    """trace() with an occluding scene: one Embree scene per group of the points (one group
    unless self_occlusion is 'same-mesh'), occluder triangles out of reach culled from each;
    the stats carry the scene's account for the manifest (culled triangles included). The lift
    checks (aobake.occlusion.clearance) are against the baked mesh, one clearance scene for every group."""
    labels = occ.groups[texels.face] if occ.groups is not None else np.zeros(len(texels), np.int64)
    lift = OFFSET_REL * max(mesh.radius, 1e-300)
    sets = occluding_sets(mesh, occ, settings.max_distance, lift, np.unique(labels))
    n = len(texels)
    clear = np.zeros(n, dtype=np.float64 if settings.falloff != "none" else np.int64)
    total = np.zeros(n, dtype=np.int64)
    direction = np.zeros((n, 3), dtype=np.float64)
    rays, seconds, embree, contact, threads = 0, 0.0, 0.0, 0, settings.threads or os.cpu_count() or 1
    errors: list = [np.zeros(n), np.zeros(n)]
    shared: ClearanceScene | None = None
    for oset in sets:
        sel = np.flatnonzero(labels == oset.group)
        scene = occluding_scene(mesh, occ, oset)
        scene._clearance = shared  # the same frame for every group: build the clearance scene once
        part, stats = trace(mesh, texels.subset(sel), settings, progress, scene=scene)
        shared = scene.clearance(mesh)
        clear[sel], total[sel], direction[sel] = part.clear, part.total, part.direction
        for i, e in enumerate((stats.predicted_error, stats.estimated_error)):
            if errors[i] is not None and e is not None:
                errors[i][sel] = e
            else:
                errors[i] = None
        rays, seconds, embree = rays + stats.rays, seconds + stats.seconds, embree + stats.embree_seconds
        contact, threads = contact + stats.contact_points, stats.threads
    return (PointSums(clear, total, direction, texels.normal),
            TraceStats(rays, seconds, embree, threads, contact, scene=describe(occ, sets),
                       predicted_error=errors[0], estimated_error=errors[1]))


class _TraceState:
    """Per-point accumulators of one trace, and the chunked, threaded rounds that fill them."""

    def __init__(self, scene: OcclusionScene, texels: Texels, settings, origins: np.ndarray, nested: bool = False):
        n = len(texels)
        self.scene, self.texels, self.settings, self.origins = scene, texels, settings, origins
        self.which, self.scenes = np.zeros(n, dtype=np.int64), tuple([scene])  # a point traces in scenes[which]
        # with a falloff a ray counts 1 - w(t) as clear: float sums; else exact counts
        self.clear = np.zeros(n, dtype=np.float64 if settings.falloff != "none" else np.int64)
        self.total = np.zeros(n, dtype=np.int64)
        self.direction = np.zeros((n, 3), dtype=np.float64)  # float64 sums cannot drift
        self.threads = settings.threads or os.cpu_count() or 1
        self.embree_time: list[float] = []
        # nested rule: each point's clear sum over the first half of the rays it has traced
        # (its F(n / 2), set by the round that ends at n)
        self.half = np.zeros_like(self.clear) if nested else None

    def move_origins(self, origins: np.ndarray, contact: np.ndarray) -> np.ndarray:
        """Take the checked origins (aobake.occlusion.clearance): the points whose origin moved lose what they
        traced; those in contact count every sample blocked (F = 0) and are not traced. Returns the
        int64 indices of the moved points that are to be traced again."""
        moved = contact | (origins != self.origins).any(axis=1)
        self.origins = origins
        self.clear[moved], self.total[moved], self.direction[moved] = 0, 0, 0.0
        if self.half is not None:
            self.half[moved] = 0
        self.total[contact] = self.settings.samples
        return np.flatnonzero(moved & ~contact)

    def run_round(self, pool, points: np.ndarray, count: int, progress) -> None:
        """Trace `count` more rays for each of `points` (int64 indices, all with equal totals)."""
        self.run_rounds(pool, [(points, count)], progress)

    def run_rounds(self, pool, rounds: list, progress) -> None:
        """Trace rounds [(points, count), ...] (each round's points with equal totals) in one pool
        of chunks, so that no thread waits at a round's end."""
        rounds = [(p, c) for p, c in rounds if len(p) and c > 0]
        if not rounds:
            return
        # chunks of at most RAYS_PER_CHUNK rays and at least 8 per thread, in equal numbers per
        # thread: with big chunks a small bake ends with one thread tracing the last chunk alone
        rays = sum(len(p) * c for p, c in rounds)
        n_chunks = max(-(-rays // RAYS_PER_CHUNK), 8 * self.threads)
        n_chunks = -(-n_chunks // self.threads) * self.threads
        chunk_rays = -(-rays // n_chunks)
        work = []
        for points, count in rounds:
            per_chunk = max(1, chunk_rays // count)
            for sub in (points[self.which[points] == k] for k in range(len(self.scenes))):  # one scene a chunk
                work += [(sub[s:s + per_chunk], count) for s in range(0, len(sub), per_chunk)]
        for _ in pool.map(lambda w: self._chunk(w[0], w[1], progress), work):
            pass

    def _chunk(self, idx: np.ndarray, count: int, progress) -> None:
        t, s = self.texels, self.settings
        first = int(self.total[idx[0]])
        dirs = hemisphere_directions(t.normal[idx], t.pixel[idx], count, s.sampler, s.weighting, s.seed, first,
                                     spread=s.spread_angle)
        o = repeat_rows(self.origins[idx], count)
        t0 = time.perf_counter()
        ok = self._clear(self.scenes[self.which[idx[0]]], o, dirs.reshape(-1, 3)).reshape(len(idx), count)
        self.embree_time.append(time.perf_counter() - t0)
        mid = (first + count) // 2 - first  # rays of this round within the first half of the point's total
        if self.half is not None and mid >= 0:
            self.half[idx] = self.clear[idx] + ok[:, :mid].sum(axis=1)
        self.clear[idx] += ok.sum(axis=1)
        self.total[idx] += count
        if s.bent_normal:
            # a chunk's sum (at most `samples` unit vectors) in float32, the running total in float64
            self.direction[idx] += np.matmul(ok.astype(np.float32)[:, None, :], dirs)[:, 0, :]
        progress.advance(len(idx) * count)

    def _clear(self, scene: OcclusionScene, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(n,) what each ray counts as unoccluded: bool, or 1 - w(t) with a falloff."""
        s = self.settings
        if s.falloff == "none":
            return scene.unoccluded(origins, directions, s.max_distance, s.ignore_backfaces)
        t = scene.hit_distance(origins, directions, s.max_distance, s.ignore_backfaces)
        return 1.0 - falloff_weight(t, s.max_distance, s.falloff)
