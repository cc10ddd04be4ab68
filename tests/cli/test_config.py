"""TOML configs: defaults, overrides, and errors that name the file, the table and the key."""

import math
import sys

import click
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from aobake.cli import main
from aobake.cli.options import option_values
from aobake.config import FIELD_OF_KEY, SETTING_KEYS, BakeSettings, Real, TerrainOptions, declared, specs
from aobake.config.density import parse as parse_density
from aobake.errors import ConfigError, SettingError
from aobake.exchange.configfile import PATH_KEYS, load_config
from tests.helpers.scenes import REPO

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as the tomli package (a dependency there)
    import tomli as tomllib


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_then_asset_then_overrides(tmp_path):
    p = write(tmp_path, '[defaults]\nresolution = 256\nsamples = 64\n'
                        '[[asset]]\nname = "a"\ninputs = ["m/a.obj"]\nsamples = 32\n'
                        '[[asset]]\ninputs = ["b.ply"]\nmax_distance = "inf"\n')
    a, b = load_config(p, overrides={"seed": 7})
    assert (a.name, a.settings.resolution, a.settings.samples, a.settings.seed) == ("a", 256, 32, 7)
    assert a.inputs == (str(tmp_path / "m" / "a.obj"),)
    assert (b.name, b.settings.samples, b.settings.max_distance) == ("b", 64, math.inf)


def test_default_toml_documents_every_setting():
    """configs/default.toml sets every setting to its default (those whose default is "none",
    cache_dir and target_error, in a comment: TOML has no null)."""
    path = REPO / "configs" / "default.toml"
    text = path.read_text()
    for key in SETTING_KEYS:
        field = FIELD_OF_KEY.get(key, key)  # 'from' is the TOML key of sources
        assert f"{key} =" in text if getattr(BakeSettings(), field) is not None else f"# {key} =" in text, key
    doc = tomllib.loads(text)["defaults"]
    defaults = BakeSettings()
    for key, value in doc.items():
        expected = getattr(defaults, key)
        expected = list(expected) if isinstance(expected, tuple) else expected  # TOML arrays are lists
        assert value == ("inf" if expected == math.inf else expected), key


@pytest.mark.parametrize("text, message", [
    ('[defaults]\nresolutoin = 5\n', "unknown key 'resolutoin' in [defaults]"),
    ('[[asset]]\ninputs = ["a.obj"]\nsampler = "halton"\n',
     "sampler must be one of auto, lattice, sobol, stratified, random"),
    ('[[asset]]\ninputs = ["a.obj"]\nsamples = 0\n', "samples must be an integer"),
    ('[[asset]]\ninputs = ["a.obj"]\nsamples = "many"\n', "samples must be an integer"),
    ('[[asset]]\ninputs = ["a.obj"]\nbent_normal = "yes"\n', "bent_normal must be true or false"),
    ('[[asset]]\nname = "x"\n', "give either inputs"),
    ('[[asset]]\ninputs = ["a.obj"]\nscene = "demo"\n', "give either inputs"),
    ('[[asset]]\ninputs = ["a.obj"]\n[[asset]]\ninputs = ["b/a.obj"]\n', "two assets are named 'a'"),
    ('resolution = [\n', "not valid TOML"),
])
def test_errors_name_file_table_and_key(tmp_path, text, message):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert str(exc.value).startswith(str(p)) and message in str(exc.value)
    assert "\n" not in str(exc.value)


