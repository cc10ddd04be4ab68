"""Hemisphere sampling: point sets, maps, frames, determinism."""

import numpy as np
import pytest
from scipy.stats import qmc

from aobake.sampling import (
    cone_directions,
    cosine_hemisphere,
    frames,
    hash_uniform,
    hemisphere_directions,
    sobol_2d,
    uniform_hemisphere,
    unit_square,
)


def test_sobol_matches_scipy_as_a_set():
    """scipy orders Sobol points by Gray code; at powers of two both are the same point set."""
    for n in (8, 64, 256):
        ours = {tuple(p) for p in sobol_2d(n)}
        theirs = {tuple(p) for p in qmc.Sobol(2, scramble=False).random_base2(int(np.log2(n)))}
        assert ours == theirs


@pytest.mark.parametrize("sampler", ["lattice", "sobol", "stratified", "random"])
def test_unit_square_points_are_uniform_and_deterministic(sampler):
    keys = np.arange(2000)
    u = unit_square(sampler, keys, 64, seed=5)
    assert u.shape == (2000, 64, 2) and u.dtype == np.float32 and u.min() >= 0 and u.max() < 1
    # mean of a uniform variable over 128k samples: sigma = sqrt(1/12 / 128000) = 8e-4
    assert np.all(np.abs(u.reshape(-1, 2).mean(0) - 0.5) < 4 * 8.1e-4)
    assert np.array_equal(u, unit_square(sampler, keys, 64, seed=5))
    assert not np.array_equal(u, unit_square(sampler, keys, 64, seed=6))
    # a point's samples do not depend on which other points are in the batch
    assert np.array_equal(u[7:9], unit_square(sampler, keys[7:9], 64, seed=5))


def test_map_moments():
    """Cosine lobe: E[z] = 2/3, E[z^2] = 1/2; uniform: E[z] = 1/2, E[z^2] = 1/3 (exact with a
    fine midpoint grid on the unit square, the maps being area-preserving)."""
    g = (np.arange(512) + 0.5) / 512
    u = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2).astype(np.float32)
    c = cosine_hemisphere(u)
    w = uniform_hemisphere(u)
    np.testing.assert_allclose(np.linalg.norm(c, axis=1), 1, atol=1e-6)
    np.testing.assert_allclose([c[:, 2].mean(), (c[:, 2] ** 2).mean()], [2 / 3, 1 / 2], atol=1e-5)
    np.testing.assert_allclose([w[:, 2].mean(), (w[:, 2] ** 2).mean()], [1 / 2, 1 / 3], atol=1e-5)
    np.testing.assert_allclose(c[:, :2].mean(0), 0, atol=1e-5)


