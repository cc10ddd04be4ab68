"""Ambient occlusion of terrain computed from the density itself (GPU Gems 3, ch. 1): the
lecture's third estimator of F and B, beside ray tracing the mesh.  [pure numpy]

For each surface point p with outward normal n (towards air):

    F = (1 / K) * sum_k V_k,        B = normalize(sum_k V_k * w_k)

over K cosine-distributed directions w_k about n (2-D Sobol with a per-vertex random rotation
and shift, hashed from the vertex's lattice key: aobake.sampling, so a vertex gets the same rays
in whichever block it is baked). V_k is the visibility along the ray, read from the density:

**Sample pattern.** Along ray k, M samples at distances

    t_kj = t_0 * q^(j + u_k),   j = 0 .. M-1,   q = (t_max / t_0)^(1 / M)

from the point lifted by `lift` cells along n: dense close to the surface (small crevices),
ever sparser far away (big caves and valleys). u_k in [0, 1) is a per-ray jitter (hashed), so
sample positions do not line up between neighbouring vertices and banding becomes noise.
Samples within `near` cells read the block's density volume (the lattice values sampled for
marching cubes, with an apron), trilinearly; farther ones read the density function directly,
leaving out noise octaves finer than the sample spacing (q - 1) * t.

**Soft decision.** Each sample occludes by o(delta) in [0, 1], delta the density's estimate of
the signed distance into rock (density.py: d / gradient_scale for functions, a redistanced
volume for grids); the ray's transmittance is T_k = prod_j (1 - o_kj).
The default, `smooth`, is a smoothstep centred on the surface,

    o(delta) = smoothstep(-w/2, w/2, delta),    w_kj = max(width * h, width_per_step * (q - 1) * t_kj),

its width growing with the sample spacing: a far sample stands for a ray segment of length
(q - 1) t, and a rock sliver thinner than the spacing (the rim of a valley seen from far) is
seen in proportion instead of hit or missed by chance. `hard` is o = [delta > 0] (the inside/
outside test, which leaves artefacts: rays that pass thin rock between two samples see through
it); `inside` is the one-sided smoothstep(0, w, delta) (only rock occludes, so it never darkens
open ground, but rock thinner than w only partly occludes: too bright at concave edges).

**Normalisation.** A centred soft decision also sees the surface's own tangent plane: samples of
a ray near the horizon stay within w/2 of the ground and lose some transmittance on perfectly
open ground. Each ray is therefore divided by what the same samples give on the infinite plane
through p (height lift + t cos theta above it, computed exactly):

    V_k = min(1, T_k / max(T_plane_k, floor)).

Flat ground gets F = 1 exactly and a convex surface (whose samples stay farther from rock than
the plane's) F = 1, while rays into a wall (T_k ~ 0) stay occluded. `floor` keeps rays whose
plane response is near zero (grazing, a small cosine-weighted share) from dividing by nothing.

Exact references: flat ground F = 1; a planet F = 1; the bottom of a hemispherical pit F = 1/2
(its opening is a 45-degree cone, sin^2 45 = 1/2, for cosine weighting and unbounded rays:
t_max is the lattice's diagonal by default, and the density function extends beyond it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ._deps import ConfigError, hash_uniform, hemisphere_directions

SOFT_DECISIONS = ("smooth", "inside", "hard")
COMBINES = ("min", "product")
JITTER_DIMENSION = 5  # hash dimension of the per-ray distance jitter (Sobol uses 0 and 1)
POINTS_PER_CHUNK = 1 << 20  # ray samples held at once (bounded memory)
REFINE_GAIN = 0.02  # refine a segment where rock could add this much occlusion to its ray


@dataclass(frozen=True)
class DensityAOSettings:
    """The density estimator's sample pattern and soft decision; lengths in cells unless noted.

    rays : cosine-distributed directions per vertex (the CLI's --samples)
    steps : samples per ray (geometric spacing)
    first : distance of the first sample, cells
    lift : the ray starts this far off the surface along the normal, cells
    near : samples up to this distance (plus lift) read the block volume, cells
    range : farthest sample, world units; None = the lattice's diagonal
    soft : 'smooth' | 'inside' | 'hard' (see the module docstring)
    width : smallest soft width, cells
    width_per_step : soft width as a multiple of the sample spacing (q - 1) t
    normalise : divide each ray by its response on the tangent plane
    floor : smallest plane response divided by
    jitter : per-ray random offset of the sample distances
    seed : seeds the directions and the jitter
    """

    rays: int = 64
    steps: int = 24
    first: float = 0.5
    lift: float = 0.0
    near: float = 6.0
    range: float | None = None
    soft: str = "smooth"
    width: float = 0.5
    width_per_step: float = 1.5
    normalise: bool = False
    clearance: bool = True
    combine: str = "min"
    refine: int = 3
    rotate: bool = True
    floor: float = 0.1
    jitter: bool = True
    seed: int = 0

    def __post_init__(self):
        if self.combine not in COMBINES:
            raise ConfigError(f"density AO: combine {self.combine!r}: use one of {', '.join(COMBINES)}")
        if self.soft not in SOFT_DECISIONS:
            raise ConfigError(f"soft decision {self.soft!r}: use one of {', '.join(SOFT_DECISIONS)}")
        if not (1 <= self.rays <= 1 << 16 and 1 <= self.steps <= 1024):
            raise ConfigError(f"density AO: rays must be in [1, 65536] and steps in [1, 1024], got {self.rays}, "
                              f"{self.steps}")
        lengths = (self.first, self.lift, self.near, self.width, self.width_per_step, self.floor)
        if not all(math.isfinite(v) for v in lengths) or not (self.first > 0 and self.width > 0 and self.lift >= 0
                                                              and self.near >= 0 and self.width_per_step >= 0):
            raise ConfigError("density AO: first and width must be > 0; lift, near and width_per_step >= 0")
        if self.range is not None and not (math.isfinite(self.range) and self.range > 0):
            raise ConfigError(f"density AO: range must be a positive distance, got {self.range!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    def apron(self) -> int:
        """Cells of block volume needed around a block for its near samples (and the trilinear
        stencil)."""
        return int(np.ceil(self.near + self.lift)) + 2


def occupancy(delta: np.ndarray, width: np.ndarray, soft: str) -> np.ndarray:
    """o(delta): how much a sample at signed distance delta into rock occludes, in [0, 1]."""
    if soft == "hard":
        return (delta > 0).astype(np.float64)
    if soft == "smooth":
        x = np.clip(delta / width + 0.5, 0.0, 1.0)
    else:  # inside
        x = np.clip(delta / width, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class Pattern:
    """The sample distances of one bake: t_0, q and M in world units."""

    t0: float
    q: float
    steps: int
    lift: float
    near: float  # world units
    min_width: float  # world units

    @classmethod
    def make(cls, settings: DensityAOSettings, cell: float, diagonal: float) -> Pattern:
        t0 = settings.first * cell
        t_max = settings.range if settings.range is not None else diagonal
        t_max = max(t_max, 2.0 * t0)
        q = (t_max / t0) ** (1.0 / settings.steps)
        return cls(t0, q, settings.steps, settings.lift * cell, settings.near * cell, settings.width * cell)

    def is_near(self, j: int) -> bool:
        """Whether every jittered sample of step j lies within the near range."""
        return self.t0 * self.q ** (j + 1) + self.lift <= self.near

    def spacing(self, j: int) -> float:
        """Smallest spacing of step j's samples (no jitter): the detail its density may drop."""
        return self.t0 * self.q**j * (self.q - 1.0)

    def describe(self) -> dict:
        return {"t0": self.t0, "q": self.q, "t_max": self.t0 * self.q**self.steps, "steps": self.steps,
                "near_steps": sum(self.is_near(j) for j in range(self.steps))}


def density_ao(positions: np.ndarray, normals: np.ndarray, keys: np.ndarray, read, pattern: Pattern,
               settings: DensityAOSettings, stats: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """F (V,) float32 and unit B (V, 3) float32 at surface points from the density.

    positions : (V, 3) float64 points on the surface; normals : (V, 3) unit, towards air
    keys : (V,) int64 stable identities (lattice keys): they seed each vertex's rays
    read : callable(points (n, 3) float64, detail: float, near: bool) -> (n,) signed distance
        estimates (world units, positive in rock; +-inf for a hard decision)
    stats : if given, stats['samples'] is increased by the density samples read (refinement included)
    """
    n_vertices = len(positions)
    F = np.empty(n_vertices, dtype=np.float32)
    B = np.empty((n_vertices, 3), dtype=np.float32)
    per_chunk = max(1, POINTS_PER_CHUNK // (settings.rays * settings.steps))
    counted = [0]

    def counting(points, detail, near):
        counted[0] += len(points)
        return read(points, detail, near)

    for s in range(0, n_vertices, per_chunk):
        sl = slice(s, min(s + per_chunk, n_vertices))
        F[sl], B[sl] = _chunk(positions[sl], normals[sl], keys[sl], counting, pattern, settings)
    if stats is not None:
        stats["samples"] = stats.get("samples", 0) + counted[0]
    return F, B


def _width(pattern: Pattern, settings: DensityAOSettings, t: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """Soft width of samples at distances t on rays with cos(theta) = cos to the normal."""
    width = np.maximum(pattern.min_width, settings.width_per_step * (pattern.q - 1.0) * t)
    if settings.clearance:  # never wider than twice the sample's height above the tangent plane
        width = np.minimum(width, np.maximum(2.0 * (pattern.lift + t * cos), 1e-12 * pattern.t0))
    return width


def _chunk(p, n, keys, read, pattern: Pattern, settings: DensityAOSettings):
    m, k = len(p), settings.rays
    keys = np.asarray(keys, dtype=np.int64) if settings.rotate else np.zeros(m, dtype=np.int64)
    dirs = hemisphere_directions(n, keys, k, "sobol", "cosine", settings.seed).astype(np.float64)  # (m, k, 3)
    if settings.jitter:
        u = hash_uniform(settings.seed, keys[:, None], np.arange(k)[None, :], JITTER_DIMENSION).astype(np.float64)
    else:
        u = np.full((m, k), 0.5)
    cos = np.einsum("mkd,md->mk", dirs, n)
    origin = p + pattern.lift * n  # (m, 3)
    T = np.ones((m, k))
    T_plane = np.ones((m, k))
    refine = settings.refine if settings.combine == "min" else 0
    if refine:
        delta = np.empty((pattern.steps, m, k))
    for j in range(pattern.steps):
        t = pattern.t0 * pattern.q ** (j + u)  # (m, k)
        width = _width(pattern, settings, t, cos)
        pts = origin[:, None, :] + t[..., None] * dirs
        d = read(pts.reshape(-1, 3), pattern.spacing(j), pattern.is_near(j)).reshape(m, k)
        o = occupancy(d, width, settings.soft)
        if settings.combine == "min":
            np.minimum(T, 1.0 - o, out=T)
        else:
            T *= 1.0 - o
        if refine:
            delta[j] = d
        if settings.normalise:
            T_plane *= 1.0 - occupancy(-(pattern.lift + t * cos), width, settings.soft)
    if refine:
        _refine(T, delta, u, cos, origin, dirs, read, pattern, settings)
    V = np.minimum(1.0, T / np.maximum(T_plane, settings.floor)) if settings.normalise else T
    F = V.mean(axis=1)
    bent = np.einsum("mk,mkd->md", V, dirs)
    length = np.linalg.norm(bent, axis=1, keepdims=True)
    B = np.where(length > 1e-12, bent / np.maximum(length, 1e-300), n)
    return F.astype(np.float32), B.astype(np.float32)


def _refine(T, delta, u, cos, origin, dirs, read, pattern: Pattern, settings: DensityAOSettings) -> None:
    """Extra samples inside the segments between consecutive samples where rock could hide.

    With delta a distance estimate (1-Lipschitz), the segment of length L between samples at
    delta_a and delta_b reaches at most (delta_a + delta_b + L) / 2: where that bound would
    occlude more than the ray already is (by `REFINE_GAIN`), the segment gets `refine` evenly
    spaced samples. This is what finds the thin rock beyond a valley's rim, which samples
    spaced (q - 1) t apart step over (the sharper the rim, the more).
    """
    for j in range(pattern.steps - 1):
        a, b = delta[j], delta[j + 1]
        with np.errstate(invalid="ignore"):  # +-inf: beyond a volume, no segment to refine
            bound = 0.5 * (a + b + pattern.t0 * pattern.q ** (j + u) * (pattern.q - 1.0))
        t_mid = pattern.t0 * pattern.q ** (j + 0.5 + u)
        bound = np.where(np.isnan(bound), -np.inf, bound)
        gain = occupancy(bound, _width(pattern, settings, t_mid, cos), settings.soft) - (1.0 - T)
        flag = np.isfinite(a) & np.isfinite(b) & (gain > REFINE_GAIN)
        if not flag.any():
            continue
        rows, cols = np.nonzero(flag)
        near = pattern.is_near(j)
        for i in range(1, settings.refine + 1):
            f = (j + u[rows, cols] + i / (settings.refine + 1))
            t = pattern.t0 * pattern.q ** f
            pts = origin[rows] + t[:, None] * dirs[rows, cols]
            d = read(pts, pattern.spacing(j) / (settings.refine + 1), near)
            o = occupancy(d, _width(pattern, settings, t, cos[rows, cols]), settings.soft)
            T[rows, cols] = np.minimum(T[rows, cols], 1.0 - o)
