"""TOML config files: an optional [defaults] table and [[asset]] tables, read into AssetConfigs whose
BakeSettings are checked; unknown keys and bad values are errors naming the file, the table and the key."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from ..config import FIELD_OF_KEY, SETTING_KEYS, BakeSettings
from ..config.density import from_config as density_from_config
from ..errors import ConfigError
from ..paths import check_regular, name_problem
from .engines import ORM

ASSET_KEYS = ("name", "inputs", "scene")  # keys of an [[asset]] table besides the settings


SCENES = ("demo",)  # built-in procedural scenes an asset may name instead of inputs


MAX_CONFIG_BYTES = 64 << 20  # far above any hand-written config; a bound on what the reader holds


# paths in a config (meshes, the texture to pack into), relative to it (command-line ones: to the
# working folder)
PATH_KEYS = ("from", "cage", "occluders", "pack_into")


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
    if not isinstance(defaults, dict) or not isinstance(assets, list) or not all(isinstance(a, dict) for a in assets):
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
        label = f"asset {table['name']}" if name_problem(table.get("name")) is None else f"asset {i + 1}"
        _check_keys(path, label, table, SETTING_KEYS + ASSET_KEYS)
        out.append(_asset(path, base, label, table, defaults, overrides or {}))
        if out[-1].name in names:
            raise ConfigError(f"{path}: two assets are named {out[-1].name!r}")
        names.add(out[-1].name)
    return out


def load_configs(paths) -> list[AssetConfig]:
    """The assets of several config files, in order; their names must be unique across them."""
    from collections import Counter

    assets = [a for path in paths for a in load_config(path)]
    dupes = sorted(name for name, n in Counter(a.name for a in assets).items() if n > 1)
    if dupes:
        raise ConfigError(f"asset names must be unique across configs: {', '.join(dupes)}")
    return assets


def settings_from_table(path, label: str, values: dict) -> BakeSettings:
    """BakeSettings from config values; a bad value becomes an error naming file and table."""
    values = {FIELD_OF_KEY.get(k, k): v for k, v in values.items()}
    if "texel_density" in values:
        values["texel_density"] = density_from_config(values["texel_density"])
    md = values.get("max_distance")
    if md in ("inf", "unlimited") or (isinstance(md, float) and md == math.inf):  # -inf is refused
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
    # a name given is checked as given: "" and 0 are not "no name" (they silently meant the stem)
    name = table["name"] if "name" in table else (
        os.path.splitext(os.path.basename(resolved[0]))[0] if resolved else scene)
    problem = name_problem(name)
    if problem is not None or not isinstance(name, str):
        raise ConfigError(f"{path}: [{label}] name {problem}")
    values = {**defaults, **{k: v for k, v in table.items() if k not in ASSET_KEYS}}
    for key in PATH_KEYS:
        if key == "pack_into" and values.get(key) == ORM:
            continue  # --pack-into orm: each material's own texture, not a file beside the config
        values[key] = _relative_to(base, values[key]) if key in values else None
        if values[key] is None:
            del values[key]
    if isinstance(values.get("from"), str):
        values["from"] = [values["from"]]
    values = {FIELD_OF_KEY.get(k, k): v for k, v in values.items()}
    values.update(overrides)
    settings = settings_from_table(path, label, values).replace(name=name)
    return AssetConfig(name, resolved, scene, settings, os.fspath(path))


def _relative_to(base: str, value):
    """Mesh path(s) of a config resolved against its folder; other values pass on to the checks."""
    import os

    def resolve(p):
        return p if not isinstance(p, str) or not p or os.path.isabs(p) else os.path.normpath(os.path.join(base, p))

    if isinstance(value, list):
        return [resolve(p) for p in value]
    return resolve(value)


def _check_keys(path, label: str, table: dict, allowed: tuple) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{path}: unknown key {key!r} in [{label}]; allowed: {', '.join(allowed)}")


def _read_toml(path) -> dict:
    import os

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # Python 3.10
        import tomli as tomllib
    check_regular(path, " (a config file)", ConfigError)
    try:
        if os.path.getsize(path) > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: {os.path.getsize(path):,} bytes; config files are limited to "
                              f"{MAX_CONFIG_BYTES:,} (split it: batch takes many configs)")
        with open(path, "rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
        text = data.decode("utf-8")
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); TOML files are UTF-8") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (nested too deeply)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
