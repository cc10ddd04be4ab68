"""The nested adaptive rule: its error estimate, the all-agree stop, the plan, and a bake's
determinism, thread- and tile-independence (aobake.adaptive)."""

from __future__ import annotations

import numpy as np
import pytest

from aobake import adaptive as ad
from aobake.config import BakeSettings
from aobake.mesh import from_arrays
from aobake.scenes import box, combine, quad
from aobake.surface import texels_for_points
from aobake.trace import trace


def test_kappa_is_interpolated_in_log_n():
    """The table at powers of two, linear in log2 n between them (so 2^5.5 lies halfway: the
    uneven factor applies to its integer 45), held beyond the ends."""
    assert ad.kappa(np.array([32]))[0] == ad.KAPPA[0]
    assert ad.kappa(np.array([1 << 16]))[0] == ad.KAPPA[-1]
    halfway = ad.KAPPA[0] + (ad.KAPPA[1] - ad.KAPPA[0]) * (np.log2(45) - 5)
    assert np.isclose(ad.kappa(np.array([45]))[0], halfway * ad.KAPPA_UNEVEN)


def test_one_mixed_point_is_kappa_times_its_squared_difference():
    """Alone in its window, the pooled ratio is d^2 / b, so sigma^2 = kappa d^2: F(32) = 0.5 and
    F(16) = 0.25 give d^2 = 1/16."""
    sigma2, stop = ad.nested_error2(np.array([16.0]), np.array([4.0]), np.array([32]), np.array([0]))
    assert np.isclose(sigma2[0], ad.KAPPA[0] / 16) and not stop[0]


def test_window_pools_the_ratio_and_shapes_it_by_the_binomial_variance():
    """Two mixed points in one window: ratio = (d1^2 + d2^2) / (b1 + b2), sigma_i^2 = kappa ratio
    shape_i, shape_i = b_i^SHAPE mean(b)^(1 - SHAPE)."""
    clear, half, n = np.array([16.0, 8.0]), np.array([6.0, 4.0]), np.array([32, 32])
    sigma2, _ = ad.nested_error2(clear, half, n, np.array([3, 3]))
    d2 = (clear / 32 - half / 16) ** 2
    p = (clear + 0.5) / 33
    b = p * (1 - p) / 32
    shape = b ** ad.SHAPE * b.mean() ** (1 - ad.SHAPE)
    assert np.allclose(sigma2, ad.KAPPA[0] * d2.sum() / b.sum() * shape)


def test_all_agree_stops_only_where_the_whole_window_agrees():
    """The thin-occluder guard: an all-clear point next to a mixed one is not stopped (it takes the
    window's ratio with GUARD x its guarded binomial variance, p = (n + 1/2) / (n + 1)); a window of
    all-clear points is."""
    clear = np.array([32.0, 32.0, 32.0, 16.0])
    half = np.array([16.0, 16.0, 16.0, 4.0])
    window = np.array([0, 0, 1, 1])
    sigma2, stop = ad.nested_error2(clear, half, np.full(4, 32), window)
    assert stop.tolist() == [True, True, False, False]
    assert sigma2[0] == sigma2[1] == 0.0
    p = 32.5 / 33
    b_guard, b_mixed = p * (1 - p) / 32, (16.5 / 33) * (16.5 / 33) / 32
    assert np.isclose(sigma2[2], ad.KAPPA[0] * (1 / 16) / b_mixed * ad.GUARD * b_guard) and sigma2[2] > 0


def test_ladder_starts_at_the_pilot_then_doubles_and_steps_in_sixteens():
    steps = ad.ladder(32, 2048)
    assert steps[0] == 32 and steps[1] == 64 and steps[-1] == 2048
    assert np.all(steps[1:] % 16 == 0) and np.all(np.diff(steps) > 0)
    # STEPS per octave, rounded to sixteens: no step of more than 2^(1/STEPS) but for the rounding
    assert np.all(steps[2:] <= steps[1:-1] * 2 ** (1 / ad.STEPS) + 16)
    assert ad.ladder(32, 48).tolist() == [32]  # no room to double: the pilot is all


