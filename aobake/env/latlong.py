"""The lat-long convention and F as a cone: directions, texture coordinates, mip levels.  [pure]

The one place of the lat-long convention, OpenEXR's LATLONG (ImfEnvmap.cpp, LatLongMap):

* +y is up; latitude = asin(y), longitude = atan2(x, z): longitude 0 is +z, +pi/2 is +x.
* Longitude runs from +pi at the image's left edge to -pi at its right edge (OpenEXR:
  x = (longitude / (-2 pi) + 0.5) (W - 1)), so +x lies a quarter of the way in, +z in the
  middle, -x at three quarters and -z on the left/right seam.
* Row 0 is latitude +pi/2 (up), the last row -pi/2.

As texture coordinates (what a shader passes to textureLod; GL addressing, texel i centred at
(i + 1/2) / W): u = 1/2 - longitude / (2 pi), v = 1/2 - latitude / pi, with v = 0 the image's
first row. OpenEXR puts longitude +-pi on the centres of the first and last columns (the seam
meridian twice); a periodic texture puts it on their outer edges: the two differ by less than
half a texel, and only in where texel centres sit, never in direction or handedness.

F as a cone (cosine weighting, F = (1/pi) int V cos): the visible set is modelled as the cone
about the normal whose cosine-weighted fraction is F, sin^2(alpha) = F, of solid angle
omega = 2 pi (1 - cos alpha) = 2 pi (1 - sqrt(1 - F)). Uniform weighting (F = omega / 2 pi):
1 - cos alpha = F. The cone is then aimed along B.
"""

from __future__ import annotations

import math

import numpy as np

HEMISPHERE_WIDTH = 64  # the level holding the hemisphere is 64 x 32: see the module docstring


LOD_BIAS = math.log2(HEMISPHERE_WIDTH / math.sqrt(2 * math.pi))  # relative to log2(sqrt(omega / omega_texel))


MIN_RELATIVE_LEVEL = -16.0  # F = 0 has no cone: any map narrower than 2^22 texels clamps to level 0


LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709


LATLONG_CHANNELS = ("R", "G", "B", "halfangle", "omega")  # EXR sorts names other than R, G, B, A


LATLONG_DOC = ("R = u, G = v (lat-long texture coordinates of B), B = relative mip level "
               "1/2 log2(omega / 2 pi) (add log2(W / 64)), halfangle = cone half-angle (radians), "
               "omega = cone solid angle (steradians)")


