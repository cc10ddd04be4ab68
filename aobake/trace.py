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
    lift_length = OFFSET_REL * scene.radius
    corners = mesh.faces[texels.face]
    v = mesh.vertices[corners]  # (n, 3, 3)
    vn = mesh.normals[corners]
    position = away_from_edges(texels.position, texels.bary, v, EDGE_MARGIN_LIFTS * lift_length)
    rel = position[:, None, :] - v
    inward = np.minimum(0.0, np.einsum("nkd,nkd->nk", rel, vn))
    smooth = np.einsum("nk,nkd->nd", texels.bary, v + rel - inward[..., None] * vn)
    side = np.sign(np.einsum("nd,nd->n", texels.normal, texels.geo_normal))
    side[side == 0] = 1.0
    lift = lift_length * side[:, None] * texels.geo_normal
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
    """Trace `settings.samples` rays per point; returns (PointSums, TraceStats).

    Rays of a point depend only on (seed, point pixel, sample index), so the result is
    bit-identical for any thread count or chunking.
    """
    scene = scene or OcclusionScene(mesh)
    n, samples = len(texels), settings.samples
    origins = ray_origins(scene, mesh, texels)
    clear = np.zeros(n, dtype=np.int64)
    direction = np.zeros((n, 3), dtype=np.float64)
    per_chunk = max(1, RAYS_PER_CHUNK // samples)
    chunks = [slice(s, min(s + per_chunk, n)) for s in range(0, n, per_chunk)]
    threads = settings.threads or os.cpu_count() or 1
    embree_time = []
    if progress is not None:
        progress.start("trace", n * samples)

    def work(chunk: slice) -> None:
        dirs = hemisphere_directions(texels.normal[chunk], texels.pixel[chunk], samples,
                                     settings.sampler, settings.weighting, settings.seed)
        m = len(dirs)
        o = np.repeat(origins[chunk], samples, axis=0)
        t0 = time.perf_counter()
        ok = scene.unoccluded(o, dirs.reshape(-1, 3), settings.max_distance).reshape(m, samples)
        embree_time.append(time.perf_counter() - t0)
        clear[chunk] = ok.sum(axis=1)
        if settings.bent_normal:
            direction[chunk] = np.einsum("mn,mnd->md", ok.astype(np.float32), dirs, dtype=np.float64)
        if progress is not None:
            progress.advance(m * samples)

    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=threads) as pool:
        for _ in pool.map(work, chunks):
            pass
    seconds = time.perf_counter() - t0
    if progress is not None:
        progress.finish()
    total = np.full(n, samples, dtype=np.int64)
    sums = PointSums(clear, total, direction, texels.normal)
    return sums, TraceStats(n * samples, seconds, float(sum(embree_time)), threads)