@pytest.mark.parametrize("metric", ["rmse", "p99"])
def test_identical_points_get_the_least_count_that_meets_the_target(metric):
    """Equal points in one band all pick one count: the least on the ladder whose predicted error
    sigma (n0 / n)^RATE meets the target (its square for rmse, its tail probability for p99)."""
    sigma2 = np.full(50, 0.03 ** 2)
    counts, pred = ad.plan_counts(sigma2, 32, 4096, np.zeros(50, int), 0.01, metric)
    steps = ad.ladder(32, 4096)
    s = 0.03 * (32 / steps) ** ad.RATE
    meets = s <= 0.01 if metric == "rmse" else ad.exceed_probability(s, 0.01) <= ad.P99_FRACTION
    assert np.all(counts == steps[np.argmax(meets)])
    assert np.allclose(pred, (0.03 * (32 / counts) ** ad.RATE) ** 2, rtol=1e-5)


def test_a_band_spends_its_budget_where_it_is_needed():
    """rmse: in a band of four points of which three have no error, the fourth may end with up
    to 4 x target^2 (the band's mean meets target^2); it needs fewer rays than alone."""
    sigma2 = np.array([0.0, 0.0, 0.0, 0.03 ** 2])
    shared, pred = ad.plan_counts(sigma2, 32, 4096, np.zeros(4, int), 0.01, "rmse")
    alone, _ = ad.plan_counts(sigma2[3:], 32, 4096, np.zeros(1, int), 0.01, "rmse")
    assert shared[:3].tolist() == [32, 32, 32] and shared[3] < alone[0]
    assert pred.mean() <= 0.01 ** 2 < pred[3]


def test_bands_are_planned_alone():
    """Tile independence: a band's counts do not depend on the other bands."""
    rng = np.random.default_rng(1)
    sigma2 = (rng.random(300) * 0.05) ** 2
    band = np.repeat([0, 1, 2], 100)
    whole, _ = ad.plan_counts(sigma2, 32, 4096, band, 0.01, "p99")
    part, _ = ad.plan_counts(sigma2[100:200], 32, 4096, band[100:200], 0.01, "p99")
    assert np.array_equal(whole[100:200], part)


def test_p99_of_a_mixture_of_equal_errors_is_the_tail_quantile():
    s = np.full(10, 0.004)
    q = ad.error_metric(s, "p99")
    assert np.isclose(ad.exceed_probability(np.array([0.004]), q)[0], ad.P99_FRACTION, rtol=2e-2)
    assert np.isclose(ad.error_metric(np.array([0.003, 0.004]), "rmse"), np.sqrt((0.003**2 + 0.004**2) / 2))


def scene():
    floor = quad([-500, -500, 0], [1000, 0, 0], [0, 1000, 0], n=2)
    return from_arrays(*combine(floor, box([-50, -50, 0], [50, 50, 100])))


def floor_and_roof_points(mesh, n: int = ad.WINDOW):
    """n points on the floor 5 to 40 from the box's wall (partly occluded) in band 0, n open roof
    points (F = 1) in a band of their own (keys are rows of a fine grid 1 wide). With n = WINDOW
    each group is one pooling window: a window of one mixed point whose nested halves agree (at
    32 rays about 1 in 5 do) plans no more rays for it."""
    near = np.column_stack([np.linspace(55, 90, n), np.linspace(-5, 5, n), np.zeros(n)])
    roof = np.column_stack([np.linspace(-5, 5, n), np.zeros(n), np.full(n, 100.0)])
    keys = np.r_[np.arange(n), ad.WINDOW * 1000 + np.arange(n)]
    return texels_for_points(mesh, np.concatenate([near, roof]), keys)


