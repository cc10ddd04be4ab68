"""The reference for environment lighting: per texel Monte Carlo radiance of a white diffuse
surface under a lat-long map (MIS of cosine and luminance rays through Embree), from the bake's
own surface points.  [edge: embreex]

Both tools that need it (shade --reference, the benchmarks) get the mesh and texels as an
`exchange.bakeread.BakeView`: from memory, or re-derived from a bake folder."""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..config import trace_sampler
from ..embreescene import shared_scene
from ..exchange.bakeread import BakeView
from ..mesh import Mesh
from ..occlusion.clearance import cleared_origins
from ..progress import NULL_PROGRESS
from ..sampling import hemisphere_directions, unit_square
from ..surface import Texels
from .latlong import LUMINANCE, bilinear, direction_to_uv, latlong_to_direction, row_band_areas

REFERENCE_SAMPLES = 1024


RAYS_PER_CHUNK = 1 << 17


ENV_SEED_OFFSET = 0x5EED  # the luminance-sampled rays draw from their own stream


@dataclass(frozen=True)
class Reference:
    """Per texel Monte Carlo radiance of a white diffuse surface under an environment map.

    radiance : (R, R, 3) float32   (1/pi) int V L cos, zero on texels not estimated
    stderr : (R, R) float32        standard error of its luminance
    mask : (R, R) bool             texels estimated
    samples : int                  rays per surface point
    """

    radiance: np.ndarray
    stderr: np.ndarray
    mask: np.ndarray
    samples: int


def chosen_texels(texels: Texels, max_texels: int | None) -> np.ndarray:
    """(n,) bool: points of at most max_texels output texels, evenly spread over the atlas order."""
    texel = texels.texel
    unique = np.unique(texel)
    if max_texels is not None and len(unique) > max_texels:
        unique = unique[np.unique(np.linspace(0, len(unique) - 1, max_texels).round().astype(np.int64))]
    return np.isin(texel, unique)


class EnvSampler:
    """Directions drawn in proportion to an environment's luminance (its pixels' luminance times
    their solid angle, then uniform in solid angle within the pixel), and their pdf.

    env : (H, W, 3) float32 lat-long radiance.
    """

    def __init__(self, env: np.ndarray):
        h, w = env.shape[:2]
        self.shape = (h, w)
        band = row_band_areas(h)  # solid angle per radian of longitude
        self.pixel_solid_angle = np.repeat(band * (2 * np.pi / w), w)  # (H * W,)
        weight = np.maximum(env.reshape(-1, 3) @ LUMINANCE, 0.0) * self.pixel_solid_angle
        total = weight.sum()
        if not total > 0:  # a black map: sample by solid angle (every estimate is 0 anyway)
            weight, total = self.pixel_solid_angle.copy(), self.pixel_solid_angle.sum()
        self.probability = weight / total
        self.cdf = np.cumsum(self.probability)
        self.cdf[-1] = 1.0

    def sample(self, u: np.ndarray) -> np.ndarray:
        """(n, 3) unit directions from (n, 3) uniforms in [0, 1)."""
        h, w = self.shape
        pixel = np.minimum(np.searchsorted(self.cdf, u[:, 0], side="right"), h * w - 1)
        row, col = np.divmod(pixel, w)
        top, bottom = np.pi * (0.5 - row / h), np.pi * (0.5 - (row + 1) / h)
        sin_lat = np.sin(bottom) + u[:, 1] * (np.sin(top) - np.sin(bottom))  # uniform in solid angle
        longitude = 2 * np.pi * (0.5 - (col + u[:, 2]) / w)
        latitude = np.arcsin(np.clip(sin_lat, -1.0, 1.0))
        return latlong_to_direction(latitude, longitude)

    def pdf(self, directions: np.ndarray) -> np.ndarray:
        """(n,) solid-angle density of sample() at (n, 3) directions."""
        h, w = self.shape
        uv = direction_to_uv(directions)
        col = np.clip((uv[:, 0] * w).astype(np.int64), 0, w - 1)
        row = np.clip((uv[:, 1] * h).astype(np.int64), 0, h - 1)
        pixel = row * w + col
        return self.probability[pixel] / self.pixel_solid_angle[pixel]


