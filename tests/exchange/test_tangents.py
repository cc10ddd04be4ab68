"""MikkTSpace tangents and tangent frames: analytic cases, invariances, and Blender's output.

The Blender reference (tests/data/mikktspace_blender.npz) was written by
scripts/dev/check_mikktspace_blender.py --fixture with bpy 5.0.1 (Mesh.calc_tangents), see there.
"""

from __future__ import annotations

import numpy as np
import pytest

from aobake.tangent.bent import mean_frames, object_to_tangent, tangent_to_object, texel_frames
from aobake.tangent.mikktspace import mikktspace, tangent_space, vertex_tangents
from tests.helpers.scenes import DATA

FLOAT32_TOL = 1e-6  # a few float32 ulps of a unit vector


def grid(nx=4, ny=3, size=(2.0, 1.0)):
    """A plane z = 0 over [0, sx] x [0, sy], counter-clockwise seen from +z; positions, faces."""
    xs, ys = np.linspace(0, size[0], nx + 1), np.linspace(0, size[1], ny + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pos = np.stack([gx, gy, np.zeros_like(gx)], -1).reshape(-1, 3)
    idx = np.arange(len(pos)).reshape(nx + 1, ny + 1)
    faces = []
    for i in range(nx):
        for j in range(ny):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            faces += [[a, b, c], [a, c, d]]
    return pos, np.array(faces)


def up(n):
    return np.tile([0.0, 0.0, 1.0], (n, 1))


def assert_all_close(actual, expected, tol=FLOAT32_TOL):
    np.testing.assert_allclose(np.asarray(actual, np.float64), np.broadcast_to(expected, np.shape(actual)),
                               atol=tol, rtol=0)


# ------------------------------------------------------------------ analytic tangents

def test_uv_aligned_plane_tangent_is_x_and_right_handed():
    pos, faces = grid()
    uv = pos[:, :2] / 2.0  # 2 object units per UV unit along x and y
    ts = tangent_space(pos, up(len(pos)), uv, faces)
    assert_all_close(ts.tangent, [1, 0, 0])
    assert (ts.sign == 1).all()
    assert_all_close(ts.bitangent, [0, 1, 0])  # sign * cross(N, T) = +Y: glTF's bitangent
    assert_all_close(ts.mag_s, 2.0, 1e-5)  # |dP/ds|
    assert_all_close(ts.mag_t, 2.0, 1e-5)
    assert mikktspace(pos, up(len(pos)), uv, faces).shape == (len(faces), 3, 4)


@pytest.mark.parametrize("flip, tangent", [("u", [-1, 0, 0]), ("v", [1, 0, 0])])
def test_mirrored_chart_has_negative_handedness(flip, tangent):
    pos, faces = grid()
    uv = pos[:, :2].copy()
    uv[:, 0 if flip == "u" else 1] *= -1
    t = mikktspace(pos, up(len(pos)), uv, faces)
    assert_all_close(t[..., :3], tangent)  # T follows +s wherever s grows
    assert (t[..., 3] == -1).all()
    # the renderer's bitangent w * cross(N, T) points along +t: -Y when v is flipped, +Y when u is
    expected_b = [0, -1, 0] if flip == "v" else [0, 1, 0]
    assert_all_close(t[..., 3:] * np.cross([0, 0, 1], t[..., :3]), expected_b)


@pytest.mark.parametrize("theta", [0.3, 1.2, 2.5, -0.7])
def test_rotating_uvs_rotates_the_tangent_the_other_way(theta):
    """uv = R(θ) xy  ⇒  xy = R(-θ) uv  ⇒  T = ∂P/∂s = R(-θ) x̂ = (cos θ, -sin θ, 0)."""
    pos, faces = grid()
    c, s = np.cos(theta), np.sin(theta)
    uv = pos[:, :2] @ np.array([[c, -s], [s, c]]).T
    t = mikktspace(pos, up(len(pos)), uv, faces)
    assert_all_close(t[..., :3], [c, -s, 0])
    assert (t[..., 3] == 1).all()


def test_shear_gives_the_real_bitangent_and_magnitudes():
    """uv = (x + y/2, y): ∂P/∂s = (1, 0, 0), ∂P/∂t = (-1/2, 1, 0) (mikktspace.c's fvBiTangent)."""
    pos, faces = grid()
    uv = np.stack([pos[:, 0] + 0.5 * pos[:, 1], pos[:, 1]], 1)
    ts = tangent_space(pos, up(len(pos)), uv, faces)
    assert_all_close(ts.tangent, [1, 0, 0])
    assert_all_close(ts.bitangent, np.array([-0.5, 1, 0]) / np.sqrt(1.25))
    assert_all_close(ts.mag_s, 1.0, 1e-5)
    assert_all_close(ts.mag_t, np.sqrt(1.25), 1e-5)


def cylinder(n_around=12, n_up=3, radius=0.7, height=2.0):
    """Open cylinder about z, u = φ / 2π, v = z / h, seam at φ = 0 (a column at u = 0 and u = 1)."""
    phi = np.linspace(0, 2 * np.pi, n_around + 1)
    z = np.linspace(0, height, n_up + 1)
    gp, gz = np.meshgrid(phi, z, indexing="ij")
    pos = np.stack([radius * np.cos(gp), radius * np.sin(gp), gz], -1).reshape(-1, 3)
    pos[-(n_up + 1):] = pos[:n_up + 1]  # the seam column: the same points as φ = 0, exactly
    normals = np.stack([np.cos(gp), np.sin(gp), np.zeros_like(gp)], -1).reshape(-1, 3)
    normals[-(n_up + 1):] = normals[:n_up + 1]
    uv = np.stack([gp / (2 * np.pi), gz / height], -1).reshape(-1, 2)
    idx = np.arange(len(pos)).reshape(n_around + 1, n_up + 1)
    faces = []
    for i in range(n_around):
        for j in range(n_up):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            faces += [[a, b, c], [a, c, d]]  # outward: (dP/dφ x dP/dz) is radial
    return pos, normals, uv, np.array(faces), gp.reshape(-1)


def test_cylinder_tangents_follow_phi_on_both_sides_of_the_seam():
    """Each face's ∂P/∂s is a horizontal chord; projected into a vertex's tangent plane and
    normalised, both neighbouring chords give exactly φ̂ = (-sin φ, cos φ, 0) of that vertex."""
    pos, normals, uv, faces, phi = cylinder()
    t = mikktspace(pos, normals, uv, faces)
    expected = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], -1)[faces]
    assert_all_close(t[..., :3], expected, 1e-5)
    assert (t[..., 3] == 1).all()
    seam0 = faces == 0  # vertex 0 (u = 0) and its twin at u = 1 share position and normal
    twin = faces == 12 * 4  # first vertex of the seam column (φ = 2π, n_around = 12, n_up = 3)
    assert np.array_equal(pos[0], pos[12 * 4]) and uv[12 * 4, 0] == 1
    assert seam0.any() and twin.any()
    assert_all_close(t[seam0][:, :3], [0, 1, 0], 1e-5)
    assert_all_close(t[twin][:, :3], [0, 1, 0], 1e-5)


