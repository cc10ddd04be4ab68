"""Lat-long environment lighting from the baked maps: radiance = F x env(B, level(F)).  [pure]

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
import os

import numpy as np

from ..errors import InputError, OutputError
from ..exchange.atomic import atomic_path
from ..exchange.images import read_image
from .chain import EnvChain, box_chain, resize
from .latlong import HEMISPHERE_WIDTH

ENV_SUFFIXES = (".hdr", ".exr")


def load_env(path: str) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of a lat-long .hdr/.exr, resized to a 2:1 power of two.

    Raises InputError naming the file when it is unreadable, too small or holds non-finite values.
    """
    if os.path.splitext(str(path))[1].lower() not in ENV_SUFFIXES:
        raise InputError(f"{path}: environment maps are lat-long {' or '.join(ENV_SUFFIXES)} files")
    pixels, _ = read_image(path)
    h, w, c = pixels.shape
    if w != 2 * h:
        raise InputError(f"{path}: a lat-long map is twice as wide as high; this one is {w} x {h}")
    if c < 3:
        pixels = np.repeat(pixels[..., :1], 3, axis=-1)
    pixels = pixels[..., :3]
    if not np.isfinite(pixels).all():
        raise InputError(f"{path}: environment map holds {int((~np.isfinite(pixels)).sum())} NaN or infinite values")
    if w < HEMISPHERE_WIDTH or h < 2:
        raise InputError(f"{path}: environment map is {w} x {h}; lat-long maps need at least "
                         f"{HEMISPHERE_WIDTH} x {HEMISPHERE_WIDTH // 2} texels")
    width = 1 << max(int(round(math.log2(w))), int(math.log2(HEMISPHERE_WIDTH)))
    if (w, h) != (width, width // 2):
        pixels = resize(pixels, width, width // 2)
    return np.maximum(pixels, 0.0).astype(np.float32)  # negative radiance is a file's rounding


def write_chain(path: str, chain: EnvChain) -> None:
    """The chain as a tiled, MIP-mapped lat-long EXR (OpenImageIO), ready for an engine's texture
    loader: levels 0..log2(W / 64) as prefiltered, then area-weighted box reductions down to
    1 x 1, which OpenEXR's MIPMAP_LEVELS mode requires and the shader never reaches (its level
    is at most log2(W / 64); set GL_TEXTURE_MAX_LEVEL there). Values are texel-centred at
    (i + 1/2) / W as a GL texture samples them; OpenImageIO tags lat-long environments with
    oiio:sampleborder 1 regardless (OpenEXR's centres, under half a texel away)."""
    import OpenImageIO as oiio


    levels = [np.asarray(lvl, dtype=np.float32) for lvl in chain.levels]
    levels += [lvl.astype(np.float32) for lvl in box_chain(levels[-1])[1:]]
    while levels[-1].shape[1] > 1:  # the 2 x 1 level's last step: one texel of both
        levels.append(levels[-1].mean(axis=1, keepdims=True).astype(np.float32))
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise OutputError(f"{path}: cannot create image writer ({oiio.geterror()})")
        for level, img in enumerate(levels):
            h, w = img.shape[:2]
            spec = oiio.ImageSpec(w, h, 3, "float")
            spec.tile_width = spec.tile_height = 64
            spec.attribute("textureformat", "LatLong Environment")  # makes OpenEXR write MIPMAP_LEVELS
            spec.attribute("compression", "zip")
            if not (out.open(tmp, spec, "Create" if level == 0 else "AppendMIPLevel")
                    and out.write_image(np.ascontiguousarray(img))):
                raise OutputError(f"{path}: cannot write MIP level {level} ({out.geterror() or oiio.geterror()})")
        if not out.close():
            raise OutputError(f"{path}: write failed on close ({out.geterror()})")
        del out  # the EXR library finishes the file when the writer goes


def read_chain_levels(path: str) -> list:
    """Every MIP level of an EXR as (h, w, c) float32, finest first (OpenImageIO)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise InputError(f"{path}: cannot read image ({oiio.geterror()})")
    levels = []
    try:
        while inp.seek_subimage(0, len(levels)):
            levels.append(np.asarray(inp.read_image("float"), dtype=np.float32))
    finally:
        inp.close()
    return levels
