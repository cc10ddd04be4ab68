"""OpenImageIO reads and writes. OIIO reports errors by return value: every call is checked."""

from __future__ import annotations

import os

import numpy as np

from ..errors import BackendError, InputError, OutputError
from .atomic import atomic_path


def write_exr(path: str, pixels: np.ndarray, channels: tuple[str, ...]) -> None:
    """Write (h, w, c) float32 pixels as a zip-compressed float EXR with named channels."""
    import OpenImageIO as oiio

    pixels = np.ascontiguousarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, "float")
    spec.channelnames = tuple(channels)
    spec.attribute("compression", "zip")
    spec.attribute("DateTime", "")  # else OpenImageIO stamps the second: same maps, other bytes
    if "A" in channels:
        spec.alpha_channel = channels.index("A")
    _write(path, spec, pixels)


def write_png16(path: str, values: np.ndarray) -> None:
    """Write (h, w) or (h, w, 3) values in [0, 1] as a 16-bit PNG (gray or RGB)."""
    import OpenImageIO as oiio

    values = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float32)), 0.0, 1.0)  # float32: half the temporaries
    if values.ndim == 2:
        values = values[..., None]
    data = np.round(values * np.float32(65535.0)).astype(np.uint16)
    del values
    h, w, c = data.shape
    spec = oiio.ImageSpec(w, h, c, "uint16")
    spec.attribute("oiio:UnassociatedAlpha", 1)  # RGBA: write A as data, never divide colour by it
    spec.attribute("png:compressionLevel", 3)  # measured: 20% faster than 6, files 1% larger (noise)
    _write(path, spec, np.ascontiguousarray(data))


def write_png8(path: str, values: np.ndarray) -> None:
    """Write (h, w, c) values in [0, 1] as an 8-bit PNG (previews)."""
    import OpenImageIO as oiio

    values = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), 0.0, 1.0)
    if values.ndim == 2:
        values = values[..., None]
    data = np.round(values * 255.0).astype(np.uint8)
    h, w, c = data.shape
    _write(path, oiio.ImageSpec(w, h, c, "uint8"), np.ascontiguousarray(data))


def _write(path: str, spec, pixels: np.ndarray) -> None:
    import OpenImageIO as oiio

    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise OutputError(f"{path}: cannot create image writer ({oiio.geterror() or 'unknown format'})")
        try:
            if not out.open(tmp, spec):
                raise OutputError(f"{path}: cannot open for writing ({out.geterror() or oiio.geterror()})")
            if not out.write_image(pixels):
                raise OutputError(f"{path}: write failed ({out.geterror() or oiio.geterror()})")
        finally:
            ok = out.close()
        if not ok:
            raise OutputError(f"{path}: write failed on close ({out.geterror() or oiio.geterror()})")


def read_image(path: str, unassociated_alpha: bool = False) -> tuple[np.ndarray, tuple[str, ...]]:
    """Read an image as (h, w, c) float32 pixels and its channel names.

    unassociated_alpha : return a PNG's RGBA as stored (data textures), not colour x alpha."""
    import OpenImageIO as oiio

    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    config = oiio.ImageSpec()
    if unassociated_alpha:
        config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise InputError(f"{path}: cannot read image ({oiio.geterror() or 'unknown format'})")
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None or isinstance(pixels, bool):
            raise InputError(f"{path}: cannot read pixels ({inp.geterror() or oiio.geterror()})")
        names = tuple(spec.channelnames)
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    return pixels, names


def fill_holes(pixels: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """Push-pull fill (OpenImageIO) of uncovered texels from covered ones.

    pixels : (h, w, c) float32; coverage : (h, w) bool. Covered texels are returned unchanged.
    """
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    rgba = np.concatenate([pixels, coverage[..., None].astype(np.float32)], axis=-1)
    rgba[~coverage] = 0.0  # push-pull treats colour as premultiplied by alpha
    spec = oiio.ImageSpec(w, h, c + 1, "float")
    spec.alpha_channel = c
    buf = oiio.ImageBuf(spec)
    if not buf.set_pixels(oiio.ROI(), np.ascontiguousarray(rgba)):
        raise BackendError(f"gutter fill: cannot set pixels ({buf.geterror()})")
    del rgba  # OpenImageIO holds its own copy
    out = oiio.ImageBuf()
    if not oiio.ImageBufAlgo.fillholes_pushpull(out, buf):
        raise BackendError(f"gutter fill failed ({out.geterror() or oiio.geterror()})")
    filled = pixels_of(out)[..., :c]
    return np.where(coverage[..., None], pixels, filled).astype(np.float32)


def pixels_of(buf) -> np.ndarray:
    """An ImageBuf's float pixels, or BackendError when OpenImageIO has none to give."""
    import OpenImageIO as oiio

    pixels = buf.get_pixels(oiio.FLOAT)
    if pixels is None:
        raise BackendError(f"OpenImageIO returned no pixels ({buf.geterror()})")
    return pixels


def resize(pixels: np.ndarray, width: int, height: int) -> np.ndarray:
    """OpenImageIO resize (its default filter) of (h, w, c) pixels to height x width."""
    import OpenImageIO as oiio


    h, w, c = pixels.shape
    src = oiio.ImageBuf(oiio.ImageSpec(w, h, c, "float"))
    if not src.set_pixels(oiio.ROI(), np.ascontiguousarray(pixels, dtype=np.float32)):
        raise BackendError(f"resize: cannot set pixels ({src.geterror()})")
    dst = oiio.ImageBufAlgo.resize(src, roi=oiio.ROI(0, width, 0, height, 0, 1, 0, c))
    if dst.has_error:
        raise BackendError(f"resize failed ({dst.geterror()})")
    resized = dst.get_pixels(oiio.FLOAT)
    if resized is None:
        raise BackendError(f"resize: OpenImageIO returned no pixels ({dst.geterror()})")
    return resized.reshape(height, width, c)
