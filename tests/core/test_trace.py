"""Ray-traced F and B on analytic scenes; tolerances are 4 sigma of the binary estimator."""

import numpy as np
import pytest

from aobake.config import BakeSettings
from aobake.mesh import from_arrays
from aobake.planes import scene_split
from aobake.scenes import box, combine, icosphere, quad
from aobake.surface import repeat_rows, texels_for_points
from aobake.trace import OcclusionScene, trace
from tests.helpers.scenes import mc_tolerance, point_F

N = 1024
SAMPLERS = ["lattice", "sobol", "stratified", "random"]
ADAPTIVE_SAMPLERS = ["sobol", "stratified", "random"]  # a lattice has no samples past its n


def floor_and_wall():
    """Floor z = 0 (facing +z) and a tall, wide wall x = 0 (facing +x)."""
    floor = quad([0, -500, 0], [500, 0, 0], [0, 1000, 0], n=4)
    wall = quad([0, -500, 0], [0, 1000, 0], [0, 0, 500], n=4)
    return from_arrays(*combine(floor, wall))


@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
@pytest.mark.parametrize("sampler", SAMPLERS)
def test_foot_of_wall_is_half_open(weighting, sampler):
    """A floor point at the foot of a wall sees half its hemisphere, for both weightings."""
    mesh = floor_and_wall()
    points = np.column_stack([np.full(16, 1e-3), np.linspace(-5, 5, 16), np.zeros(16)])
    F, _ = point_F(mesh, points, N, weighting=weighting, sampler=sampler)
    # the wall is finite: from x = 1e-3 it spans all but ~1e-3/500 rad of the half-space
    assert abs(F.mean() - 0.5) < mc_tolerance(N, 16) + 1e-3
    assert np.all(np.abs(F - 0.5) < mc_tolerance(N) + 1e-3)


@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
@pytest.mark.parametrize("r_over_d", [0.3, 0.6])
def test_sphere_above_floor_point(weighting, r_over_d):
    """A sphere of radius r, centre at distance d straight above: cosine-weighted occlusion is
    (r/d)^2 (the projected solid angle of its cap over pi), uniform occlusion 1 - cos(alpha)."""
    d = 2.0
    r = r_over_d * d
    floor = quad([-50, -50, 0], [100, 0, 0], [0, 100, 0], n=2)
    sphere = icosphere([0, 0, d], r, subdivisions=5)
    mesh = from_arrays(*combine(floor, sphere))
    s2 = r_over_d**2
    expected = 1 - s2 if weighting == "cosine" else np.sqrt(1 - s2)
    F, _ = point_F(mesh, [[0.0, 0.0, 0.0]], 16384, weighting=weighting)
    # the floor is finite (50 units): rays leaving under the floor's rim do not exist (it is a plane
    # facing up), so only the icosphere's facets (inscribed, radius error < 1e-3 r) add bias
    assert abs(F[0] - expected) < mc_tolerance(16384) + 2e-3 * s2


def test_inside_closed_box_is_zero():
    lo, hi = np.array([-1.0, -1, -1]), np.array([1.0, 1, 1])
    mesh = from_arrays(*box(lo, hi, inward=True))
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.9, 0.9, size=(64, 3))
    axis = rng.integers(0, 3, 64)
    pts[np.arange(64), axis] = np.where(rng.random(64) < 0.5, -1.0, 1.0)
    F, sums = point_F(mesh, pts, 256)
    assert np.all(F == 0.0)
    assert np.all(sums.direction == 0.0)


@pytest.mark.parametrize("sampler", SAMPLERS)
def test_outside_convex_solid_is_one(sampler):
    sphere = from_arrays(*icosphere([3, 2, 1], 1.5, subdivisions=3))
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(128, 3))
    pts = np.array([3, 2, 1]) + 1.5 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    F, _ = point_F(sphere, pts, 256, sampler=sampler)
    assert np.all(F == 1.0)
    cube = from_arrays(*box([0, 0, 0], [1, 2, 3]))
    F, _ = point_F(cube, rng.uniform([0, 0, 0], [1, 2, 3], size=(64, 3)), 256, sampler=sampler)
    assert np.all(F == 1.0)