def test_invariant_to_corner_rotation_face_order_and_vertex_numbering():
    pos, normals, uv, faces, _ = cylinder(9, 4)
    rng = np.random.default_rng(3)
    uv = uv + 0.02 * rng.normal(size=uv.shape)  # break the symmetry so that errors show
    ref = mikktspace(pos, normals, uv, faces)
    shift = rng.integers(0, 3, len(faces))
    rolled = np.stack([np.roll(f, -k) for f, k in zip(faces, shift)])
    got = mikktspace(pos, normals, uv, rolled)
    back = np.stack([np.roll(g, k, axis=0) for g, k in zip(got, shift)])
    assert_all_close(back, ref)
    order = rng.permutation(len(faces))
    assert_all_close(mikktspace(pos, normals, uv, faces[order]), ref[order])
    perm = rng.permutation(len(pos))
    inverse = np.argsort(perm)
    assert_all_close(mikktspace(pos[perm], normals[perm], uv[perm], inverse[faces]), ref)


def test_welded_by_value_not_by_index():
    """An unindexed copy (every corner its own vertex) gives the same tangents, bit for bit."""
    pos, normals, uv, faces, _ = cylinder(7, 2)
    ref = mikktspace(pos, normals, uv, faces)
    corners = np.arange(faces.size).reshape(-1, 3)
    got = mikktspace(pos[faces].reshape(-1, 3), normals[faces].reshape(-1, 3), uv[faces].reshape(-1, 2), corners)
    assert np.array_equal(got, ref)


