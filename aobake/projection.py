"""High-to-low projection: which point of a detailed source mesh each texel of a target stands for.

The job of Substance's, Marmoset's and xNormal's bakers and Blender's "Selected to Active": the
target (a game mesh, its atlas) gets the AO of the source (a sculpt, a scan). For every texel
point p of the target, with the target's smooth normal n there (its shading normals, with the
several normals of a crease- or UV-split position averaged into one, so rays of the faces either
side of a hard edge do not part and leave a gap; `smooth_normals`), one ray is cast from the cage
inwards:

* `--cage-distance D` (or `--cage-front D1 --cage-back D2`): from p + D1 n along -n, up to
  D1 + D2 long, so it finds a source surface between D1 above and D2 below the target;
* `--cage CAGE`: from the cage point c (the same face and barycentrics on the cage mesh, the
  target's faces with their vertices pushed out) through p, |c - p| + D2 long (D2 = |c - p|
  unless --cage-back gives it).

The first source surface the ray meets (either side of it) is the point that is baked: its
F and B, occluded by the source, and by the target too with `--low-occludes`. A ray that
meets nothing is a **miss**: the texel keeps no value of its own; `fill_misses` fills it from
its neighbours (push-pull, like the gutter), and the bake reports and shows every one.

The geometry is pure: the Embree query is the caller's scene, passed to `intersect`
(aobake.trace.OcclusionScene). `aobake.highlow.projection_stage` conducts it for a bake: it reads the source
(and cage) files, builds that scene and casts the rays.
"""

from __future__ import annotations

import logging
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .config import BakeSettings
from .errors import Field, SettingError
from .exchange.images import fill_holes
from .maps import Maps, PointSums, reduce_to_maps, unit
from .mesh import Mesh
from .surface import Texels, surface_points
from .topology import weld_index

log = logging.getLogger("aobake")

RAYS_PER_CHUNK = 1 << 18  # projection rays per Embree call (one INTERSECT each)
AUTO_CAGE_REL = 0.01  # default cage distance: this fraction of the target's bounding-box diagonal


@dataclass(frozen=True)
class Cage:
    """Where projection rays start and how far they reach (scene units).

    front : float          start distance above the target along its smooth normal (no cage mesh)
    back : float or None   reach below the target; None with a cage mesh: the cage's own offset
    mesh : Mesh or None    an explicit cage: the target's faces (same order), vertices pushed out
    """

    front: float
    back: float | None
    mesh: Mesh | None = None

    def describe(self) -> dict:
        return {"front": None if self.mesh is not None else self.front,
                "back": self.back, "mesh": self.mesh.sources[0] if self.mesh is not None and self.mesh.sources
                else None, "directions": "averaged smooth normals" if self.mesh is None else "cage point to target"}


@dataclass(frozen=True)
class CageRays:
    """One projection ray per target texel point.

    origin : (n, 3) float64    world-space start (on the cage)
    direction : (n, 3) float64 unit direction, inwards
    length : (n,) float64      how far the ray may go
    front : (n,) float64       distance from the origin to the target point along the ray
    """

    origin: np.ndarray
    direction: np.ndarray
    length: np.ndarray
    front: np.ndarray


@dataclass(frozen=True)
class Projection:
    """The source points that the target's texel points stand for.

    texels : Texels          one per hit, on the SOURCE (face, bary, position, normal of the
                             source), keyed by the target point's fine-grid pixel: the trace
                             samples them exactly as it would the target's own points
    index : (k,) int64       the target point each source point belongs to
    hit : (n,) bool          per target point: its ray met the source within the cage
    height : (n,) float64    per target point: how far the source lies above the target along
                             the outward normal (negative: below), NaN for misses
    missed : (R, R) float32  per output texel: fraction of its target points that missed
                             (0 outside charts); 1 where the texel is a miss
    coverage : (R, R) bool   the target's texels (those with at least one point)
    rays : int               projection rays cast
    """

    texels: Texels
    index: np.ndarray
    hit: np.ndarray
    height: np.ndarray
    missed: np.ndarray
    coverage: np.ndarray
    rays: int

    @property
    def missed_texels(self) -> np.ndarray:
        """(R, R) bool: texels none of whose points found the source."""
        return self.missed >= 1.0

    def summary(self) -> dict:
        """Counts for the manifest."""
        partly = (self.missed > 0) & (self.missed < 1)
        h = self.height[self.hit]
        texels = int(self.coverage.sum())
        missed = int(self.missed_texels.sum())
        return {"points": int(len(self.hit)), "points_missed": int((~self.hit).sum()), "texels": texels,
                "texels_missed": missed, "texels_partly_missed": int(partly.sum()),
                "miss_fraction": missed / texels if texels else 0.0,
                "rays": int(self.rays),
                "height": ({"min": float(h.min()), "max": float(h.max()), "mean": float(h.mean())}
                           if h.size else None)}