def test_bent_normal_leans_away_from_wall():
    """Foot of a wall x = 0 on a floor z = 0: B is the mean open direction of the cosine lobe
    over x > 0. Integrals of the lobe p = cos(theta)/pi there: E[x] = 2/(3 pi), E[z] = 1/3,
    E[y] = 0, so B is proportional to (2/pi, 0, 1)."""
    mesh = floor_and_wall()
    texels = texels_for_points(mesh, [[1e-3, 0.0, 0.0]])
    sums, _ = trace(mesh, texels, BakeSettings(samples=4096))
    b = sums.direction[0] / np.linalg.norm(sums.direction[0])
    expected = np.array([2 / np.pi, 0.0, 1.0])
    expected /= np.linalg.norm(expected)
    # 4 sigma of the mean direction: per open sample E|d - E d|^2 = 1 - |E[d | open]|^2, and
    # |E[d | open]| = 2 |(2/(3 pi), 0, 1/3)|; about half the 4096 samples are open
    mean_len = 2 * np.linalg.norm([2 / (3 * np.pi), 0, 1 / 3])
    tol = 4 * np.sqrt((1 - mean_len**2) / 2048) / mean_len
    assert abs(b[1]) < tol
    assert np.arccos(np.clip(b @ expected, -1, 1)) < tol


def test_threads_do_not_change_the_result():
    mesh = floor_and_wall()
    pts = np.column_stack([np.linspace(0.01, 3, 300), np.linspace(-2, 2, 300), np.zeros(300)])
    texels = texels_for_points(mesh, pts)
    one, _ = trace(mesh, texels, BakeSettings(samples=64, threads=1))
    two, _ = trace(mesh, texels, BakeSettings(samples=64, threads=2))
    assert np.array_equal(one.clear, two.clear)
    assert np.array_equal(one.direction, two.direction)


def test_max_distance_ignores_far_occluders():
    d, r = 2.0, 1.0
    floor = quad([-50, -50, 0], [100, 0, 0], [0, 100, 0], n=2)
    mesh = from_arrays(*combine(floor, icosphere([0, 0, d], r, 4)))
    F_near, _ = point_F(mesh, [[0.0, 0.0, 0.0]], 1024, max_distance=0.9)
    assert F_near[0] == 1.0  # the sphere's nearest point is at distance 1
    F_far, _ = point_F(mesh, [[0.0, 0.0, 0.0]], 1024, max_distance=10.0)
    assert abs(F_far[0] - 0.75) < mc_tolerance(1024)


@pytest.mark.parametrize("opening_deg", [30.0, 45.0, 90.0])  # sharp: normals split at the crease
def test_point_on_a_concave_edge_sees_the_wedge(opening_deg):
    """Regression: border texels sit on triangle edges; at a concave edge whose opening is under
    90 degrees, lifting such a point along its face's normal put it behind the other face, so
    chart borders of fandisk came out black. Cross-section of the cosine lobe about face A's
    normal: the angle phi from A's plane has density sin(phi)/2, so on the edge of a wedge of
    opening alpha, F = (1 - cos alpha) / 2."""
    a = np.radians(opening_deg)
    floor = quad([0, -50, 0], [50, 0, 0], [0, 100, 0], n=2)  # face A: z = 0, x >= 0, normal +z
    # face B: from the edge (x = 0) up at angle alpha over A, its normal into the wedge
    up = np.array([np.cos(a), 0.0, np.sin(a)])
    side = quad([0, -50, 0], [0, 100, 0], 50 * up, n=2)
    mesh = from_arrays(*combine(floor, side))
    pts = np.column_stack([np.zeros(16), np.linspace(-5, 5, 16), np.zeros(16)])
    texels = texels_for_points(mesh, pts)
    sums, _ = trace(mesh, texels, BakeSettings(samples=1024))
    F = sums.clear / sums.total
    assert abs(F.mean() - (1 - np.cos(a)) / 2) < mc_tolerance(1024, len(F)) + 2e-3


