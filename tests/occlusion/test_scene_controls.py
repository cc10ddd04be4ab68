"""Scene controls against analytic scenes: occluder-only meshes, the ground, back faces,
same-mesh self-occlusion, falloff, spread angle and culling.

Tolerances come from the estimator. Each ray's contribution to F lies in [0, 1] (binary
visibility, or 1 - w(t) with a falloff), so its variance is at most F (1 - F) <= 1/4 and the
mean of N rays is within 4 sigma = 2 / sqrt(N) (conftest.mc_tolerance) of its expectation. A
polygon stands in for a disk: inscribed in the circle of radius r, it covers at least the disk of
radius r cos(pi / n), so the exact answer for the polygon lies between the two disks'
(polygon_bias). Where every ray has the same fate, the answer is exact and tested with ==.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aobake.config import BakeSettings
from aobake.mesh import Mesh, from_arrays
from aobake.occlusion.occluders import (
    faces_clear_of_occluders,
    falloff_weight,
    occluders_from,
    occluding_sets,
    scene_occluders,
)
from aobake.occlusion.proximity import far_triangles, point_triangle_distance, triangle_distance
from aobake.pipeline import trace_points
from aobake.sampling import cone_directions, cone_pdf, hemisphere_directions
from aobake.scenes import box, combine, quad
from aobake.surface import OFFSET_REL, ray_origins, texels_for_points
from aobake.trace import OcclusionScene, occluding_scene, trace
from tests.helpers.scenes import mc_tolerance

N = 4096
SEGMENTS = 512


def floor(half: float = 1.0, y: float = 0.0) -> tuple:
    """(vertices, faces) of a square in the plane at height y, facing +y."""
    v, f, _ = quad([-half, y, half], [2 * half, 0, 0], [0, 0, -2 * half])
    return v, f


def disk(center, r: float, facing: str = "down", n: int = SEGMENTS) -> tuple:
    """(vertices, faces) of a regular n-gon inscribed in the circle of radius r about `center`,
    in the plane y = center y, its front towards -y ("down") or +y ("up")."""
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c = np.asarray(center, float)
    v = np.vstack([c, c + np.column_stack([r * np.cos(a), np.zeros(n), r * np.sin(a)])])
    f = np.column_stack([np.zeros(n, int), 1 + np.arange(n), 1 + (np.arange(n) + 1) % n])
    return v, (f if facing == "down" else f[:, ::-1])


def mesh_of(*parts) -> Mesh:
    return from_arrays(*combine(*parts))


def disk_occlusion(h: float, a: float, r: float) -> float:
    """Cosine-weighted occlusion of a floor point by a parallel disk of radius r at height h whose
    centre is a off the point's vertical (the point-to-disk form factor)."""
    s = h * h + a * a + r * r
    return 0.5 * (1.0 - (h * h + a * a - r * r) / math.sqrt(s * s - 4.0 * a * a * r * r))


def polygon_bias(h: float, a: float, r: float, n: int = SEGMENTS) -> float:
    return disk_occlusion(h, a, r) - disk_occlusion(h, a, r * math.cos(math.pi / n))


def baked_F(mesh: Mesh, points, samples: int = N, occluders=None, **settings):
    """F at surface points of `mesh` and the trace's (sums, stats)."""
    texels = texels_for_points(mesh, np.asarray(points, dtype=np.float64))
    sums, stats = trace(mesh, texels, BakeSettings(samples=samples, **settings), occluders=occluders)
    return sums.clear / sums.total, sums, stats


def floor_points(k: int = 16, spread: float = 0.02) -> np.ndarray:
    """k floor points near the origin (independent sample keys; the answers barely change)."""
    g = np.linspace(-spread, spread, int(math.sqrt(k)))
    x, z = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), np.zeros(x.size), z.ravel()])


# --- occluder-only meshes -----------------------------------------------------------------------