def test_frames_are_orthonormal_even_at_the_poles():
    n = np.array([[0, 0, 1.0], [0, 0, -1.0], [1, 0, 0], [0, 1, 0], [0.6, 0, -0.8], [1e-9, 0, -1]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t, b = frames(n)
    for x, y in ((t, b), (t, n), (b, n)):
        np.testing.assert_allclose(np.einsum("nd,nd->n", x, y), 0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1, atol=1e-6)
    np.testing.assert_allclose(np.cross(t, b), n, atol=1e-6)  # right-handed


@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
def test_sobol_fast_path_equals_mapping_the_shifted_points(weighting):
    """The Sobol path folds the per-point shift of u1 into a frame rotation; it must give the
    directions the generic path gives: map frac(base + shift), then the frame."""
    rng = np.random.default_rng(1)
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    keys = rng.integers(0, 1 << 40, 50)
    fast = hemisphere_directions(n, keys, 128, "sobol", weighting, 9, first=64)
    u = unit_square("sobol", keys, 128, 9, first=64)
    local = cosine_hemisphere(u) if weighting == "cosine" else uniform_hemisphere(u)
    t, b = frames(n)
    slow = local[..., :1] * t[:, None] + local[..., 1:2] * b[:, None] + local[..., 2:] * n[:, None]
    np.testing.assert_allclose(fast, slow, atol=2e-5)
    assert np.all(np.einsum("mnd,md->mn", fast, n) >= -1e-6)


@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
@pytest.mark.parametrize("spread", [90.0, 179.0])
def test_sobol_fast_path_in_a_cone_equals_mapping_the_shifted_points(weighting, spread):
    """The same for cones (the planar path's second branch): the generic warp of frac(base +
    shift) into the cone, then the frame."""
    rng = np.random.default_rng(2)
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    keys = rng.integers(0, 1 << 40, 40)
    fast = hemisphere_directions(n, keys, 96, "sobol", weighting, 4, first=32, spread=spread)
    local = cone_directions(unit_square("sobol", keys, 96, 4, first=32), weighting, spread)
    t, b = frames(n)
    slow = local[..., :1] * t[:, None] + local[..., 1:2] * b[:, None] + local[..., 2:] * n[:, None]
    np.testing.assert_allclose(fast, slow, atol=2e-5)
    cos = np.einsum("mnd,md->mn", fast, n)
    assert np.all(cos >= np.cos(np.radians(spread / 2)) - 1e-5)


def test_hash_uniform_is_in_range_and_decorrelated():
    x = hash_uniform(3, np.arange(100000))
    y = hash_uniform(3, np.arange(100000) + 1)
    assert 0 <= x.min() and x.max() < 1
    assert abs(np.corrcoef(x, y)[0, 1]) < 4 / np.sqrt(100000)


def _net_boxes_hold_one(u0: np.ndarray, cell1: np.ndarray, k: int) -> bool:
    """Whether 2^k points (u0 in [0, 1), u1 as its cell index on the 2^-k grid) are a (0, k, 2)-net:
    every elementary box of 2^-p by 2^-(k - p) holds exactly one."""
    for p in range(k + 1):
        box = np.floor(u0 * 2**p).astype(np.int64) * 2 ** (k - p) + cell1 // 2**p
        if len(np.unique(box)) != 2**k:
            return False
    return True


def test_sobol_prefixes_stay_nets_under_each_points_randomisation():
    """A point's first 2^k Sobol samples, its u1 rotation undone, are a (0, k, 2)-net: the digital
    shift of u0 keeps the net (an additive shift of u0, which wraps large radii to small, does not)."""
    keys = np.arange(200) * 7919 + 3
    u = unit_square("sobol", keys, 64, seed=2)
    shift1 = hash_uniform(2, keys, 1).astype(np.float64)
    # base u1 of the first 64 samples is on the 2^-6 grid: undo the rotation, snap to it
    cell1 = np.rint(((u[..., 1] - shift1[:, None]) % 1.0) * 64).astype(np.int64) % 64
    assert all(_net_boxes_hold_one(u[i, :, 0].astype(np.float64), cell1[i], 6) for i in range(len(keys)))
    # the additive shift this replaced breaks it for most points
    wrapped = (sobol_2d(64)[None, :, 0] + hash_uniform(2, keys, 0)[:, None].astype(np.float64)) % 1.0
    assert sum(_net_boxes_hold_one(wrapped[i], cell1[i], 6) for i in range(len(keys))) < len(keys) // 2


# --- the rank-1 lattice (aobake.lattice) -----------------------------------------------------------

def _largest_partial_quotient(n: int, g: int) -> int:
    a, b, largest = n, g, 0
    while b:
        largest, (a, b) = max(largest, a // b), (b, a % b)
    return largest


@pytest.mark.parametrize("n", [3, 16, 64, 72, 100, 110, 128, 256, 257, 1000])
def test_the_lattice_generator_has_the_smallest_largest_partial_quotient(n):
    """Zaremba's figure of merit by brute force over every generator coprime with n, and among
    the generators that reach it, the longest shortest vector (by brute force over the points)."""
    from math import gcd

    from aobake.lattice import generator

    g = generator(n)
    coprime = [c for c in range(1, n) if gcd(c, n) == 1]
    best = min(_largest_partial_quotient(n, c) for c in coprime)
    assert gcd(g, n) == 1 and _largest_partial_quotient(n, g) == best

    def shortest(c):  # squared, in units of 1 / n, over the points i (i, i c) mod n of the torus
        i = np.arange(1, n)
        x, y = i % n, (i * c) % n
        return int(np.min(np.minimum(x, n - x) ** 2 + np.minimum(y, n - y) ** 2))

    tied = [c for c in coprime if _largest_partial_quotient(n, c) == best]
    assert shortest(g) == max(shortest(c) for c in tied)


def test_shortest_vectors_match_brute_force():
    from aobake.lattice import shortest_vectors

    for n in (5, 64, 97, 210):
        g = np.arange(1, n)
        i = np.arange(1, n)[:, None]
        x, y = i % n, (i * g[None, :]) % n
        brute = np.min(np.minimum(x, n - x) ** 2 + np.minimum(y, n - y) ** 2, axis=0)
        np.testing.assert_array_equal(shortest_vectors(n, g), brute)


@pytest.mark.parametrize("n", [1, 5, 64, 110])
def test_a_texel_s_lattice_is_the_lattice_rotated_on_the_torus(n):
    """Each key's n points are {i / n + a} and {i g / n + b} mod 1 for its own shifts a, b: u1 a
    permutation of n equally spaced values, u0 the 2^-24 grid's floor(i 2^24 / n) rotated."""
    from aobake.lattice import generator

    u = unit_square("lattice", np.arange(40), n, seed=3).astype(np.float64)
    i = np.arange(n)
    for point in u:
        b = point[0, 1]
        np.testing.assert_allclose((point[:, 1] - b) % 1.0, (i * generator(n) % n) / n, atol=1e-6)
        bits = np.round(point[:, 0] * 2**24).astype(np.int64)
        np.testing.assert_array_equal((bits - bits[0]) % 2**24, (i * 2**24) // n)


@pytest.mark.parametrize("n", [16, 110, 256])
def test_a_cone_of_directions_is_counted_to_within_one_point(n):
    """V = [theta > theta0] depends on u0 alone (cos^2 theta = 1 - u0 for cosine weights): n
    equally spaced u0 count its true share 1 - sin^2 theta0 to within 1/n, at every shift; a
    random point set's counts spread by sqrt(F (1 - F) / n)."""
    theta0 = 0.7
    d = hemisphere_directions(np.tile([[0, 0, 1.0]], (500, 1)), np.arange(500), n, "lattice", "cosine", 2)
    F = (d[..., 2] < np.cos(theta0)).mean(axis=1)
    assert np.abs(F - np.cos(theta0) ** 2).max() <= 1.0 / n + 1e-6


def test_a_lattice_has_no_later_samples_and_adaptive_bakes_trace_sobol():
    from aobake.config import BakeSettings
    from aobake.errors import SettingError

    with pytest.raises(ValueError, match="lattice"):
        hemisphere_directions(np.array([[0, 0, 1.0]]), np.arange(1), 8, "lattice", "cosine", 0, first=8)
    with pytest.raises(SettingError, match="lattice"):
        BakeSettings(sampler="lattice", target_error=0.01)
    assert BakeSettings().point_set == "lattice"
    assert BakeSettings(target_error=0.01).point_set == "sobol"
    assert BakeSettings(sampler="random").point_set == "random"


@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
@pytest.mark.parametrize("spread", [180.0, 120.0, 30.0])
def test_mean_cosine_is_the_samples_mean_height(weighting, spread):
    """mean_cosine against the mean z of 4096 lattice directions per key over 64 keys (exact to
    the 2^-24 grid and 1/n: the heights are a fixed warp of equally spaced u0)."""
    from aobake.sampling import mean_cosine

    d = hemisphere_directions(np.tile([[0, 0, 1.0]], (64, 1)), np.arange(64), 4096, "lattice", weighting, 1,
                              spread=spread)
    assert abs(float(d[..., 2].mean()) - mean_cosine(weighting, spread)) < 2.0 / 4096


def test_the_lattice_estimate_of_a_half_hemisphere_is_unbiased():
    """V = [x > 0] (a wall along the normal): F = 1/2 for either weighting. Each key's estimate
    errs by a fixed pattern of its shifts; over 4000 keys the mean is 1/2 within 4 standard
    errors of the keys' own spread."""
    for weighting in ("cosine", "uniform"):
        d = hemisphere_directions(np.tile([[0, 0, 1.0]], (4000, 1)), np.arange(4000), 37, "lattice", weighting, 8)
        F = (d[..., 0] > 0).mean(axis=1)
        assert abs(F.mean() - 0.5) < 4 * F.std() / np.sqrt(len(F)) + 1e-12
