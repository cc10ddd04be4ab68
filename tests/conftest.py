"""Shared fixtures: shared assets folder, procedural scenes, a point-bake helper."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aobake.config import BakeSettings
from aobake.maps import PointSums
from aobake.mesh import Mesh
from aobake.surface import texels_for_points
from aobake.trace import trace

ASSETS = Path(__file__).resolve().parent.parent.parent / "shared" / "assets"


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


@pytest.fixture
def tmp_out(tmp_path):
    out = tmp_path / "out"
    return str(out)


@pytest.fixture(autouse=True)
def _test_cache(monkeypatch, tmp_path_factory):
    """Atlas cache in a per-session temporary folder, never the user's ~/.cache."""
    monkeypatch.setenv("AOBAKE_CACHE", str(tmp_path_factory.getbasetemp() / "aobake-cache"))