def test_adaptive_stops_open_points_early_and_keeps_error_bound():
    """A big box on a floor. Points on its roof are open (F = 1 exactly): they stop after
    min_samples. Points at the foot of a side wall (F = 0.5) need sqrt(0.25 / n) <= E, i.e.
    n >= 0.25 / E^2 rays: with E = 0.02 that is 625, so they run to 1024 (the next doubling of
    64) and their F stays within 4 sigma."""
    floor = quad([-500, -500, 0], [1000, 0, 0], [0, 1000, 0], n=2)
    mesh = from_arrays(*combine(floor, box([-50, -50, 0], [50, 50, 100])))
    near = np.column_stack([np.full(8, 50 + 1e-3), np.linspace(-5, 5, 8), np.zeros(8)])
    open_pts = np.column_stack([np.linspace(-5, 5, 8), np.zeros(8), np.full(8, 100.0)])
    texels = texels_for_points(mesh, np.concatenate([near, open_pts]))
    settings = BakeSettings(samples=4096, target_error=0.02, min_samples=64, stopping="binomial")
    sums, stats = trace(mesh, texels, settings)
    assert np.all(sums.total[:8] == 1024)
    # an open point: p = 64.5/65, error sqrt(p (1-p) / 64) = 0.011 < 0.02: stops at 64
    assert np.all(sums.total[8:] == 64)
    F = sums.clear / sums.total
    assert np.all(np.abs(F[:8] - 0.5) < mc_tolerance(1024) + 1e-3)
    assert stats.rays == 8 * 1024 + 8 * 64


@pytest.mark.parametrize("sampler", ADAPTIVE_SAMPLERS)
def test_adaptive_is_deterministic_and_unbiased(sampler):
    mesh = floor_and_wall()
    pts = np.column_stack([np.linspace(0.01, 2, 64), np.linspace(-2, 2, 64), np.zeros(64)])
    texels = texels_for_points(mesh, pts)
    s = BakeSettings(samples=512, target_error=0.01, min_samples=16, sampler=sampler)
    a, _ = trace(mesh, texels, s.replace(threads=1))
    b, _ = trace(mesh, texels, s.replace(threads=2))
    assert np.array_equal(a.clear, b.clear) and np.array_equal(a.total, b.total)
    # points within 2 units of a wall 500 tall and 1000 wide: F = 0.5 to within 2e-3
    F = a.clear / a.total
    assert abs(F.mean() - 0.5) < mc_tolerance(512, 64) + 3e-3


@pytest.mark.parametrize("sampler", SAMPLERS)
@pytest.mark.parametrize("weighting, spread", [("cosine", 180.0), ("uniform", 180.0), ("cosine", 90.0)])
def test_an_open_point_s_bent_normal_is_its_normal_exactly(sampler, weighting, spread):
    """Every ray clear: trace.bent_sums takes the point set's own first-moment error out, so B is
    the shading normal to float32 rounding at any count, where the plain mean of a lattice's
    directions is off by about 1 / count (and a Sobol prefix's by less)."""
    mesh = from_arrays(*quad([-1, -1, 0], [2, 0, 0], [0, 2, 0]))
    texels = texels_for_points(mesh, [[0.1, 0.2, 0.0], [-0.3, 0.4, 0.0]])
    for n in (7, 64, 110):
        sums, _ = trace(mesh, texels, BakeSettings(samples=n, sampler=sampler, weighting=weighting,
                                                   spread_angle=spread))
        assert np.array_equal(sums.clear, sums.total)
        B = sums.direction / np.linalg.norm(sums.direction, axis=1, keepdims=True)
        np.testing.assert_allclose(B, [[0, 0, 1.0]] * 2, atol=1e-6)


def test_fast_triangle_test_leaks_no_random_rays_out_of_a_closed_shell():
    """OcclusionScene drops Embree's robust flag (trace.ROBUST_OCCLUSION): rays that graze an edge
    within float32 rounding may pass between its triangles. From inside a closed icosphere every
    ray is blocked; of 10^6 randomly directed rays (the AO rays' situation: directions that no edge
    is aimed at) the robust scene lets none out, and the fast one at most 10 (the measured rate on
    the shared meshes is 1e-7)."""
    from aobake.trace import OcclusionScene

    v, f = icosphere((0.0, 0.0, 0.0), 1.0, 4)
    mesh = from_arrays(v, f)
    rng = np.random.default_rng(7)
    d = rng.normal(size=(1_000_000, 3))
    d = (d / np.linalg.norm(d, axis=1)[:, None]).astype(np.float32)
    o = np.repeat(OcclusionScene(mesh).frame(rng.uniform(-0.3, 0.3, (1000, 3))), 1000, axis=0)
    fast, robust = OcclusionScene(mesh), OcclusionScene(mesh, robust=True)
    assert int(robust.unoccluded(o, d, np.inf).sum()) == 0
    assert int(fast.unoccluded(o, d, np.inf).sum()) <= 10


