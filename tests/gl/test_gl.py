"""Shadow-map (GL) bake against analytic scenes, its float32 rounding bound, and the RT bake.

How far a GL value may be from the truth, derived rather than tuned. With L lights on a rotated
spherical Fibonacci set, the GL estimate of F at a point is F_GL = sum w_l v_l / sum w_l, where
v_l is visibility as the shadow map decides it. Two errors add up:

1. Quadrature. With exact visibility the set gives F_L = sum w_l V(l) / sum w_l. Its error is
   not binomial (the lights are not independent): it is a quadrature error, which we measure
   exactly where it is defined, over the estimator's own randomization: F_L for 64 random
   rotations (seeds) of the set, with the analytic visibility V, give its standard deviation
   sigma_Q; |F_L - F| <= 4 sigma_Q (+ the small bias of a ratio estimator, inside that).
2. Shadow-map discretization. The depth test of light l is exact for a ray displaced laterally
   by at most delta = sqrt(2) (2 pcf + 1) shadow texels: the tap's texel centre is up to
   (pcf + 1/2) sqrt(2) texels from the point's projection, and the normal offset lifts the
   point by at most that much again (aobake.gl.bake.bias_settings). Only a light whose exact ray
   passes within delta of an occluder's silhouette ("clearance" below delta) can be decided
   differently, so |F_GL - F_L| <= sum of w_l over those lights / sum w_l =: band.

Hence |F_GL - F| <= 4 sigma_Q + band (+ a facet term where a sphere is an icosphere), and the
stronger, seed-specific |F_GL - F_L| <= band, which tests the renderer alone.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from aobake.config import BakeSettings
from aobake.errors import BackendError, ConfigError
from aobake.gl.bake import SPHERE_MARGIN, accumulate, compute_gl_maps, point_frame
from aobake.gl.lights import light_directions, light_weights, weight_sums
from aobake.mesh import Mesh, from_arrays
from aobake.scenes import box, combine, icosphere, quad
from aobake.surface import texels_for_points
from tests.helpers.scenes import sphere_over_floor

L = 512
ENSEMBLE = 64
U32 = 2.0**-24  # unit roundoff of float32


pytestmark = pytest.mark.usefixtures("gl_ctx")  # every test here skips, with the reason, without EGL


def gl_bake_points(mesh: Mesh, points, **settings):
    """GL sums at surface points: (accum (n, 4), total (n,), normals (n, 3) float32, settings)."""
    s = BakeSettings(**{"lights": L, **settings})
    texels = texels_for_points(mesh, np.asarray(points, dtype=np.float64))
    frame = point_frame(mesh, texels)
    directions = light_directions(s.lights, s.seed)
    total, _ = weight_sums(frame.normal, directions, s.weighting)
    accum, _ = accumulate(mesh, frame, directions, s)
    return accum, total, frame.normal, s


def gl_F(mesh: Mesh, points, **settings) -> np.ndarray:
    accum, total, _, _ = gl_bake_points(mesh, points, **settings)
    return accum[:, 3] / total


def rounding(lights: int = L) -> float:
    """Relative float32 rounding bound of the accumulated sums (see the precision test)."""
    # |A - S| / S with S = sum w: about L / 4 for any normal on a well-spread set, >= L / 8 surely
    return (lights - 1) * U32 + 4.01 * U32 * 8


def delta_world(mesh: Mesh, shadow_resolution: int, pcf: int = 0) -> float:
    """The lateral error bound delta of the module docstring, in world units."""
    texel = 2.0 * SPHERE_MARGIN * mesh.radius / shadow_resolution
    return math.sqrt(2.0) * (2 * pcf + 1) * texel


def quadrature(normal, visible, weighting: str, seed: int = 0, lights: int = L) -> float:
    """F_L with exact visibility: visible(directions (L, 3)) -> (L,) bool."""
    d = light_directions(lights, seed)
    w = light_weights(np.asarray(normal, float)[None], d, weighting)[0]
    return float((w * visible(d)).sum() / w.sum())


def sigma_q(normal, visible, weighting: str, lights: int = L) -> float:
    """Standard deviation of F_L over ENSEMBLE random rotations of the light set."""
    values = [quadrature(normal, visible, weighting, seed, lights) for seed in range(1, ENSEMBLE + 1)]
    return float(np.std(values, ddof=1))


def band(normal, clearance, weighting: str, delta: float, seed: int = 0) -> float:
    """Weighted fraction of lights whose exact ray passes within delta of a silhouette."""
    d = light_directions(L, seed)
    w = light_weights(np.asarray(normal, float)[None], d, weighting)[0]
    return float((w * (np.abs(clearance(d)) < delta)).sum() / w.sum())


# --- sphere of radius r, centre at height d above a floor point ----------------------------------


def sphere_clearance(r: float, d: float):
    """Signed distance of the ray from the origin along l to the sphere's surface (< 0: hits)."""
    def clearance(l):
        along = l[:, 2] * d
        miss = np.sqrt(np.maximum(0.0, d * d - along * along)) - r
        return np.where(along > 0, miss, np.inf)
    return clearance


