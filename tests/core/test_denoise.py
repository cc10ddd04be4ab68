"""Surface denoiser: parts never mix, the gutter stays, an analytic floor comes out closer to
the exact F with no lightened contact and a truthful error estimate; its pieces (the nested
LDL^T solves, ICI) against their definitions; its time is its own stage."""

from __future__ import annotations

import io

import numpy as np
import pytest

from aobake.config import BakeSettings
from aobake.denoise import denoise
from aobake.lpa import ici, intercept_row, ldl
from aobake.pipeline import bake, compute_rt_maps, unwrap_options
from aobake.progress import Progress
from aobake.raster import rasterize
from aobake.scenes import demo_scene
from aobake.unwrap import make_atlas
from tests.helpers.scenes import disk_scene, exact_floor_F


@pytest.fixture(scope="module")
def disk_bake():
    mesh = disk_scene()
    settings = BakeSettings(resolution=128, samples=64, quiet=True)
    atlas = make_atlas(mesh, "xatlas", 128, options=unwrap_options(settings))
    texels = rasterize(mesh, atlas, 128)
    raw, _ = compute_rt_maps(mesh, texels, settings)
    den, info = compute_rt_maps(mesh, texels, settings.replace(denoise=True))
    floor = (np.abs(texels.position[:, 2]) < 1e-9) & (texels.geo_normal[:, 2] > 0.99)
    return texels, raw, den, info, floor


def test_analytic_floor_closer_to_exact(disk_bake):
    texels, raw, den, info, floor = disk_bake
    tex = texels.texel[floor]
    exact = exact_floor_F(texels.position[floor])
    e_raw = raw.F.ravel()[tex] - exact
    e_den = den.F.ravel()[tex] - exact
    rmse_raw, rmse_den = np.sqrt(np.mean(e_raw ** 2)), np.sqrt(np.mean(e_den ** 2))
    assert rmse_den < 0.75 * rmse_raw
    assert rmse_den < 0.02  # the bar for the denoised analytic scene
    # contacts: the darkest 2% (by the exact F) do not come out lighter. The mean of m texels'
    # raw errors has sigma <= rms(raw error) / sqrt(m): the denoised mean stays within 4 of them
    dark = exact <= np.quantile(exact, 0.02)
    assert e_den[dark].mean() < 4 * rmse_raw / np.sqrt(dark.sum())
    assert info["denoise"]["noise_factor"] < 1.0  # Sobol beats the binomial bound


def test_denoised_stderr_is_truthful(disk_bake):
    """The claimed error of the denoised map matches its real error within a factor of 2."""
    texels, raw, den, info, floor = disk_bake
    tex = texels.texel[floor]
    err2 = np.mean((den.F.ravel()[tex] - exact_floor_F(texels.position[floor])) ** 2)
    claimed2 = np.mean(den.stderr.ravel()[tex] ** 2)
    assert 0.25 * claimed2 < err2 < 4.0 * claimed2
    assert np.mean(den.stderr[den.coverage]) < np.mean(raw.stderr[raw.coverage])


def test_the_second_pass_lowers_the_error_on_the_analytic_floor():
    """denoise.reweighed weighs the candidates by their bias on a smooth pilot, where it shows
    without the noise, instead of by their pooled Stein risk (the one-pass rule): on the floor
    under a disk (exact F) the RMSE falls 11-12% at 64 rays (4 seeds tried; the MSE 21-23%)
    and the claimed error stays truthful."""
    from aobake.denoise import denoise_maps
    from aobake.maps import reduce_to_maps
    from aobake.pipeline import trace_points

    mesh = disk_scene()
    settings = BakeSettings(resolution=128, samples=64, quiet=True)
    texels = rasterize(mesh, make_atlas(mesh, "xatlas", 128, options=unwrap_options(settings)), 128)
    floor = (np.abs(texels.position[:, 2]) < 1e-9) & (texels.geo_normal[:, 2] > 0.99)
    exact, tex = exact_floor_F(texels.position[floor]), texels.texel[floor]
    mse = {True: [], False: []}
    for seed in (0, 1):
        sums, _, _ = trace_points(mesh, texels, settings.replace(seed=seed))
        maps = reduce_to_maps(texels.texel, sums, 128)
        for second in (False, True):
            out, info = denoise_maps(maps, texels, sums, mesh, second_pass=second)
            assert info["passes"] == (2 if second else 1)
            mse[second].append(np.mean((out.F.ravel()[tex] - exact) ** 2))
            claimed2 = np.mean(out.stderr.ravel()[tex] ** 2)
            assert 0.25 * claimed2 < mse[second][-1] < 4.0 * claimed2
    assert np.mean(mse[True]) < 0.9 * np.mean(mse[False])