values = st.one_of(st.integers(-10, 5000), st.floats(allow_nan=True), st.text(max_size=8), st.booleans(),
                   st.lists(st.integers(), max_size=2))


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(st.sampled_from(SETTING_KEYS + ("bogus", "name")), values, max_size=4))
@example({"texel_density": 1})  # a number is the asset's D, held as the entry "1.0"
def test_fuzzed_asset_tables_load_or_raise_config_error(tmp_path_factory, table):
    """Any table either gives valid BakeSettings or a one-line ConfigError naming the file."""
    body = "\n".join(f"{k} = {_toml_value(v)}" for k, v in table.items())
    p = write(tmp_path_factory.mktemp("fuzz"), '[[asset]]\ninputs = ["a.obj"]\n' + body + "\n")
    try:
        (asset,) = load_config(p)
    except ConfigError as exc:
        assert str(exc).startswith(str(p)) and "\n" not in str(exc)
        return
    for k, v in table.items():
        if k != "name" and k not in PATH_KEYS:  # mesh paths are resolved against the config's folder
            got = getattr(asset.settings, FIELD_OF_KEY.get(k, k))  # TOML `from` is the field `sources`
            got = list(got) if isinstance(got, tuple) else got  # list settings are held as tuples
            assert got == v or (k == "max_distance" and float(got) == float(v)) or (
                k == "texel_density" and parse_density(tuple(got)).asset == float(v)), k  # a number: the asset's D


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


@pytest.mark.parametrize("command", ["bake", "bake-anim", "demo"])
def test_cli_defaults_equal_bake_settings(command):
    """Every command that bakes takes its defaults from the one declaration: the values its
    options default to, turned into settings, are BakeSettings() (demo names its bake)."""
    cmd = main.commands[command]
    ctx = click.Context(cmd)
    defaults = {p.name: p.get_default(ctx) for p in cmd.params if isinstance(p, click.Option)}
    fields = set(specs())
    values = {k: v for k, v in option_values(defaults).items() if k in fields}
    assert BakeSettings(**values) == BakeSettings()
    taken = {s for s in specs() if specs()[s].commands is None or command in specs()[s].commands}
    assert set(values) == taken


def test_bake_anim_help_lists_only_what_it_accepts():
    """bake-anim refuses --method both and --per-vertex, so its options do not offer them."""
    cmd = main.commands["bake-anim"]
    names = {n for p in cmd.params for n in p.opts}
    assert "--per-vertex" not in names
    method = next(p for p in cmd.params if p.name == "method")
    assert tuple(method.type.choices) == ("rt", "gl")


def test_float_ranges_are_declared_and_checked_from_the_declaration():
    """Every float setting declares its range; containment treats infinity and NaN as the
    declaration says, and the message says the range as declared."""
    reals = {name: spec for name, spec in specs().items() if spec.kind == "real"}
    assert set(reals) == {"max_distance", "target_error", "cage_distance", "cage_front", "cage_back",
                          "ground_height", "spread_angle"}
    assert all(spec.range is not None for spec in reals.values())
    unlimited = reals["max_distance"].range
    assert math.inf in unlimited and 0.0 not in unlimited and math.nan not in unlimited
    cage = reals["cage_distance"].range
    assert 0.0 in cage and math.inf not in cage and 1e300 not in cage and cage.describe() == "a distance in [0, 1e+30]"
    ground = reals["ground_height"].range
    assert -1e30 in ground and -1e300 not in ground and -math.inf not in ground  # issue 30.10: float32 bounds
    assert reals["spread_angle"].range.describe() == "a number of degrees in (0, 180]"
    assert Real(0, 1, True, True).describe() == "a number in (0, 1)"
    with pytest.raises(SettingError, match=r"^spread_angle must be a number of degrees in \(0, 180\], got 181$"):
        BakeSettings(spread_angle=181)


def test_option_types_follow_the_declared_kinds():
    """The CLI has no case for a single setting: each option's click type comes from its kind."""
    from aobake.cli.options import DeclaredFloat, DeclaredInt

    expect = {"int": DeclaredInt, "choice": click.Choice, "folder": click.Path, "file": click.Path}
    for cls, command in ((BakeSettings, "bake"), (TerrainOptions, "terrain")):
        params = {p.name: p for p in main.commands[command].params}
        for name, spec in declared(cls).items():
            if spec.commands is not None and command not in spec.commands:
                continue
            p = params[name if not spec.invert else spec.invert[2:].replace("-", "_")]
            if spec.kind in expect:
                assert isinstance(p.type, expect[spec.kind]), name
            elif spec.kind == "real":
                assert isinstance(p.type, (DeclaredFloat, click.types.FloatParamType)), name
            elif spec.kind == "flag":
                assert p.is_flag, name
            elif spec.kind in ("texts", "paths"):
                assert p.multiple, name
            else:
                assert isinstance(p.type, click.types.StringParamType), name