@pytest.mark.parametrize("offset", [0.0, 0.7])
def test_occluder_disk_over_a_floor_point(offset):
    """A disk that is only an occluder shadows the floor by its form factor; the floor alone
    (the baked mesh) is open."""
    h, r = 1.0, 0.8
    base = mesh_of(floor())
    occ = occluders_from([from_arrays(*disk([offset, h, 0.0], r))])
    F, _, stats = baked_F(base, [[0.0, 0.0, 0.0]], 16384, occ)
    expected = 1.0 - disk_occlusion(h, offset, r)
    assert abs(F[0] - expected) <= mc_tolerance(16384) + polygon_bias(h, offset, r)
    assert stats.scene["occluder_triangles"] == SEGMENTS and stats.scene["occluder_triangles_culled"] == 0
    F_alone, _, _ = baked_F(base, [[0.0, 0.0, 0.0]], 256)
    assert F_alone[0] == 1.0


def test_occluder_disk_uniform_weighting():
    """Uniform weighting: occlusion by a centred disk is its solid angle over 2 pi, 1 - cos(beta)."""
    h, r = 1.0, 1.2
    occ = occluders_from([from_arrays(*disk([0.0, h, 0.0], r))])
    F, _, _ = baked_F(mesh_of(floor()), floor_points(), N, occ, weighting="uniform")
    expected = h / math.hypot(h, r)
    inscribed = h / math.hypot(h, r * math.cos(math.pi / SEGMENTS))
    assert abs(F.mean() - expected) <= mc_tolerance(N, len(F)) + abs(inscribed - expected)


def test_occluding_scene_frames_rays_by_the_baked_mesh():
    """Occluders do not move the scene's centre or radius (the ray lift): the baked mesh frames it."""
    base = mesh_of(floor())
    far = from_arrays(*disk([500.0, 40.0, 0.0], 100.0))
    scene = occluding_scene(base, occluders_from([far]), occluding_sets(base, occluders_from([far]), math.inf, 0.0)[0])
    assert np.array_equal(scene.center, base.center) and scene.radius == base.radius
    assert scene.triangles == len(base.faces) + len(far.faces)


# --- the ground -----------------------------------------------------------------------------------


@pytest.mark.parametrize("theta_deg", [30.0, 90.0, 135.0])
@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
def test_ground_below_a_tilted_plate(theta_deg, weighting):
    """A plate whose normal is theta from +y, above an infinite ground: the ground hides the
    directions below the horizon, (1 - cos theta) / 2 of the cosine lobe, theta / pi of the
    uniform hemisphere (the lune between the two hemispheres)."""
    t = math.radians(theta_deg)
    v, f, _ = quad([-0.5 * math.cos(t), 2.0 + 0.5 * math.sin(t), -0.5], [0, 0, 1], [math.cos(t), -math.sin(t), 0])
    plate = from_arrays(v, f)
    assert np.allclose(plate.face_normals(), [math.sin(t), math.cos(t), 0.0])
    occ = occluders_from(ground=0.0)
    centre = v.mean(axis=0)
    pts = centre + np.column_stack([np.linspace(-0.1, 0.1, 16) * math.cos(t), -np.linspace(-0.1, 0.1, 16) * math.sin(t),
                                    np.linspace(-0.2, 0.2, 16)])
    F, _, _ = baked_F(plate, pts, N, occ, weighting=weighting)
    expected = (1 + math.cos(t)) / 2 if weighting == "cosine" else 1 - t / math.pi
    assert abs(F.mean() - expected) <= mc_tolerance(N, 16)
    assert np.all(np.abs(F - expected) <= mc_tolerance(N))


def test_ground_is_exact_where_every_ray_shares_a_fate():
    """A box resting on the ground (default height: the lowest y of the baked mesh): its bottom
    lies in the solid ground (F = 0, B = the normal), its top sees only sky (F = 1), a face
    turned down above the ground sees only ground (F = 0): no finite plane could do that."""
    lo, hi = np.array([-0.5, 0.3, -0.5]), np.array([0.5, 1.0, 0.5])
    shelf_v, shelf_f, _ = quad([-3, 2.0, -3], [6, 0, 0], [0, 0, 6])  # facing -y, 1.7 above the box bottom's level
    mesh = mesh_of(box(lo, hi), (shelf_v + [20, 0, 0], shelf_f))
    occ = scene_occluders(BakeSettings(ground_plane=True), mesh)
    assert occ.ground == 0.3
    F, sums, _ = baked_F(mesh, [[0.1, 0.3, 0.2], [0.0, 1.0, 0.0], [20.0, 2.0, 0.0]], 512, occ)
    assert F.tolist() == [0.0, 1.0, 0.0]
    assert np.all(sums.direction[[0, 2]] == 0.0)


