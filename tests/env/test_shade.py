"""NAME_latlong.exr, `aobake shade`, the Monte Carlo reference and the error report (aobake.env)."""

import json
import math
import os

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.batch import bake_folder
from aobake.cli import main
from aobake.config import BakeSettings
from aobake.env.chain import prefilter
from aobake.env.envfile import load_env, read_chain_levels
from aobake.env.latlong import LATLONG_CHANNELS, bilinear, latlong_channels, luminance, row_band_areas, uv_to_direction
from aobake.env.reference import reference_radiance, view_reference
from aobake.exchange.bakeread import from_result, read_bake, split_ao_path
from aobake.exchange.images import read_image, write_exr
from aobake.mesh import from_arrays
from aobake.scenes import box, quad
from tests.helpers.scenes import sphere_over_yup_floor

SMALL = dict(resolution=40, samples=64, quiet=True, padding=2)


@pytest.fixture(scope="module")
def sphere_bake(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("sphere"))
    return bake_folder([], out, BakeSettings(name="sf", **SMALL), mesh=sphere_over_yup_floor()), out


def write_env(path, pixels):
    write_exr(str(path), np.asarray(pixels, np.float32), ("R", "G", "B"))
    return str(path)


def env_pixels(h, radiance):
    """(h, 2h, 3) lat-long map of radiance(directions (h, 2h, 3)) -> (h, 2h, 3) at texel centres."""
    w = 2 * h
    uv = np.stack(np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h), axis=-1)
    return radiance(uv_to_direction(uv)).astype(np.float32)


# --- NAME_latlong.exr ---------------------------------------------------------------------------

def test_bake_writes_the_latlong_map(sphere_bake):
    result, out = sphere_bake
    path = result.files["latlong_exr"]
    assert os.path.basename(path) == "sf_latlong.exr"
    pixels, names = read_image(path)
    assert names == LATLONG_CHANNELS
    ao, _ = read_image(result.files["ao_exr"])
    from aobake.maps import Maps

    maps = Maps(ao[..., 3], ao[..., :3], ao[..., 3] * 0, ao[..., 4] > 0.5)
    np.testing.assert_array_equal(pixels, latlong_channels(maps, "cosine"))


def test_uniform_bake_writes_the_uniform_cone(tmp_path):
    mesh = sphere_over_yup_floor()
    result = bake_folder([], str(tmp_path), BakeSettings(name="u", weighting="uniform", **SMALL), mesh=mesh)
    pixels, _ = read_image(result.files["latlong_exr"])
    cov = result.bake.maps.coverage
    np.testing.assert_allclose(pixels[..., 4][cov], 2 * np.pi * result.bake.maps.F[cov], rtol=1e-6)