def facet_depth(mesh: Mesh, r: float, d: float) -> float:
    """How far inside the sphere the icosphere's facets reach: its vertices are on the sphere,
    and a facet plane's distance from the centre bounds how deep any point of it lies."""
    on_sphere = (mesh.vertices[mesh.faces][:, :, 2] > 1e-9).all(axis=1)
    plane = np.abs(np.einsum("fd,fd->f", mesh.face_normals()[on_sphere],
                             mesh.vertices[mesh.faces[on_sphere, 0]] - [0, 0, d]))
    depth = r - plane.min()
    assert 0 < depth < 0.01 * r
    return float(depth)


def cap_F(r: float, d: float, weighting: str) -> float:
    """F at a floor point under a sphere: 1 - (r/d)^2 (the cap's projected solid angle over pi)
    for cosine weighting, cos(alpha) = sqrt(1 - (r/d)^2) for uniform."""
    s2 = (r / d) ** 2
    return 1 - s2 if weighting == "cosine" else math.sqrt(1 - s2)


@pytest.mark.slow  # the closed box, the convex solids and spot bound the GL error in make test
@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
@pytest.mark.parametrize("r_over_d", [0.3, 0.6])
def test_sphere_above_floor_point(weighting, r_over_d):
    d = 2.0
    r = r_over_d * d
    mesh = sphere_over_floor(r, d)
    F = gl_F(mesh, [[0.0, 0.0, 0.0]], weighting=weighting, shadow_resolution=2048)[0]
    # the icosphere's vertices are on the sphere, its facets inside: down to r - facet
    facet = facet_depth(mesh, r, d)
    clearance = sphere_clearance(r, d)
    n = [0.0, 0.0, 1.0]
    b = band(n, clearance, weighting, delta_world(mesh, 2048) + facet)
    F_L = quadrature(n, lambda l: clearance(l) > 0, weighting)
    assert abs(F - F_L) <= b + rounding()
    facet_term = abs(cap_F(r - facet, d, weighting) - cap_F(r, d, weighting))
    tol = 4 * sigma_q(n, lambda l: clearance(l) > 0, weighting) + b + facet_term + rounding()
    assert abs(F - cap_F(r, d, weighting)) <= tol


def test_pcf_stays_within_its_wider_band():
    """PCF averages (2 pcf + 1)^2 taps: visibility becomes fractional near silhouettes, and the
    band widens with the farthest tap, delta = sqrt(2) (2 pcf + 1) texels."""
    d, r = 2.0, 1.2
    mesh = sphere_over_floor(r, d)
    n = [0.0, 0.0, 1.0]
    clearance = sphere_clearance(r, d)
    F_L = quadrature(n, lambda l: clearance(l) > 0, "cosine")
    accum, total, _, _ = gl_bake_points(mesh, [[0.0, 0.0, 0.0]], pcf=1, shadow_resolution=512)
    b = band(n, clearance, "cosine", delta_world(mesh, 512, pcf=1) + facet_depth(mesh, r, d))
    assert b > 0
    assert abs(accum[0, 3] / total[0] - F_L) <= b + rounding()


# --- foot of a wall -------------------------------------------------------------------------------