@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
def test_ground_within_max_distance(weighting):
    """A face turned down at height h with max distance D > h meets the ground where
    h / cos(theta) < D: F = (h / D)^2 (cosine) or h / D (uniform); with D < h, F = 1 exactly."""
    h = 0.4
    plate_v, plate_f, _ = quad([-0.5, h, -0.5], [1, 0, 0], [0, 0, 1])  # facing -y
    plate = from_arrays(plate_v, plate_f)
    occ = occluders_from(ground=0.0)
    pts = floor_points(16, 0.2) + [0, h, 0]
    D = 1.0
    F, _, _ = baked_F(plate, pts, N, occ, weighting=weighting, max_distance=D)
    expected = (h / D) ** 2 if weighting == "cosine" else h / D
    assert abs(F.mean() - expected) <= mc_tolerance(N, 16)
    F, _, stats = baked_F(plate, pts, 256, occ, weighting=weighting, max_distance=0.3)
    assert np.all(F == 1.0)


def test_ground_keeps_a_convex_part_from_being_skipped():
    """A lone convex box with nothing within max distance is skipped (F = 1 without rays), but not
    when the ground is within reach: its bottom face is traced and sees (h / D)^2."""
    h, D = 0.2, 0.5
    mesh = from_arrays(*box([-0.5, h, -0.5], [0.5, h + 1.0, 0.5]))
    occ = occluders_from(ground=0.0)
    lift = OFFSET_REL * mesh.radius
    bottom = np.abs(mesh.face_normals()[:, 1] + 1) < 1e-9
    clear = faces_clear_of_occluders(mesh, occ, D, lift)
    top = np.abs(mesh.face_normals()[:, 1] - 1) < 1e-9
    assert not clear[bottom].any() and clear[top].all() and not clear[~top].any()  # sides reach down to h

    texels = texels_for_points(mesh, floor_points(16, 0.3) + [0, h, 0])
    sums, _, skipped = trace_points(mesh, texels, BakeSettings(samples=N, max_distance=D), occluders=occ)
    assert skipped == 0
    F = sums.clear / sums.total
    assert abs(F.mean() - (h / D) ** 2) <= mc_tolerance(N, 16)


# --- back faces -----------------------------------------------------------------------------------


def test_a_sheet_seen_from_its_back_passes_rays():
    """A one-sided sheet facing up hovers over the floor: by default it occludes from both sides;
    with ignore_backfaces the floor sees its back, and every ray passes (F = 1 exactly). A sheet
    facing down shadows the same either way, ray for ray."""
    h, r = 1.0, 1.0
    up = mesh_of(floor(), disk([0, h, 0], r, "up"))
    p = [[0.0, 0.0, 0.0]]
    F, _, _ = baked_F(up, p, N)
    assert abs(F[0] - (1 - disk_occlusion(h, 0, r))) <= mc_tolerance(N) + polygon_bias(h, 0, r)
    F, sums, _ = baked_F(up, p, N, ignore_backfaces=True)
    assert F[0] == 1.0
    down = mesh_of(floor(), disk([0, h, 0], r, "down"))
    _, a, _ = baked_F(down, floor_points(), 256)
    _, b, _ = baked_F(down, floor_points(), 256, ignore_backfaces=True)
    assert np.array_equal(a.clear, b.clear) and np.allclose(a.direction, b.direction, atol=1e-4)