def test_gutter_untouched_and_B_unit(disk_bake):
    texels, raw, den, info, floor = disk_bake
    assert np.array_equal(raw.coverage, den.coverage)
    gutter = ~raw.coverage
    assert np.array_equal(raw.F[gutter], den.F[gutter]) and np.array_equal(raw.B[gutter], den.B[gutter])
    length = np.linalg.norm(den.B[den.coverage], axis=1)
    assert np.allclose(length, 1.0, atol=1e-5)
    assert ((den.F >= 0) & (den.F <= 1)).all()


def test_parts_never_mix():
    """Two parts on the very same points, one all open (F = 1), one all blocked (F = 0): each
    keeps its value exactly, though every texel's 3-D neighbours include the other part's."""
    rng = np.random.default_rng(0)
    xy = rng.random((4000, 2))
    position = np.concatenate([np.c_[xy, np.zeros(4000)]] * 2)
    normal = np.tile([0.0, 0.0, 1.0], (8000, 1))
    part = np.repeat([0, 1], 4000)
    F = np.repeat([1.0, 0.0], 4000)
    binom = np.full(8000, 0.25 / 64 / 64)
    out = denoise(position, normal, F, binom, part)
    assert np.allclose(out.F, F, atol=1e-5)  # float32 kernels; a mix would be off by ~0.5


def test_noisy_plane_mean_kept():
    """A plane of constant F = 0.7 with independent noise of known sigma: the denoised mean is
    within 4 sigma of 0.7 and the denoised spread is well below the input's."""
    rng = np.random.default_rng(1)
    n, samples = 6000, 64
    side = int(np.sqrt(n))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2).astype(float)
    position = np.c_[g, np.zeros(len(g))]
    F = rng.binomial(samples, 0.7, len(g)) / samples
    binom = np.maximum(F * (1 - F), 0.25 / samples) / samples
    out = denoise(position, np.tile([0.0, 0.0, 1.0], (len(g), 1)), F, binom, np.zeros(len(g), dtype=int))
    sigma = np.sqrt(0.7 * 0.3 / samples)
    assert abs(out.F.mean() - 0.7) < 4 * sigma / np.sqrt(len(g))  + 4 * sigma / 7  # kernel-correlated mean
    assert out.F.std() < 0.5 * F.std()


def _grid(side: int = 80):
    """A flat side x side grid of texels 0.01 apart (one part, normal +z), and its interior
    (texels at least 4 spacings from the border: every kernel sees a full disk there)."""
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2).astype(float)
    position = np.c_[g * 0.01, np.zeros(len(g))]
    interior = ((g >= 4) & (g < side - 4)).all(axis=1)
    return g, position, np.tile([0.0, 0.0, 1.0], (len(g), 1)), np.zeros(len(g), dtype=int), interior


def test_constant_stays_constant_and_a_ramp_is_reproduced():
    """Every candidate is a fit with an intercept (its weights sum to 1) or the texel's own F, so
    a constant F comes out unchanged; every fit has u and v among its regressors, so a noise-free
    linear ramp does too, where the neighbourhood is a full disk (float32 kernels: 1e-6). At the
    border the ridge (RIDGE 1e-3 on the slope terms) may shift it by about 1e-3 of the slope
    times a few spacings."""
    g, position, normal, part, interior = _grid()
    var = np.full(len(g), 1e-3)
    out = denoise(position, normal, np.full(len(g), 0.6), var, part)
    assert np.abs(out.F - 0.6).max() < 2e-6
    ramp = 0.5 + 0.004 * g[:, 0] - 0.002 * g[:, 1]
    out = denoise(position, normal, ramp, var, part)
    assert np.abs(out.F - ramp)[interior].max() < 2e-6
    assert np.abs(out.F - ramp).max() < 1e-3


