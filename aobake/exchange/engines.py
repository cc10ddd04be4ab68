"""Engine presets: which maps each engine's material slots take, under names that say so, in the
engine's conventions; and F packed into the AO channel of an existing ORM / mask texture.

Every preset image is a 16-bit PNG of linear data (docs/guides/engines.md: import them with sRGB off).
The tables of docs/guides/engines.md list the same files; tests/exchange/test_engines.py checks it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .images import read_image, resize

FLIP_GREEN = np.array([1.0, -1.0, 1.0], dtype=np.float32)  # OpenGL -> DirectX tangent-space convention
UNITY_OBJECT = np.array([-1.0, 1.0, 1.0], dtype=np.float32)  # Unity imports mirror x


@dataclass(frozen=True)
class Preset:
    """What one engine takes.

    prefix : str           files are NAME_<prefix>_<slot>.png
    ao : str or None       slot name of the standalone F image (None: F goes into `mask`)
    bent : str             slot name of the tangent-space B
    convention : str       'opengl' or 'directx' for `bent`
    packed : str           slot name of --pack-into's output (the texture with F in `ao_channel`)
    ao_channel : int       channel of the ORM / mask texture the engine reads AO from
    bent_object : str or None  slot of an object-space B (Unity HDRP's "Bent Normal Map OS")
    mask : str or None     slot of a generated mask map when no texture is packed (Unity HDRP)
    """

    prefix: str
    ao: str | None
    bent: str
    convention: str
    packed: str
    ao_channel: int = 0
    bent_object: str | None = None
    mask: str | None = None


PRESETS = {
    "gltf": Preset("gltf", ao="occlusion", bent="bentNormal", convention="opengl", packed="ORM"),
    "unreal": Preset("unreal", ao="AO", bent="BentNormal", convention="directx", packed="ORM"),
    "godot": Preset("godot", ao="ao", bent="bent_normal", convention="opengl", packed="orm"),
    "unity-hdrp": Preset("hdrp", ao=None, bent="BentNormalMap", convention="opengl", packed="MaskMap",
                         ao_channel=1, bent_object="BentNormalMapOS", mask="MaskMap"),
}
ORM = "orm"  # --pack-into orm: F into each glTF material's own metallicRoughness texture (exchange.gltfpack)
DEFAULT_PACKED = "ORM"  # --pack-into without a preset: NAME_ORM.png, F in R
# A generated HDRP mask map: R metallic 0, G = F, B detail mask 1 (what HDRP assumes without a
# mask map), A smoothness 1 (so the material's Smoothness Remapping max is its smoothness).
HDRP_MASK_DEFAULTS = (0.0, None, 1.0, 1.0)


def ao_channel(preset: str) -> int:
    """Channel of a packed texture that receives F: R, or G for Unity HDRP's mask map."""
    return PRESETS[preset].ao_channel if preset in PRESETS else 0


def packed_name(name: str, preset: str) -> str:
    """File name of --pack-into's output."""
    if preset in PRESETS:
        p = PRESETS[preset]
        return f"{name}_{p.prefix}_{p.packed}.png"
    return f"{name}_{DEFAULT_PACKED}.png"


def preset_images(name: str, preset: str, F: np.ndarray, B: np.ndarray, Bt: np.ndarray,
                  packed: np.ndarray | None = None) -> dict[str, tuple[str, np.ndarray]]:
    """{key: (file name, (h, w) or (h, w, c) values in [0, 1])} of a preset.

    F (R, R); B (R, R, 3) object space; Bt (R, R, 3) tangent space, OpenGL convention;
    packed: the --pack-into texture with F already in its AO channel, or None.
    """
    p = PRESETS[preset]
    stem = f"{name}_{p.prefix}_"
    bent = Bt * FLIP_GREEN if p.convention == "directx" else Bt
    out = {"bent_png": (f"{stem}{p.bent}.png", 0.5 + 0.5 * bent)}
    if p.ao is not None:
        out["ao_png"] = (f"{stem}{p.ao}.png", F)
    if p.bent_object is not None:
        out["bent_object_png"] = (f"{stem}{p.bent_object}.png", 0.5 + 0.5 * B * UNITY_OBJECT)
    if p.mask is not None and packed is None:
        mask = np.empty(F.shape + (4,), np.float32)
        for k, value in enumerate(HDRP_MASK_DEFAULTS):
            mask[..., k] = F if value is None else value
        out["mask_png"] = (f"{stem}{p.mask}.png", mask)
    return out


def read_pack_texture(path: str) -> np.ndarray:
    """The texture --pack-into names, (h, w, c) float32 in [0, 1] with 3 or 4 channels.

    Raises InputError naming the file when it is missing, unreadable or not RGB / RGBA."""
    pixels, _ = read_image(path, unassociated_alpha=True)
    if pixels.shape[2] not in (3, 4):
        raise InputError(f"{path}: --pack-into needs an RGB or RGBA texture (an ORM or mask map), "
                         f"this one has {pixels.shape[2]} channel(s)")
    if not np.isfinite(pixels).all():
        raise InputError(f"{path}: holds NaN or infinite values")
    return np.clip(pixels, 0.0, 1.0)


def pack(F: np.ndarray, texture: np.ndarray, channel: int) -> np.ndarray:
    """The texture with F (resized to its size when they differ) in `channel`; others kept."""
    h, w = texture.shape[:2]
    if F.shape != (h, w):
        F = np.clip(resize(F[..., None].astype(np.float32), w, h)[..., 0], 0.0, 1.0)
    out = np.array(texture, dtype=np.float32)
    out[..., channel] = F
    return out