def test_rays_pass_back_faces_until_a_front_face():
    """An upward sheet (passed) under a downward disk (met from the front): F is the upper disk's
    alone, and an occluder mesh's back faces pass as the baked mesh's do."""
    occ = occluders_from([from_arrays(*disk([0, 0.5, 0], 2.0, "up")), from_arrays(*disk([0, 1.0, 0], 1.0, "down"))])
    F, _, _ = baked_F(mesh_of(floor()), floor_points(), N, occ, ignore_backfaces=True)
    assert abs(F.mean() - (1 - disk_occlusion(1.0, 0, 1.0))) <= mc_tolerance(N, 16) + polygon_bias(1.0, 0, 1.0)


def test_interpenetrating_box_no_longer_darkens_the_floor_inside_it():
    """A closed box sunk halfway through the floor: floor texels inside it see its inner (back)
    faces, F = 0; with ignore_backfaces every ray leaves through them, F = 1; outside the box its
    outer faces still occlude."""
    mesh = mesh_of(floor(3.0), box([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5]))
    inside = floor_points(16, 0.3)
    F, _, _ = baked_F(mesh, inside, 256)
    assert np.all(F == 0.0)
    F, _, _ = baked_F(mesh, inside, 256, ignore_backfaces=True)
    assert np.all(F == 1.0)
    F, _, _ = baked_F(mesh, [[0.6, 0.0, 0.0]], 1024, ignore_backfaces=True)
    assert F[0] < 0.75  # the box's outer face, 0.1 away, fills close to half the lobe


# --- same-mesh self-occlusion ---------------------------------------------------------------------


def two_inputs():
    """A floor and a disk over it, as two input meshes (groups 0 and 1)."""
    fl, dk = floor(), disk([0, 1.0, 0], 1.0)
    mesh = mesh_of(fl, dk)
    groups = np.repeat([0, 1], [len(fl[1]), len(dk[1])])
    return mesh, groups


def test_same_mesh_keeps_other_inputs_from_occluding():
    mesh, groups = two_inputs()
    p = floor_points()
    F, _, _ = baked_F(mesh, p, N)
    assert abs(F.mean() - (1 - disk_occlusion(1.0, 0, 1.0))) <= mc_tolerance(N, 16) + polygon_bias(1.0, 0, 1.0)
    F, _, stats = baked_F(mesh, p, 256, occluders_from(groups=groups))
    assert np.all(F == 1.0)
    assert [g["faces"] for g in stats.scene["groups"]] == [2]  # only the floor's group had points


def test_same_mesh_still_sees_the_occluders():
    mesh, groups = two_inputs()
    occ = occluders_from([from_arrays(*disk([0, 2.0, 0], 2.0))], groups=groups)
    F, _, _ = baked_F(mesh, floor_points(), N, occ)
    assert abs(F.mean() - (1 - disk_occlusion(2.0, 0, 2.0))) <= mc_tolerance(N, 16) + polygon_bias(2.0, 0, 2.0)


def test_an_occluder_matched_by_name_occludes_only_its_mesh():
    """With the mesh-name rule an occluder occludes only the mesh of its name: an occluder of the
    disk's group leaves the floor open."""
    mesh, groups = two_inputs()
    occ = occluders_from([from_arrays(*disk([0, 2.0, 0], 2.0))], groups=groups, face_groups=[1])
    F, _, _ = baked_F(mesh, floor_points(), 256, occ)
    assert np.all(F == 1.0)


def test_mesh_name_rule_merges_suffixed_names(tmp_path):
    """same_mesh_suffixes: 'panel_low' and 'panel_high' are one mesh, 'bolt' another."""
    import trimesh

    for name, part in (("panel_low", floor()), ("panel_high", disk([0, 1.0, 0], 1.0)), ("bolt", disk([5, 1, 0], 0.1))):
        trimesh.Trimesh(*part, process=False).export(tmp_path / f"{name}.obj")
    from aobake.exchange.meshfile import mesh_parts, read_mesh

    paths = [tmp_path / f"{n}.obj" for n in ("panel_low", "panel_high", "bolt")]
    mesh = read_mesh(paths)
    settings = BakeSettings(self_occlusion="same-mesh", same_mesh_suffixes=("_low", "_high"))
    occ = scene_occluders(settings, mesh, mesh_parts(paths))
    assert occ.group_names == ("panel", "bolt")
    assert np.bincount(occ.groups).tolist() == [2 + SEGMENTS, SEGMENTS]
    F, _, _ = baked_F(mesh, floor_points(), N, occ)
    assert abs(F.mean() - (1 - disk_occlusion(1.0, 0, 1.0))) <= mc_tolerance(N, 16) + polygon_bias(1.0, 0, 1.0)