def direction_to_latlong(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(latitude, longitude) in radians of (n, 3) directions (any length > 0), as OpenEXR's
    LatLongMap::latLong: latitude = asin(y / |d|), longitude = atan2(x, z) (0 where x = z = 0)."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    latitude = np.arctan2(y, np.hypot(x, z))  # = asin(y / |d|), accurate near the poles too
    longitude = np.where((x == 0) & (z == 0), 0.0, np.arctan2(x, z))
    return latitude, longitude


def latlong_to_direction(latitude: np.ndarray, longitude: np.ndarray) -> np.ndarray:
    """(..., 3) unit directions, as OpenEXR's LatLongMap::direction."""
    c = np.cos(latitude)
    return np.stack([np.sin(longitude) * c, np.sin(latitude), np.cos(longitude) * c], axis=-1)


def direction_to_uv(d: np.ndarray) -> np.ndarray:
    """(..., 2) lat-long texture coordinates (u, v) in [0, 1] of directions; v = 0 is row 0 (up)."""
    latitude, longitude = direction_to_latlong(d)
    return np.stack([0.5 - longitude / (2 * np.pi), 0.5 - latitude / np.pi], axis=-1)


def uv_to_direction(uv: np.ndarray) -> np.ndarray:
    """(..., 3) unit directions of lat-long texture coordinates (inverse of direction_to_uv)."""
    uv = np.asarray(uv, dtype=np.float64)
    return latlong_to_direction(np.pi * (0.5 - uv[..., 1]), 2 * np.pi * (0.5 - uv[..., 0]))


def exr_pixel_position(d: np.ndarray, width: int, height: int) -> np.ndarray:
    """(..., 2) pixel (x, y) of directions in a width x height map, exactly as OpenEXR's
    LatLongMap::pixelPosition for a data window (0, 0) - (width - 1, height - 1)."""
    latitude, longitude = direction_to_latlong(d)
    x = longitude / (-2 * np.pi) + 0.5
    y = latitude / (-np.pi) + 0.5
    return np.stack([x * (width - 1), y * (height - 1)], axis=-1)


def cone_half_angle(F: np.ndarray, weighting: str = "cosine") -> np.ndarray:
    """Half-angle alpha (radians) of the cone about the normal whose unoccluded fraction is F:
    sin^2(alpha) = F (cosine weighting) or 1 - cos(alpha) = F (uniform)."""
    F = np.clip(np.asarray(F, dtype=np.float64), 0.0, 1.0)
    if weighting == "cosine":
        return np.arcsin(np.sqrt(F))
    if weighting == "uniform":
        return np.arccos(1.0 - F)
    raise ValueError(f"unknown weighting {weighting!r}")


def cone_solid_angle(F: np.ndarray, weighting: str = "cosine") -> np.ndarray:
    """Solid angle (steradians) of that cone: 2 pi (1 - sqrt(1 - F)) (cosine) or 2 pi F (uniform)."""
    F = np.clip(np.asarray(F, dtype=np.float64), 0.0, 1.0)
    if weighting == "cosine":
        return 2 * np.pi * (F / (1.0 + np.sqrt(1.0 - F)))  # = 1 - sqrt(1 - F) without cancellation
    if weighting == "uniform":
        return 2 * np.pi * F
    raise ValueError(f"unknown weighting {weighting!r}")


def relative_level(omega: np.ndarray) -> np.ndarray:
    """1/2 log2(omega / 2 pi): the mip level of a cone relative to the hemisphere's level (<= 0)."""
    omega = np.asarray(omega, dtype=np.float64)
    with np.errstate(divide="ignore"):
        level = 0.5 * np.log2(omega / (2 * np.pi))
    return np.clip(level, MIN_RELATIVE_LEVEL, 0.0)


def hemisphere_level(width: int) -> float:
    """log2(width / 64): the level of a width-texel-wide chain that holds hemisphere caps."""
    return math.log2(width / HEMISPHERE_WIDTH)


def mip_level(omega: np.ndarray, width: int) -> np.ndarray:
    """Level of the prefiltered chain of a width-texel map for cones of solid angle omega:
    log2(width / 64) + 1/2 log2(omega / 2 pi), clamped to [0, log2(width / 64)]."""
    return np.clip(hemisphere_level(width) + relative_level(omega), 0.0, hemisphere_level(width))


def texel_footprint_level(omega: np.ndarray, width: int) -> np.ndarray:
    """The textbook level log2(sqrt(omega / omega_texel)), omega_texel = 4 pi^2 / width^2 the solid
    angle of an equator texel of a 2:1 map (for box-filtered chains; mip_level = this - LOD_BIAS)."""
    with np.errstate(divide="ignore"):
        return 0.5 * np.log2(np.asarray(omega, dtype=np.float64) * width**2 / (4 * np.pi**2))


def latlong_channels(maps, weighting: str = "cosine") -> np.ndarray:
    """(R, R, 5) float32 NAME_latlong.exr pixels, channels LATLONG_CHANNELS (see LATLONG_DOC).

    Every texel gets values (gutter too: the maps are dilated), so the map mips like the others.
    """
    uv = direction_to_uv(maps.B)
    omega = cone_solid_angle(maps.F, weighting)
    out = np.concatenate([uv, relative_level(omega)[..., None], cone_half_angle(maps.F, weighting)[..., None],
                          omega[..., None]], axis=-1)
    return out.astype(np.float32)


def row_band_areas(height: int) -> np.ndarray:
    """(height,) solid angle per radian of longitude of each row: sin(top) - sin(bottom)."""
    edges = np.pi * (0.5 - np.arange(height + 1) / height)
    return np.sin(edges[:-1]) - np.sin(edges[1:])


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(n, c) float64 bilinear samples of a (h, w, c) lat-long image at (n, 2) texture coordinates:
    GL addressing (texel i centred at (i + 1/2) / w), longitude wraps, latitude clamps."""
    h, w, c = image.shape
    flat = image.reshape(h * w, c)
    x = uv[:, 0] * w - 0.5
    y = np.clip(uv[:, 1] * h - 0.5, 0.0, h - 1.0)
    x0 = np.floor(x)
    y0 = np.minimum(np.floor(y), max(h - 2.0, 0.0))
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    c0 = np.mod(x0, w).astype(np.int64)
    c1 = np.where(c0 + 1 == w, 0, c0 + 1)
    r0 = y0.astype(np.int64) * w
    r1 = np.minimum(y0.astype(np.int64) + 1, h - 1) * w
    top = flat.take(r0 + c0, axis=0) * (1 - fx) + flat.take(r0 + c1, axis=0) * fx
    bottom = flat.take(r1 + c0, axis=0) * (1 - fx) + flat.take(r1 + c1, axis=0) * fx
    return top * (1 - fy) + bottom * fy


def luminance(rgb: np.ndarray) -> np.ndarray:
    """(...) Rec. 709 luminance of (..., 3) linear RGB."""
    return np.asarray(rgb, dtype=np.float64) @ LUMINANCE


def srgb(linear: np.ndarray) -> np.ndarray:
    """sRGB encoding of linear values, clipped to [0, 1] (PNG previews)."""
    x = np.clip(np.nan_to_num(np.asarray(linear, dtype=np.float64)), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
