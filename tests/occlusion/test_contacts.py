"""Objects resting on, or sunk into, a floor: ray origins never end up on the floor's far side.

The bound every test here uses, from the geometry alone: a point above an infinite plane sends
every ray that points below the horizon into the plane, so its F is at most the cosine-weighted
share of its hemisphere above the horizon, (1 + n_z) / 2 for a shading normal n (the sky view
factor of a tilted surface). A floor of half-width W lets rays escape under its rim only within
an elevation of z / (W - rho) of the horizon, a band of solid angle at most 2 pi that elevation
where the cosine pdf is at most 1 / pi: at most 2 z / (W - rho) more. Objects occlude more, never
less, so the bound holds for every texel of the object. The estimate is k of N binary rays: a
texel fails when k exceeds the binomial quantile of its bound at 1e-9 (1e-4 over 1e5 texels).
"""

import numpy as np
from scipy.stats import binom

from aobake.config import BakeSettings
from aobake.mesh import from_arrays
from aobake.pipeline import bake
from aobake.scenes import box, combine, demo_scene, icosphere, quad

SAMPLES = 64
ALPHA = 1e-9
FLOOR_FACES = 8  # floor(): a 2 x 2 grid of quads
HALF = 5.0  # floor half-width (one atlas, one texel density: a larger floor starves the objects)


def floor(half=HALF, z=0.0):
    return quad([-half, -half, z], [2 * half, 0, 0], [0, 2 * half, 0], n=2)[:2]  # faces +z


def f_limit(bound: np.ndarray, samples: int = SAMPLES) -> np.ndarray:
    """Largest F = k / N that a true F <= bound still gives with probability 1 - ALPHA."""
    return binom.isf(ALPHA, samples, np.clip(bound, 0.0, 1.0)) / samples


def bake_scene(tmp_path, mesh, resolution=128, samples=SAMPLES):
    return bake([], BakeSettings(resolution=resolution, samples=samples, quiet=True, padding=2, use_cache=False),
                mesh=mesh)


def point_F(res):
    """(n,) F of each texel point (its texel's value), with the texels."""
    return res.maps.F.ravel()[res.texels.texel], res.texels


def above_plane_bound(position, normal, up=2, half=HALF, center=(0.0, 0.0)):
    """(1 + n_up) / 2 plus the rim escape 2 h / (W - rho), per point above the plane."""
    h = position[:, up]
    lateral = [d for d in range(3) if d != up]
    rho = np.abs(position[:, lateral] - np.asarray(center)).max(axis=1)
    return (1 + normal[:, up]) / 2 + 2 * np.maximum(h, 0) / np.maximum(half - rho, 1e-9)


def test_icosphere_resting_on_a_vertex_stays_dark(tmp_path):
    """Story: an icosphere (2 subdivisions) standing with its lowest vertex on a floor baked F = 1
    on all six faces round that vertex: they look at the floor from a few thousandths away, but
    the smooth-surface (shadow-terminator) offset pushed their ray origins through it, and the
    downward rays saw the open space under the floor. Every texel of the sphere must now obey
    the floor's bound, the six faces included."""
    v, f = icosphere([0, 0, 0], 1.0, 2)
    v = v - [0, 0, v[:, 2].min()]
    res = bake_scene(tmp_path, from_arrays(*combine(floor(), (v, f))))
    F, t = point_F(res)
    sphere = t.face >= FLOOR_FACES
    bound = above_plane_bound(t.position[sphere], t.normal[sphere])
    over = F[sphere] > f_limit(bound)
    assert not over.any(), f"{int(over.sum())} sphere texels brighter than the floor allows"
    low = sphere & (t.position[:, 2] < 0.05)  # the six faces round the contact vertex
    assert low.sum() > 20 and F[low].max() <= f_limit(np.array([0.05]))[0]


def test_box_resting_on_a_plane(tmp_path):
    """A box on the floor: its bottom is coplanar with the floor and faces it, so no lift of its
    points clears the floor: they are in contact, F = 0 exactly (they were lifted through the
    floor and saw its underside: F = 1). The floor under the box looks into the box (F = 0), the
    sides obey the floor's bound (1/2 at their foot)."""
    mesh = from_arrays(*combine(floor(), box([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0])))
    res = bake_scene(tmp_path, mesh)
    F, t = point_F(res)
    on_box = t.face >= FLOOR_FACES
    bottom = on_box & (t.geo_normal[:, 2] < -0.9)
    under = ~on_box & (np.abs(t.position[:, :2]).max(axis=1) < 0.4)
    assert bottom.sum() > 100 and np.all(F[bottom] == 0.0)
    assert res.info["points_in_contact"] >= bottom.sum()
    assert np.all(F[under] == 0.0)
    bound = above_plane_bound(t.position[on_box], t.normal[on_box])
    assert np.all(F[on_box] <= f_limit(bound))


