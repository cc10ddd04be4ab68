"""Shared fixtures: shared assets folder, procedural scenes, a point-bake helper."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from aobake.config import BakeSettings
from aobake.errors import BackendUnavailable
from aobake.gl.context import get_context
from aobake.maps import PointSums
from aobake.mesh import Mesh
from aobake.surface import texels_for_points
from aobake.trace import trace

ROOT = Path(__file__).resolve().parent.parent
ASSETS = ROOT.parent / "shared" / "assets"
VALIDATOR = ROOT / ".venv" / "node" / "node_modules" / "gltf-validator"  # make install puts it there


def gltf_validator_available() -> bool:
    return shutil.which("node") is not None and VALIDATOR.is_dir()


def validate_glbs(paths) -> list[dict]:
    """The Khronos glTF-Validator's report of each GLB: {'path', 'errors', 'warnings', 'messages'}."""
    env = dict(os.environ, GLTF_VALIDATOR=str(VALIDATOR))
    out = subprocess.run(["node", str(ROOT / "tests" / "gltf_validator.js"), *map(str, paths)], env=env,
                         capture_output=True, text=True, timeout=600, check=True).stdout
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def asset(*parts) -> Path:
    """Path of a shared asset; skips the test when the shared folder is absent."""
    path = ASSETS.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared asset {path} not present")
    return path


def point_F(mesh: Mesh, points, samples: int = 256, **settings) -> tuple[np.ndarray, PointSums]:
    """F at surface points (traced, no atlas): (n,) float64 and the raw sums."""
    texels = texels_for_points(mesh, np.asarray(points, dtype=np.float64))
    sums, _ = trace(mesh, texels, BakeSettings(samples=samples, **settings))
    return sums.clear / sums.total, sums


def mc_tolerance(samples: int, points: int = 1) -> float:
    """4 sigma of a mean of binary visibility (sigma <= 0.5 / sqrt(N)), averaged over points."""
    return 4 * 0.5 / np.sqrt(samples * points)


@pytest.fixture(scope="session")
def gl_ctx():
    """The shared GL context (gl/context.py); a test that needs it skips, with the reason, when
    EGL cannot start (`make install` names the Debian packages)."""
    try:
        return get_context()
    except BackendUnavailable as exc:
        pytest.skip(f"no GL context: {exc}")


@pytest.fixture
def tmp_out(tmp_path):
    out = tmp_path / "out"
    return str(out)


@pytest.fixture(autouse=True)
def _test_cache(monkeypatch, tmp_path_factory):
    """Atlas cache in a per-session temporary folder, never the user's ~/.cache."""
    monkeypatch.setenv("AOBAKE_CACHE", str(tmp_path_factory.getbasetemp() / "aobake-cache"))


def written_by_aobake(path: Path) -> bool:
    """Whether a GLB's asset.generator is aobake (test inputs built by gltf_builder.py are not)."""
    with open(path, "rb") as f:
        head = f.read(20)
        if len(head) < 20 or head[:4] != b"glTF":
            return False
        length = int.from_bytes(head[12:16], "little")
        try:
            return json.loads(f.read(length)).get("asset", {}).get("generator") == "aobake"
        except ValueError:
            return False


@pytest.fixture(scope="session", autouse=True)
def _every_glb_validated(tmp_path_factory):
    """After the session, the Khronos glTF-Validator checks every GLB aobake wrote in the tests (as
    trimesh's tests do); skipped where node or the validator is missing (`make install` installs it)."""
    yield
    if not gltf_validator_available():
        return
    glbs = [p for p in sorted(Path(tmp_path_factory.getbasetemp()).rglob("*.glb")) if written_by_aobake(p)]
    bad = [r for r in validate_glbs(glbs) if r["errors"]] if glbs else []
    assert not bad, f"glTF-Validator errors in {len(bad)} of {len(glbs)} GLBs: {bad[:3]}"
