"""`aobake cache info` and `aobake cache clear`: the folder, the cap and the sizes they print are
the files' own; a bad AOBAKE_CACHE_SIZE is one line and exit 2, for them and for a bake."""

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.cache import Cache, format_size
from aobake.cli import main


@pytest.fixture
def folder(tmp_path):
    """A cache with two atlas entries (8000 bytes of values each) and one denoise entry."""
    cache = Cache(str(tmp_path / "c"), max_bytes=1 << 30)
    for i, kind in ((1, "atlas"), (2, "atlas"), (3, "denoise")):
        cache.store(kind, f"{i:064x}", {"values": np.full(1000 * i, float(i))})
    return tmp_path / "c"


def sizes(folder, kind):
    return sum(p.stat().st_size for p in (folder / kind).glob("*.npz"))


def run(*args, env=None):
    return CliRunner().invoke(main, ["cache", *args], env=env)


def test_info_prints_the_folder_the_cap_and_each_kind(folder, monkeypatch):
    monkeypatch.setenv("AOBAKE_CACHE_SIZE", "500M")
    r = run("info", "--cache-dir", str(folder))
    assert r.exit_code == 0, r.output
    lines = dict(line.split(None, 1) for line in r.stdout.splitlines())
    atlas, denoise = sizes(folder, "atlas"), sizes(folder, "denoise")
    assert atlas > 3 * 8000 and denoise > 3 * 8000  # the values alone: 3000 and 3000 float64
    assert lines == {"folder": str(folder), "cap": "500 MiB (AOBAKE_CACHE_SIZE=500M)",
                     "atlas": f"{format_size(atlas)} in 2 entries", "denoise": f"{format_size(denoise)} in 1 entry",
                     "total": f"{format_size(atlas + denoise)} in 3 entries"}


def test_info_reads_aobake_cache_and_says_when_the_cache_is_off(folder, monkeypatch):
    monkeypatch.setenv("AOBAKE_CACHE", str(folder))
    monkeypatch.setenv("AOBAKE_CACHE_SIZE", "0")
    r = run("info")
    assert r.exit_code == 0, r.output
    assert f"folder   {folder}\n" in r.stdout and "cap      0 (off" in r.stdout


def test_clear_one_kind_then_all(folder):
    atlas, denoise = sizes(folder, "atlas"), sizes(folder, "denoise")
    r = run("clear", "--kind", "atlas", "--cache-dir", str(folder))
    assert r.exit_code == 0, r.output
    assert r.stdout == f"removed 2 atlas entries ({format_size(atlas)}) from {folder}\n"
    assert not list((folder / "atlas").glob("*.npz")) and sizes(folder, "denoise") == denoise
    r = run("clear", "--cache-dir", str(folder))
    assert r.stdout == f"removed 1 entry ({format_size(denoise)}) from {folder}\n"
    assert run("clear", "--cache-dir", str(folder)).stdout == f"removed 0 entries (0 B) from {folder}\n"
    assert "total   0 B in 0 entries" in run("info", "--cache-dir", str(folder)).stdout


def test_clear_refuses_a_kind_that_is_a_path(folder):
    r = run("clear", "--kind", "../c", "--cache-dir", str(folder / "atlas"))
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1 and "'../c': not a plain name" in r.stderr
    assert sizes(folder, "atlas") > 0


@pytest.mark.parametrize("args", [["cache", "info"], ["cache", "clear"]])
def test_a_bad_cache_size_is_one_line_and_exit_2(args, folder):
    r = CliRunner().invoke(main, [*args, "--cache-dir", str(folder)], env={"AOBAKE_CACHE_SIZE": "2 gigs"})
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1 and "AOBAKE_CACHE_SIZE='2 gigs': not a size" in r.stderr
    assert sizes(folder, "atlas") > 0  # clear removed nothing


def test_a_bake_with_a_bad_cache_size_is_one_line_and_exit_2(tmp_path):
    mesh = tmp_path / "quad.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", str(mesh), "-o", str(out), "-r", "16", "-s", "4", "-q"],
                           env={"AOBAKE_CACHE_SIZE": "-1G"})
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1 and "AOBAKE_CACHE_SIZE='-1G'" in r.stderr
    assert not out.exists() or not any(out.iterdir())