def smooth_normals(mesh: Mesh) -> np.ndarray:
    """(V, 3) the mesh's shading normals made smooth: every vertex at one position gets the mean
    of the normals of all the face corners there, weighted by corner angle. Where a position has
    one normal (a smooth file) it is kept as it is; where crease or UV splits gave it several, they
    are welded (a cube's corner gets the diagonal, however its squares are split): the "averaged
    normals" bakers cast projection rays along, so rays either side of a hard edge do not part."""
    weld = weld_index(mesh.vertices)
    tri = mesh.vertices[mesh.faces]
    sums = np.zeros((int(weld.max()) + 1, 3))
    for k in range(3):
        e1 = tri[:, (k + 1) % 3] - tri[:, k]
        e2 = tri[:, (k + 2) % 3] - tri[:, k]
        cos = np.einsum("nd,nd->n", e1, e2) / np.maximum(np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1),
                                                          1e-300)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
        np.add.at(sums, weld[mesh.faces[:, k]], angle[:, None] * mesh.normals[mesh.faces[:, k]])
    out = unit(sums)[weld]
    single = np.bincount(weld, minlength=len(sums))[weld] == 1  # one vertex at its position: exactly its own
    out[single] = mesh.normals[single]
    return out


def auto_cage_distance(target: Mesh) -> float:
    """The default cage distance: AUTO_CAGE_REL of the target's bounding-box diagonal."""
    return AUTO_CAGE_REL * float(np.linalg.norm(np.ptp(target.vertices, axis=0)))


def nearest_source(scene, rays: CageRays, missed: np.ndarray, reach: float, threads: int = 0) -> tuple:
    """(front, back) a cage needs for the missed points: over the points whose nearest source
    surface (along their ray's line, within `reach` either way) lies above the target, the
    farthest such distance, and likewise below; None on a side where none lies (scene: an
    OcclusionScene of the source; missed: (n,) bool over the rays)."""
    d = rays.direction[missed]
    p = rays.origin[missed] + d * rays.front[missed, None]  # the target points themselves
    length, zero = np.full(len(p), reach), np.zeros(len(p))
    up = intersect(scene, CageRays(p, -d, length, zero), threads)[2]  # the rays point inwards: -d is out
    down = intersect(scene, CageRays(p, d, length, zero), threads)[2]
    above = np.isfinite(up) & (up <= down)
    below = np.isfinite(down) & (down < up)
    return (float(up[above].max()) if above.any() else None, float(down[below].max()) if below.any() else None)


def _up2(x: float) -> float:
    """x rounded up to two significant digits (0.3125 -> 0.32)."""
    if x <= 0:
        return x
    scale = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / scale - 1e-9) * scale


def cage_advice(cage: Cage, need: tuple) -> str:
    """What to try after misses: a cage reaching 1.25 x the distances nearest_source measured
    (`need`: front, back; never less than the cage had), or, with a cage mesh, to push it out."""
    front, back = need
    if front is None and back is None:
        return "no source lies along the missed texels' normals either: holes in the source?"
    if cage.mesh is not None:
        return "push the cage mesh further out, or give a longer --cage-back"
    had_back = cage.front if cage.back is None else cage.back
    f = _up2(max(cage.front, 1.25 * front)) if front is not None else cage.front
    b = _up2(max(had_back, 1.25 * back)) if back is not None else had_back
    found = " and ".join(f"{v:.3g} {what}" for what, v in (("above", front), ("below", back)) if v is not None)
    return f"the missed texels' nearest source lies up to {found} the target: try --cage-front {f:g} --cage-back {b:g}"


CAGE_MAX_REL = 1000.0  # a cage offset past this many target diagonals loses the target in float32


def check_cage_reach(target: Mesh, cage: Cage) -> Cage:
    """`cage` when its offsets are within CAGE_MAX_REL target diagonals; past that a ray's start
    (float32 in Embree, 7 digits) no longer tells the target's texels apart, and every ray missed
    (--cage-distance 1e300 gave overflow warnings and an F = 0 map, rc 0)."""
    size = float(np.linalg.norm(np.ptp(target.vertices, axis=0)))
    for field, value in (("cage_distance" if cage.front == cage.back else "cage_front", cage.front),
                         ("cage_back", cage.back)):
        if value is not None and value > CAGE_MAX_REL * size:
            raise SettingError(Field(field), f" {value:g} is more than {CAGE_MAX_REL:g} times the target's size "
                               f"(bounding-box diagonal {size:g}): rays from that far cannot find its surface; give "
                               "about the gap between target and source", owner=BakeSettings)
    return cage


def cage_rays(target: Mesh, texels: Texels, cage: Cage) -> CageRays:
    """The projection ray of every target texel point (see the module's docstring)."""
    corners = target.faces[texels.face]
    p = texels.position
    if cage.mesh is None:
        n = unit(np.einsum("nk,nkd->nd", texels.bary, smooth_normals(target)[corners]))
        bad = ~(np.linalg.norm(n, axis=1) > 0.5)  # opposite normals average to nothing: the face's own
        n[bad] = texels.geo_normal[bad]
        front = np.full(len(p), float(cage.front))
        reach = front + float(cage.front if cage.back is None else cage.back)
        return CageRays(p + front[:, None] * n, -n, reach, front)
    c = np.einsum("nk,nkd->nd", texels.bary, cage.mesh.vertices[cage.mesh.faces[texels.face]])
    offset = p - c
    front = np.linalg.norm(offset, axis=1)
    direction = np.where(front[:, None] > 0, offset / np.maximum(front, 1e-300)[:, None], -texels.normal)
    below = front if cage.back is None else np.full(len(p), float(cage.back))
    return CageRays(c, direction, front + below, front)


