"""Embree occlusion tracing of texel points -> per-point sums.  [edge: embreex]"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .errors import BackendUnavailable
from .maps import PointSums
from .mesh import Mesh
from .raster import Texels
from .sampling import hemisphere_directions

ORIGIN_CHUNK = 1 << 20  # points per block of ray_origins' set-up arrays
RAYS_PER_CHUNK = 1 << 18  # measured: embreex throughput is flat from 1e4 rays per call up
OFFSET_REL = 1e-5  # ray origin offset as a fraction of the scene radius
EDGE_MARGIN_LIFTS = 8  # clears concave edges whose opening is down to about 7 degrees (cot < 8)


@dataclass(frozen=True)
class TraceStats:
    rays: int
    seconds: float
    embree_seconds: float  # summed over threads: time inside scene.run()
    threads: int


class OcclusionScene:
    """An Embree scene of a mesh, recentred: embree works in float32, so coordinates are made
    relative to the bounding-box centre to keep their low bits."""

    def __init__(self, mesh: Mesh):
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise BackendUnavailable(f"embreex is not installed ({exc}); run `make install`") from None
        self.center = mesh.center
        self.radius = max(mesh.radius, 1e-300)
        self.scene = rtcore_scene.EmbreeScene()
        vertices = (mesh.vertices - self.center).astype(np.float32)
        TriangleMesh(self.scene, vertices, mesh.faces.astype(np.int32))

    def unoccluded(self, origins: np.ndarray, directions: np.ndarray, tfar: float) -> np.ndarray:
        """(n,) bool: rays (float32, recentred origins) that reach tfar without a hit."""
        dists = None if math.isinf(tfar) else np.full(len(origins), tfar, dtype=np.float32)
        hit = self.scene.run(origins, directions, dists=dists, query="OCCLUDED")
        return hit == -1  # embreex: 0 = occluded, -1 = clear


def ray_origins(scene: OcclusionScene, mesh: Mesh, texels: Texels) -> np.ndarray:
    """(n, 3) float32 recentred origins, lifted off the surface on the shading normal's side.

    Two lifts. (1) The shadow-terminator offset of Hanika (Ray Tracing Gems II, ch. 4): the
    point moves to the smooth surface the vertex normals describe (projections onto the
    vertices' tangent planes, blended by barycentrics, outward only), so rays about a smooth
    shading normal do not dive into the flat triangle and facet the map. (2) A scene-scaled lift
    along the geometric normal: float32 resolution of recentred coordinates is about
    6e-8 x radius, and 1e-5 x radius clears triangle-intersection error by two orders.
    Points on or near a triangle edge (chart-border texels sit on edges) first move into the
    triangle by a few lifts: at a concave edge whose opening is under 90 degrees, a point on the
    edge lifted along one face's normal would land behind the other face.
    """
    out = np.empty((len(texels), 3), dtype=np.float32)
    for s in range(0, len(texels), ORIGIN_CHUNK):  # the (n, 3, 3) temporaries stay bounded
        sl = slice(s, min(s + ORIGIN_CHUNK, len(texels)))
        out[sl] = _origins(scene, mesh, texels.face[sl], texels.bary[sl], texels.position[sl],
                           texels.normal[sl], texels.geo_normal[sl])
    return out


def _origins(scene, mesh, face, bary, position, normal, geo_normal) -> np.ndarray:
    lift_length = OFFSET_REL * scene.radius
    corners = mesh.faces[face]
    v = mesh.vertices[corners]  # (n, 3, 3)
    vn = mesh.normals[corners]
    position = away_from_edges(position, bary, v, EDGE_MARGIN_LIFTS * lift_length)
    rel = position[:, None, :] - v
    inward = np.minimum(0.0, np.einsum("nkd,nkd->nk", rel, vn))
    smooth = np.einsum("nk,nkd->nd", bary, v + rel - inward[..., None] * vn)
    side = np.sign(np.einsum("nd,nd->n", normal, geo_normal))
    side[side == 0] = 1.0
    lift = lift_length * side[:, None] * geo_normal
    return (smooth - scene.center + lift).astype(np.float32)


def away_from_edges(position: np.ndarray, bary: np.ndarray, tri: np.ndarray, margin: float) -> np.ndarray:
    """(n, 3) points moved towards their triangle's centroid until about `margin` from every edge
    (never past half the way to the centroid). position (n, 3), bary (n, 3), tri (n, 3, 3)."""
    e = [tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2], tri[:, 1] - tri[:, 0]]  # edge i faces vertex i
    area2 = np.linalg.norm(np.cross(e[1], e[2]), axis=1)
    heights = np.stack([area2 / np.maximum(np.linalg.norm(ei, axis=1), 1e-300) for ei in e], axis=1)
    nearest = (bary * heights).min(axis=1)
    to_centre = tri.mean(axis=1) - position
    dist = np.linalg.norm(to_centre, axis=1)
    step = np.minimum(2.0 * np.maximum(margin - nearest, 0.0), 0.5 * dist)
    return position + to_centre * (step / np.maximum(dist, 1e-300))[:, None]


def trace(mesh: Mesh, texels: Texels, settings, progress=None, scene: OcclusionScene | None = None):
    """Trace rays for every point; returns (PointSums, TraceStats).

    Fixed budget: `settings.samples` rays per point. With `settings.target_error`, adaptive:
    `settings.min_samples` rays for every point, then rounds that double the count of the
    points whose standard error of F is still above the target, up to `settings.samples`.
    A point's rays depend only on (seed, point pixel, sample index) and its rounds only on its
    own counts, so the result is bit-identical for any thread count or chunking.
    """
    if scene is None:
        from .prefetch import scene_for

        scene = scene_for(mesh) or OcclusionScene(mesh)
    n = len(texels)
    state = _TraceState(scene, texels, settings, ray_origins(scene, mesh, texels))
    adaptive = settings.target_error is not None
    qmc = adaptive and getattr(settings, "stopping", "binomial") == "qmc" and settings.sampler == "sobol"
    if qmc:  # replicates: every round traces the same count in each (see aobake.adaptive)
        from .adaptive import REPLICATES, qmc_stopping_error

        state.replicates = REPLICATES
        state.rep_clear = np.zeros((n, REPLICATES), dtype=np.int64)
    first_round = min(settings.min_samples, settings.samples) if adaptive else settings.samples
    if qmc:
        first_round = max(REPLICATES, first_round // REPLICATES * REPLICATES)
    if progress is not None:
        progress.start("trace", n * (first_round if adaptive else settings.samples))
    t0 = time.perf_counter()
    pool = ThreadPoolExecutor(max_workers=state.threads)
    try:
        active, count = np.arange(n), first_round
        while len(active) and count > 0:
            state.run_round(pool, active, count, progress)
            if not adaptive:
                break
            if qmc:
                row = texels.pixel[active] // (texels.resolution * texels.supersample)  # pools: fine-grid rows
                err = qmc_stopping_error(state.rep_clear[active], state.total[active] // REPLICATES, row)
            else:
                err = stopping_error(state.clear[active], state.total[active])
            active = active[err > settings.target_error]
            done = int(state.total[active[0]]) if len(active) else settings.samples  # equal within a round
            count = min(done, settings.samples - done)
            if qmc:
                count -= count % REPLICATES
            if progress is not None and len(active):
                progress.total += len(active) * count
    finally:
        # on Ctrl-C, drop the queued chunks instead of tracing them all before exiting
        pool.shutdown(wait=True, cancel_futures=True)
    seconds = time.perf_counter() - t0
    if progress is not None:
        progress.finish()
    sums = PointSums(state.clear, state.total, state.direction, texels.normal)
    rays = int(state.total.sum())
    return sums, TraceStats(rays, seconds, float(sum(state.embree_time)), state.threads)


def stopping_error(clear: np.ndarray, total: np.ndarray) -> np.ndarray:
    """Standard error of F used to stop sampling: binomial with p = (k + 1/2) / (n + 1), so
    that an all-clear or all-blocked start still owes error (it cannot stop a point early)."""
    p = (clear + 0.5) / (total + 1.0)
    return np.sqrt(p * (1.0 - p) / np.maximum(total, 1))


class _TraceState:
    """Per-point accumulators of one trace, and the chunked, threaded rounds that fill them."""

    def __init__(self, scene: OcclusionScene, texels: Texels, settings, origins: np.ndarray):
        n = len(texels)
        self.scene, self.texels, self.settings, self.origins = scene, texels, settings, origins
        self.clear = np.zeros(n, dtype=np.int64)
        self.total = np.zeros(n, dtype=np.int64)
        self.direction = np.zeros((n, 3), dtype=np.float64)  # float64 sums cannot drift
        self.threads = settings.threads or os.cpu_count() or 1
        self.embree_time = []
        self.replicates = 1  # > 1: the adaptive QMC rule's independent randomisations
        self.rep_clear = None

    def run_round(self, pool, points: np.ndarray, count: int, progress) -> None:
        """Trace `count` more rays for each of `points` (int64 indices, all with equal totals)."""
        # equal chunks, a multiple of the thread count (at least 4 per thread): with chunks of
        # RAYS_PER_CHUNK rays a small bake ends with one thread tracing the last chunk alone
        per_chunk = max(1, RAYS_PER_CHUNK // count)
        n_chunks = max(-(-len(points) // per_chunk), 4 * self.threads)
        n_chunks = -(-n_chunks // self.threads) * self.threads
        per_chunk = max(1, -(-len(points) // n_chunks))
        chunks = [points[s:s + per_chunk] for s in range(0, len(points), per_chunk)]
        for _ in pool.map(lambda c: self._chunk(c, count, progress), chunks):
            pass

    def _chunk(self, idx: np.ndarray, count: int, progress) -> None:
        t, s = self.texels, self.settings
        first = int(self.total[idx[0]])
        if self.replicates > 1:
            from .adaptive import replicate_directions

            K = self.replicates
            dirs = replicate_directions(t.normal[idx], t.pixel[idx], count // K, s.weighting, s.seed, first // K, K)
        else:
            dirs = hemisphere_directions(t.normal[idx], t.pixel[idx], count, s.sampler, s.weighting, s.seed, first)
        o = np.repeat(self.origins[idx], count, axis=0)
        t0 = time.perf_counter()
        ok = self.scene.unoccluded(o, dirs.reshape(-1, 3), s.max_distance).reshape(len(idx), count)
        self.embree_time.append(time.perf_counter() - t0)
        self.clear[idx] += ok.sum(axis=1)
        if self.replicates > 1:
            self.rep_clear[idx] += ok.reshape(len(idx), self.replicates, -1).sum(axis=2)
        self.total[idx] += count
        if s.bent_normal:
            # a chunk's sum (at most `samples` unit vectors) in float32, the running total in float64
            self.direction[idx] += np.matmul(ok.astype(np.float32)[:, None, :], dirs)[:, 0, :]
        if progress is not None:
            progress.advance(len(idx) * count)
