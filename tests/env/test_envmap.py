"""Lat-long convention, cones of F, the prefiltered chain, lookups and shading (aobake.envmap)."""

import math

import numpy as np
import pytest

from aobake.env.chain import COSINE_MIN_ALPHA, EnvChain, box_chain, cap_half_angle, lookup, prefilter, shade
from aobake.env.envfile import load_env
from aobake.env.latlong import (
    LOD_BIAS,
    bilinear,
    cone_half_angle,
    cone_solid_angle,
    direction_to_uv,
    exr_pixel_position,
    hemisphere_level,
    latlong_channels,
    latlong_to_direction,
    mip_level,
    relative_level,
    row_band_areas,
    texel_footprint_level,
    uv_to_direction,
)
from aobake.errors import InputError
from aobake.maps import Maps
from tests.helpers.scenes import asset

AXES = np.eye(3)


def unit_vectors(n, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


# --- the convention -----------------------------------------------------------------------------

def test_axes_land_where_openexr_puts_them():
    """OpenEXR LatLongMap: longitude atan2(x, z) runs from +pi on the left edge to -pi on the right,
    row 0 is latitude +pi/2: +x a quarter in, +z in the middle, -x at three quarters, -z on the seam."""
    uv = direction_to_uv(np.array([[1, 0, 0], [0, 0, 1], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float))
    np.testing.assert_allclose(uv[:3], [[0.25, 0.5], [0.5, 0.5], [0.75, 0.5]], atol=1e-15)
    np.testing.assert_allclose(uv[3:, 1], [0.0, 1.0], atol=1e-15)
    assert direction_to_uv(np.array([[1e-9, 0, -1.0]]))[0, 0] < 1e-9  # -z, a hair towards +x: u = 0+
    assert direction_to_uv(np.array([[-1e-9, 0, -1.0]]))[0, 0] > 1 - 1e-9


def test_texture_coordinates_are_openexrs_pixel_positions_normalized():
    d = unit_vectors(1000)
    w, h = 1024, 512
    px = exr_pixel_position(d, w, h)
    np.testing.assert_allclose(px / [w - 1, h - 1], direction_to_uv(d), atol=1e-12)
    # OpenEXR's direction() of those pixel positions is the direction again
    lat = -np.pi * (px[:, 1] / (h - 1) - 0.5)
    lon = -2 * np.pi * (px[:, 0] / (w - 1) - 0.5)
    np.testing.assert_allclose(latlong_to_direction(lat, lon), d, atol=1e-12)


def test_uv_round_trip():
    d = unit_vectors(1000, seed=1)
    np.testing.assert_allclose(uv_to_direction(direction_to_uv(d)), d, atol=1e-12)
    uv = np.random.default_rng(2).uniform(0.001, 0.999, size=(1000, 2))
    np.testing.assert_allclose(direction_to_uv(uv_to_direction(uv)), uv, atol=1e-12)


# --- the six-axis orientation test ----------------------------------------------------------------
# OrientationLatLong.exr shows, at each axis direction, the corner of a black gizmo whose two arms
# point towards the two positive axes perpendicular to it, and below or beside the corner a black
# label ("+X", "-Y", ...). Seen from inside the sphere (as an environment is) with the `up`
# vectors below, every label reads upright. The check: the arms point the right way and the
# label's letter is the axis's. Any signed permutation of the axes other than the identity fails
# it: a sign flip turns an arm around (every positive axis is some face's arm), and a permutation
# without sign flips keeps the arms but shows the wrong letter somewhere.

FACES = {"+x": ((1, 0, 0), (0, 1, 0)), "-x": ((-1, 0, 0), (0, 1, 0)), "+z": ((0, 0, 1), (0, 1, 0)),
         "-z": ((0, 0, -1), (0, 1, 0)), "+y": ((0, 1, 0), (0, 0, 1)), "-y": ((0, -1, 0), (0, 0, -1))}
PATCH, PATCH_FOV = 256, 40.0
PX_PER_DEG = PATCH / PATCH_FOV


def patch_directions(forward, up):
    """(PATCH, PATCH, 3) gnomonic view directions about `forward`, `up` at the top, row 0 on top."""
    f, u = np.asarray(forward, float), np.asarray(up, float)
    right = np.cross(f, u)
    u = np.cross(right, f)
    s = (np.arange(PATCH) + 0.5) / PATCH * 2 - 1
    px, py = np.meshgrid(s, -s)
    t = math.tan(math.radians(PATCH_FOV / 2))
    d = f + px[..., None] * t * right + py[..., None] * t * u
    return d / np.linalg.norm(d, axis=-1, keepdims=True), right, u


def ink(rgb):
    """Black label ink: dark in every channel (the blue text is bright in blue, the grid pink)."""
    return 1.0 - rgb.max(axis=-1)


def arm_ink(img):
    """Mean ink along rays from the patch centre, 1.5 to 6 degrees out: up, down, left, right."""
    c = PATCH // 2
    r = np.arange(int(1.5 * PX_PER_DEG), int(6 * PX_PER_DEG))
    return {k: img[c + dy * r, c + dx * r].mean() for k, (dx, dy) in
            {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0)}.items()}


def letter_templates():
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default(size=40)  # about the labels' size at PX_PER_DEG
    out = {}
    for letter in "XYZ":
        im = Image.new("L", (80, 60), 0)
        ImageDraw.Draw(im).text((3, 2), letter, font=font, fill=255)
        a = np.asarray(im, float) / 255
        ys, xs = np.nonzero(a > 0.1)
        out[letter] = a[ys.min() - 2:ys.max() + 3, xs.min() - 2:xs.max() + 3]
    return out


def best_correlation(img, t):
    """Max normalized cross-correlation of template t over img (flat windows do not count)."""
    from scipy.signal import fftconvolve

    t = (t - t.mean()) / np.linalg.norm(t - t.mean())
    ones = np.ones_like(t)
    num = fftconvolve(img, t[::-1, ::-1], mode="valid")
    s1 = fftconvolve(img, ones, mode="valid")
    s2 = fftconvolve(img**2, ones, mode="valid")
    var = np.maximum(s2 - s1**2 / t.size, 0.02 * t.size)  # windows without 2% ink variance score low
    return float((num / np.sqrt(var)).max())


def label_problems(sample, templates) -> list[str]:
    """What is wrong with the patches `sample(directions (n, 3)) -> (n, 3) rgb` shows at each axis."""
    problems = []
    for face, (forward, up) in FACES.items():
        d, right, u = patch_directions(forward, up)
        img = ink(sample(d.reshape(-1, 3)).reshape(PATCH, PATCH, 3))
        arms = arm_ink(img)
        world = {"up": u, "down": -u, "left": -right, "right": right}
        for side, v in world.items():
            towards_positive_axis = np.isclose(v.max(), 1.0)
            if towards_positive_axis != (arms[side] > 0.5):
                problems.append(f"{face}: arm {'missing' if towards_positive_axis else 'present'} on the {side}"
                                f" (ink {arms[side]:.2f})")
        scores = {k: best_correlation(img, t) for k, t in templates.items()}
        seen = max(scores, key=scores.get)
        if seen != face[1].upper():
            problems.append(f"{face}: label reads {seen} ({', '.join(f'{k} {v:.2f}' for k, v in scores.items())})")
    return problems


@pytest.fixture(scope="module")
def orientation():
    return load_env(asset("envmaps", "OrientationLatLong.exr"))


@pytest.fixture(scope="module")
def sharp_chain(orientation):
    """A chain whose level 0 blurs by a third of a degree (hemisphere on the 4 x 2 level), so
    texels with a tiny F look the map up sharp enough to read its labels."""
    return prefilter(orientation, hemisphere_width=4)


def shade_directions(chain, directions):
    """What shade() gives texels whose B is `directions` and whose F is tiny, divided by F."""
    n = len(directions)
    F = np.full((1, n), 1e-9, np.float32)
    maps = Maps(F, directions.reshape(1, n, 3).astype(np.float32), np.zeros_like(F), np.ones_like(F, bool))
    return shade(maps, chain)[0].astype(np.float64) / 1e-9


def test_each_face_picks_up_its_axis_label(orientation):
    """Through the convention and the lookup of the map itself (level 0, bilinear)."""
    problems = label_problems(lambda d: bilinear(orientation, direction_to_uv(d)), letter_templates())
    assert not problems, problems


def test_shaded_faces_pick_up_their_axis_label(sharp_chain):
    """Through shade(): B -> (u, v) -> textureLod-style trilinear lookup, wrap at -z, clamp at the poles."""
    problems = label_problems(lambda d: shade_directions(sharp_chain, d), letter_templates())
    assert not problems, problems


@pytest.mark.parametrize("name, transform", [
    ("longitude mirrored (x -> -x)", np.diag([-1.0, 1, 1])),
    ("latitude flipped (row 0 down)", np.diag([1.0, -1, 1])),
    ("longitude 0 at +x (x <-> z)", np.array([[0.0, 0, 1], [0, 1, 0], [1, 0, 0]])),
    ("longitude turned by 180 degrees", np.diag([-1.0, 1, -1])),
])
def test_the_orientation_check_fails_for_a_wrong_convention(orientation, name, transform):
    """The check is not vacuous: looking directions up through a wrong convention fails it."""
    problems = label_problems(lambda d: bilinear(orientation, direction_to_uv(d @ transform.T)),
                              letter_templates())
    assert problems, name


# --- F as a cone, levels ------------------------------------------------------------------------------

def test_cone_of_F_has_F_as_its_unoccluded_fraction():
    F = np.linspace(0, 1, 101)
    alpha = cone_half_angle(F, "cosine")
    np.testing.assert_allclose(np.sin(alpha) ** 2, F, atol=1e-12)  # (1/pi) int_cone cos = sin^2 alpha
    np.testing.assert_allclose(cone_solid_angle(F, "cosine"), 2 * np.pi * (1 - np.cos(alpha)), atol=1e-12)
    alpha_u = cone_half_angle(F, "uniform")
    np.testing.assert_allclose(cone_solid_angle(F, "uniform") / (2 * np.pi), 1 - np.cos(alpha_u), atol=1e-12)
    np.testing.assert_allclose(cone_solid_angle(F, "uniform"), 2 * np.pi * F, atol=1e-12)
    with pytest.raises(ValueError):
        cone_half_angle(F, "gaussian")


def test_mip_level_from_F_and_width():
    w = 1024
    assert mip_level(2 * np.pi, w) == pytest.approx(math.log2(w / 64))  # F = 1: the 64 x 32 level
    assert mip_level(2 * np.pi / 4, w) == pytest.approx(math.log2(w / 64) - 1)  # half the cone's width
    assert mip_level(0.0, w) == 0.0
    omega = np.geomspace(1e-3, 2 * np.pi, 20)
    np.testing.assert_allclose(texel_footprint_level(omega, w) - LOD_BIAS,
                               hemisphere_level(w) + relative_level(omega), atol=1e-12)
    # the footprint formula: a cone as large as an equator texel (4 pi^2 / W^2 sr) is level 0
    assert texel_footprint_level(4 * np.pi**2 / w**2, w) == pytest.approx(0.0, abs=1e-12)


# --- the chain -------------------------------------------------------------------------------------

def smooth_env(h=64, k=(0.3, 0.5, -0.2)):
    """A lat-long map of L(w) = 1 + k . w at texel centres, and k."""
    w = 2 * h
    uv = np.stack(np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h), axis=-1)
    d = uv_to_direction(uv)
    k = np.asarray(k)
    L = 1.0 + d @ k
    return np.repeat(L[..., None], 3, axis=-1) * np.array([1.0, 0.8, 0.6]), k


