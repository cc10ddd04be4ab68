"""Environment lighting from the baked maps: radiance = F x env(B, level(F)), from a prefiltered
lat-long chain (cosine-weighted caps), and its error against a reference.  [pure]

The prefiltered chain: level l of a W x W/2 map is (W / 2^l) x (H / 2^l) texels holding the
environment averaged over caps of solid angle omega_l = 2 pi 4^(l - L), L = log2(W / 64), about
each texel centre, with weight cos theta to the cap's axis: the hemisphere (F = 1) sits on the
64 x 32 level and each finer level halves the cap's size. A cosine-weighted cap makes the
approximation exact whenever the visible set is a cone about the normal (F = 1 included):
F x (int_cone L cos / int_cone cos) = (1/pi) int_cone L cos. So

    level(omega, W) = log2(W / 64) + 1/2 log2(omega / 2 pi),   clamped to [0, log2(W / 64)],

which is the texel-footprint formula log2(sqrt(omega / omega_texel)) (omega_texel = 4 pi^2 / W^2,
an equator texel of a 2:1 map) less LOD_BIAS = log2(64 / sqrt(2 pi)) = 4.67: every level's caps
span about 14 of its texels' rows. Why the bias (measured against brute-force cosine integrals
of the 1k maps in ../shared/assets/envmaps): lookups between texel centres interpolate, and a
lookup beyond the first or last row centre clamps to it (up to half a row from the pole). With
the plain formula the hemisphere lands on the 2 x 1 level, whose only row is the equator; with
the hemisphere on 16 x 8 random directions err by up to 28 % and the poles by 50 %; on 64 x 32
by 1.4 % and 7 %. The price: level 0 blurs over caps of 5 degrees at W = 1024, which only cones
of F < 0.8 % would want sharper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..progress import NULL_PROGRESS
from .latlong import (
    HEMISPHERE_WIDTH,
    bilinear,
    cone_solid_angle,
    direction_to_uv,
    luminance,
    relative_level,
    row_band_areas,
)

CAP_BANDS = 8  # latitude bands across a cap's diameter when prefiltering (the quadrature's rows)


COSINE_CAP_ROWS = 48  # source rows across a cosine cap: its weight runs from 0 to 1 across it


COSINE_MIN_ALPHA = math.radians(20.0)  # smaller caps weigh uniformly (cos theta within 6 % of 1)


@dataclass(frozen=True)
class EnvChain:
    """A lat-long environment map and its prefiltered chain.

    levels : tuple of (H / 2^l, W / 2^l, 3) float32
        levels[l] holds cosine-weighted cap averages of solid angle 2 pi 4^(l - L), L = len - 1.
    source : (H, W, 3) float32
        The map itself (for reference integrals and backgrounds).
    """

    levels: tuple
    source: np.ndarray

    @property
    def width(self) -> int:
        return self.levels[0].shape[1]


def box_chain(env: np.ndarray) -> list:
    """Area-correct 2 x 2 reductions of a 2^k x 2^(k-1) map down to 2 x 1 texels.

    Each coarse texel is the solid-angle-weighted mean of its four (rows weigh by their band's
    area, sin(top) - sin(bottom)), so polar rows do not count as much as equatorial ones.
    """
    levels = [np.asarray(env, dtype=np.float64)]
    while levels[-1].shape[0] >= 2 and levels[-1].shape[1] >= 2:
        img = levels[-1]
        w = row_band_areas(img.shape[0])[:, None, None]
        pairs = (img[:, 0::2] + img[:, 1::2]) * w  # rows weighted, columns summed
        num = pairs[0::2] + pairs[1::2]
        den = 2.0 * (w[0::2] + w[1::2])
        levels.append(num / den)
    return levels


def _row_prefix(img: np.ndarray, cosine: bool) -> np.ndarray:
    """(H, W + 1, k, 4) running sums along each row of [L, 1] times the kernel's k terms per texel:
    [1, cos lon, sin lon] for the cosine kernel (weight cos theta to the cap axis), [1] for uniform.

    Channel 3 is the constant 1: the cap's normalizer goes through the same sums as the radiance,
    so a constant environment stays constant to the last bit of rounding.
    """
    h, w, _ = img.shape
    lon = np.pi - 2 * np.pi * (np.arange(w) + 0.5) / w
    kinds = np.stack([np.ones(w), np.cos(lon), np.sin(lon)] if cosine else [np.ones(w)], axis=-1)
    vals = np.concatenate([img, np.ones((h, w, 1))], axis=-1)  # (H, W, 4)
    terms = kinds[None, :, :, None] * vals[:, :, None, :]  # (H, W, k, 4)
    prefix = np.zeros((h, w + 1) + terms.shape[2:])
    np.cumsum(terms, axis=1, out=prefix[:, 1:])
    return prefix


def _periodic_integral(prefix: np.ndarray, rows: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Integral from pixel coordinate 0 to x (any real, periodic in W) of each row's terms.

    rows : (b,) int; x : (b, m) float. Returns (b, m, k, 4).
    """
    w = prefix.shape[1] - 1
    turns = np.floor(x / w)
    xr = x - turns * w
    i = np.minimum(xr.astype(np.int64), w - 1)
    f = (xr - i)[..., None, None]
    r = rows[:, None]
    lo = prefix[r, i]
    return lo + f * (prefix[r, i + 1] - lo) + turns[..., None, None] * prefix[rows, w][:, None]


