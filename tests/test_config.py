"""TOML configs: defaults, overrides, and errors that name the file, the table and the key."""

import math
import sys

import click
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aobake.cli import main
from aobake.cli.options import option_values
from aobake.config import FIELD_OF_KEY, SETTING_KEYS, BakeSettings, specs
from aobake.errors import ConfigError
from aobake.exchange.configfile import PATH_KEYS, load_config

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
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "configs" / "default.toml"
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
    ('[[asset]]\ninputs = ["a.obj"]\nsampler = "halton"\n', "sampler must be one of sobol, stratified, random"),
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
            assert got == v or (k == "max_distance" and float(got) == float(v)), k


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