def test_faces_of_a_baked_box_look_up_their_axis(tmp_path):
    """The box is convex: F = 1, B = the face normal up to Monte Carlo noise; each face's (u, v)
    decode to its axis within the noise of B (4 sigma of a mean of 64 cosine directions' tangential
    parts, sigma <= 1 / sqrt(2 N) per component, over at least 20 texels a face)."""
    v, f = box([-1, -1, -1], [1, 1, 1])
    result = bake_folder([], str(tmp_path), BakeSettings(name="box", **SMALL), mesh=from_arrays(v, f))
    ll, _ = read_image(result.files["latlong_exr"])
    cov = result.bake.maps.coverage
    d = uv_to_direction(ll[..., :2][cov].astype(np.float64))
    major = np.argmax(np.abs(d), axis=1)
    faces = major * 2 + (d[np.arange(len(d)), major] < 0)  # 0: +x, 1: -x, 2: +y, ...
    for k in range(6):
        axis = np.zeros(3)
        axis[k // 2] = -1.0 if k % 2 else 1.0
        sel = faces == k
        assert sel.sum() >= 20
        mean = d[sel].mean(axis=0)
        angle = math.degrees(math.acos(min(1.0, mean @ axis / np.linalg.norm(mean))))
        assert angle < math.degrees(4 / math.sqrt(2 * 64 * sel.sum())), (axis, angle)


# --- reading a bake back -------------------------------------------------------------------------

def test_read_bake_rederives_the_bakes_texels(sphere_bake):
    result, out = sphere_bake
    view = read_bake(result.files["ao_exr"], geometry=True)
    assert view.name == "sf" and view.weighting == "cosine"
    np.testing.assert_array_equal(view.maps.coverage, result.bake.maps.coverage)
    np.testing.assert_array_equal(view.texels.pixel, result.bake.texels.pixel)
    np.testing.assert_allclose(view.texels.position, result.bake.texels.position, atol=1e-7)
    np.testing.assert_allclose(view.texels.normal, result.bake.texels.normal, atol=1e-5)


def test_split_ao_path():
    assert split_ao_path("/a/b/spot_ao.exr") == ("/a/b", "spot", "")
    assert split_ao_path("x_gl_ao.exr") == ("", "x", "gl_")
    with pytest.raises(Exception, match="not a NAME_ao.exr"):
        split_ao_path("spot_F.png")


# --- the reference -------------------------------------------------------------------------------

def open_floor():
    v, f, _ = quad([-1, 0, -1], [0, 0, 2], [2, 0, 0], n=2)  # faces +y, nothing above it
    return from_arrays(v, f, name="floor")


def floor_reference(env, samples=64):
    """Reference of every texel of an unoccluded floor (24 x 24 atlas)."""
    from aobake.raster import rasterize
    from aobake.unwrap import make_atlas

    mesh = open_floor()
    texels = rasterize(mesh, make_atlas(mesh, "xatlas", 24), 24)
    return reference_radiance(mesh, texels, env, samples=samples, seed=3)


def check_mean(ref, expected, bias=0.0):
    """The texels' mean luminance against `expected` within 4 sigma of that mean (+ a known bias bound)."""
    lum = luminance(ref.radiance[ref.mask])
    sigma = math.sqrt((ref.stderr[ref.mask] ** 2).sum()) / ref.mask.sum()
    assert abs(lum.mean() - expected) < 4 * sigma + bias, (lum.mean(), expected, sigma)
    return sigma


def test_reference_of_an_open_floor_under_a_linear_sky():
    """L(w) = 1 + k . w: (1/pi) int_hemisphere L cos = 1 + (2/3) k_y for the +y normal."""
    k = np.array([0.2, 0.7, -0.3])
    h = 64
    env = env_pixels(h, lambda d: np.repeat((1 + d @ k)[..., None], 3, axis=-1))
    ref = floor_reference(env)
    # the map holds L at texel centres and is sampled bilinearly: linear in (u, v), while w is not;
    # the interpolation error is at most |k| (h_lat^2 + h_lon^2) / 8 with texel sizes pi / h
    bias = np.linalg.norm(k) * 2 * (np.pi / h) ** 2 / 8
    check_mean(ref, 1 + (2 / 3) * k[1], bias)


def test_reference_finds_a_small_bright_sun():
    """A sun about a degree wide holding nine tenths of the light: cosine rays alone would miss it
    in most texels; the luminance-distributed rays find it. The truth is checked against a
    midpoint sum of the same bilinear map over a 4x finer grid (its error is far below 4 sigma)."""
    sun = np.array([0.3, 0.8, 0.52])
    sun /= np.linalg.norm(sun)
    env = env_pixels(128, lambda d: (0.05 + 4000.0 * np.exp(-(1 - d @ sun) / 2e-4))[..., None] * np.ones(3))
    ref = floor_reference(env, samples=64)
    h, w = 512, 1024
    uv = np.stack(np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h), axis=-1).reshape(-1, 2)
    d = uv_to_direction(uv)
    area = np.repeat(row_band_areas(h) * 2 * np.pi / w, w)
    truth = luminance((bilinear(env, uv) * (np.maximum(d[:, 1], 0) * area / np.pi)[:, None]).sum(axis=0))
    sigma = check_mean(ref, truth)
    assert sigma < 0.02 * truth  # and the estimate is a good one, not merely a wide one


def test_reference_agrees_with_F_under_a_white_sky(sphere_bake):
    """White environment: the reference estimates F itself; the bake's F is an estimate of it with
    the same cosine rays. Their mean difference stays within 4 sigma of the reference's noise
    plus the bake's (sqrt(F(1 - F) / N) per texel, conservative for correlated estimates)."""
    result, _ = sphere_bake
    view = from_result(result.bake, "sf")
    ref = view_reference(view, np.ones((64, 128, 3), np.float32), samples=128)
    m = ref.mask
    diff = luminance(ref.radiance[m]) - result.bake.maps.F[m]
    F = result.bake.maps.F[m]
    sigma = math.sqrt((ref.stderr[m] ** 2 + F * (1 - F) / 64).sum()) / m.sum()
    assert abs(diff.mean()) < 4 * sigma


# --- aobake shade -----------------------------------------------------------------------------------

def test_shade_cli_white_environment_gives_F(sphere_bake, tmp_path):
    result, out = sphere_bake
    env = write_env(tmp_path / "white.exr", np.ones((64, 128, 3)))
    lit, png = str(tmp_path / "lit.exr"), str(tmp_path / "lit.png")
    r = CliRunner().invoke(main, ["shade", result.files["ao_exr"], "--env", env, "-o", lit, "--png", png, "-q"])
    assert r.exit_code == 0, r.output
    pixels, names = read_image(lit)
    assert names == ("R", "G", "B")
    ao, _ = read_image(result.files["ao_exr"])
    for c in range(3):
        np.testing.assert_array_max_ulp(pixels[..., c], ao[..., 3], maxulp=1)
    png_pixels, _ = read_image(png)
    assert png_pixels.shape == (40, 40, 3)
    assert not [f for f in os.listdir(tmp_path) if ".tmp-" in f]