WALL = np.array([[0.0, -8, 0], [0, 8, 0], [0, 8, 8], [0, -8, 8]])  # x = 0, 16 wide, 8 tall


def floor_and_wall() -> Mesh:
    floor = quad([0, -8, 0], [4, 0, 0], [0, 16, 0], n=4)
    wall = quad([0, -8, 0], [0, 16, 0], [0, 0, 8], n=4)
    return from_arrays(*combine(floor, wall))


def projected_solid_angle(p, polygon) -> float:
    """Lambert's formula: cosine-weighted fraction (projected solid angle / pi) of a planar
    polygon seen from p about +z, for a polygon wholly above p's horizon."""
    R = polygon - p
    total = 0.0
    for i in range(len(R)):
        a, b = R[i], R[(i + 1) % len(R)]
        c = np.cross(a, b)
        gamma = math.atan2(np.linalg.norm(c), a @ b)
        total += gamma * c[2] / np.linalg.norm(c)
    return abs(total) / (2 * math.pi)


def solid_angle(p, polygon) -> float:
    """Solid angle of a convex planar polygon seen from p (Van Oosterom and Strackee, by fan)."""
    R = polygon - p
    omega = 0.0
    for i in range(1, len(R) - 1):
        a, b, c = R[0], R[i], R[i + 1]
        la, lb, lc = np.linalg.norm(a), np.linalg.norm(b), np.linalg.norm(c)
        num = abs(a @ np.cross(b, c))
        den = la * lb * lc + (a @ b) * lc + (a @ c) * lb + (b @ c) * la
        omega += 2 * math.atan2(num, den)
    return omega


def wall_clearance(p):
    """In-plane distance of the ray's hit on the wall plane to the rectangle's rim, times
    |l_x|: the orthographic view shrinks lengths in the wall's plane by at most |n_wall . l|."""
    def clearance(l):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(l[:, 0] < 0, p[0] / -l[:, 0], np.inf)
            q = p + t[:, None] * l
            rim = np.minimum.reduce([q[:, 1] + 8, 8 - q[:, 1], q[:, 2], 8 - q[:, 2]])
            return np.where(np.isfinite(t), np.abs(rim) * -l[:, 0], np.inf)
    return clearance


def wall_visible(p):
    def visible(l):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(l[:, 0] < 0, p[0] / -l[:, 0], np.inf)
            q = p + t[:, None] * l
            hit = np.isfinite(t) & (np.abs(q[:, 1]) < 8) & (q[:, 2] > 0) & (q[:, 2] < 8)
        return ~hit
    return visible


@pytest.mark.slow  # as the sphere above a floor point
@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
def test_foot_of_wall_is_half_open(weighting):
    """Floor points 0.25 from a wall 8 tall and 16 wide: F = 1/2 plus what escapes over the top
    and round the sides, exactly 1/2 - ... by Lambert's formula (cosine) or the polygon's solid
    angle (uniform). The points sit 0.25 from the wall, 34 shadow texels: a shadow map cannot
    resolve an occluder closer than delta, so the RT test's 1e-3 would only measure that."""
    mesh = floor_and_wall()
    ys = np.linspace(-1.0, 1.0, 5)
    points = np.column_stack([np.full(5, 0.25), ys, np.zeros(5)])
    F = gl_F(mesh, points, weighting=weighting, shadow_resolution=2048)
    n = [0.0, 0.0, 1.0]
    delta = delta_world(mesh, 2048)
    for p, f in zip(points, F):
        if weighting == "cosine":
            expected = 1.0 - projected_solid_angle(p, WALL)
        else:
            expected = 1.0 - solid_angle(p, WALL) / (2 * math.pi)
        assert 0.5 < expected < 0.53  # nearly half: the wall spans most of the half-space
        b = band(n, wall_clearance(p), weighting, delta)
        assert abs(f - quadrature(n, wall_visible(p), weighting)) <= b + rounding()
        assert abs(f - expected) <= 4 * sigma_q(n, wall_visible(p), weighting) + b


# --- closed box, convex solids --------------------------------------------------------------------