# --- falloff --------------------------------------------------------------------------------------


def plane_occlusion(s: float, falloff: str, weighting: str) -> float:
    """Weighted occlusion of a floor point by an infinite plane at height h, s = h / D: the
    integral of w(h / u) over u = cos(theta) in [s, 1], with density 2u (cosine) or 1 (uniform)."""
    table = {
        ("none", "cosine"): 1 - s * s,
        ("linear", "cosine"): (1 - s) ** 2,
        ("smooth", "cosine"): 1 + 3 * s * s - 4 * s**3 + 6 * s * s * math.log(s),
        ("none", "uniform"): 1 - s,
        ("linear", "uniform"): 1 - s + s * math.log(s),
        ("smooth", "uniform"): (1 - s) ** 3,
    }
    return table[(falloff, weighting)]


@pytest.mark.parametrize("falloff", ["none", "linear", "smooth"])
@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
def test_falloff_under_a_plane(falloff, weighting):
    h, D = 1.0, 2.5
    w, f, _ = quad([-3 * D, h, -3 * D], [6 * D, 0, 0], [0, 0, 6 * D])  # facing -y, wider than D's reach
    occ = occluders_from([from_arrays(w, f)])
    F, _, _ = baked_F(mesh_of(floor()), floor_points(), N, occ, max_distance=D, falloff=falloff, weighting=weighting)
    assert abs(F.mean() - (1 - plane_occlusion(h / D, falloff, weighting))) <= mc_tolerance(N, 16)


@pytest.mark.parametrize("stopping", ["qmc", "binomial"])
def test_falloff_and_spread_with_adaptive_sampling(stopping):
    """Adaptive rounds keep the weighted sums (float sums, and the nested rule's half sums) and
    draw every round in the cone: a plane at height h under linear falloff, seen through a
    120-degree cone, has occlusion = integral over u = cos(theta) in [cos a, 1] of
    (1 - h / (u D)) 2u du / sin^2 a (where h / u < D), integrated here by the trapezoid rule."""
    h, D, spread = 1.0, 2.5, 120.0
    w, f, _ = quad([-3 * D, h, -3 * D], [6 * D, 0, 0], [0, 0, 6 * D])
    occ = occluders_from([from_arrays(w, f)])
    F, sums, _ = baked_F(mesh_of(floor()), floor_points(), N, occ, max_distance=D, falloff="linear",
                         spread_angle=spread, target_error=0.004, min_samples=64, stopping=stopping)
    assert sums.clear.dtype == np.float64 and (sums.total <= N).all()
    a = math.radians(spread) / 2
    u = np.linspace(math.cos(a), 1.0, 200001)
    w_of_u = np.where(u > h / D, 1 - h / (u * D), 0.0)  # t = h / u < D
    occlusion = np.trapezoid(w_of_u * 2 * u, u) / math.sin(a) ** 2  # cosine weights renormalised to the cone
    assert abs(F.mean() - (1 - occlusion)) <= mc_tolerance(int(sums.total.min()), 16) + 1e-6