def test_sphere_sunk_into_a_plane(tmp_path):
    """A sphere sunk 5 % of its radius into a floor: above the floor its texels obey the floor's
    bound (at the waterline the normal is 18 degrees from straight down: F <= 0.025); floor texels
    inside the waterline look into the sphere's inside (F = 0)."""
    sunk = 0.05
    v, f = icosphere([0, 0, 1.0 - sunk], 1.0, 3)
    res = bake_scene(tmp_path, from_arrays(*combine(floor(), (v, f))))
    F, t = point_F(res)
    sphere = t.face >= FLOOR_FACES
    above = sphere & (t.position[:, 2] > 0)
    bound = above_plane_bound(t.position[above], t.normal[above])
    over = F[above] > f_limit(bound)
    assert above.sum() > 1000 and not over.any(), f"{int(over.sum())} texels above the floor too bright"
    waterline = np.sqrt(1 - (1 - sunk) ** 2)
    inside = ~sphere & (np.linalg.norm(t.position[:, :2], axis=1) < 0.8 * waterline)
    assert inside.sum() > 0 and np.all(F[inside] == 0.0)


def test_demo_sphere_has_no_bright_spot_at_its_foot(tmp_path):
    """Story: demo_F.png showed a 5-texel '+' of F = 1 at the bottom of the demo sphere, which
    rests on the ground. Every object texel above the ground obeys the ground's bound (y is up,
    the ground is 6 x 6 about the origin)."""
    res = bake_scene(tmp_path, demo_scene(), resolution=256)
    F, t = point_F(res)
    y = t.position[:, 1]
    on_ground = np.abs(t.geo_normal[:, 1] - 1) < 1e-9
    on_ground &= np.abs(y) < 1e-9
    objects = ~on_ground & (y > 0)
    bound = above_plane_bound(t.position[objects], t.normal[objects], up=1, half=3.0)
    over = F[objects] > f_limit(bound)
    assert not over.any(), f"{int(over.sum())} object texels brighter than the ground allows"
    foot = objects & (np.linalg.norm(t.position - [-1.2, 0.8, 0.6], axis=1) < 0.801) & (y < 0.02)
    assert foot.sum() >= 5 and F[foot].max() <= f_limit(np.array([0.02]))[0]


def test_plates_a_hair_apart_are_in_contact_a_double_sided_sheet_is_open():
    """Two unit plates facing each other 1e-7 apart (below every lift): no lift clears the other
    plate, so both are in contact, F = 0 (their origins used to land beyond the other plate: F = 1).
    At no gap the same two plates are the same triangles in both windings: a double-sided sheet,
    one sheet seen from two sides, open on both."""
    from aobake.surface import texels_for_points
    from aobake.trace import trace

    pts = np.column_stack([np.linspace(0.2, 0.8, 6), np.full(6, 0.4), np.zeros(6)])
    for gap, open_ in ((1e-7, False), (0.0, True)):
        lower = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)[:2]  # faces +z
        upper = quad([0, 0, gap], [0, 1, 0], [1, 0, 0], 2)[:2]  # faces -z, towards the lower one
        mesh = from_arrays(*combine(lower, upper))
        for p in (pts, pts + [0, 0, gap]):
            sums, stats = trace(mesh, texels_for_points(mesh, p), BakeSettings(samples=64))
            if open_:
                assert stats.contact_points == 0 and np.all(sums.clear == sums.total)
            else:
                assert stats.contact_points == len(p) and np.all(sums.clear == 0) and stats.rays == 0


def test_the_coplanar_stage_sees_faces_turned_round_in_one_plane_only():
    """aobake.clearance's second stage holds the faces whose plane is another face's turned round
    (within 2e-6 radius): a box's bottom and the floor under it, not the box's sides or top; a
    bottom 1e-6 radius above the floor still, 1e-4 above no longer; a double-sided sheet's two
    faces are one sheet (reversed duplicates), not a contact."""
    from aobake.occlusion.clearance import ClearanceScene, opposite_coplanar_faces

    def faces_in_pairs(lift):
        mesh = from_arrays(*combine(floor(), box([-1, -1, lift], [1, 1, 1.5])))
        tol = 2e-6 * mesh.radius
        return mesh, opposite_coplanar_faces(mesh, tol), tol

    mesh, pairs, tol = faces_in_pairs(0.0)
    bottom = np.isclose(mesh.face_normals()[:, 2], -1.0)
    is_floor = np.arange(len(mesh.faces)) < FLOOR_FACES
    assert bottom.sum() == 2 and pairs[bottom].all() and pairs[is_floor].all()
    assert not pairs[~bottom & ~is_floor].any()
    assert opposite_coplanar_faces(faces_in_pairs(0.5 * tol)[0], tol)[bottom].all()
    assert not opposite_coplanar_faces(faces_in_pairs(50 * tol)[0], tol).any()
    sheet = from_arrays(*combine(quad([-1, -1, 0], [2, 0, 0], [0, 2, 0]), quad([-1, -1, 0], [0, 2, 0], [2, 0, 0])))
    assert opposite_coplanar_faces(sheet, 2e-6 * sheet.radius).all()
    assert not ClearanceScene(sheet, sheet.center, sheet.radius).pair_faces.any()
