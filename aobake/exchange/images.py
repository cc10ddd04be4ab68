"""OpenImageIO reads and writes. OIIO reports errors by return value: every call is checked."""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from ..errors import BackendError, InputError, OutputError
from ..paths import check_regular
from .atomic import atomic_path, write_checked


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


PNG_COLOUR_TYPES = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> gray, gray + alpha, RGB, RGBA (alpha unassociated)


def write_png16(path: str, values: np.ndarray) -> None:
    """Write (h, w) or (h, w, c) values in [0, 1], c = 1..4, as a 16-bit PNG (gray, gray + alpha,
    RGB or RGBA, alpha stored as data as PNG defines it) of linear data.

    Encoded here rather than by OpenImageIO, whose PNG writer tags the file sRGB (sRGB, gAMA
    and cHRM chunks: a viewer or engine would then decode F and B as colour) and does not notice
    a short write (a full disk left a truncated PNG under its final name). The file holds
    IHDR, IDAT and IEND only; rows use PNG's Sub filter (sizes within 1 % of libpng's adaptive
    choice on bakes) and zlib level 3.
    """
    values = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float32)), 0.0, 1.0)  # float32: half the temporaries
    if values.ndim == 2:
        values = values[..., None]
    h, w, c = values.shape
    if c not in PNG_COLOUR_TYPES or h < 1 or w < 1:
        raise OutputError(f"{path}: a 16-bit PNG has 1 to 4 channels, got shape {values.shape}")
    data = np.round(values * np.float32(65535.0)).astype(">u2")
    del values
    with atomic_path(path) as tmp:
        write_checked(tmp, png_bytes(data.reshape(h, w * c).view(np.uint8), w, h, 16, PNG_COLOUR_TYPES[c], 2 * c))


def png_bytes(rows: np.ndarray, width: int, height: int, depth: int, colour: int, bpp: int) -> bytes:
    """A PNG file of `rows` ((height, row bytes) uint8, unfiltered): IHDR, one IDAT, IEND."""
    filtered = rows.copy()
    filtered[:, bpp:] -= rows[:, :-bpp]  # Sub: each byte minus the one a pixel before (mod 256)
    body = np.empty((height, rows.shape[1] + 1), dtype=np.uint8)
    body[:, 0] = 1
    body[:, 1:] = filtered
    del filtered
    idat = zlib.compress(body.data, 3)
    del body
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    return PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def file_bytes(path: str) -> bytes:
    """The bytes of an image this run wrote (a GLB embeds its PNGs byte for byte)."""
    with open(path, "rb") as f:
        return f.read()


def png_chunks(path: str) -> list[bytes]:
    """The chunk types of a PNG file in order; OutputError when the file is truncated or a chunk's
    CRC is wrong (the check every written PNG passes before it is renamed into place)."""
    with open(path, "rb") as f:
        data = f.read()
    if not data.startswith(PNG_SIGNATURE):
        raise OutputError(f"{path}: not a PNG file")
    kinds, i = [], len(PNG_SIGNATURE)
    while i < len(data):
        if i + 12 > len(data):
            raise OutputError(f"{path}: PNG truncated at byte {len(data)}")
        (n,) = struct.unpack(">I", data[i:i + 4])
        kind, end = data[i + 4:i + 8], i + 12 + n
        if end > len(data):
            raise OutputError(f"{path}: PNG truncated at byte {len(data)} (chunk {kind!r} needs {end})")
        (crc,) = struct.unpack(">I", data[end - 4:end])
        if zlib.crc32(data[i + 4:end - 4]) & 0xFFFFFFFF != crc:
            raise OutputError(f"{path}: PNG chunk {kind!r} is damaged (CRC)")
        kinds.append(kind)
        i = end
        if kind == b"IEND":
            break
    if not kinds or kinds[-1] != b"IEND":
        raise OutputError(f"{path}: PNG truncated (no IEND chunk)")
    return kinds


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
        check_image(path, tmp, spec)


