"""The docs site against the code it describes: every command has a section in the CLI reference,
every option a row in the options reference, every file a bake writes a row in the outputs page,
and the README stays the front door (short, its links resolve).

The generated pages' freshness is `make lint`'s check (scripts/dev/docs_reference.py --check)."""

from __future__ import annotations

import dataclasses
import os
import re

import click
import numpy as np
import pytest

from aobake.batch import bake_folder
from aobake.cli import main
from aobake.config import BakeSettings, specs
from aobake.mesh import from_arrays
from aobake.scenes import quad
from tests.helpers.scenes import REPO as ROOT

DOCS = ROOT / "docs"
SMALL = dict(resolution=32, samples=8, padding=2, quiet=True, use_cache=False)


def page(name: str) -> str:
    return (DOCS / name).read_text(encoding="utf-8")


def commands(group: click.Group, prefix: str = "aobake") -> list[str]:
    """Every command's full name under `group` ('aobake bake', nested groups included)."""
    ctx = click.Context(group, info_name=prefix)
    names = []
    for name in group.list_commands(ctx):
        command = group.get_command(ctx, name)
        if command is None or command.hidden:
            continue
        names.append(f"{prefix} {name}")
        if isinstance(command, click.Group):
            names += commands(command, f"{prefix} {name}")
    return names


def test_every_command_has_a_section_in_the_cli_reference():
    headings = set(re.findall(r"^## (aobake.*)$", page("reference/cli.md"), re.M))
    missing = [name for name in commands(main) if name not in headings]
    assert commands(main), "no commands found: the test would pass on nothing"
    assert not missing, f"undocumented in docs/reference/cli.md (run scripts/dev/docs_reference.py): {missing}"


def test_every_option_has_a_row_in_the_options_reference():
    """A row starts with the option as typed: `-r, --resolution`, `--from HIGH`, `--no-cache`."""
    text = page("reference/options.md")
    defaults = {f.name: f.default for f in dataclasses.fields(BakeSettings)}
    for name, spec in specs().items():
        switch = spec.invert if spec.invert and isinstance(defaults[name], bool) else None
        flag = switch or spec.flag or f"--{name.replace('_', '-')}"
        assert re.search(rf"^\| `(-\w, )?{re.escape(flag)}( [A-Z0-9_:=\[\]]+)?` \|", text, re.M), name


def two_quads():
    """A floor and a wall standing on it, each in its own half of the UV square."""
    fv, ff, fuv = quad([-1, -1, 0], [2, 0, 0], [0, 2, 0], n=2)
    wv, wf, wuv = quad([-1, 0, 0], [2, 0, 0], [0, 0, 1], n=2)
    v = np.concatenate([fv, wv])
    f = np.concatenate([ff, wf[:, ::-1] + len(fv)])
    uv = np.concatenate([fuv * [0.4, 0.8] + 0.05, wuv * [0.4, 0.8] + [0.55, 0.05]])
    return from_arrays(v, f, None, uv)


@pytest.mark.parametrize("changes", [dict(bent_space="both"), dict(per_vertex=True)], ids=["maps", "per-vertex"])
def test_the_outputs_page_names_every_file_a_bake_writes(changes, tmp_path):
    out = tmp_path / "out"
    bake_folder([], str(out), BakeSettings(**SMALL, **changes, name="q"), mesh=two_quads())
    written = sorted(os.listdir(out))
    assert "q_manifest.json" in written
    text = page("reference/outputs.md")
    missing = [f for f in written if f"`NAME{f[1:]}`" not in text]
    assert not missing, f"files a bake writes that docs/reference/outputs.md does not name: {missing}"


def test_the_readme_is_the_front_door():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    links = re.findall(r"\]\(((?!https?:)[^)#\s]+)", text)
    assert links, "the README links to no page of the docs"
    missing = [link for link in links if not (ROOT / link).exists()]
    assert not missing, f"README links to files that do not exist: {missing}"


def test_bake_help_names_every_file_of_the_outputs_page():
    """Issue 29: NAME_latlong.exr was missing from `bake --help`'s list of files."""
    from click.testing import CliRunner

    text = CliRunner().invoke(main, ["bake", "--help"], terminal_width=100).output
    rows = [line.split("|")[1] for line in page("reference/outputs.md").splitlines() if line.startswith("| `NAME")]
    names = re.findall(r"`(NAME[^`]*)`", "\n".join(rows))
    assert len(names) > 12
    missing = [n for n in names if n not in text]
    assert not missing, f"files docs/reference/outputs.md names that bake --help does not: {missing}"


def test_help_says_where_the_cache_writes_and_offers_no_refused_choice():
    """Issue 29: the atlas cache (~/.cache/aobake, outside the project) was named only in the
    options table; `bake-anim --method` help offered `both`, which bake-anim refuses."""
    from click.testing import CliRunner

    runner = CliRunner()
    bake_help = runner.invoke(main, ["bake", "--help"], terminal_width=100).output
    assert "~/.cache/aobake" in bake_help.split("Options:")[0]  # in the description, not only --cache-dir
    anim_help = runner.invoke(main, ["bake-anim", "--help"], terminal_width=100).output
    method = anim_help.split("--method")[1].split("\n  -")[0]
    assert "both" not in method and "[rt|gl]" in method


def test_environment_variables_are_documented():
    """Issue 29: AOBAKE_BPY_PYTHON was named only in a pytest skip message."""
    text = page("contributing.md")
    for name in ("AOBAKE_BPY_PYTHON", "AOBAKE_CACHE"):
        assert f"| `{name}` |" in text