def box_clearance(p):
    """Clearance of rays leaving the inside of the box [-1, 1]^3: distance of the exit point to
    its face's rim times |n_face . l| (the exit face's projection lies inside the silhouette)."""
    def clearance(l):
        with np.errstate(divide="ignore", invalid="ignore"):
            t_axis = np.where(l > 0, (1 - p) / l, np.where(l < 0, (-1 - p) / l, np.inf))
        axis = np.argmin(t_axis, axis=1)
        t = t_axis[np.arange(len(l)), axis]
        q = p + t[:, None] * l
        rim = np.min(np.where(np.eye(3, dtype=bool)[axis], np.inf, 1 - np.abs(q)), axis=1)
        return rim * np.abs(l[np.arange(len(l)), axis])
    return clearance


def test_inside_closed_box_is_zero():
    mesh = from_arrays(*box([-1.0, -1, -1], [1.0, 1, 1], inward=True))
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.9, 0.9, size=(32, 3))
    axis = rng.integers(0, 3, 32)
    pts[np.arange(32), axis] = np.where(rng.random(32) < 0.5, -1.0, 1.0)
    accum, total, normals, _ = gl_bake_points(mesh, pts, shadow_resolution=1024)
    F = accum[:, 3] / total
    delta = delta_world(mesh, 1024)
    bands = np.array([band(n, box_clearance(p), "cosine", delta) for p, n in zip(pts, normals)])
    assert np.all(F >= 0)
    assert np.all(F <= bands + rounding())
    assert np.count_nonzero(F) <= np.count_nonzero(bands)


def test_outside_convex_solids_is_one():
    """Planar faces of a convex solid: the normal offset puts the point in front of every tap of
    the solid's half-space (bias_settings), so a cube is exactly open. On an icosphere the shading
    normal differs from the facet's: lights above the shading horizon but not above the facet
    (n.l > 0 >= g.l) may go either way, and only they."""
    rng = np.random.default_rng(2)
    cube = from_arrays(*box([0, 0, 0], [1, 2, 3]))
    F = gl_F(cube, rng.uniform([0, 0, 0], [1, 2, 3], size=(48, 3)), shadow_resolution=512)
    assert np.all(np.abs(F - 1.0) <= rounding())
    sphere = from_arrays(*icosphere([3, 2, 1], 1.5, subdivisions=3))
    dirs = rng.normal(size=(48, 3))
    pts = np.array([3, 2, 1]) + 1.5 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    texels = texels_for_points(sphere, pts)
    F = gl_F(sphere, pts, shadow_resolution=512)
    d = light_directions(L, 0)
    w = light_weights(texels.normal, d, "cosine")
    grey = (w * ((texels.normal @ d.T > 0) & (texels.geo_normal @ d.T <= 0))).sum(1) / w.sum(1)
    assert np.all(F <= 1.0 + rounding())
    assert np.all(F >= 1.0 - grey - rounding())


def test_max_distance_is_refused():
    """A shadow map holds the first surface towards a light only: nothing to cut at a distance."""
    mesh = sphere_over_floor(0.6)
    texels = texels_for_points(mesh, [[0.0, 0.0, 0.0]])
    with pytest.raises(ConfigError, match="first surface"):
        compute_gl_maps(mesh, texels, BakeSettings(method="gl", max_distance=1.0))


# --- accumulation precision -----------------------------------------------------------------------


def open_plane_points():
    mesh = from_arrays(*quad([-1, -1, 0], [2, 0, 0], [0, 2, 0], n=1)[:2])
    g = np.linspace(-0.9, 0.9, 8)
    x, y = np.meshgrid(g, g)
    return mesh, np.column_stack([x.ravel(), y.ravel(), np.zeros(64)])