def test_terrain_options_declare_what_terrain_checks():
    """TerrainOptions' ranges and choices are the ones aobake.terrain accepts: the bounds pass
    its TerrainSettings, one past them does not."""
    from aobake.terrain.ao import SOFT_DECISIONS, DensityAOSettings
    from aobake.terrain.bake import AO_METHODS, TerrainSettings
    from aobake.terrain.density import PRESETS

    t = declared(TerrainOptions)
    assert t["ao"].choices == AO_METHODS and t["preset"].choices == PRESETS and t["soft"].choices == SOFT_DECISIONS
    for name in ("samples", "block", "resolution", "threads", "seed"):
        TerrainSettings(**{name: t[name].lo})
        TerrainSettings(**{name: t[name].hi})
        for outside in (t[name].lo - 1, t[name].hi + 1):
            with pytest.raises(ConfigError):
                TerrainSettings(**{name: outside})
    DensityAOSettings(steps=t["steps"].lo)
    DensityAOSettings(steps=t["steps"].hi)
    for outside in (t["steps"].lo - 1, t["steps"].hi + 1):
        with pytest.raises(ConfigError):
            DensityAOSettings(steps=outside)


@pytest.mark.parametrize("values, fields, text", [
    ({}, (), "give --volume FILE.npy (with --bounds) or --preset NAME, one of them"),
    ({"volume": "v.npy"}, (), "--volume needs --bounds"),
    ({"volume": "v.npy", "bounds": "0,0,0,1,1,1", "octaves": 2, "warp": 0.5}, ("octaves", "warp"),
     "octaves, warp: only for --preset"),
    ({"preset": "flat", "samples": 0}, ("samples",), "samples must be an integer in [1, 65536], got 0"),
    ({"preset": "flat", "warp": math.nan}, ("warp",), "warp must be a finite number, got nan"),
])
def test_terrain_rules_are_a_table_of_named_fields(values, fields, text):
    with pytest.raises(SettingError) as raised:
        TerrainOptions(**values)
    assert raised.value.fields == fields and str(raised.value).startswith(text)
    assert raised.value.owner is TerrainOptions


def test_every_per_asset_setting_is_a_config_key():
    """Issue 29: pack_into was command-line only, so a batch could not pack. Only quiet (how the
    run talks) and name (an [[asset]]'s own `name` key) stay off the config."""
    from aobake.config import specs
    from aobake.exchange.configfile import ASSET_KEYS

    missing = {n for n, spec in specs().items() if not spec.in_config}
    assert missing == {"quiet", "name"} and "name" in ASSET_KEYS


@pytest.mark.parametrize("values, fields", [
    ({"normal_convention": "directx"}, ("normal_convention",)),
    ({"same_mesh_suffixes": ("_low",)}, ("same_mesh_suffixes", "self_occlusion")),
])
def test_settings_that_do_nothing_alone_are_refused(values, fields):
    """Issue 30.15: --normal-convention with object-space B and --same-mesh-suffix without
    same-mesh were accepted and did nothing. Each is a rule of BAKE_RULES now; with its partner
    the setting is taken."""
    with pytest.raises(SettingError) as raised:
        BakeSettings(**values)
    assert raised.value.fields == fields
    partner = {"normal_convention": {"bent_space": "tangent"}, "same_mesh_suffixes": {"self_occlusion": "same-mesh"}}
    BakeSettings(**values, **partner[fields[0]])


@pytest.mark.parametrize("name", ['""', "0", "false"])
def test_a_config_name_given_is_checked_as_given(tmp_path, name):
    """Issue 30.15: name = "" or 0 in a config silently meant the mesh's stem."""
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    path = tmp_path / "a.toml"
    path.write_text(f'name = {name}\ninputs = ["m.obj"]\n')
    with pytest.raises(ConfigError, match="name must be a non-empty string"):
        load_config(str(path))