def test_open_points_stop_after_the_pilot_and_occluded_points_keep_their_error():
    """Roof points (F = 1 exactly, their whole window all clear) stop after min_samples; floor
    points near the wall trace on, and end within 4 of their predicted sigma of a 16384-ray
    reference (another seed; its own error is under 1e-3)."""
    mesh = scene()
    texels = floor_and_roof_points(mesh)
    k = ad.WINDOW
    sums, stats = trace(mesh, texels, BakeSettings(samples=4096, target_error=0.01, min_samples=32))
    assert np.all(sums.total[k:] == 32) and np.all(sums.clear[k:] == 32)
    assert np.all(sums.total[:k] > 32)
    ref, _ = trace(mesh, texels.subset(np.arange(k)), BakeSettings(samples=16384, seed=99))
    F, F_ref = sums.clear[:k] / sums.total[:k], ref.clear / ref.total
    sigma = stats.predicted_error[:k]
    assert np.all(sigma > 0) and np.all(np.abs(F - F_ref) < 4 * sigma + 1e-3)
    assert stats.estimated_error is not None and np.all(stats.estimated_error[k:] == 0)


def test_exact_points_stop_where_their_nested_halves_agree():
    """Points at the foot of a wall see exactly half the hemisphere blocked by a straight edge,
    which Sobol points split exactly (F(16) = F(32) = 1/2): d = 0, no error to trace for."""
    mesh = scene()
    pts = np.column_stack([np.full(8, 50 + 1e-3), np.linspace(-5, 5, 8), np.zeros(8)])
    sums, stats = trace(mesh, texels_for_points(mesh, pts), BakeSettings(samples=4096, target_error=0.01))
    assert np.all(sums.clear / sums.total == 0.5) and np.all(stats.predicted_error == 0)


@pytest.mark.parametrize("metric", ["rmse", "p99"])
def test_nested_adaptive_is_deterministic_and_thread_independent(metric):
    mesh = scene()
    pts = np.column_stack([np.full(64, 50 + 1e-3), np.linspace(-40, 40, 64), np.linspace(0.01, 80, 64)])
    texels = texels_for_points(mesh, pts)
    s = BakeSettings(samples=1024, target_error=0.01, min_samples=16, target_metric=metric)
    a, sa = trace(mesh, texels, s.replace(threads=1))
    b, sb = trace(mesh, texels, s.replace(threads=2))
    assert np.array_equal(a.clear, b.clear) and np.array_equal(a.total, b.total)
    assert np.allclose(a.direction, b.direction)
    assert np.array_equal(sa.predicted_error, sb.predicted_error)