def test_noise_variance_falls_within_the_kernels_bounds():
    """Independent noise of known sigma on a constant plane. No linear smoother of the 37
    neighbours within 3.3 spacings can take the variance below sigma^2 / 37; the aggregate
    stays within the widest fits, whose variance factor is at most 0.2 (the linear fit's
    Epanechnikov kernel: sum w^2 / (sum w)^2 = 0.039; the quadratic one's is larger). The
    claimed error matches the real one within a factor of 1.5."""
    g, position, normal, part, interior = _grid()
    sigma = 0.02
    e = np.random.default_rng(5).standard_normal(len(g)) * sigma
    out = denoise(position, normal, 0.5 + e, np.full(len(g), sigma ** 2), part)
    mse = np.mean((out.F - 0.5)[interior] ** 2)
    assert sigma ** 2 / 37 < mse < 0.2 * sigma ** 2
    claimed = np.mean(out.stderr[interior] ** 2)
    assert claimed / 1.5 ** 2 < mse < claimed * 1.5 ** 2
    assert out.noise_factor == 1.0  # the measured noise is the stated one (clipped at the bound)


def test_design_is_kept_for_the_same_texels_only():
    """A second bake of the same texels reuses the design and gives the same result as a
    fresh build; other texels (one moved) build their own."""
    from aobake import denoise_design

    g, position, normal, part, _ = _grid(40)
    F = 0.5 + 0.1 * np.sin(g[:, 0] / 3.0)
    var = np.full(len(g), 1e-4)
    denoise_design.forget()
    first = denoise(position, normal, F, var, part)
    again = denoise(position, normal, F, var, part)
    assert (first.source, again.source) == ("built", "memory") and np.array_equal(first.F, again.F)
    moved = position.copy()
    moved[0, 2] += 1e-3
    assert denoise(moved, normal, F, var, part).source == "built"


def test_design_on_disk_gives_the_same_bake(tmp_path):
    """The atlas cache keeps the design: a fresh process (memory forgotten) reads it back and
    bakes bit for bit the same; an entry that does not fit these texels is rebuilt."""
    from aobake import denoise_design
    from aobake.cache import Cache

    g, position, normal, part, _ = _grid(40)
    F = 0.5 + 0.1 * np.cos(g[:, 1] / 2.0)
    var = np.full(len(g), 1e-4)
    cache = Cache(str(tmp_path))
    denoise_design.forget()
    built = denoise(position, normal, F, var, part, store=cache)
    denoise_design.forget()
    read = denoise(position, normal, F, var, part, store=cache)
    assert (built.source, read.source) == ("built", "cache")
    assert np.array_equal(built.F, read.F) and np.array_equal(built.stderr, read.stderr)
    (entry,) = (tmp_path / "denoise").iterdir()
    key = entry.stem
    arrays = cache.load("denoise", key)
    cache.store("denoise", key, {**arrays, "part": arrays["part"][:-1]})  # another texel count
    denoise_design.forget()
    assert denoise(position, normal, F, var, part, store=cache).source == "built"


def test_a_large_design_is_stored_from_its_second_build(tmp_path, monkeypatch):
    """Over STORE_BYTES a design is not written on its first build, only a marker of a few bytes
    (a batch of assets each baked once writes none); the second build of the same atlas stores it
    and the next bake reads it back. Over SECOND_STORE_BYTES it is never written."""
    from aobake import denoise_design
    from aobake.cache import Cache

    g, position, normal, part, _ = _grid(30)
    F = 0.5 + 0.1 * np.cos(g[:, 1] / 2.0)
    var = np.full(len(g), 1e-4)
    cache = Cache(str(tmp_path))
    monkeypatch.setattr(denoise_design, "STORE_BYTES", 0)
    sources = []
    for _ in range(3):
        denoise_design.forget()
        sources.append(denoise(position, normal, F, var, part, store=cache).source)
        if len(sources) == 1:
            assert not (tmp_path / "denoise").exists() and len(list((tmp_path / "denoise-built").iterdir())) == 1
    assert sources == ["built", "built", "cache"]
    monkeypatch.setattr(denoise_design, "SECOND_STORE_BYTES", 0)
    moved = position + 1e-3  # another atlas
    for _ in range(2):
        denoise_design.forget()
        assert denoise(moved, normal, F, var, part, store=cache).source == "built"
    assert len(list((tmp_path / "denoise").iterdir())) == 1 and len(list((tmp_path / "denoise-built").iterdir())) == 1