def square_occlusion(half: float, height: float) -> float:
    """Cosine-weighted occlusion of a square (side 2 half) centred `height` straight above a point,
    parallel to its surface: four corner rectangles of the differential-area form factor."""
    x = half / height
    s = np.sqrt(1 + x * x)
    return 4 * (2 * x / s * np.arctan(x / s)) / (2 * np.pi)


def test_ignore_backfaces_passes_thousands_of_back_faces():
    """Past 4096 back faces a ray counted as open, with no warning: 5000 stacked back-facing quads
    under one front quad gave F = 1.0 (4200 here, just past the old limit). Now a ray passes
    every back face it meets and stops at the front quad, so F is that of the front quad alone."""
    floor = quad([-1, -1, 0], [2, 0, 0], [0, 2, 0])
    front = quad([-0.5, -0.5, 1], [0, 1, 0], [1, 0, 0])  # faces -z, towards the floor
    backs = [quad([-0.5, -0.5, z], [1, 0, 0], [0, 1, 0]) for z in np.linspace(0.1, 0.9, 4200)]
    mesh = from_arrays(*combine(floor, front, *backs))
    F, _ = point_F(mesh, [[0.0, 0.0, 0.0]], N * 2, ignore_backfaces=True)
    assert abs(F[0] - (1 - square_occlusion(0.5, 1.0))) < mc_tolerance(N * 2)