def cap_level(source: np.ndarray, width: int, height: int, alpha: float, cosine: bool = True,
              prefix: np.ndarray | None = None) -> np.ndarray:
    """(height, width, 3) averages over caps of half-angle alpha <= pi/2 about each texel centre
    of a width x height lat-long grid, integrated over `source` (H, W, 3); weight cos theta to
    the cap's axis (cosine) or 1.

    Exact per latitude band: a cap meets a band at latitude phi in one longitude interval,
    |lon - lon0| <= acos((cos alpha - sin phi sin phi0) / (cos phi cos phi0)) (all of it over a
    pole), where cos theta = sin phi sin phi0 + cos phi cos phi0 cos(lon - lon0) integrates
    through running sums of L, L cos lon and L sin lon. Longitude wraps; nothing is clamped.
    prefix : _row_prefix(source, cosine), when the caller reuses it.
    """
    hs, ws = source.shape[:2]
    prefix = _row_prefix(source, cosine) if prefix is None else prefix
    sub = max(1, math.ceil(CAP_BANDS / (2 * alpha * hs / np.pi)))
    edges = np.pi * (0.5 - np.arange(hs * sub + 1) / (hs * sub))
    band_lat = 0.5 * (edges[:-1] + edges[1:])
    band_area = np.sin(edges[:-1]) - np.sin(edges[1:])
    band_row = np.arange(hs * sub) // sub
    u = (np.arange(width) + 0.5) / width
    lon0 = np.pi - 2 * np.pi * u
    x0 = u * ws
    out = np.empty((height, width, 3))
    for r in range(height):
        lat0 = np.pi * (0.5 - (r + 0.5) / height)
        near = np.abs(band_lat - lat0) <= alpha
        lat, area, rows = band_lat[near], band_area[near], band_row[near]
        a = np.sin(lat) * np.sin(lat0)
        b = np.cos(lat) * np.cos(lat0)
        t = (np.cos(alpha) - a) / np.maximum(b, 1e-300)
        dx = np.arccos(np.clip(t, -1.0, 1.0)) * ws / (2 * np.pi)  # pi: the whole band lies in the cap
        s = (_periodic_integral(prefix, rows, x0[None] + dx[:, None])
             - _periodic_integral(prefix, rows, x0[None] - dx[:, None]))  # (bands, width, k, 4)
        if cosine:
            s = a[:, None, None] * s[..., 0, :] + b[:, None, None] * (
                np.cos(lon0)[None, :, None] * s[..., 1, :] + np.sin(lon0)[None, :, None] * s[..., 2, :])
        else:
            s = s[..., 0, :]
        total = np.einsum("b,bmc->mc", area, s)
        out[r] = total[:, :3] / total[:, 3:]
    return out


def cap_half_angle(level: int, top: int) -> float:
    """Half-angle of the caps of chain level `level` when level `top` holds the hemisphere:
    1 - cos(alpha) = omega / 2 pi = 4^(level - top), at most pi/2."""
    return math.acos(max(0.0, 1.0 - 4.0 ** (level - top)))