def test_mirrored_half_meets_unmirrored_half_at_shared_vertices():
    """u = |x|: corners on x = 0 belong to two groups (one per orientation), w differs."""
    pos, faces = grid(4, 2, (2.0, 1.0))
    pos = pos - [1.0, 0, 0]
    uv = np.stack([np.abs(pos[:, 0]), pos[:, 1]], 1)
    t = mikktspace(pos, up(len(pos)), uv, faces)
    left = pos[faces].mean(1)[:, 0] < 0
    assert (t[left, :, 3] == -1).all() and (t[~left, :, 3] == 1).all()
    assert_all_close(t[left, :, :3], [-1, 0, 0])
    assert_all_close(t[~left, :, :3], [1, 0, 0])


def test_degenerate_triangle_copies_its_welded_neighbours():
    pos, faces = grid(2, 1)
    uv = pos[:, :2].copy()
    pos = np.vstack([pos, pos[1]])  # a vertex at the position of vertex 1
    uv = np.vstack([uv, uv[1]])
    bad = [[1, len(pos) - 1, 4]]  # vertex 1 and its copy: two corners at one position
    t = mikktspace(pos, up(len(pos)), uv, np.vstack([faces, bad]))
    assert_all_close(t[-1, :, :3], [1, 0, 0])
    assert (t[-1, :, 3] == 1).all()


def test_zero_uv_area_triangle_alone_gets_mikktspace_default():
    """A triangle with no UV area and no neighbours joins no group: (1, 0, 0), w = -1."""
    pos = np.array([[0, 0, 0], [0, 1, 0], [1, 1, 0.0]])
    uv = np.array([[0.2, 0.2], [0.2, 0.2], [0.5, 0.7]])
    t = mikktspace(pos, up(3), uv, [[0, 1, 2]])
    assert np.array_equal(t[0], np.tile([1, 0, 0, -1], (3, 1)).astype(np.float32))


def test_tangent_is_orthogonal_to_the_given_normal():
    pos, normals, uv, faces, _ = cylinder(10, 3)
    rng = np.random.default_rng(5)
    normals = normals + 0.2 * rng.normal(size=normals.shape)  # normals that are not the surface's
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    t = mikktspace(pos, normals, uv, faces)
    assert_all_close(np.einsum("fkd,fkd->fk", t[..., :3], normals[faces]), 0.0, 1e-6)
    assert_all_close(np.linalg.norm(t[..., :3], axis=-1), 1.0, 1e-6)


# ------------------------------------------------------------------ Blender's MikkTSpace

@pytest.mark.parametrize("case", ["spot_subset", "edge_cases"])
def test_matches_blender_calc_tangents(case):
    """Blender's per-loop tangents on its own corner data (unindexed: position, the corner
    normal Blender used, uv). spot_subset: 1400 faces of spot.obj with its file UVs (seams,
    mirrored faces); edge_cases: zero-UV-area strip between mirrored and unmirrored groups
    (the order-dependent rule), a degenerate triangle, a non-manifold fin, an isolated
    zero-area triangle. Identical to the bit when written; the tolerance allows a few ulps."""
    with np.load(DATA / "mikktspace_blender.npz") as d:
        pos, nrm, uv, blender = (d[f"{case}/{k}"] for k in ("positions", "normals", "uv", "blender_tangent"))
    corners = np.arange(len(pos)).reshape(-1, 3)
    ours = mikktspace(pos, nrm, uv, corners).reshape(-1, 4)
    assert np.array_equal(ours[:, 3], blender[:, 3])
    assert np.abs(ours[:, :3] - blender[:, :3]).max() <= FLOAT32_TOL