def test_float32_within_rounding_bound_float16_drifts():
    """An open plane: every light above the horizon is visible, so the exact sum is the float64
    weight total S = sum_l max(0, n.l) (normals as the GPU holds them, in float32).

    float32 bound: each weight is one 3-term dot product of float32 vectors, the light rounded
    to float32 (|l32 - l| <= u): absolute error <= u + gamma_3 <= 4.01 u. Any order of L
    additions (the batch sums in registers, then blends) adds at most gamma_(L-1) sum|x|, so
    |A - S| <= (L - 1) u S + 4.01 u L (first order in u = 2^-24). With L = 1024 and S ~ 256 that
    is ~6e-5 relative. A float16 target rounds every blend to 11 bits: once the sum passes 256
    its spacing is 0.25, and the expected error of ~L such roundings dwarfs the float32 bound;
    a 10x margin is asked for."""
    mesh, pts = open_plane_points()
    Lq = 1024
    errors = {}
    for accum_kind in ("float32", "float16"):
        # the plane's visibility does not depend on the shadow map's size (bias_settings): a small one
        accum, total, _, _ = gl_bake_points(mesh, pts, lights=Lq, accum=accum_kind, shadow_resolution=256)
        errors[accum_kind] = np.abs(accum[:, 3] - total)
    bound32 = (Lq - 1) * U32 * total + 4.01 * U32 * Lq
    assert np.all(errors["float32"] <= bound32)
    assert errors["float16"].max() > 10 * bound32.max()
    # and in F: float16 is off by more than 1e-3 somewhere, float32 within 6.2e-5 everywhere
    assert np.all(errors["float32"] / total <= (Lq - 1) * U32 + 4.01 * U32 * Lq / total)
    assert (errors["float16"] / total).max() > 1e-3


def test_float16_is_exact_for_integer_sums():
    """Uniform weighting adds 1.0 per visible light: integers up to 2048 are exact in float16
    (11-bit significand), so with 1024 lights the float16 F equals the float32 F exactly. Its
    drift comes from fractional weights, not from the count of lights."""
    mesh, pts = open_plane_points()
    accum16, total, _, _ = gl_bake_points(mesh, pts, lights=1024, accum="float16", weighting="uniform",
                                          shadow_resolution=256)
    assert np.array_equal(accum16[:, 3], total)
    assert total.max() < 2048 and np.all(total == np.round(total))


def test_seed_rotates_the_lights():
    """Different seeds give different estimates of the same F (the rotation is random), and
    the spread over seeds is what sigma_Q measures."""
    mesh = sphere_over_floor(1.2)
    a = gl_F(mesh, [[0.0, 0.0, 0.0]], seed=1, lights=64, shadow_resolution=512)[0]
    b = gl_F(mesh, [[0.0, 0.0, 0.0]], seed=2, lights=64, shadow_resolution=512)[0]
    assert a != b


# --- the shadow band on a real mesh ------------------------------------------------------------


def test_shadow_band_bounds_the_shadow_map_error_on_spot():
    """shadow_band (Embree, displaced rays) against the shadow map's actual error at every
    texel point of spot: |F_GL - F_L| <= band, with F_L traced exactly for the same lights."""
    from aobake.crosscheck import shadow_band
    from aobake.exchange.meshfile import read_mesh
    from aobake.raster import rasterize
    from aobake.surface import ray_origins
    from aobake.trace import OcclusionScene
    from aobake.unwrap import make_atlas
    from tests.helpers.scenes import asset

    mesh = read_mesh([asset("meshes", "spot.obj")])
    texels = rasterize(mesh, make_atlas(mesh, "auto", 64), 64)
    s = BakeSettings(resolution=64, lights=64, shadow_resolution=512)
    frame = point_frame(mesh, texels)
    d = light_directions(s.lights, s.seed)
    total, _ = weight_sums(frame.normal, d, s.weighting)
    accum, _ = accumulate(mesh, frame, d, s)
    scene = OcclusionScene(mesh)
    origins = ray_origins(mesh, texels, scene.center, scene.radius, scene.scale)
    w = light_weights(frame.normal, d, s.weighting)
    rays = np.broadcast_to(d[None].astype(np.float32), (len(texels), len(d), 3)).reshape(-1, 3)
    clear = scene.unoccluded(np.repeat(origins, len(d), axis=0), np.ascontiguousarray(rays), math.inf)
    F_L = (w * clear.reshape(len(texels), len(d))).sum(1) / w.sum(1)
    b = shadow_band(mesh, texels, s)
    err = np.abs(accum[:, 3] / total - F_L)
    assert np.all(err <= b + rounding(s.lights))
    assert err.max() > 0 and b.max() > 0  # the shadow map does err somewhere at 512²