def prefilter(env: np.ndarray, hemisphere_width: int = HEMISPHERE_WIDTH, progress=NULL_PROGRESS) -> EnvChain:
    """The prefiltered chain of a (H, W, 3) 2:1 lat-long map (W a power of two >= hemisphere_width).

    Level l (W / 2^l wide) averages caps of half-angle cap_half_angle(l, L), L = log2(W / hemisphere_width),
    integrated over the coarsest box-reduced level that still puts CAP_BANDS / 2 rows across a
    cap. Caps under COSINE_MIN_ALPHA weigh uniformly: cos theta varies there by under 6 %.
    """
    env = np.asarray(env, dtype=np.float64)
    h, w = env.shape[:2]
    top = int(round(math.log2(w / hemisphere_width)))
    boxes = box_chain(env)
    levels = []
    progress.start("prefilter", top + 1, "levels")
    for level in range(top + 1):
        alpha = cap_half_angle(level, top)
        cosine = alpha >= COSINE_MIN_ALPHA
        rows = COSINE_CAP_ROWS if cosine else CAP_BANDS / 2
        s = level
        while s + 1 < len(boxes) and 2 * alpha * boxes[s + 1].shape[0] / np.pi >= rows:
            s += 1
        img = cap_level(boxes[s], w >> level, h >> level, alpha, cosine=cosine)
        levels.append(img.astype(np.float32))
        progress.advance(1)
    progress.finish()
    return EnvChain(tuple(levels), env.astype(np.float32))


def lookup(chain: EnvChain, uv: np.ndarray, level: np.ndarray) -> np.ndarray:
    """(n, 3) float64 trilinear lookups (bilinear in the two levels about `level`, then linear),
    as textureLod with GL_LINEAR_MIPMAP_LINEAR. uv (n, 2), level (n,) clamped to the chain."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    level = np.clip(np.asarray(level, dtype=np.float64).reshape(-1), 0.0, len(chain.levels) - 1.0)
    lo = np.floor(level).astype(np.int64)
    t = (level - lo)[:, None]
    hi = np.minimum(lo + 1, len(chain.levels) - 1)
    out = np.zeros((len(uv), 3))
    for l in np.unique(lo):
        m = lo == l
        out[m] += (1.0 - t[m]) * bilinear(chain.levels[l], uv[m])
    for l in np.unique(hi[t[:, 0] > 0]):
        m = (hi == l) & (t[:, 0] > 0)
        out[m] += t[m] * bilinear(chain.levels[l], uv[m])
    return out


def env_radiance(chain: EnvChain, directions: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """(n, 3) environment averaged over cones of solid angle omega (n,) about directions (n, 3)."""
    top = len(chain.levels) - 1  # = log2(W / 64): mip_level(omega, W) for the default chain
    level = np.clip(top + relative_level(omega), 0.0, top)
    return lookup(chain, direction_to_uv(directions).reshape(-1, 2), level)


def shade(maps, chain: EnvChain, weighting: str = "cosine") -> np.ndarray:
    """(R, R, 3) float32 radiance per texel of a white diffuse surface: F x env(B, level(F)).

    With cosine weighting this estimates (1/pi) int V(w) L(w) cos(theta) dw; a constant
    environment c gives c F exactly (up to float rounding), texel for texel.
    """
    F = np.asarray(maps.F, dtype=np.float64)
    omega = cone_solid_angle(F, weighting)
    env = env_radiance(chain, np.asarray(maps.B).reshape(-1, 3), omega.reshape(-1))
    return (F.reshape(-1, 1) * env).reshape(F.shape + (3,)).astype(np.float32)


def error_report(approx: np.ndarray, reference: np.ndarray, mask: np.ndarray,
                 reference_stderr: np.ndarray | None = None, dark: float = 0.01) -> dict:
    """Relative error of the luminance of `approx` against `reference` over `mask` texels.

    approx, reference : (..., 3); mask : (...) bool; reference_stderr : (...) standard error of
    the reference's luminance (its Monte Carlo noise floor). Relative errors skip texels darker than
    `dark` x the mean reference (a near-zero denominator says nothing about the shading); `nmae`
    (mean |error| / mean reference) covers every texel.
    """
    a, r = luminance(approx[mask]), luminance(reference[mask])
    if r.size == 0:
        return {"texels": 0}
    mean_ref = float(r.mean())
    lit = r > dark * mean_ref
    rel = np.abs(a[lit] - r[lit]) / r[lit]
    signed = (a[lit] - r[lit]) / r[lit]
    report = {
        "texels": int(r.size),
        "dark_texels_skipped": int((~lit).sum()),
        "rel_mean": float(rel.mean()) if rel.size else None,
        "rel_median": float(np.median(rel)) if rel.size else None,
        "rel_p95": float(np.percentile(rel, 95)) if rel.size else None,
        "rel_bias": float(signed.mean()) if rel.size else None,
        "nmae": float(np.abs(a - r).mean() / mean_ref) if mean_ref > 0 else None,
        "mean_reference": mean_ref,
        "mean_approx": float(a.mean()),
    }
    if reference_stderr is not None:
        noise = np.asarray(reference_stderr, dtype=np.float64)[mask][lit] / r[lit]
        report["reference_rel_stderr_mean"] = float(noise.mean()) if noise.size else None
    return report