def test_falloff_weights_each_ray_and_its_direction():
    """Ray by ray: clear sums 1 - w(t) and B sums (1 - w(t)) d, t = h / d_y to the plane, less F
    times the point set's own first-moment error (trace.bent_sums: sum d - N mu, mu = 2/3 n for
    cosine weights), for the very directions the sampler draws (a half-plane occluder, so B
    leans away from it)."""
    h, D = 1.0, 2.0
    w, f, _ = quad([0, h, -3 * D], [3 * D, 0, 0], [0, 0, 6 * D])  # x in [0, 6]: a half-plane, facing -y
    occ = occluders_from([from_arrays(w, f)])
    base = mesh_of(floor())
    texels = texels_for_points(base, [[0.0, 0.0, 0.0]])
    settings = BakeSettings(samples=1024, max_distance=D, falloff="smooth")
    sums, _ = trace(base, texels, settings, occluders=occ)
    d = hemisphere_directions(texels.normal, texels.pixel, 1024, settings.point_set, "cosine", 0)[0].astype(np.float64)
    o = ray_origins(base, texels, base.center, base.radius)[0].astype(np.float64) + base.center
    t = (h - o[1]) / np.maximum(d[:, 1], 1e-300)
    t[(d[:, 1] <= 0) | (o[0] + t * d[:, 0] < 0)] = np.inf
    clear = 1.0 - falloff_weight(t, D, "smooth")
    assert abs(sums.clear[0] - clear.sum()) < 1e-3
    moment_error = d.sum(axis=0) - 1024 * (2.0 / 3.0) * texels.normal[0]
    assert np.allclose(sums.direction[0], (clear[:, None] * d).sum(axis=0) - clear.mean() * moment_error, atol=1e-3)
    assert sums.direction[0, 0] < 0


def test_falloff_weight_formulas():
    t = np.array([0.0, 0.5, 1.0, 2.0, np.inf])
    assert np.allclose(falloff_weight(t, 1.0, "none"), [1, 1, 0, 0, 0])
    assert np.allclose(falloff_weight(t, 1.0, "linear"), [1, 0.5, 0, 0, 0])
    assert np.allclose(falloff_weight(t, 1.0, "smooth"), [1, 0.5, 0, 0, 0])
    assert np.allclose(falloff_weight(np.array([0.25]), 1.0, "smooth"), [1 - (3 / 16 - 2 / 64)])


# --- spread angle ---------------------------------------------------------------------------------


@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
@pytest.mark.parametrize("spread", [30.0, 90.0, 150.0])
def test_cone_warp_matches_its_pdf(weighting, spread):
    """Directions lie in the cone and cos(theta) follows the pdf's distribution: P(cos <= c) =
    (c^2 - cos^2 a) / sin^2 a (cosine) or (c - cos a) / (1 - cos a) (uniform); the pdf integrates
    to 1 over the cone. Kolmogorov-Smirnov at 1.95 / sqrt(n) (p = 0.001)."""
    a = math.radians(spread) / 2
    rng = np.random.default_rng(3)
    u = rng.random((20000, 2)).astype(np.float32)
    d = cone_directions(u, weighting, spread).astype(np.float64)
    c = np.sort(d[:, 2])
    assert np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-6) and c[0] >= math.cos(a) - 1e-6
    if weighting == "cosine":
        cdf = (c * c - math.cos(a) ** 2) / math.sin(a) ** 2
    else:
        cdf = (c - math.cos(a)) / (1 - math.cos(a))
    emp = np.arange(1, len(c) + 1) / len(c)
    assert np.abs(cdf - emp).max() < 1.95 / math.sqrt(len(c))
    x = np.linspace(math.cos(a), 1, 20001)
    assert abs(2 * math.pi * np.trapezoid(cone_pdf(x, weighting, spread), x) - 1) < 1e-6
    assert cone_pdf(np.array([math.cos(a) - 0.01]), weighting, spread)[0] == 0


@pytest.mark.parametrize("sampler", ["sobol", "stratified", "random"])
def test_spread_180_is_the_hemisphere_bit_for_bit(sampler):
    n = np.tile([[0.0, 0.0, 1.0]], (5, 1))
    keys = np.arange(5)
    a = hemisphere_directions(n, keys, 64, sampler, "cosine", 1)
    b = hemisphere_directions(n, keys, 64, sampler, "cosine", 1, spread=180.0)
    c = hemisphere_directions(n, keys, 64, sampler, "cosine", 1, spread=120.0)
    assert np.array_equal(a, b) and (c[..., 2] >= math.cos(math.radians(60)) - 1e-6).all()