def test_box_chain_keeps_the_integral_over_the_sphere():
    env, _ = smooth_env()
    totals = []
    for img in box_chain(env):
        area = row_band_areas(img.shape[0])[:, None] * (2 * np.pi / img.shape[1])
        totals.append((img * area[..., None]).sum(axis=(0, 1)))
    np.testing.assert_allclose(totals, np.broadcast_to(totals[0], np.shape(totals)), rtol=1e-12)


def test_constant_environment_stays_constant_in_every_level():
    chain = prefilter(np.full((64, 128, 3), 2.5, np.float32))
    assert len(chain.levels) == 2 and chain.levels[-1].shape == (32, 64, 3)
    for img in chain.levels:
        np.testing.assert_array_equal(img, 2.5)


def test_cap_averages_of_a_linear_environment():
    """For L(w) = 1 + k . w the cosine-weighted cap average about n is 1 + m(alpha) k . n with
    m = E[cos theta] = 2 (1 - cos^3 alpha) / (3 (1 - cos^2 alpha)) (2/3 for the hemisphere);
    uniform caps: m = (1 + cos alpha) / 2. Every texel of every level, poles and seam included.
    The quadrature's error bound: a linear L varies by |k| per radian and the texel-to-band
    discretization misplaces weight by at most half a source texel (pi / H_source / 2) -- a
    first-order error, so 0.6 |k| pi / H0."""
    env, k = smooth_env(h=128)
    chain = prefilter(env)
    top = len(chain.levels) - 1
    tol = 0.6 * np.linalg.norm(k) * np.pi / env.shape[0]
    for level, img in enumerate(chain.levels):
        h, w = img.shape[:2]
        uv = np.stack(np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h), axis=-1)
        n = uv_to_direction(uv)
        alpha = cap_half_angle(level, top)
        c = math.cos(alpha)
        m = 2 * (1 - c**3) / (3 * (1 - c**2)) if alpha >= COSINE_MIN_ALPHA else (1 + c) / 2
        expected = 1 + m * (n @ k)
        err = np.abs(img[..., 0] - expected)
        assert err.max() < tol, (level, err.max(), tol)


