"""scripts/tools/blender_view.py: NAME.glb in Blender shows the bake. Runs only where a Python with
bpy exists apart from aobake's (AOBAKE_BPY_PYTHON); bpy is never a dependency."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.exchange.images import read_image
from aobake.mesh import from_arrays
from aobake.scenes import combine, icosphere, quad
from tests.helpers.scenes import REPO

SCRIPT = REPO / "scripts" / "tools" / "blender_view.py"
BPY_PYTHON = os.environ.get("AOBAKE_BPY_PYTHON", "")


@pytest.mark.skipif(not os.path.isfile(BPY_PYTHON), reason="no Python with bpy (set AOBAKE_BPY_PYTHON)")
def test_blender_renders_F_itself(tmp_path):
    """Issue 16: Blender's importer wires occlusionTexture only into a 'glTF Material Output' group,
    which Cycles never renders. With the script's --flat wiring (F as emission, Standard view)
    every pixel of the model decodes to a value F takes on the map: within [min F, max F] of the
    covered texels, up to 8-bit rounding and Cycles' pixel filter mixing in the backdrop at
    silhouettes (those pixels are left out by a margin to the backdrop's value)."""
    v, f = combine(quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], n=2), icosphere([0, 1.1, 0], 1.0, 2))
    res = bake_folder([], str(tmp_path), BakeSettings(resolution=64, samples=32, quiet=True, name="sf"),
                      mesh=from_arrays(v, f))
    out = tmp_path / "blender.png"
    run = subprocess.run([BPY_PYTHON, str(SCRIPT), res.files["glb"], "--flat", "--render", str(out),
                          "--size", "64", "--samples", "4"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    pixels, _ = read_image(str(out))
    code = pixels[..., 0].astype(np.float64)
    linear = np.where(code <= 0.04045, code / 12.92, ((code + 0.055) / 1.055) ** 2.4)
    backdrop = 0.32
    model = np.abs(linear - backdrop) > 0.05
    assert model.mean() > 0.05
    F = res.bake.maps.F[res.bake.maps.coverage]
    assert linear[model].min() >= F.min() - 0.01 and linear[model].max() <= F.max() + 0.01