def reference_radiance(mesh: Mesh, texels: Texels, env: np.ndarray, samples: int = REFERENCE_SAMPLES,
                       seed: int = 0, sampler: str = "sobol", max_distance: float = math.inf,
                       max_texels: int | None = None, threads: int = 0, progress=NULL_PROGRESS) -> Reference:
    """(1/pi) int V(w) L(w) cos(theta) dw per texel, by rays through Embree.

    env : (H, W, 3) float32 lat-long radiance, sampled bilinearly at full resolution.
    Each point gets samples / 2 cosine-distributed rays and samples / 2 rays drawn by the
    environment's luminance, combined by multiple importance sampling (balance heuristic,
    Veach 1997): cosine rays find what the normal sees, luminance rays find small bright lights
    (studio lamps, the sun) that cosine rays alone would need millions of rays to average.
    The cosine rays are the bake's own (clearance.cleared_origins, sampling's hemisphere_directions keyed
    by the point's pixel, same max_distance): with the bake's seed and sampler, F's noise does
    not count as the approximation's error (a Sobol bake's rays are a prefix of these; a
    lattice's are these when samples / 2 is its count, else another lattice of the same
    shifts). max_texels : estimate only that many texels.
    """
    scene = shared_scene(mesh)[0]
    points = texels.subset(chosen_texels(texels, max_texels))
    origins, contact = cleared_origins(mesh, points, scene.clearance(mesh))
    env_sampler = EnvSampler(env)
    half = max(1, samples // 2)
    n = len(points)
    mean = np.zeros((n, 3))
    variance = np.zeros(n)
    per_chunk = max(1, RAYS_PER_CHUNK // (2 * half))
    chunks = [slice(s, min(s + per_chunk, n)) for s in range(0, n, per_chunk)]

    def work(chunk: slice) -> None:
        mean[chunk], variance[chunk] = _mis_estimate(scene, env, env_sampler, points.subset(chunk), origins[chunk],
                                                      half, seed, sampler, max_distance)
        progress.advance((chunk.stop - chunk.start) * 2 * half)

    pool = ThreadPoolExecutor(max_workers=threads or os.cpu_count() or 1)
    try:
        with progress.stage("reference", n * 2 * half, "rays"):
            for _ in pool.map(work, chunks):
                pass
    finally:  # on Ctrl-C or SIGTERM, drop the queued chunks
        pool.shutdown(wait=True, cancel_futures=True)
    mean[contact], variance[contact] = 0.0, 0.0  # in contact (aobake.occlusion.clearance): no light, as F = 0 says
    return _reduce(points, mean, variance, 2 * half)


def _mis_estimate(scene, env, env_sampler: EnvSampler, points: Texels, origins: np.ndarray, half: int,
                  seed: int, sampler: str, max_distance: float):
    """Per point (m, 3) estimate and (m,) variance of its luminance; `half` rays per technique."""
    m = len(points)
    normal = points.normal
    cos_dirs = hemisphere_directions(normal, points.pixel, half, sampler, "cosine", seed).reshape(-1, 3)
    u = unit_square("random", points.pixel, half, seed + ENV_SEED_OFFSET).reshape(-1, 2)
    u3 = unit_square("random", points.pixel, half, seed + ENV_SEED_OFFSET + 1).reshape(-1, 2)[:, :1]
    env_dirs = env_sampler.sample(np.concatenate([u, u3], axis=1).astype(np.float64)).astype(np.float32)
    estimates = []
    for dirs in (cos_dirs, env_dirs):
        n_rep = np.repeat(normal, half, axis=0)
        cos = np.einsum("nd,nd->n", dirs.astype(np.float64), n_rep)
        up = cos > 0
        clear = np.zeros(len(dirs), dtype=bool)
        if up.any():
            o = np.repeat(origins, half, axis=0)[up]
            clear[up] = scene.unoccluded(o, np.ascontiguousarray(dirs[up]), max_distance)
        p_cos = np.maximum(cos, 0.0) / np.pi
        p_env = env_sampler.pdf(dirs)
        f = np.where(clear[:, None], bilinear(env, direction_to_uv(dirs)) * p_cos[:, None], 0.0)  # V L cos / pi
        g = f / np.maximum(half * (p_cos + p_env), 1e-300)[:, None]  # balance heuristic weight / pdf
        estimates.append(g.reshape(m, half, 3))
    total = estimates[0].sum(axis=1) + estimates[1].sum(axis=1)
    # the two techniques are independent sample means: var = sum over techniques of N var(g)
    variance = sum(half * (e @ LUMINANCE).var(axis=1, ddof=1) for e in estimates) if half > 1 else np.zeros(m)
    return total, variance


def _reduce(points: Texels, mean: np.ndarray, variance: np.ndarray, samples: int) -> Reference:
    """Pool each texel's points (supersampling): the mean of their estimates, and its standard error."""
    res = points.resolution
    size = res * res
    texel = points.texel
    count = np.bincount(texel, minlength=size).astype(np.float64)
    total = np.stack([np.bincount(texel, weights=mean[:, c], minlength=size) for c in range(3)], axis=-1)
    var_sum = np.bincount(texel, weights=variance, minlength=size)
    mask = count > 0
    safe = np.where(mask, count, 1.0)
    shape = (res, res)
    radiance = np.where(mask[:, None], total / safe[:, None], 0.0)
    stderr = np.where(mask, np.sqrt(var_sum) / safe, 0.0)
    return Reference(radiance.reshape(shape + (3,)).astype(np.float32), stderr.reshape(shape).astype(np.float32),
                     mask.reshape(shape), samples)


def view_reference(view: BakeView, env: np.ndarray, samples: int = REFERENCE_SAMPLES,
                   max_texels: int | None = None, threads: int = 0, progress=NULL_PROGRESS) -> Reference:
    """reference_radiance of a BakeView with the bake's own seed, sampler and max distance."""
    if view.mesh is None or view.texels is None:
        raise ValueError("view_reference needs a BakeView read with geometry=True")
    s = view.settings
    md = s.get("max_distance", math.inf)
    sampler = trace_sampler(s.get("sampler", "sobol"), s.get("target_error"))  # what the bake traced
    return reference_radiance(view.mesh, view.texels, env, samples, int(s.get("seed", 0)), sampler,
                              math.inf if md is None else float(md), max_texels, threads, progress)