# --- RT against GL, with thresholds derived from the two estimators --------------------------------


def ci_compare():
    """scripts/bench/ci_compare.py as a module: the CI check and this test share one implementation."""
    from scripts.bench import ci_compare

    return ci_compare


def bake_both(tmp_path, mesh=None, inputs=(), **settings):
    from aobake.batch import bake_folder

    s = BakeSettings(method="both", quiet=True, padding=2, **settings)
    return bake_folder(list(inputs), str(tmp_path), s, mesh=mesh).bake, s


def test_rt_and_gl_agree_on_the_demo_scene(tmp_path):
    """RT and GL bakes of the same texels agree within agreement_thresholds (compare.py holds
    the derivation); and the check has power: GL baked with the other weighting fails it."""
    from aobake.compare import check_thresholds, compare_maps
    from aobake.scenes import demo_scene

    result, settings = bake_both(tmp_path, mesh=demo_scene(), resolution=64, samples=128, lights=128,
                                 shadow_resolution=1024)
    limits = ci_compare().agreement(result, settings)
    report = compare_maps(result.maps, result.gl_maps)
    assert check_thresholds(report, **{k: v for k, v in limits.items() if k != "terms"}) == []
    assert limits["max_f_mae"] < 0.06  # noise of 128 samples and 128 lights, not a free pass
    wrong, _ = compute_gl_maps(result.mesh, result.texels, settings.replace(weighting="uniform"))
    failures = check_thresholds(compare_maps(result.maps, wrong), max_f_mae=limits["max_f_mae"])
    assert failures and "F MAE" in failures[0]


@pytest.mark.slow  # the demo scene runs the same check in make test
@pytest.mark.parametrize("name", ["spot", "fandisk"])
def test_rt_and_gl_agree_on_shared_meshes(tmp_path, name):
    """The CI check itself (scripts/bench/ci_compare.py) at CI-sized settings, through `aobake compare`."""
    from tests.helpers.scenes import asset

    asset("meshes", f"{name}.obj")
    module = ci_compare()
    args = argparse.Namespace(out=str(tmp_path), resolution=128, samples=128, lights=128, shadow_resolution=2048)
    row = module.run_scene(name, args)
    assert row["exit"] == 0, row
    assert row["thresholds"]["max_f_mae"] < 0.06


# --- context ------------------------------------------------------------------------------------


def test_gl_errors_are_raised_and_two_bakes_in_a_row_work():
    """Regression: releasing the framebuffer a bake had bound left moderngl re-binding a deleted
    one after the next clear, and the second bake in a process failed with GL_INVALID_OPERATION.
    Bakes now end on the context's long-lived framebuffer; check() is what caught it."""
    from aobake.gl.context import check, create_context

    ctx = create_context()  # a private one: the shared context must stay clean
    try:
        fbo = ctx.simple_framebuffer((4, 4))
        fbo.use()
        fbo.release()
        ctx.simple_framebuffer((4, 4)).clear()  # re-binds the deleted framebuffer
        with pytest.raises(BackendError, match="after the test pass: GL_INVALID_OPERATION"):
            check(ctx, "the test pass")
        check(ctx, "reading the flag again")  # reading clears it
    finally:
        ctx.release()
    mesh = sphere_over_floor(0.6)
    first = gl_F(mesh, [[0.0, 0.0, 0.0]], lights=16, shadow_resolution=256)
    second = gl_F(mesh, [[0.0, 0.0, 0.0]], lights=16, shadow_resolution=256)
    assert np.array_equal(first, second)  # and deterministic


def test_unavailable_egl_names_the_packages():
    """With no EGL vendor library (glvnd finds none), the error says what to install."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent")
    code = "from aobake.gl.context import create_context; create_context()"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if done.returncode == 0:
        pytest.skip("EGL started without vendor files here (not a glvnd system)")
    assert "BackendUnavailable" in done.stderr
    assert "apt-get install libegl1 libgl1-mesa-dri libgles2" in done.stderr