def pixel_centres_in_triangles(loop_uv, pixel, size):
    """(face, barycentrics) of the centres of pixels (flat index, row 0 at v = 0) in UV triangles."""
    tri = loop_uv.reshape(-1, 3, 2).astype(np.float64)
    centre = np.stack([(pixel % size + 0.5) / size, (pixel // size + 0.5) / size], 1)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    d = centre[:, None, :] - a[None]
    l1 = (d[..., 0] * e2[:, 1] - d[..., 1] * e2[:, 0]) / det
    l2 = (e1[:, 0] * d[..., 1] - e1[:, 1] * d[..., 0]) / det
    bary = np.stack([1 - l1 - l2, l1, l2], -1)  # (pixels, faces, 3)
    face = np.argmax(bary.min(-1), axis=1)
    return face, bary[np.arange(len(pixel)), face]


def test_texel_frames_invert_blenders_tangent_space_normal_bake():
    """Cycles baked (NORMAL, tangent space) a coarse smooth torus whose material normal is
    normalize(N + offset); at those pixels object_to_tangent of the same normal in our default
    frames is Blender's pixel (to float32: measured 0.004°), while a Gram–Schmidt frame is off by
    about a degree on this mesh: Blender's baker keeps the interpolated frame's skew."""
    with np.load(DATA / "mikktspace_blender.npz") as d:
        pos, nrm, uv, pixel, baked, size, offset = (d[f"torus_bake/{k}"] for k in (
            "positions", "normals", "uv", "pixel", "baked", "bake_size", "bake_offset"))
    tangents = mikktspace(pos, nrm, uv, np.arange(len(pos)).reshape(-1, 3))
    face, bary = pixel_centres_in_triangles(uv, pixel, int(size))
    assert bary.min() > 0
    frames = texel_frames(tangents, nrm.reshape(-1, 3, 3), face, bary)
    shading = unit(unit(frames.normal) + offset)  # Cycles' Geometry Normal is unit
    blender = unit(2 * baked.astype(np.float64) - 1)

    def angles(x):
        return np.degrees(np.arccos(np.clip(np.einsum("nd,nd->n", x, blender), -1, 1)))

    assert angles(object_to_tangent(shading, frames)).max() < 0.01
    ortho = texel_frames(tangents, nrm.reshape(-1, 3, 3), face, bary, orthonormalize=True)
    assert np.median(angles(object_to_tangent(shading, ortho))) > 0.3


# ------------------------------------------------------------------ per-vertex TANGENT

def test_vertex_tangents_keep_an_unsplit_mesh():
    pos, faces = grid()
    t = mikktspace(pos, up(len(pos)), pos[:, :2], faces)
    vmap, new_faces, tangents = vertex_tangents(t, faces)
    assert np.array_equal(vmap, np.arange(len(pos)))
    assert np.array_equal(new_faces, faces)
    assert tangents.dtype == np.float32 and tangents.shape == (len(pos), 4)
    assert np.array_equal(tangents[new_faces], t)


def test_vertex_tangents_split_where_corners_disagree():
    pos, faces = grid(4, 2, (2.0, 1.0))
    pos = pos - [1.0, 0, 0]
    uv = np.stack([np.abs(pos[:, 0]), pos[:, 1]], 1)
    t = mikktspace(pos, up(len(pos)), uv, faces)
    vmap, new_faces, tangents = vertex_tangents(t, faces)
    on_seam = np.flatnonzero(np.abs(pos[:, 0]) < 1e-12)  # 3 vertices on x = 0
    copies = np.bincount(vmap, minlength=len(pos))
    assert (copies[on_seam] == 2).all() and copies.sum() == len(pos) + len(on_seam)
    assert np.array_equal(tangents[new_faces], t)  # each corner gets its own tangent
    assert np.array_equal(vmap[new_faces], faces)  # and the vertex it came from


# ------------------------------------------------------------------ texel frames

def random_frames(n, rng, skew=0.3):
    """Corner tangents/normals of n random faces, frames at random barycentrics."""
    normals = rng.normal(size=(n, 3, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    t = rng.normal(size=(n, 3, 3))
    t -= (1 - skew) * np.einsum("nkd,nkd->nk", t, normals)[..., None] * normals  # not quite ⊥ N
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    w = np.repeat(rng.choice([-1.0, 1.0], size=(n, 1)), 3, axis=1)
    bary = rng.dirichlet([1, 1, 1], size=n)
    return np.concatenate([t, w[..., None]], -1), normals, np.arange(n), bary


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("orthonormalize", [False, True])
@pytest.mark.parametrize("convention", ["opengl", "directx"])
def test_round_trip_object_tangent_object(orthonormalize, convention):
    rng = np.random.default_rng(11)
    ct, cn, face, bary = random_frames(2000, rng)
    frames = texel_frames(ct, cn, face, bary, orthonormalize=orthonormalize)
    b = unit(rng.normal(size=(2000, 3)))
    bt = object_to_tangent(b, frames, convention)
    assert_all_close(np.linalg.norm(bt, axis=1), 1.0, 1e-12)
    assert_all_close(tangent_to_object(bt, frames, convention), b, 1e-9)
    t = unit(rng.normal(size=(2000, 3)))
    assert_all_close(object_to_tangent(tangent_to_object(t, frames, convention), frames, convention), t, 1e-9)


def test_frames_are_the_mikktspace_exact_inverse_not_the_transpose():
    """Interpolated T is skewed against interpolated N: the default keeps the skew (like Blender's
    baker and Cycles' normal map node), orthonormalize=True removes it (Gram–Schmidt against N)."""
    rng = np.random.default_rng(2)
    ct, cn, face, bary = random_frames(500, rng, skew=0.5)
    frames = texel_frames(ct, cn, face, bary)
    t_interp = np.einsum("nk,nkd->nd", bary, ct[..., :3])
    n_interp = np.einsum("nk,nkd->nd", bary, cn)
    assert_all_close(frames.tangent, t_interp, 1e-12)  # not renormalised
    assert_all_close(frames.normal, n_interp, 1e-12)
    sign = np.sign(np.einsum("nk,nk->n", bary, ct[..., 3]))
    assert_all_close(frames.bitangent, sign[:, None] * np.cross(n_interp, t_interp), 1e-12)
    # object_to_tangent solves [T B N] x ∝ b, so mapping back with the same columns gives b
    b = unit(rng.normal(size=(500, 3)))
    x = object_to_tangent(b, frames)
    m = np.stack([frames.tangent, frames.bitangent, frames.normal], axis=2)
    assert_all_close(unit(np.einsum("nij,nj->ni", m, x)), b, 1e-9)
    # ... which the transpose would not (the skew is real)
    transposed = unit(np.einsum("nji,nj->ni", m, b))
    assert np.abs(transposed - x).max() > 1e-2
    ortho = texel_frames(ct, cn, face, bary, orthonormalize=True)
    mo = np.stack([ortho.tangent, ortho.bitangent, ortho.normal], axis=2)
    assert_all_close(np.einsum("nji,njk->nik", mo, mo), np.eye(3), 1e-12)
    assert_all_close(object_to_tangent(b, ortho), np.einsum("nji,nj->ni", mo, b), 1e-12)


def test_plane_frames_and_the_directx_green_flip():
    pos, faces = grid()
    t = mikktspace(pos, up(len(pos)), pos[:, :2], faces)
    cn = up(len(pos))[faces]
    rng = np.random.default_rng(4)
    face = rng.integers(0, len(faces), 50)
    frames = texel_frames(t, cn, face, rng.dirichlet([1, 1, 1], 50))
    b = unit(rng.normal(size=(50, 3)))
    assert_all_close(object_to_tangent(b, frames), b, 1e-6)  # T = X, B = Y, N = Z
    assert_all_close(object_to_tangent(b, frames, "directx"), b * [1, -1, 1], 1e-6)
    assert_all_close(object_to_tangent([[0, 0, 1.0]] * 50, frames), [0, 0, 1], 1e-6)
    with pytest.raises(ValueError, match="convention"):
        object_to_tangent(b, frames, "y-down")


def test_frame_at_a_corner_is_the_corner_frame():
    rng = np.random.default_rng(8)
    ct, cn, face, _ = random_frames(30, rng)
    for k in range(3):
        bary = np.zeros((30, 3))
        bary[:, k] = 1
        f = texel_frames(ct, cn, face, bary)
        assert_all_close(f.tangent, ct[:, k, :3], 1e-12)
        assert_all_close(f.normal, cn[:, k], 1e-12)


def test_mean_frames_over_points_of_one_face_is_the_frame_at_their_mean():
    """T and N are linear in barycentrics: the mean frame of a texel's points is the frame at
    their mean barycentric; groups mix faces too, and an empty group gets some frame."""
    rng = np.random.default_rng(9)
    ct, cn, _, _ = random_frames(5, rng)
    face = np.repeat(np.arange(5), 4)
    bary = rng.dirichlet([1, 1, 1], size=20)
    points = texel_frames(ct, cn, face, bary)
    group = np.repeat(np.arange(5), 4)
    mean = mean_frames(points, group, 6)
    at_mean = texel_frames(ct, cn, np.arange(5), bary.reshape(5, 4, 3).mean(1))
    for got, want in ((mean.tangent, at_mean.tangent), (mean.bitangent, at_mean.bitangent),
                      (mean.normal, at_mean.normal), (mean.sign, at_mean.sign)):
        assert_all_close(got[:5], want, 1e-12)
    assert np.isfinite(mean.tangent[5]).all() and np.linalg.norm(mean.normal[5]) == 1.0
    b = unit(rng.normal(size=(5, 3)))
    first = mean.take(np.arange(5))
    assert_all_close(tangent_to_object(object_to_tangent(b, first), first), b, 1e-9)


def test_singular_frame_falls_back_to_an_orthonormal_frame_about_n():
    ct = np.zeros((2, 3, 4))
    ct[..., 3] = 1
    ct[1, :, :3] = [0, 0, 1]  # tangent along the normal
    cn = np.tile([0, 0, 1.0], (2, 3, 1))
    frames = texel_frames(ct, cn, [0, 1], np.full((2, 3), 1 / 3))
    m = np.stack([frames.tangent, frames.bitangent, frames.normal], axis=2)
    assert_all_close(np.einsum("nji,njk->nik", m, m), np.eye(3), 1e-12)
    assert_all_close(frames.normal, [0, 0, 1], 1e-12)
    b = unit(np.array([[0.3, -0.2, 0.9], [0.1, 0.5, 0.5]]))
    assert_all_close(tangent_to_object(object_to_tangent(b, frames), frames), b, 1e-12)


@pytest.mark.parametrize("scale", [2.0**70, 2.0**-100, 1e20, 1e-30])
def test_tangents_do_not_depend_on_the_size_of_the_mesh(scale):
    """At x1e20 mikktspace printed numpy RuntimeWarnings under -q (float32 products of positions
    overflow past 1.8e19). Tangent frames are directions: a scaled cylinder gets the unit
    cylinder's, with no warning; by a power of two, bit for bit (and magnitudes scale along)."""
    pos, normals, uv, faces, _ = cylinder()
    ref = tangent_space(pos, normals, uv, faces)
    with np.errstate(over="raise", divide="raise", invalid="raise"):  # what numpy prints by default
        got = tangent_space(pos.astype(np.float32).astype(np.float64) * scale, normals, uv, faces)
    if np.log2(scale).is_integer():
        np.testing.assert_array_equal(got.tangent, ref.tangent)
        np.testing.assert_array_equal(got.sign, ref.sign)
        np.testing.assert_array_equal(got.mag_s, (ref.mag_s.astype(np.float64) * scale).astype(np.float32))
    else:
        assert_all_close(got.tangent, ref.tangent, 1e-5)
        assert np.array_equal(got.sign, ref.sign)