@pytest.mark.parametrize("weighting", ["cosine", "uniform"])
@pytest.mark.parametrize("sampler", ["sobol", "random"])
def test_spread_renormalises_to_the_cone(weighting, sampler):
    """A centred occluder disk of angular radius beta inside a cone of half-angle a: occlusion is
    sin^2 beta / sin^2 a (cosine) or (1 - cos beta) / (1 - cos a) (uniform); a disk wider than the
    cone closes it (F = 0 exactly); B of an open point is its normal."""
    spread, h = 60.0, 1.0
    a = math.radians(spread) / 2
    beta = math.radians(20.0)
    r = h * math.tan(beta)
    occ = occluders_from([from_arrays(*disk([0, h, 0], r))])
    F, _, _ = baked_F(mesh_of(floor()), floor_points(), N, occ, spread_angle=spread, weighting=weighting,
                      sampler=sampler)

    def occlusion(b):
        return math.sin(b) ** 2 / math.sin(a) ** 2 if weighting == "cosine" else (1 - math.cos(b)) / (1 - math.cos(a))

    inscribed = math.atan(r * math.cos(math.pi / SEGMENTS) / h)
    assert abs(F.mean() - (1 - occlusion(beta))) <= mc_tolerance(N, 16) + occlusion(beta) - occlusion(inscribed)
    wide = occluders_from([from_arrays(*disk([0, h, 0], 1.2 * h * math.tan(a)))])
    F, _, _ = baked_F(mesh_of(floor()), floor_points(), 256, wide, spread_angle=spread, weighting=weighting)
    assert np.all(F == 0.0)
    F, sums, _ = baked_F(mesh_of(floor()), floor_points(), 1024, spread_angle=spread, weighting=weighting)
    assert np.all(F == 1.0)
    B = sums.direction / np.linalg.norm(sums.direction, axis=1, keepdims=True)
    assert np.all(B[:, 1] > math.cos(4 / math.sqrt(1024)))  # 4 sigma of the mean direction's tilt


def test_spread_with_the_ground_halves_a_wall():
    """A wall's cone about its horizontal normal loses its lower half to the ground, by symmetry."""
    v, f, _ = quad([0, 1.0, -1], [0, 1, 0], [0, 0, 2])  # x = 0, facing +x
    wall = from_arrays(v, f)
    assert np.allclose(wall.face_normals(), [1, 0, 0])
    pts = np.column_stack([np.zeros(16), np.linspace(1.3, 1.7, 16), np.linspace(-0.5, 0.5, 16)])
    F, _, _ = baked_F(wall, pts, N, occluders_from(ground=0.0), spread_angle=90.0)
    assert abs(F.mean() - 0.5) <= mc_tolerance(N, 16)


# --- culling --------------------------------------------------------------------------------------


def stack_of_triangles(heights, size: float = 0.01, dx: float = 0.0):
    """Small horizontal triangles over the origin at the given heights (each one's distance to a
    unit floor square below it is its height, when |dx| < 0.5)."""
    v = np.concatenate([[[dx, y, 0], [dx + size, y, 0], [dx, y, size]] for y in heights])
    return from_arrays(v, np.arange(len(v)).reshape(-1, 3))


def test_culling_counts_exactly_what_max_distance_rules_out():
    """Triangles at heights 0.1 ... 5.0 over a floor square, D = 2.05: the 30 above D are culled
    (a flat floor's origins lie within 2 lifts of it), and the bake is the same ray for ray as
    with every triangle in the BVH."""
    base = mesh_of(floor(0.5))
    heights = 0.1 * np.arange(1, 51)
    occ = occluders_from([stack_of_triangles(heights), stack_of_triangles([2.0, 2.1], dx=0.5 + 1.0)])
    D = 2.05
    lift = OFFSET_REL * base.radius
    sets = occluding_sets(base, occ, D, lift)
    # the second stack is 1.0 to the side: distances sqrt(1 + 2.0^2) and sqrt(1 + 2.1^2) > D
    assert sets[0].culled == 30 + 2 and len(sets[0].occluder_faces) == 20
    texels = texels_for_points(base, floor_points(16, 0.3))
    settings = BakeSettings(samples=256, max_distance=D)
    culled, stats = trace(base, texels, settings, occluders=occ)
    assert stats.scene["occluder_triangles"] == 52 and stats.scene["occluder_triangles_culled"] == 32
    everything = OcclusionScene(base, [(base.vertices, base.faces), (occ.vertices, occ.faces)])
    full, _ = trace(base, texels, settings, scene=everything)
    assert np.array_equal(culled.clear, full.clear) and np.array_equal(culled.direction, full.direction)