def test_a_design_too_large_to_keep_gives_the_same_bake(monkeypatch):
    """Over MEMORY_SHARE of the machine's memory the design is applied as it is built, block by
    block, and not kept: the same arithmetic on the same kernels, so the same F, error and B as
    a kept design's one-pass rule (second_pass=False: no kernels remain to apply to a pilot)."""
    from aobake import denoise_design

    g, position, normal, part, _ = _grid(60)
    rng = np.random.default_rng(2)
    F = np.clip(0.6 + 0.2 * np.sin(g[:, 0] / 4.0) + 0.02 * rng.standard_normal(len(g)), 0, 1)
    var = np.full(len(g), 4e-4)
    B = normal + 0.2 * rng.standard_normal(normal.shape)
    B /= np.linalg.norm(B, axis=1, keepdims=True)
    denoise_design.forget()
    kept = denoise(position, normal, F, var, part, B, second_pass=False)
    monkeypatch.setattr(denoise_design, "MEMORY_SHARE", 0.0)
    streamed = denoise(position, normal, F, var, part, B)
    assert (kept.source, streamed.source, kept.passes, streamed.passes) == ("built", "built, not kept", 1, 1)
    assert np.allclose(kept.F, streamed.F, atol=1e-6) and np.allclose(kept.stderr, streamed.stderr, atol=1e-6)
    assert np.allclose(kept.B, streamed.B, atol=1e-5)


def test_ldl_solves_every_nested_fit():
    """One factorisation of A gives A[:q, :q]^-1 e0 for each leading block q (the linear fit
    inside the quadratic one). Backward error of LDL^T is a few p eps |A|, so the solution's
    relative error is at most about p eps cond(A_q): 100 p eps cond leaves room and still fails a
    wrong solve (off by O(1))."""
    rng = np.random.default_rng(3)
    X = rng.standard_normal((50, 40, 9)) * np.r_[1.0, rng.uniform(0.1, 3.0, 8)]
    A = np.einsum("mki,mkj->mij", X, X) + 1e-3 * np.eye(9)
    L, d = ldl(A)
    assert np.allclose(np.tril(L, -1) + np.eye(9), L) and (d > 0).all()
    for q in (1, 6, 9):
        z = intercept_row(L, d, q)
        ref = np.linalg.solve(A[:, :q, :q], np.tile(np.eye(q)[:, :1], (50, 1, 1)))[..., 0]
        cond = np.linalg.cond(A[:, :q, :q])
        err = np.abs(z - ref).max(axis=1) / np.abs(ref).max(axis=1)
        assert (err <= 100 * q * np.finfo(float).eps * cond).all()


def test_ici_picks_the_widest_radius_all_intervals_meet():
    """Row 0: intervals around 0.5, 0.52, 0.51 (half-width 0.05) all meet: the widest (2).
    Row 1: the third, 0.7 +- 0.05, misses the first, 0.5 +- 0.05: the second (1).
    Row 2: the second already misses: the first (0). Row 3: not finite from the start: -1."""
    e = np.array([[0.5, 0.52, 0.51], [0.5, 0.52, 0.7], [0.5, 0.8, 0.5], [np.nan, 0.5, 0.5]])
    width = np.full_like(e, 0.05)
    assert ici(e, width, 1.0).tolist() == [2, 1, 0, -1]
    # a per-row gamma: row 1 with gamma 2.5 (half-width 0.125) keeps the third too
    assert ici(e, width, np.array([1.0, 2.5, 1.0, 1.0])).tolist() == [2, 2, 0, -1]


def test_denoise_is_its_own_stage(monkeypatch):
    """Issue 29: --denoise time hid inside 'trace'. It is a stage of its own in the progress
    log and in the bake's timings (the manifest's seconds), and the trace stage excludes it."""
    monkeypatch.setenv("AOBAKE_PROGRESS", "1")
    stream = io.StringIO()
    settings = BakeSettings(resolution=32, samples=8, use_cache=False, denoise=True)
    result = bake([], settings, Progress(stream=stream), mesh=demo_scene())
    started = [line.split(":")[1].strip() for line in stream.getvalue().splitlines() if "started" in line]
    assert "denoise" in started and started.index("denoise") > started.index("trace")
    # the stage's clock holds the filter's own (rounded to 0.1 ms in the manifest)
    assert result.seconds["denoise"] >= result.info["denoise"]["seconds"] - 5e-5 > 0
    plain = bake([], settings.replace(denoise=False), mesh=demo_scene())
    assert "denoise" not in plain.seconds