def intersect(scene, rays: CageRays, threads: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """First hits of the rays in `scene` (an OcclusionScene of the source): (face (n,) int64, -1
    where nothing lies within the ray's length; bary (n, 3) float64; t (n,) float64; seconds
    inside Embree's queries, summed over threads, as trace.TraceStats counts them; seconds of
    the BVH build, which embree does on the first query and is timed apart here).

    One INTERSECT query per ray, in chunks on `threads` threads (0: all cores); embreex
    releases the GIL inside its queries.
    """
    n = len(rays.length)
    face = np.full(n, -1, dtype=np.int64)
    bary = np.zeros((n, 3))
    t = np.full(n, np.inf)
    origins = scene.frame(rays.origin)  # recentred (and scaled) as the scene's own coordinates
    directions = rays.direction.astype(np.float32)
    embree: list[float] = []
    t0 = time.perf_counter()
    if n:  # commits the BVH: one ray, so the build is not counted as the queries' time
        scene.first_hits(origins[:1], directions[:1])
    build = time.perf_counter() - t0

    def run(s: int) -> None:
        sl = slice(s, min(s + RAYS_PER_CHUNK, n))
        t0 = time.perf_counter()
        hits = scene.first_hits(origins[sl], directions[sl])
        embree.append(time.perf_counter() - t0)
        dist = np.asarray(hits.distance, dtype=np.float64)
        ok = (hits.face >= 0) & (dist <= rays.length[sl])
        face[sl] = np.where(ok, hits.face, -1)
        bary[sl] = hits.bary
        t[sl] = np.where(ok, dist, np.inf)

    with ThreadPoolExecutor(max_workers=threads or os.cpu_count() or 1) as pool:
        for _ in pool.map(run, range(0, n, RAYS_PER_CHUNK)):
            pass
    return face, bary, t, float(sum(embree)), build


def project(source: Mesh, texels: Texels, rays: CageRays, face: np.ndarray, bary: np.ndarray,
            t: np.ndarray) -> Projection:
    """The Projection of target `texels` given their rays' first hits on `source` (intersect's)."""
    hit = face >= 0
    index = np.flatnonzero(hit)
    b = np.clip(bary[index], 0.0, 1.0)
    b /= np.maximum(b.sum(axis=1, keepdims=True), 1e-300)
    points = surface_points(source, texels.pixel[index], face[index], b, texels.resolution, texels.supersample)
    height = np.full(len(hit), np.nan)
    height[index] = rays.front[index] - t[index]
    size = texels.resolution * texels.resolution
    total = np.bincount(texels.texel, minlength=size)
    missed = np.bincount(texels.texel, weights=~hit, minlength=size)
    fraction = np.divide(missed, total, out=np.zeros(size), where=total > 0)
    shape = (texels.resolution, texels.resolution)
    return Projection(points, index, hit, height, fraction.reshape(shape).astype(np.float32),
                      (total > 0).reshape(shape), len(hit))


def fill_misses(maps: Maps, coverage: np.ndarray) -> Maps:
    """Maps of the hit texels (`maps.coverage`) extended to every target texel (`coverage`):
    misses take push-pull fills of their neighbours (as the gutter does), B renormalized; the
    result covers `coverage`. Raises ValueError when no texel was hit."""
    misses = coverage & ~maps.coverage
    if not misses.any():
        return Maps(maps.F, maps.B, maps.stderr, coverage)
    if not maps.coverage.any():
        raise ValueError("fill_misses: no texel holds a value to fill from")
    stack = np.concatenate([maps.F[..., None], maps.B, maps.stderr[..., None]], axis=-1)
    filled = fill_holes(stack, maps.coverage)
    F = np.where(misses, np.clip(filled[..., 0], 0.0, 1.0), maps.F).astype(np.float32)
    B = np.where(misses[..., None], unit(filled[..., 1:4].astype(np.float32)), maps.B).astype(np.float32)
    err = np.where(misses, filled[..., 4], maps.stderr).astype(np.float32)
    return Maps(F, B, err, coverage)


def all_missed(texels: Texels) -> Maps:
    """Maps of a projection whose every ray missed: F = 0, B = the target's shading normal,
    stderr = 0, over the target's texels (NAME_misses.png and the manifest flag every one)."""
    n = len(texels)
    sums = PointSums(np.zeros(n, dtype=np.int64), np.ones(n, dtype=np.int64), np.zeros((n, 3)), texels.normal)
    return reduce_to_maps(texels.texel, sums, texels.resolution)
