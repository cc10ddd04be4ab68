"""Environment map files: lat-long HDR/EXR maps read (validated), the prefiltered chain written as
a MIP-mapped lat-long EXR and read back.  [edge: OpenImageIO, files]"""

from __future__ import annotations

import math
import os

import numpy as np

from ..errors import InputError, OutputError
from ..exchange.atomic import atomic_path
from ..exchange.images import read_image, resize
from .chain import EnvChain, box_chain
from .latlong import HEMISPHERE_WIDTH

ENV_SUFFIXES = (".hdr", ".exr")


MAX_RADIANCE = 1e18  # squared (variances, luminance sums) it stays below float32's 3.4e38; the sun is ~1e9


def load_env(path: str) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of a lat-long .hdr/.exr, resized to a 2:1 power of two.

    Raises InputError naming the file when it is unreadable, too small, holds non-finite values
    or radiance beyond MAX_RADIANCE.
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
    brightest = float(np.abs(pixels).max())
    if brightest > MAX_RADIANCE:
        raise InputError(f"{path}: radiance reaches {brightest:.3g}; at most {MAX_RADIANCE:.0e} (the float32 "
                         "prefilter and reference square it; scale the map down)")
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
    levels: list[np.ndarray] = []
    try:
        while inp.seek_subimage(0, len(levels)):
            levels.append(np.asarray(inp.read_image("float"), dtype=np.float32))
    finally:
        inp.close()
    return levels