def test_repeated_origins_are_np_repeat_and_trace_alike():
    """repeat_rows hands Embree a strided view (three planar copies) instead of np.repeat's rows:
    the same values, and the same answers from the scene."""
    rng = np.random.default_rng(5)
    scene = OcclusionScene(from_arrays(*quad([-1, -1, 1], [2, 0, 0], [0, 2, 0], n=2)[:2]))
    rows = rng.uniform(-0.5, 0.5, size=(300, 3)).astype(np.float32)
    strided = repeat_rows(rows, 7)
    contiguous = np.repeat(rows, 7, axis=0)
    assert not strided.flags.c_contiguous and np.array_equal(strided, contiguous)
    d = rng.normal(size=(2100, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    clear = scene.unoccluded(strided, d, np.inf)
    np.testing.assert_array_equal(clear, scene.unoccluded(contiguous, d, np.inf))
    assert 0 < clear.mean() < 1


@pytest.mark.parametrize("settings", [dict(), dict(weighting="uniform", sampler="random"),
                                      dict(max_distance=1.5, falloff="linear", spread_angle=120.0),
                                      dict(target_error=0.02, min_samples=16)])
def test_points_traced_against_part_of_the_mesh_give_the_same_sums(settings):
    """A box floating over a floor: the floor's points trace against the box alone and the box
    top's (nothing in front of it) against nothing (aobake.planes), the same rays and sums bit
    for bit as against the whole mesh (a scene passed in is used as it is, unsplit); off-axis
    shading normals and the box's sides stay with the whole mesh."""
    floor = quad([-4, -4, 0], [8, 0, 0], [0, 8, 0], n=2)[:2]
    mesh = from_arrays(*combine(floor, box([-1, -1, 0.5], [1, 1, 2])))
    rng = np.random.default_rng(4)
    points = np.concatenate([np.column_stack([rng.uniform(-3, 3, (300, 2)), np.zeros(300)]),
                             np.column_stack([rng.uniform(-0.9, 0.9, (20, 2)), np.full(20, 2.0)]),
                             np.column_stack([np.ones(5), rng.uniform(-0.9, 0.9, 5), rng.uniform(0.6, 1.9, 5)])])
    texels = texels_for_points(mesh, points, np.arange(len(points)))
    texels.normal[:5] = [0.0, 0.6, 0.8]  # not the floor's normal
    which, parts = scene_split(mesh, texels.face, texels.normal)
    assert np.array_equal(which, np.r_[np.zeros(5), np.ones(295), np.full(20, 2), np.zeros(5)])
    assert len(parts[0][0][1]) == 12 and parts[1] == []  # the box's faces; none
    s = BakeSettings(samples=64, **settings)
    split, _ = trace(mesh, texels, s)
    whole, _ = trace(mesh, texels, s, scene=OcclusionScene(mesh))
    for a, b in ((split.clear, whole.clear), (split.total, whole.total), (split.direction, whole.direction)):
        assert np.array_equal(a, b)
    assert (split.clear[:300] < split.total[:300] - 1).sum() > 20  # the box blocks floor rays
    assert np.array_equal(split.clear[300:320], split.total[300:320])  # the top sees the open sky


def test_a_folded_floor_splits_off_its_flat_half():
    """Faces in one plane need not be one part: the flat half of a folded floor traces against
    the fold and the box; the folded half against the whole mesh; the box's top against nothing."""
    floor = quad([-4, -4, 0], [8, 0, 0], [0, 8, 0], n=2)[:2]
    bent = floor[0].copy()
    bent[:, 2] = 1e-3 * np.maximum(bent[:, 0], 0.0)  # folded along x = 0
    mesh = from_arrays(*combine((bent, floor[1]), box([-1, -1, 0.5], [1, 1, 2])))
    rng = np.random.default_rng(5)
    x = np.r_[rng.uniform(-3.5, -0.5, 100), rng.uniform(0.5, 3.5, 100)]
    points = np.concatenate([np.column_stack([x, rng.uniform(-3, 3, 200), 1e-3 * np.maximum(x, 0.0)]),
                             np.column_stack([rng.uniform(-0.9, 0.9, (20, 2)), np.full(20, 2.0)])])
    texels = texels_for_points(mesh, points, np.arange(len(points)))
    texels.normal[:] = mesh.face_normals()[texels.face]
    which, parts = scene_split(mesh, texels.face, texels.normal)
    assert np.array_equal(which, np.r_[np.ones(100), np.zeros(100), np.full(20, 2)])
    assert len(parts[0][0][1]) == 4 + 12 and parts[1] == []  # the folded half's faces and the box's
    split, _ = trace(mesh, texels, BakeSettings(samples=32))
    whole, _ = trace(mesh, texels, BakeSettings(samples=32), scene=OcclusionScene(mesh))
    assert np.array_equal(split.clear, whole.clear) and np.array_equal(split.direction, whole.direction)



def test_a_process_builds_one_scene_per_mesh_content():
    """trace() takes its Embree scene from embreescene.shared_scene: a second bake of an equal mesh
    (a copy: the key is the content, not the object) builds none and gives the same sums; the
    robust flag is another scene; at most SCENE_CACHE_SIZE are kept, the least recent dropped."""
    from aobake import embreescene as es

    mesh = floor_and_wall()
    copy = from_arrays(mesh.vertices.copy(), mesh.faces.copy())
    key = es.mesh_key(mesh)
    es.forget_scenes()
    texels = texels_for_points(mesh, np.array([[1.0, 0.0, 0.0], [50.0, 20.0, 0.0]]))
    s = BakeSettings(samples=64, quiet=True)
    before = es.SCENE_BUILDS[key]
    first, _ = trace(mesh, texels, s)
    second, _ = trace(copy, texels, s)
    assert es.SCENE_BUILDS[key] == before + 1
    np.testing.assert_array_equal(first.clear, second.clear)
    np.testing.assert_array_equal(first.direction, second.direction)
    assert es.shared_scene(mesh)[1] is False and es.shared_scene(mesh, robust=True)[1] is True
    for i in range(es.SCENE_CACHE_SIZE):
        es.shared_scene(from_arrays(*icosphere((0.0, 0.0, 0.0), 1.0 + i, 1)))
    assert es.shared_scene(mesh)[1] is True  # pushed out by SCENE_CACHE_SIZE newer ones: built again
    es.forget_scenes()
