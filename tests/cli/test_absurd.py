"""Issue 30.10: absurd but finite distances were accepted and baked an F = 0 map with rc 0. Each
is refused in one line now: a range bounded by float32 (aobake.config MAX_DISTANCE), a cage
offset bounded by the target's size, a cage that is the target, a ground above the mesh."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from aobake.cli import main

QUAD = "v 0 0 0\nv 1 0 0\nv 1 0 1\nv 0 0 1\nvn 0 1 0\nf 1//1 4//1 3//1 2//1\n"
SMALL = ["-r", "16", "-s", "4", "--padding", "1", "--no-cache", "-q"]


@pytest.mark.parametrize("args, words", [
    (["--from", "{m}", "--cage-distance", "1e300"], "--cage-distance must be a distance in [0, 1e+30]"),
    (["--from", "{m}", "--cage-distance", "1e20"], "more than 1000 times the target's size"),
    (["--from", "{m}", "--cage-front", "1e6", "--cage-back", "0.1"], "--cage-front 1e+06 is more than 1000 times"),
    (["--from", "{m}", "--cage", "{m}"], "the cage is the target itself"),
    (["--ground-height", "1"], "--ground-height 1 is above the whole mesh"),
    (["--ground-height", "-1e300"], "--ground-height must be a height in [-1e+30, 1e+30]"),
    (["--max-distance", "1e300"], "give inf for no limit"),
])
def test_absurd_distances_are_refused_in_one_line(tmp_path, args, words):
    mesh = tmp_path / "q.obj"
    mesh.write_text(QUAD)
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", str(mesh), "-o", str(out), *SMALL, *(a.format(m=mesh) for a in args)])
    assert r.exit_code == 2 and words in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not out.exists()


def test_a_ground_at_the_top_of_the_mesh_still_bakes(tmp_path):
    """The bound is the mesh's highest y: a ground there (the quad's own plane) is allowed."""
    mesh = tmp_path / "q.obj"
    mesh.write_text(QUAD)
    r = CliRunner().invoke(main, ["bake", str(mesh), "-o", str(tmp_path / "out"), *SMALL, "--ground-height", "0"])
    assert r.exit_code == 0, r.output