def test_shade_cli_reference_report(sphere_bake, tmp_path):
    result, out = sphere_bake
    env = write_env(tmp_path / "sky.exr", env_pixels(32, lambda d: (1.2 + d[..., 1:2]) * [1.0, 0.9, 0.7]))
    lit = str(tmp_path / "lit.exr")
    r = CliRunner().invoke(main, ["shade", result.files["ao_exr"], "--env", env, "-o", lit, "--reference",
                                  "--reference-samples", "32", "--reference-texels", "300"])
    assert r.exit_code == 0, r.output
    report = json.load(open(tmp_path / "lit_error.json"))
    assert report["reference_texels"] == 300 and report["reference_samples"] == 32
    e = report["luminance"]
    assert {"rel_mean", "rel_median", "rel_p95", "nmae", "reference_rel_stderr_mean"} <= set(e)
    assert 0 <= e["rel_median"] <= e["rel_p95"]
    ref, names = read_image(tmp_path / "lit_reference.exr")
    assert names == ("R", "G", "B", "stderr", "texel") and int(ref[..., 4].sum()) == 300
    assert "relative error mean" in r.output


def test_shade_cli_bad_input_is_one_line_and_leaves_nothing(sphere_bake, tmp_path):
    result, out = sphere_bake
    runner = CliRunner()
    lit = str(tmp_path / "lit.exr")
    cases = [
        ([str(tmp_path / "none_ao.exr"), "--env", "x.hdr"], "none_ao.exr: no such file"),
        ([result.files["ao_exr"], "--env", result.files["F_png"]], "sf_F.png: environment maps are lat-long"),
        ([result.files["ao_exr"], "--env", result.files["ao_exr"]], "sf_ao.exr: a lat-long map is twice as wide"),
        ([result.files["stderr_exr"], "--env", "x.hdr"], "not a NAME_ao.exr"),
    ]
    for args, message in cases:
        r = runner.invoke(main, ["shade", *args, "-o", lit])
        assert r.exit_code == 2, (args, r.output)
        assert message in r.output and len(r.output.strip().splitlines()) == 1, r.output
    # --reference needs NAME.obj: checked before anything is written
    lone = tmp_path / "lone"
    lone.mkdir()
    ao = lone / "sf_ao.exr"
    ao.write_bytes(open(result.files["ao_exr"], "rb").read())
    (lone / "sf_manifest.json").write_bytes(open(result.files["manifest"], "rb").read())
    env = write_env(tmp_path / "white.exr", np.ones((64, 128, 3)))
    r = runner.invoke(main, ["shade", str(ao), "--env", env, "-o", str(tmp_path / "lone_lit.exr"), "--reference"])
    assert r.exit_code == 2 and "sf.obj: no such file" in r.output
    assert sorted(os.listdir(lone)) == ["sf_ao.exr", "sf_manifest.json"]
    r = runner.invoke(main, ["shade", result.files["ao_exr"], "--env", env, "-o", str(tmp_path / "no" / "lit.exr")])
    assert r.exit_code == 2 and "does not exist" in r.output


def test_shade_cli_saves_the_chain_as_a_mipmapped_exr(sphere_bake, tmp_path):
    """Levels 0..log2(W/64) are the chain bit for bit; OpenEXR's MIPMAP_LEVELS mode goes on to 1 x 1."""
    result, _ = sphere_bake
    sky = env_pixels(64, lambda d: (1.2 + d[..., 1:2]) * [1.0, 0.9, 0.7])
    env = write_env(tmp_path / "sky.exr", sky)
    mips = str(tmp_path / "sky_mips.exr")
    r = CliRunner().invoke(main, ["shade", result.files["ao_exr"], "--env", env, "-o", str(tmp_path / "lit.exr"),
                                  "--save-env-mips", mips, "-q"])
    assert r.exit_code == 0, r.output
    levels = read_chain_levels(mips)
    chain = prefilter(load_env(env))
    assert [lvl.shape[:2] for lvl in levels] == [(max(64 >> k, 1), 128 >> k) for k in range(8)]
    for got, want in zip(levels, chain.levels):
        np.testing.assert_array_equal(got, want)


def test_shade_reference_with_an_absurdly_bright_map_is_one_line(sphere_bake, tmp_path):
    """`shade --reference` with a 3e38 map printed numpy RuntimeWarnings (float32 squares
    overflowed) and wrote lit_error.json holding NaN and Infinity, which is not JSON. Now a map
    brighter than any radiance float32 arithmetic can square is refused with one line."""
    result, out = sphere_bake
    env = write_env(tmp_path / "blinding.exr", np.full((32, 64, 3), 3e38))
    lit = tmp_path / "lit.exr"
    r = CliRunner().invoke(main, ["shade", result.files["ao_exr"], "--env", env, "-o", str(lit), "--reference",
                                  "--reference-samples", "8", "--reference-texels", "50"])
    assert r.exit_code == 2, r.output
    assert "blinding.exr" in r.output and "radiance" in r.output and len(r.output.strip().splitlines()) == 1
    assert not lit.exists() and not (tmp_path / "lit_error.json").exists()