def check_image(path: str, tmp: str, spec) -> None:
    """The written file `tmp` is whole: a PNG's chunks all there with good CRCs, an EXR that
    opens with the size and channels written and whose last rows decode (a short write
    truncates the end). OpenImageIO's PNG writer ignores short writes; this is what notices."""
    import OpenImageIO as oiio

    if tmp.lower().endswith(".png"):
        png_chunks(tmp)
        return
    inp = oiio.ImageInput.open(tmp)
    if inp is None:
        raise OutputError(f"{path}: written file does not read back ({oiio.geterror()})")
    try:
        got = inp.spec()
        if (got.width, got.height, got.nchannels) != (spec.width, spec.height, spec.nchannels):
            raise OutputError(f"{path}: written file reads back as {got.width} x {got.height} x {got.nchannels}")
        last = max(0, spec.height - 32)
        rows = inp.read_scanlines(0, 0, last, spec.height, 0, 0, spec.nchannels, "float")
        if rows is None or isinstance(rows, bool):
            raise OutputError(f"{path}: written file is truncated ({inp.geterror() or oiio.geterror()})")
    finally:
        inp.close()


MAX_IMAGE_PIXELS = 16384 * 16384  # the largest map aobake bakes; lat-long maps of 16k x 8k fit too


def check_declared_size(path: str, width: int, height: int, channels: int) -> None:
    """Refuse, before reading, an image whose declared size would need more memory than a map
    aobake bakes (or than half this machine has): a 3 MB file may declare 32768 x 16384."""
    pixels = int(width) * int(height)
    need = pixels * max(int(channels), 1) * 4
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        have = 1 << 40
    if width < 1 or height < 1 or channels < 1:
        raise InputError(f"{path}: declares an empty image ({width} x {height}, {channels} channels)")
    if pixels > MAX_IMAGE_PIXELS or need > have // 2:
        raise InputError(f"{path}: declares {width} x {height} x {channels} channels, {need / 2**30:.1f} GiB as "
                         f"float; at most {MAX_IMAGE_PIXELS:,} pixels and half of this machine's "
                         f"{have / 2**30:.0f} GiB are read")


def read_image(path: str, unassociated_alpha: bool = False) -> tuple[np.ndarray, tuple[str, ...]]:
    """Read an image as (h, w, c) float32 pixels and its channel names.

    unassociated_alpha : return a PNG's RGBA as stored (data textures), not colour x alpha."""
    path = check_regular(path)
    pixels, names = decode_image(path, path, "float", unassociated_alpha)
    return np.asarray(pixels, dtype=np.float32), names


def decode_image(path: str, name: str, pixel_type: str | None, unassociated_alpha: bool):
    """((h, w, c) pixels, channel names) of the image file `path`; errors name `name` (the file
    the user knows, where `path` is a temporary copy). pixel_type: 'float', or None for the
    stored type (uint16 for 16-bit and float files, else uint8)."""
    import OpenImageIO as oiio

    check_png_complete(path, name)
    config = oiio.ImageSpec()
    if unassociated_alpha:
        config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise InputError(f"{name}: cannot read image ({oiio.geterror() or 'unknown format'})")
    try:
        spec = inp.spec()
        check_declared_size(name, spec.width, spec.height, spec.nchannels)
        if pixel_type is None:
            pixel_type = "uint16" if spec.format.basetype in (oiio.UINT16, oiio.HALF, oiio.FLOAT) else "uint8"
        pixels = inp.read_image(0, 0, 0, spec.nchannels, pixel_type)
        if pixels is None or isinstance(pixels, bool):
            raise InputError(f"{name}: cannot read pixels ({inp.geterror() or oiio.geterror()})")
        names = tuple(spec.channelnames)
    finally:
        inp.close()
    pixels = np.asarray(pixels)
    return (pixels[..., None] if pixels.ndim == 2 else pixels), names




def check_png_complete(path: str, name: str | None = None) -> None:
    """InputError when `path` is a PNG that ends before its IEND chunk. libpng prints its own
    'libpng error: ...' line to stderr on a truncated file, beside aobake's one-line error, so a
    truncated PNG is found here first, by walking the chunk headers (8 bytes each, no pixels read)."""
    with open(path, "rb") as f:
        if f.read(8) != PNG_SIGNATURE:
            return  # not a PNG: the reader's own checks apply
        size = os.fstat(f.fileno()).st_size
        while True:
            head = f.read(8)
            if len(head) < 8:
                raise InputError(f"{name or path}: truncated PNG (ends before its IEND chunk)")
            length, kind = int.from_bytes(head[:4], "big"), head[4:]
            if f.tell() + length + 4 > size:
                raise InputError(f"{name or path}: truncated PNG (its {kind.decode('latin-1')!r} chunk is cut short)")
            if kind == b"IEND":
                return
            f.seek(length + 4, os.SEEK_CUR)  # data and CRC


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
