"""Bake settings: one frozen dataclass, validated on construction.

Every knob a bake has lives here, so the CLI, TOML configs and the manifest agree on names.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from .errors import ConfigError

WEIGHTINGS = ("cosine", "uniform")
SAMPLERS = ("sobol", "stratified", "random")
UV_MODES = ("auto", "keep", "xatlas")
METHODS = ("rt", "gl", "both")
ACCUMS = ("float32", "float16")

MAX_RESOLUTION = 16384
MAX_SAMPLES = 1 << 16


@dataclass(frozen=True)
class BakeSettings:
    """Everything that decides a bake's result (and a few things that only decide its speed).

    resolution : int
        Output maps are resolution x resolution texels.
    samples : int
        Rays per surface point (per sub-texel point with supersampling).
    weighting : str
        'cosine' (F is the cosine-weighted unoccluded fraction, as Cycles bakes AO) or 'uniform'.
    max_distance : float
        Rays longer than this (scene units) count as unoccluded; inf = unlimited.
    sampler : str
        Hemisphere point set: 'sobol' (2-D Sobol, per-texel random shift), 'stratified', 'random'.
    seed : int
        Seeds every random choice; same seed, same maps, bit for bit, whatever `threads` is.
    padding : int
        Texels of gutter fill around charts (0 = none).
    supersample : int
        K: K x K sub-texel points per texel, averaged.
    uv : str
        'auto' (keep valid mesh UVs, else unwrap), 'keep' (mesh UVs or error), 'xatlas' (always unwrap).
    threads : int
        Trace threads; 0 = all cores. Does not change the result.
    method : str
        'rt' (Embree), 'gl' (shadow-map many-lights accumulation), 'both' (and compare).
    atlas_padding, atlas_piece_faces, atlas_max_iterations, atlas_brute_force :
        xatlas options (texels between charts, faces per separately charted piece, chart
        iterations, brute-force packing).
    cache_dir, use_cache :
        Atlas cache folder (None: $AOBAKE_CACHE or ~/.cache/aobake) and whether to use it.
    lights, shadow_resolution, accum, pcf :
        GL bake: number of directional lights, depth-map size, accumulation target precision
        ('float32' or 'float16'), PCF kernel radius in shadow-map texels (0 = off).
    """

    resolution: int = 1024
    samples: int = 256
    weighting: str = "cosine"
    max_distance: float = math.inf
    sampler: str = "sobol"
    seed: int = 0
    padding: int = 16
    supersample: int = 1
    uv: str = "auto"
    threads: int = 0
    method: str = "rt"
    lights: int = 512
    shadow_resolution: int = 2048
    accum: str = "float32"
    pcf: int = 0
    atlas_padding: int = 2
    atlas_piece_faces: int = 4096
    atlas_max_iterations: int = 1
    atlas_brute_force: bool = False
    cache_dir: str | None = None  # speed only: where atlases are cached (None = default folder)
    use_cache: bool = True
    quiet: bool = False
    name: str | None = None
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        _check_int("resolution", self.resolution, 1, MAX_RESOLUTION)
        _check_int("samples", self.samples, 1, MAX_SAMPLES)
        _check_int("supersample", self.supersample, 1, 16)
        _check_int("padding", self.padding, 0, 4096)
        _check_int("threads", self.threads, 0, 4096)
        _check_int("lights", self.lights, 1, 1 << 16)
        _check_int("shadow_resolution", self.shadow_resolution, 16, MAX_RESOLUTION)
        _check_int("seed", self.seed, 0, 2**63 - 1)
        _check_int("pcf", self.pcf, 0, 8)
        _check_int("atlas_padding", self.atlas_padding, 0, 64)
        _check_int("atlas_piece_faces", self.atlas_piece_faces, 64, 1 << 31)
        _check_int("atlas_max_iterations", self.atlas_max_iterations, 1, 100)
        _check_choice("weighting", self.weighting, WEIGHTINGS)
        _check_choice("sampler", self.sampler, SAMPLERS)
        _check_choice("uv", self.uv, UV_MODES)
        _check_choice("method", self.method, METHODS)
        _check_choice("accum", self.accum, ACCUMS)
        md = self.max_distance
        if isinstance(md, bool) or not isinstance(md, (int, float)) or math.isnan(md) or md <= 0:
            raise ConfigError(f"max_distance must be a positive number (or inf), got {md!r}")
        if self.resolution * self.supersample > MAX_RESOLUTION:
            raise ConfigError(
                f"resolution x supersample = {self.resolution * self.supersample} exceeds "
                f"{MAX_RESOLUTION}; lower one of them"
            )

    def replace(self, **changes) -> BakeSettings:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain-JSON form for the manifest (inf written as null)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "extra"}
        if math.isinf(d["max_distance"]):
            d["max_distance"] = None
        return d


def _check_int(name: str, value, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


def _check_choice(name: str, value, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")
