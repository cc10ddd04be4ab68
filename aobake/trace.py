"""Embree occlusion tracing of texel points -> per-point sums.  [edge: embreex]"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .adaptive import binomial_rounds, nested_rounds
from .embreescene import ROBUST_OCCLUSION, UNSCALED_RADII, Hits, OcclusionScene, frame_scale, shared_scene
from .maps import PointSums
from .mesh import Mesh
from .occlusion.clearance import ClearanceScene, cleared_origins
from .occlusion.occluders import OccludingSet, SceneOccluders, describe, falloff_weight, occluding_sets
from .planes import scene_split
from .progress import NULL_PROGRESS
from .sampling import hemisphere_directions, mean_cosine
from .surface import OFFSET_REL, Texels, lift_points, repeat_rows

__all__ = ["ROBUST_OCCLUSION", "UNSCALED_RADII", "Hits", "OcclusionScene", "TraceStats", "frame_scale", "trace"]

RAYS_PER_CHUNK = 1 << 18  # measured: embreex throughput is flat from 1e4 rays per call up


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
    scene = scene or shared_scene(mesh)[0]
    clearance = scene.clearance(mesh)
    lifts = lift_points(mesh, texels, clearance.center, clearance.radius, clearance.scale)
    adaptive = settings.target_error is not None
    nested = adaptive and settings.stopping == "qmc" and settings.point_set == "sobol" and settings.samples >= 2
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


def bent_sums(ok: np.ndarray, dirs: np.ndarray, normal: np.ndarray, mean_cos: float, cleared: np.ndarray) -> np.ndarray:
    """(m, 3) float64 each point's sum of its unoccluded directions over one chunk's rays, with the
    point set's own error taken out: sum ok w - F (sum w - count mu), where ok (m, count) is what
    each ray counts as clear, cleared (m,) its row sums, dirs (m, count, 3) the rays, F = cleared /
    count and mu = mean_cos x its normal (m, 3) the mean direction of the sampling density (sum w -
    count mu has mean 0: each sample is uniform). Where every ray is clear the sum is count mu exactly, so an
    open texel's B is its normal; where none is, nothing is subtracted. A lattice's points have a
    first moment off by about 1/count (the shift of the radius wraps): on the teapot at 32 rays
    B's mean angle error was 2.3 degrees without the correction, 1.1 with it, and Sobol's 1.3 (1.2
    with it); the Cornell box, whose texels are mostly half occluded, gains little (5.5 -> 5.4)."""
    both = np.empty((ok.shape[0], 2, ok.shape[1]), dtype=np.float32)
    both[:, 0] = ok
    both[:, 1] = 1.0
    sums = np.matmul(both, dirs).astype(np.float64)  # a chunk's sums in float32, the running total in float64
    F = (cleared / ok.shape[1])[:, None]
    return sums[:, 0] - F * (sums[:, 1] - (ok.shape[1] * mean_cos) * normal)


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
        dirs = hemisphere_directions(t.normal[idx], t.pixel[idx], count, s.point_set, s.weighting, s.seed, first,
                                     spread=s.spread_angle)
        o = repeat_rows(self.origins[idx], count)
        t0 = time.perf_counter()
        ok = self._clear(self.scenes[self.which[idx[0]]], o, dirs.reshape(-1, 3)).reshape(len(idx), count)
        self.embree_time.append(time.perf_counter() - t0)
        mid = (first + count) // 2 - first  # rays of this round within the first half of the point's total
        if self.half is not None and mid >= 0:
            self.half[idx] = self.clear[idx] + ok[:, :mid].sum(axis=1)
        cleared = ok.sum(axis=1)
        self.clear[idx] += cleared
        self.total[idx] += count
        if s.bent_normal:
            self.direction[idx] += bent_sums(ok, dirs, t.normal[idx], mean_cosine(s.weighting, s.spread_angle), cleared)
        progress.advance(len(idx) * count)

    def _clear(self, scene: OcclusionScene, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(n,) what each ray counts as unoccluded: bool, or 1 - w(t) with a falloff."""
        s = self.settings
        if s.falloff == "none":
            return scene.unoccluded(origins, directions, s.max_distance, s.ignore_backfaces)
        t = scene.hit_distance(origins, directions, s.max_distance, s.ignore_backfaces)
        return 1.0 - falloff_weight(t, s.max_distance, s.falloff)
