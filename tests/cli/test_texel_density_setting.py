"""--texel-density: the entries' forms (D, NAME=D, config number and table) and their refusals."""

import pytest

from aobake.config import BakeSettings
from aobake.config.density import Density, parse
from aobake.errors import ConfigError
from aobake.exchange.configfile import load_config


def test_entries_parse_into_asset_and_named_densities():
    d = parse(BakeSettings(texel_density=("512", "Water*=32", "Water_deep=8")).texel_density)
    assert d == Density(512.0, (("Water*", 32.0), ("Water_deep", 8.0)))
    assert d.for_name("Water_deep") == 8.0  # an exact name before the first matching pattern
    assert d.for_name("Water_plane") == 32.0
    assert d.for_name("Hero") == 512.0
    assert parse(()).for_name("Hero") is None


@pytest.mark.parametrize("entry", ["x", "=3", "A=-1", "inf", "0", "A=nan"])
def test_bad_entries_are_refused_by_name(entry):
    with pytest.raises(ConfigError, match="texel_density"):
        BakeSettings(texel_density=(entry,))


def test_config_takes_a_number_or_a_table(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[defaults]\ntexel_density = 256\n[[asset]]\nscene = "demo"\nname = "a"\n'
                    '[[asset]]\nscene = "demo"\nname = "b"\ntexel_density = {"*" = 100, Floor = 8}\n')
    a, b = load_config(path)
    assert parse(a.settings.texel_density) == Density(256.0)
    assert parse(b.settings.texel_density) == Density(100.0, (("Floor", 8.0),))


def test_config_table_with_a_bad_value_names_the_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[[asset]]\nscene = "demo"\ntexel_density = {Floor = "big"}\n')
    with pytest.raises(ConfigError, match=r"c\.toml.*texel_density"):
        load_config(path)