def test_bilinear_wraps_in_longitude_and_clamps_in_latitude():
    img = np.arange(4 * 8, dtype=np.float64).reshape(4, 8, 1)
    at_seam = bilinear(img, np.array([[0.0, 0.375]]))  # u = 0: halfway between the last and first column
    assert at_seam[0, 0] == pytest.approx(0.5 * (img[1, 0, 0] + img[1, 7, 0]))
    top = bilinear(img, np.array([[0.5 / 8, 0.0]]))  # v = 0: clamped to row 0's centre
    assert top[0, 0] == img[0, 0, 0]
    bottom = bilinear(img, np.array([[1.5 / 8, 1.0]]))
    assert bottom[0, 0] == img[3, 1, 0]


def test_trilinear_lookup_blends_the_two_nearest_levels():
    chain = EnvChain((np.full((64, 128, 3), 1.0), np.full((32, 64, 3), 3.0)), np.zeros((64, 128, 3)))
    got = lookup(chain, np.array([[0.3, 0.4]] * 4), np.array([-1.0, 0.0, 0.25, 7.0]))
    np.testing.assert_allclose(got[:, 0], [1.0, 1.0, 1.5, 3.0])


# --- shading --------------------------------------------------------------------------------------

def random_maps(res=48, seed=3):
    rng = np.random.default_rng(seed)
    F = rng.uniform(0, 1, size=(res, res)).astype(np.float32)
    F[:4] = 0.0
    F[4:8] = 1.0
    B = unit_vectors(res * res, seed).reshape(res, res, 3).astype(np.float32)
    return Maps(F, B, np.zeros_like(F), np.ones_like(F, bool))


