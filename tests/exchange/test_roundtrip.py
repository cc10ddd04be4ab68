"""The atlas round trip: a bake's NAME.obj re-bakes with --uv keep onto the same texels.

Users re-bake with the atlas they shipped (more samples, the GL method, another keyframe), so
NAME.obj must carry the atlas exactly (17 significant digits: float64 read back bit for bit)
and `--uv keep` must accept everything an aobake atlas can hold.
"""

import os

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.cli import main
from aobake.config import BakeSettings
from aobake.exchange.bakedir import write_bake
from aobake.exchange.meshfile import read_mesh
from aobake.pipeline import bake
from tests.helpers.scenes import asset, mc_tolerance

MESHES = ["spot.obj", "stanford-bunny.obj", "fandisk.obj", "teapot.obj", "CornellBox-Original.obj"]
SAMPLES = 16


@pytest.mark.parametrize("name", [pytest.param(m, marks=pytest.mark.slow) if m == "stanford-bunny.obj" else m
                                  for m in MESHES])  # the bunny takes as long as the other four
def test_name_obj_rebakes_with_uv_keep_onto_the_same_texels(tmp_path, name):
    """Story: `aobake bake NAME.obj --uv keep` on a bunny bake's NAME.obj refused: "13 faces have
    zero area in UV space" (xatlas had dropped them). Now the re-bake keeps the atlas: the same
    texels (same faces, same points on them), and F within the noise of two bakes of them."""
    settings = BakeSettings(resolution=128, samples=SAMPLES, quiet=True, padding=2)
    first = write_bake(str(tmp_path / "a"), bake([str(asset("meshes", name))], settings))
    obj = first.files["obj"]
    second = bake([obj], settings.replace(uv="keep"))
    assert second.atlas.source == "mesh"
    np.testing.assert_array_equal(second.maps.coverage, first.bake.maps.coverage)
    np.testing.assert_array_equal(second.texels.pixel, first.bake.texels.pixel)
    # the same faces: by their corners, as the reader may list a many-material OBJ's in another order
    np.testing.assert_array_equal(second.mesh.vertices[second.mesh.faces[second.texels.face]],
                                  first.bake.mesh.vertices[first.bake.mesh.faces[first.bake.texels.face]])
    np.testing.assert_allclose(second.texels.position, first.bake.texels.position, rtol=0,
                               atol=1e-12 * first.bake.mesh.radius)
    cov = first.bake.maps.coverage
    assert np.abs(second.maps.F[cov] - first.bake.maps.F[cov]).mean() <= mc_tolerance(SAMPLES, int(cov.sum()))


def test_cli_round_trip(tmp_path):
    """The same through the command line, as a user runs it."""
    src = asset("meshes", "spot.obj")
    runner = CliRunner()
    r = runner.invoke(main, ["bake", str(src), "-o", str(tmp_path / "a"), "-r", "64", "-s", "8", "-q"])
    assert r.exit_code == 0, r.output
    obj = tmp_path / "a" / "spot.obj"
    r = runner.invoke(main, ["bake", str(obj), "-o", str(tmp_path / "b"), "-r", "64", "-s", "8", "--uv", "keep", "-q"])
    assert r.exit_code == 0, r.output
    assert os.path.isfile(tmp_path / "b" / "spot_ao.exr")
    assert np.array_equal(read_mesh([obj]).vertices, read_mesh([tmp_path / "b" / "spot.obj"]).vertices)
