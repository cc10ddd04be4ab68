"""Settings, each declared once: a frozen dataclass per command family, checked on construction.

Every knob lives in a declaration (`setting()`: default, kind, range or choices, help text,
group, command-line form), so the command line (aobake.cli.options), TOML configs, the checks
and the docs' option reference are all made from it; rules between settings sit in a table
beside the fields. declare: the machinery; bake: BakeSettings; terrain: TerrainOptions;
density: the --texel-density list read.
"""

from .bake import (
    ACCUMS,
    ADAPTIVE_MAX_SAMPLES,
    BENT_SPACES,
    FALLOFFS,
    FIELD_OF_KEY,
    GROUPS,
    MAX_RESOLUTION,
    MAX_SAMPLES,
    METHODS,
    NORMAL_CONVENTIONS,
    PRESETS,
    SAMPLERS,
    SELF_OCCLUSION,
    SETTING_KEYS,
    SPEED_ONLY,
    STOPPING_RULES,
    UV_MODES,
    WEIGHTINGS,
    BakeSettings,
    estimated_bytes,
    specs,
    trace_sampler,
)
from .declare import KINDS, Real, Rule, Spec, check_settings, declared, setting
from .terrain import TERRAIN_GROUPS, TerrainOptions

__all__ = ["ADAPTIVE_MAX_SAMPLES",
           "ACCUMS", "BENT_SPACES", "FALLOFFS", "FIELD_OF_KEY", "GROUPS", "KINDS", "MAX_RESOLUTION", "MAX_SAMPLES",
           "METHODS", "NORMAL_CONVENTIONS", "PRESETS", "SAMPLERS", "SELF_OCCLUSION", "SETTING_KEYS", "SPEED_ONLY",
           "STOPPING_RULES", "TERRAIN_GROUPS", "UV_MODES", "WEIGHTINGS", "BakeSettings", "Real", "Rule", "Spec",
           "TerrainOptions", "check_settings", "declared", "estimated_bytes", "setting", "specs", "trace_sampler"]
