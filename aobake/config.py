"""Bake settings: one frozen dataclass, validated on construction.

Every knob a bake has lives here, so the CLI, TOML configs and the manifest agree on names.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .errors import ConfigError

WEIGHTINGS = ("cosine", "uniform")
SAMPLERS = ("sobol", "stratified", "random")
UV_MODES = ("auto", "keep", "xatlas")
METHODS = ("rt", "gl", "both")
ACCUMS = ("float32", "float16")
STOPPING_RULES = ("qmc", "binomial")

SPEED_ONLY = ("threads", "quiet", "cache_dir", "use_cache")  # never change a bake's bytes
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
    per_vertex : bool
        Bake F and B per vertex (GLB COLOR_0 / _BENT_NORMAL and PLY) instead of into maps.
    target_error, min_samples :
        Adaptive sampling: trace min_samples rays per point, then double the count of points
        whose standard error of F exceeds target_error, up to `samples` (None = fixed count).
    stopping : str
        Adaptive sampling's error estimate: 'qmc' (the spread of K independently shifted Sobol
        replicates per point, aobake.adaptive; with other samplers the binomial rule) or
        'binomial' (sqrt(p (1 - p) / n), which overstates Sobol's error several times).
    denoise : bool
        Denoise F, B and stderr over the surface after tracing (aobake.denoise): neighbours in
        3-D on the same part of the mesh, never across parts, the gutter or uncovered texels.
    bent_normal : bool
        Accumulate B (off: B is the shading normal, and the trace skips the direction sums).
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
    bent_normal: bool = True
    per_vertex: bool = False
    target_error: float | None = None
    min_samples: int = 32
    stopping: str = "qmc"
    denoise: bool = False
    quiet: bool = False
    name: str | None = None

    def __post_init__(self) -> None:
        res = self.resolution
        if isinstance(res, int) and not isinstance(res, bool) and res > MAX_RESOLUTION:
            need = estimated_bytes(res, self.supersample if isinstance(self.supersample, int) else 1)
            raise ConfigError(f"resolution {self.resolution} would need about {need / 2**30:,.0f} GiB of memory; "
                              f"resolution must be an integer in [1, {MAX_RESOLUTION}]")
        _check_int("resolution", self.resolution, 1, MAX_RESOLUTION)
        _check_int("samples", self.samples, 1, MAX_SAMPLES)
        _check_int("supersample", self.supersample, 1, 16)
        _check_int("padding", self.padding, 0, 4096)
        _check_int("threads", self.threads, 0, 4096)
        _check_int("lights", self.lights, 1, 1 << 16)
        _check_int("shadow_resolution", self.shadow_resolution, 16, MAX_RESOLUTION)
        _check_int("seed", self.seed, 0, 2**63 - 1)
        _check_int("pcf", self.pcf, 0, 8)
        _check_int("min_samples", self.min_samples, 1, MAX_SAMPLES)
        te = self.target_error
        if te is not None and (isinstance(te, bool) or not isinstance(te, (int, float)) or not 0 < te < 1):
            raise ConfigError(f"target_error must be a number in (0, 1), got {te!r}")
        _check_int("atlas_padding", self.atlas_padding, 0, 64)
        _check_int("atlas_piece_faces", self.atlas_piece_faces, 64, 1 << 31)
        _check_int("atlas_max_iterations", self.atlas_max_iterations, 1, 100)
        _check_choice("weighting", self.weighting, WEIGHTINGS)
        _check_choice("sampler", self.sampler, SAMPLERS)
        _check_choice("uv", self.uv, UV_MODES)
        _check_choice("method", self.method, METHODS)
        _check_choice("accum", self.accum, ACCUMS)
        _check_choice("stopping", self.stopping, STOPPING_RULES)
        for flag in ("atlas_brute_force", "use_cache", "bent_normal", "per_vertex", "quiet", "denoise"):
            if not isinstance(getattr(self, flag), bool):
                raise ConfigError(f"{flag} must be true or false, got {getattr(self, flag)!r}")
        for text in ("cache_dir", "name"):
            value = getattr(self, text)
            if value is not None and (not isinstance(value, str) or not value):
                raise ConfigError(f"{text} must be a non-empty string, got {value!r}")
        md = self.max_distance
        if isinstance(md, bool) or not isinstance(md, (int, float)) or math.isnan(md) or md <= 0:
            raise ConfigError(f"max_distance must be a positive number (or inf), got {md!r}")
        if self.method in ("gl", "both") and not math.isinf(md):
            raise ConfigError("max_distance is not supported by --method gl/both: a shadow map stores only the "
                              "first surface towards each light, so occluders beyond a distance cannot be dropped")
        if self.resolution * self.supersample > MAX_RESOLUTION:
            raise ConfigError(
                f"resolution x supersample = {self.resolution * self.supersample} exceeds "
                f"{MAX_RESOLUTION}; lower one of them"
            )

    def result_dict(self) -> dict:
        """The settings that decide the result (for build keys): speed-only ones left out."""
        return {k: v for k, v in self.to_dict().items() if k not in SPEED_ONLY}

    def replace(self, **changes) -> BakeSettings:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain-JSON form for the manifest (inf written as null)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if math.isinf(d["max_distance"]):
            d["max_distance"] = None
        return d


BYTES_PER_FINE_TEXEL = 160  # raster best-candidate arrays + texel attributes + maps, measured order


def estimated_bytes(resolution: int, supersample: int = 1) -> int:
    """Memory a bake of this size needs, roughly, before tracing (which is chunked)."""
    return (resolution * supersample) ** 2 * BYTES_PER_FINE_TEXEL


def _check_int(name: str, value, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


def _check_choice(name: str, value, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")


# --- TOML configuration files ------------------------------------------------------------------

ASSET_KEYS = ("name", "inputs", "scene")  # keys of an [[asset]] table besides the settings
SCENES = ("demo",)  # built-in procedural scenes an asset may name instead of inputs
SETTING_KEYS = tuple(f.name for f in dataclasses.fields(BakeSettings) if f.name not in ("quiet", "name"))


@dataclass(frozen=True)
class AssetConfig:
    """One asset of a config file: what to bake and how.

    inputs : tuple of str
        Mesh paths, resolved relative to the config file.
    scene : str or None
        A built-in procedural scene (SCENES) instead of inputs.
    settings : BakeSettings
        [defaults], then the asset's own keys, then command-line overrides.
    """

    name: str
    inputs: tuple
    scene: str | None
    settings: BakeSettings
    source: str


def load_config(path, overrides: dict | None = None) -> list[AssetConfig]:
    """Read a TOML config: an optional [defaults] table and any number of [[asset]] tables.

    A file without [[asset]] tables is one asset made of its top-level keys. Unknown keys and
    bad values raise ConfigError naming the file, the table, the key and what is allowed.
    """
    import os

    doc = _read_toml(path)
    top = {k: v for k, v in doc.items() if k not in ("defaults", "asset")}
    defaults = doc.get("defaults", {})
    assets = doc.get("asset", [])
    if not isinstance(defaults, dict) or not isinstance(assets, list):
        raise ConfigError(f"{path}: [defaults] must be a table and [[asset]] an array of tables")
    _check_keys(path, "defaults", defaults, SETTING_KEYS)
    if assets and top:
        raise ConfigError(f"{path}: keys {', '.join(sorted(top))} outside any table; put them in [defaults] "
                          "or an [[asset]]")
    if not assets:
        assets = [top] if top else []
    base = os.path.dirname(os.path.abspath(os.fspath(path)))
    out, names = [], set()
    for i, table in enumerate(assets):
        label = f"asset {table.get('name', i + 1)!s}"
        _check_keys(path, label, table, SETTING_KEYS + ASSET_KEYS)
        out.append(_asset(path, base, label, table, defaults, overrides or {}))
        if out[-1].name in names:
            raise ConfigError(f"{path}: two assets are named {out[-1].name!r}")
        names.add(out[-1].name)
    return out


def settings_from_table(path, label: str, values: dict) -> BakeSettings:
    """BakeSettings from config values; a bad value becomes an error naming file and table."""
    values = dict(values)
    md = values.get("max_distance")
    if md in ("inf", "unlimited") or (isinstance(md, float) and math.isinf(md)):
        values["max_distance"] = math.inf
    elif isinstance(md, int) and not isinstance(md, bool):
        values["max_distance"] = float(md)
    try:
        return BakeSettings(**values)
    except ConfigError as exc:
        raise ConfigError(f"{path}: [{label}] {exc}") from None


def _asset(path, base: str, label: str, table: dict, defaults: dict, overrides: dict) -> AssetConfig:
    import os

    inputs, scene = table.get("inputs", []), table.get("scene")
    if isinstance(inputs, str):
        inputs = [inputs]
    if not isinstance(inputs, list) or not all(isinstance(p, str) and p for p in inputs):
        raise ConfigError(f"{path}: [{label}] inputs must be a list of mesh paths")
    if scene is not None and scene not in SCENES:
        raise ConfigError(f"{path}: [{label}] scene must be one of {', '.join(SCENES)}; got {scene!r}")
    if bool(inputs) == bool(scene):
        raise ConfigError(f"{path}: [{label}] give either inputs (mesh files) or scene (one of {', '.join(SCENES)})")
    resolved = tuple(p if os.path.isabs(p) else os.path.normpath(os.path.join(base, p)) for p in inputs)
    name = table.get("name") or (os.path.splitext(os.path.basename(resolved[0]))[0] if resolved else scene)
    if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
        raise ConfigError(f"{path}: [{label}] name must be a plain file-name prefix, got {name!r}")
    values = {**defaults, **{k: v for k, v in table.items() if k not in ASSET_KEYS}, **overrides}
    settings = settings_from_table(path, label, values).replace(name=name)
    return AssetConfig(name, resolved, scene, settings, os.fspath(path))


def _check_keys(path, label: str, table: dict, allowed: tuple) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{path}: unknown key {key!r} in [{label}]; allowed: {', '.join(allowed)}")


def _read_toml(path) -> dict:
    import os

    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    if not os.path.isfile(path):
        raise ConfigError(f"{path}: no such config file")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