def test_a_tile_of_whole_bands_traces_as_in_the_whole_bake():
    """Tiles are cut at band starts (aobake.distributed.tile_bounds): a band traced alone gets
    the same counts and sums as within the whole bake."""
    mesh = scene()
    n = 48
    pts = np.column_stack([np.full(n, 50 + 1e-3), np.linspace(-40, 40, n), np.linspace(0.01, 80, n)])
    keys = np.arange(n) * 3  # fine grid 1 wide: key = row, 3 rows apart, bands of WINDOW rows
    texels = texels_for_points(mesh, pts, keys)
    s = BakeSettings(samples=1024, target_error=0.01, min_samples=16, target_metric="p99")
    whole, _ = trace(mesh, texels, s)
    band = ad.windows(texels.pixel, 1)[1]
    sel = np.flatnonzero(band == band[n // 2])
    part, _ = trace(mesh, texels.subset(sel), s)
    assert np.array_equal(part.total, whole.total[sel]) and np.array_equal(part.clear, whole.clear[sel])


def test_report_states_the_errors_and_warns_when_the_target_is_out_of_reach(caplog):
    """The manifest's account: the predicted and estimated metric over every point (untraced
    points count with error 0), and a warning when --samples caps the plan above the target."""
    from aobake.maps import PointSums

    n = 4
    sums = PointSums(np.zeros(n), np.full(n, 64), np.zeros((n, 3)), np.zeros((n, 3)))
    s = BakeSettings(samples=64, target_error=0.01, min_samples=32)
    with caplog.at_level("WARNING", logger="aobake"):
        out = ad.adaptive_report(sums, s, 4 * 64, np.array([0.02, 0.02]), np.array([0.01, 0.01]))
    assert np.isclose(out["predicted_error"], np.sqrt(2 * 0.02 ** 2 / 4), atol=1e-6)
    assert np.isclose(out["estimated_error"], np.sqrt(2 * 0.01 ** 2 / 4), atol=1e-6)
    assert out["rays_per_point"] == 64 and out["error_metric"] == "rmse"
    assert "out of reach" in caplog.text


def test_target_error_on_the_command_line_lifts_the_default_ray_cap(tmp_path):
    """`--samples` caps an adaptive plan, and its fixed-count default (256) is below the ~500 rays
    fixed Sobol needs for p99 <= 0.01 on the demo scene, so `bake --target-error` without
    `--samples` plans up to ADAPTIVE_MAX_SAMPLES; a given `--samples` still caps it."""
    import json

    import trimesh
    from click.testing import CliRunner

    from aobake.cli import main
    from aobake.config import ADAPTIVE_MAX_SAMPLES

    v, f, _ = quad((-1.0, 0.0, -1.0), (2.0, 0.0, 0.0), (0.0, 0.0, 2.0), 2)
    path = tmp_path / "scene.obj"
    trimesh.Trimesh(v, f, process=False).export(str(path))
    for extra, cap in (([], ADAPTIVE_MAX_SAMPLES), (["-s", "128"], 128)):
        out = tmp_path / f"out{cap}"
        r = CliRunner().invoke(main, ["bake", str(path), "-o", str(out), "-r", "16", "--target-error", "0.05",
                                      "--no-cache", "-q", *extra])
        assert r.exit_code == 0, r.output
        assert json.loads((out / "scene_manifest.json").read_text())["settings"]["samples"] == cap


def test_a_lone_mixed_point_whose_halves_agree_takes_part_of_its_band_s_ratio():
    """Found by the rays2 round: alone in its window, a mixed point whose two nested halves agree
    by chance (F(32) = F(16) = 1/2, d = 0) had ratio 0, so sigma 0: it stopped after the pilot
    with a binomial error near 0.09. With its band (another window of the same band: ratio r) the
    window's ratio is (0 + PRIOR_POINTS b r) / (b + PRIOR_POINTS b) = r PRIOR_POINTS / (1 + PRIOR_POINTS)."""
    clear, half = np.array([16.0, 16.0, 8.0]), np.array([8.0, 6.0, 4.0])
    window, band = np.array([0, 1, 1]), np.array([0, 0, 0])
    alone, _ = ad.nested_error2(clear[:1], half[:1], np.full(1, 32), window[:1])
    assert alone[0] == 0.0  # without the band: the hole
    sigma2, stop = ad.nested_error2(clear, half, np.full(3, 32), window, band)
    d2 = (clear / 32 - half / 16) ** 2
    p = (clear + 0.5) / 33
    b = p * (1 - p) / 32
    r = d2.sum() / b.sum()  # the band's ratio: every mixed point of it
    m = ad.PRIOR_POINTS
    assert not stop.any() and np.isclose(sigma2[0], ad.KAPPA[0] * r * m / (1 + m) * b[0])
    # a window of many mixed points keeps nearly its own ratio
    own = (d2[1:].sum() + m * b[1:].mean() * r) / (b[1:].sum() + m * b[1:].mean())
    shape = b[1:] ** ad.SHAPE * b[1:].mean() ** (1 - ad.SHAPE)
    assert np.allclose(sigma2[1:], ad.KAPPA[0] * own * shape)