def test_white_environment_shades_to_F_texel_for_texel():
    maps = random_maps()
    lit = shade(maps, prefilter(np.ones((64, 128, 3), np.float32)))
    for c in range(3):
        np.testing.assert_array_max_ulp(lit[..., c], maps.F, maxulp=1)


def test_constant_environment_scales_F():
    maps = random_maps(seed=4)
    radiance = np.array([0.25, 2.0, 7.5], np.float32)
    lit = shade(maps, prefilter(np.broadcast_to(radiance, (64, 128, 3)).copy()))
    np.testing.assert_allclose(lit, maps.F[..., None] * radiance, rtol=4 * np.finfo(np.float32).eps)


def test_open_texel_gets_the_cosine_weighted_hemisphere():
    """F = 1 about B = n: exactly the diffuse irradiance / pi, here 1 + (2/3) k . n (texel centres)."""
    env, k = smooth_env(h=128)
    chain = prefilter(env)
    n = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1], [0.6, -0.8, 0]], np.float32)
    maps = Maps(np.ones((1, 4), np.float32), n[None], np.zeros((1, 4), np.float32), np.ones((1, 4), bool))
    lit = shade(maps, chain)[0, :, 0]
    # n on texel centres of the hemisphere level except +y (clamped to row 0: half a row, 2.8 deg)
    tol = 0.6 * np.linalg.norm(k) * np.pi / env.shape[0] + np.linalg.norm(k) * math.radians(180 / 32 / 2)
    np.testing.assert_allclose(lit, 1 + (2 / 3) * (n @ k), atol=tol)