def test_nothing_is_culled_without_a_max_distance():
    base = mesh_of(floor(0.5))
    occ = occluders_from([stack_of_triangles([100.0, 1000.0])])
    assert occluding_sets(base, occ, math.inf, 0.0)[0].culled == 0


def test_culling_reaches_as_far_as_the_smooth_surface_lift():
    """Rays of a coarse curved face start on the smooth surface of its vertex normals, off the
    flat triangle: the reach grows by that lift, so a triangle just beyond D from the facet but
    within D of where rays start is kept."""
    from aobake.occlusion.occluders import origin_lift_bound

    v = np.array([[-1.0, 0, -1], [1, 0, -1], [0, 0, 1]])
    n = np.array([[-0.3, 1, 0], [0.3, 1, 0], [0, 1, 0.3]])
    mesh = Mesh(v, np.array([[0, 2, 1]]), n / np.linalg.norm(n, axis=1, keepdims=True), None)
    bound = origin_lift_bound(mesh, np.array([0]), 0.0)[0]
    assert bound > 0.1
    occ = occluders_from([stack_of_triangles([1.0 + 0.5 * bound])])
    assert occluding_sets(mesh, occ, 1.0, 0.0)[0].culled == 0
    occ = occluders_from([stack_of_triangles([1.0 + 1.5 * bound])])
    assert occluding_sets(mesh, occ, 1.0, 0.0)[0].culled == 1


def test_triangle_distance_against_dense_sampling():
    """Exact distances are at most the closest of densely sampled point pairs and at least that
    less the sampling's spacing; crossing triangles are at 0."""
    rng = np.random.default_rng(7)
    a = rng.normal(size=(24, 3, 3))
    b = rng.normal(size=(24, 3, 3)) + rng.normal(size=(24, 1, 3)) * 1.5
    exact = triangle_distance(a, b)
    k = 40
    i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1))
    keep = (i + j) <= k
    bary = np.column_stack([i[keep], j[keep], k - i[keep] - j[keep]]) / k
    for t in range(len(a)):
        pa, pb = bary @ a[t], bary @ b[t]
        sampled = np.sqrt(((pa[:, None, :] - pb[None, :, :]) ** 2).sum(-1)).min()
        spacing = max(np.linalg.norm(a[t] - np.roll(a[t], 1, 0), axis=1).max(),
                      np.linalg.norm(b[t] - np.roll(b[t], 1, 0), axis=1).max()) / k
        assert exact[t] <= sampled + 1e-12 and exact[t] >= sampled - 2 * spacing
    crossing_a = np.array([[[-1.0, 0, -1], [1, 0, -1], [0, 0, 1]]])
    crossing_b = np.array([[[0.0, -1, 0], [0, 1, 0], [0.2, 1, 0.1]]])
    assert triangle_distance(crossing_a, crossing_b)[0] == 0.0
    assert point_triangle_distance(np.array([[0.0, 2.0, 0.0]]), crossing_a)[0] == 2.0


def test_far_triangles_uses_exact_distance_not_bounding_spheres():
    """A long thin triangle whose bounding sphere reaches the floor but whose body stays 1.5 above
    it is culled at D = 1; one that dips to 0.9 is kept."""
    base = mesh_of(floor(0.5))
    sliver = np.array([[[-20.0, 1.5, 0.0], [20.0, 1.5, 0.0], [0.0, 1.5, 0.01]]])
    dipping = np.array([[[-20.0, 1.5, 0.0], [20.0, 1.5, 0.0], [0.0, 0.9, 0.01]]])
    baked = base.vertices[base.faces]
    assert far_triangles(sliver, baked, 1.0).tolist() == [True]
    assert far_triangles(dipping, baked, 1.0).tolist() == [False]
