"""The QMC stopping rule: replicate spread, the unanimous-point guard, determinism."""

from __future__ import annotations

import numpy as np

from aobake.adaptive import REPLICATES, qmc_stopping_error
from aobake.config import BakeSettings
from aobake.mesh import from_arrays
from aobake.scenes import box, combine, quad
from aobake.surface import texels_for_points
from aobake.trace import trace


def test_spread_of_replicates():
    """Replicate means 0.25 and 0.75 (K = 2, 4 rays each): var = sum (F_r - F)^2 / (K (K - 1))
    = 2 * 0.0625 / 2, error 0.25, without pooling (a single mixed point is its own pool)."""
    err = qmc_stopping_error(np.array([[1, 3]]), np.array([4]))
    if REPLICATES == 2:
        assert np.isclose(err[0], 0.25)


def test_unanimous_points_keep_the_binomial_guard():
    """All clear after n rays: the error is the binomial one with p = (n + 1/2) / (n + 1)."""
    n = 32
    err = qmc_stopping_error(np.array([[n // 2, n // 2]]), np.array([n // 2]))
    p = (n + 0.5) / (n + 1)
    assert np.isclose(err[0], np.sqrt(p * (1 - p) / n))


def scene():
    floor = quad([-500, -500, 0], [1000, 0, 0], [0, 1000, 0], n=2)
    return from_arrays(*combine(floor, box([-50, -50, 0], [50, 50, 100])))


def test_open_points_stop_at_the_guard_and_wall_points_keep_their_error():
    """Roof points (F = 1 exactly) stop once the binomial guard sqrt(p (1 - p) / n) is below
    the target; points at the foot of a wall (F = 0.5) end within 4 of their claimed sigma."""
    mesh = scene()
    near = np.column_stack([np.full(8, 50 + 1e-3), np.linspace(-5, 5, 8), np.zeros(8)])
    roof = np.column_stack([np.linspace(-5, 5, 8), np.zeros(8), np.full(8, 100.0)])
    texels = texels_for_points(mesh, np.concatenate([near, roof]))
    target = 0.02
    sums, _ = trace(mesh, texels, BakeSettings(samples=4096, target_error=target, min_samples=16))
    # the guard's first n (a power of two from 16) with binomial error <= target
    n = 16
    while np.sqrt((n + 0.5) / (n + 1) * (0.5 / (n + 1)) / n) > target:
        n *= 2
    assert np.all(sums.total[8:] == n)
    F = sums.clear / sums.total
    assert np.all(np.abs(F[:8] - 0.5) < 4 * target + 1e-3)


def test_qmc_adaptive_is_deterministic():
    mesh = scene()
    pts = np.column_stack([np.full(64, 50 + 1e-3), np.linspace(-40, 40, 64), np.linspace(0.01, 80, 64)])
    texels = texels_for_points(mesh, pts)
    s = BakeSettings(samples=1024, target_error=0.01, min_samples=16)
    a, _ = trace(mesh, texels, s.replace(threads=1))
    b, _ = trace(mesh, texels, s.replace(threads=2))
    assert np.array_equal(a.clear, b.clear) and np.array_equal(a.total, b.total)
    assert np.allclose(a.direction, b.direction)