def test_latlong_channels_decode_to_B_and_the_cone():
    maps = random_maps(seed=5)
    ll = latlong_channels(maps)
    assert ll.shape == maps.F.shape + (5,) and ll.dtype == np.float32
    np.testing.assert_allclose(uv_to_direction(ll[..., :2]), maps.B, atol=1e-5)
    omega = cone_solid_angle(maps.F)
    np.testing.assert_allclose(ll[..., 2], relative_level(omega), atol=1e-6)
    np.testing.assert_allclose(ll[..., 3], np.arcsin(np.sqrt(maps.F)), atol=1e-6)
    np.testing.assert_allclose(ll[..., 4], omega, rtol=1e-6, atol=1e-7)
    # the shader's level: log2(W / 64) + channel B
    np.testing.assert_allclose(np.clip(hemisphere_level(1024) + ll[..., 2], 0, 4), mip_level(omega, 1024),
                               atol=1e-5)


# --- loading ----------------------------------------------------------------------------------------

def test_load_env_refuses_what_is_not_a_lat_long_map(tmp_path):
    from aobake.exchange.images import write_exr

    square = tmp_path / "square.exr"
    write_exr(str(square), np.ones((64, 64, 3), np.float32), ("R", "G", "B"))
    with pytest.raises(InputError, match="square.exr: a lat-long map is twice as wide"):
        load_env(str(square))
    bad = tmp_path / "nan.exr"
    pixels = np.ones((64, 128, 3), np.float32)
    pixels[3, 4, 1] = np.nan
    write_exr(str(bad), pixels, ("R", "G", "B"))
    with pytest.raises(InputError, match="nan.exr: environment map holds 1 NaN"):
        load_env(str(bad))
    with pytest.raises(InputError, match="x.png: environment maps are lat-long"):
        load_env(str(tmp_path / "x.png"))
    with pytest.raises(InputError, match="missing.hdr: no such file"):
        load_env(str(tmp_path / "missing.hdr"))


def test_load_env_resizes_to_a_power_of_two(tmp_path):
    from aobake.exchange.images import write_exr

    path = tmp_path / "odd.exr"
    write_exr(str(path), np.full((50, 100, 3), 0.5, np.float32), ("R", "G", "B"))
    env = load_env(str(path))
    assert env.shape == (64, 128, 3)
    np.testing.assert_allclose(env, 0.5, rtol=1e-5)


def test_load_env_reads_the_shared_hdr_maps():
    for name in ("studio_small_03_1k.hdr", "venice_sunset_1k.hdr"):
        env = load_env(asset("envmaps", name))
        assert env.shape == (512, 1024, 3) and env.dtype == np.float32 and env.min() >= 0 and env.max() > 100
