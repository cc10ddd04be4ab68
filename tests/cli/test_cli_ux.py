"""What a newcomer meets at the command line (issue 16): one-line usage errors naming the flag as
typed, setting errors naming flags, help texts that list only what a command accepts."""

from __future__ import annotations

import os

import click
import pytest
from click.testing import CliRunner

from aobake.cli import main
from aobake.cli.errors import setting_message
from aobake.config import BakeSettings
from aobake.errors import Field, SettingError
from aobake.scenes import icosphere


def write_mesh(tmp_path, v, f, name="scene.obj"):
    import trimesh

    path = tmp_path / name
    trimesh.Trimesh(v, f, process=False).export(path)
    return str(path)


def lines_of(result) -> list[str]:
    return [line for line in result.output.splitlines() if line.strip()]


@pytest.mark.parametrize("args, flag", [
    (["bake", "m.obj", "-o", "out", "-r", "x"], "-r"),
    (["bake", "m.obj", "-o", "out", "--resolution", "x"], "--resolution"),
    (["bake", "m.obj", "-o", "out", "--resolution=x"], "--resolution"),
    (["bake", "m.obj", "-o", "out", "--weighting", "area"], "--weighting"),
    (["shade", "a_ao.exr", "--env", "e.hdr", "-o", "l.exr", "--reference-samples", "1"], "--reference-samples"),
])
def test_usage_error_is_one_line_naming_the_flag_as_typed(args, flag):
    """Issue 16: click's usage errors took four lines (usage, 'Try --help', blank, 'Error: Invalid
    value for '--resolution' / '-r': ...') where the README promises one."""
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2
    (line,) = lines_of(r)
    assert f": {flag}: " in line and "--help" in line
    assert "Usage:" not in r.output


@pytest.mark.parametrize("args, text", [
    (["bake", "--frobnicate"], "--frobnicate"),
    (["bake", "m.obj"], "--output"),
    (["bakee"], "bakee"),
])
def test_other_usage_errors_are_one_line(args, text):
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2
    (line,) = lines_of(r)
    assert text in line


def test_setting_errors_name_the_flag(tmp_path):
    """Issue 16: setting errors named the config key (max_distance) where the user typed a flag."""
    mesh = write_mesh(tmp_path, *icosphere([0, 0, 0], 1, 1), name="m.obj")
    runner = CliRunner()
    r = runner.invoke(main, ["bake", mesh, "-o", str(tmp_path / "o"), "--max-distance", "-1", "-q"])
    assert r.exit_code == 2
    (line,) = lines_of(r)
    assert "--max-distance must be" in line and "max_distance" not in line
    r = runner.invoke(main, ["bake", mesh, "-o", str(tmp_path / "o"), "--method", "gl", "--max-distance", "1"])
    assert r.exit_code == 2 and "--max-distance is not supported by --method gl" in r.output
    assert not (tmp_path / "o").exists() or not os.listdir(tmp_path / "o")


def test_setting_errors_name_each_field_by_the_flag_typed():
    """Library errors name setting fields; the command line says each as the flag the user typed
    (-r when they typed -r), else as its declared flag, and a config file by the field itself."""
    exc = SettingError(Field("resolution"), " x ", Field("supersample"), " = 32768 exceeds 16384", owner=BakeSettings)
    assert str(exc) == "resolution x supersample = 32768 exceeds 16384"
    assert setting_message(exc, ["--supersample", "4"]) == "--resolution x --supersample = 32768 exceeds 16384"
    assert setting_message(exc, ["-r8192", "--supersample=4"]) == "-r x --supersample = 32768 exceeds 16384"
    off = SettingError(Field("use_cache"), " must be true or false", owner=BakeSettings)
    assert setting_message(off, []) == "--no-cache must be true or false"
    with pytest.raises(SettingError) as raised:
        BakeSettings(target_error=2)
    assert raised.value.fields == ("target_error",)
    assert setting_message(raised.value, []) == "--target-error must be a number in (0, 1), got 2"


def options_of(command: str) -> dict[str, click.Option]:
    cmd = main.commands[command]
    return {opt: p for p in cmd.params if isinstance(p, click.Option) for opt in p.opts + p.secondary_opts}


def test_help_lists_only_what_each_command_accepts():
    """Issue 16: bake-anim --help listed --method both and --per-vertex, demo --help --per-vertex."""
    anim, demo = options_of("bake-anim"), options_of("demo")
    assert "--per-vertex" not in anim and "--per-vertex" not in demo
    assert "both" not in anim["--method"].type.choices
    for command in main.commands:
        for opt, param in options_of(command).items():
            assert param.help, f"{command} {opt} has no help text"


def test_help_order_essentials_first_scale_out_last():
    names = [p.name for p in main.commands["bake"].params if isinstance(p, click.Option)]
    assert names.index("resolution") < names.index("samples") < names.index("threads") < names.index("tiles")
    assert names.index("tiles") < names.index("scheduler")
    assert names[:3] == ["outdir", "config", "resolution"]


def test_every_valued_option_shows_its_default():
    for command in main.commands:
        for param in main.commands[command].params:
            if not isinstance(param, click.Option) or param.required or param.name == "help":
                continue
            shown = param.show_default or "[default:" in (param.help or "")
            unset = param.default is None or param.default is getattr(click.core, "UNSET", None)
            optional = unset or param.is_flag  # options that act only when given, flags off unless given
            assert shown or optional or param.name == "version", f"{command} --{param.name}: no default shown"


def test_compare_help_states_its_exit_rule():
    r = CliRunner().invoke(main, ["compare", "--help"])
    text = " ".join(r.output.split())
    assert "Without thresholds it only reports, and exits 0" in text
    assert "0.1" in text


def test_printed_paths_keep_an_absolute_output_folder(tmp_path):
    """Issue 16: with -o /abs/out the written files were printed relative (../relt/spot_ao.exr)."""
    mesh = write_mesh(tmp_path, *icosphere([0, 0, 0], 1, 1), name="m.obj")
    out = str(tmp_path / "abs")
    r = CliRunner().invoke(main, ["bake", mesh, "-o", out, "-r", "16", "-s", "8"])
    assert r.exit_code == 0, r.output
    printed = [line for line in lines_of(r) if not line.startswith(("baked ", "aobake: "))]
    assert printed and all(line.startswith(out + os.sep) for line in printed)


def test_terrain_setting_errors_name_the_flag_typed(tmp_path):
    """terrain's options are declared like bake's: a bad value names the flag as typed, before
    anything is written."""
    runner = CliRunner()
    r = runner.invoke(main, ["terrain", "-o", str(tmp_path / "t"), "--preset", "flat", "-s", "0"])
    assert r.exit_code == 2 and lines_of(r) == ["Error: -s must be an integer in [1, 65536], got 0"]
    r = runner.invoke(main, ["terrain", "-o", str(tmp_path / "t"), "--volume", "v.npy", "--bounds", "0,0,0,1,1,1",
                             "--resolution", "8"])
    assert r.exit_code == 2
    assert lines_of(r) == ["Error: --resolution: only for --preset (a volume keeps its own samples)"]
    assert not (tmp_path / "t").exists()


def test_python_m_aobake_cli_runs_the_command_line():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "aobake.cli", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("aobake, version ")
