"""Conservative UV rasterization: coverage, surface points, attribute interpolation."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from aobake.atlas import Atlas
from aobake.mesh import from_arrays
from aobake.raster import center_coverage_count, rasterize


def one_triangle_atlas(uv):
    """A triangle in 3-D whose positions equal (u, v, 0): position = uv, easy to check."""
    uv = np.asarray(uv, dtype=np.float64)
    vertices = np.column_stack([uv, np.zeros(3)])
    mesh = from_arrays(vertices, [[0, 1, 2]] if _ccw(uv) else [[0, 2, 1]], uv=uv)
    return mesh, Atlas(np.arange(3), mesh.faces, mesh.uv, "mesh")


def _ccw(uv):
    return (uv[1, 0] - uv[0, 0]) * (uv[2, 1] - uv[0, 1]) - (uv[1, 1] - uv[0, 1]) * (uv[2, 0] - uv[0, 0]) > 0


coord = st.floats(0.02, 0.98)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coord, coord), min_size=3, max_size=3), st.sampled_from([8, 16, 33]),
       st.sampled_from([1, 2]))
def test_every_texel_a_triangle_touches_is_covered(corners, res, k):
    uv = np.array(corners)
    d1, d2 = uv[1] - uv[0], uv[2] - uv[0]
    area = abs(d1[0] * d2[1] - d1[1] * d2[0]) / 2
    if area < 1e-6:
        return
    mesh, atlas = one_triangle_atlas(uv)
    texels = rasterize(mesh, atlas, res, k)
    fine = res * k
    covered = np.zeros(fine * fine, bool)
    covered[texels.pixel] = True
    # dense points inside the triangle (and on its edges): each one's texel must be covered
    rng = np.random.default_rng(0)
    w = rng.dirichlet([1, 1, 1], size=4000)
    w = np.concatenate([w, np.eye(3), [[0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5]]])
    # nudged a hair inwards: a square that meets the triangle in one boundary point has no overlap
    p = (w @ uv) * (1 - 1e-9) + uv.mean(0) * 1e-9
    col = np.clip(np.floor(p[:, 0] * fine).astype(int), 0, fine - 1)
    row = np.clip(np.floor((1 - p[:, 1]) * fine).astype(int), 0, fine - 1)
    assert covered[row * fine + col].all()
    # and nothing far away is covered: a covered texel's centre is within half a diagonal
    r, c = np.divmod(texels.pixel, fine)
    centre = np.column_stack([(c + 0.5) / fine, 1 - (r + 0.5) / fine])
    surface_uv = texels.position[:, :2]  # position = (u, v, 0) by construction
    assert np.all(np.linalg.norm(centre - surface_uv, axis=1) <= np.sqrt(0.5) / fine + 1e-12)
    # surface points are on the triangle
    assert np.all(texels.bary >= -1e-12) and np.allclose(texels.bary.sum(1), 1)


def test_interior_points_sit_at_texel_centres():
    uv = np.array([[0.1, 0.1], [0.9, 0.2], [0.3, 0.9]])
    mesh, atlas = one_triangle_atlas(uv)
    texels = rasterize(mesh, atlas, 32)
    r, c = np.divmod(texels.pixel, 32)
    centre = np.column_stack([(c + 0.5) / 32, 1 - (r + 0.5) / 32])
    inside = np.all(texels.bary > 1e-9, axis=1)
    assert inside.sum() > 100
    np.testing.assert_allclose(texels.position[inside, :2], centre[inside], atol=1e-12)


def test_shared_edge_texels_are_covered_once():
    """Two triangles of a quad: texels along the diagonal belong to one face, no duplicates."""
    uv = np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]])
    mesh = from_arrays(np.column_stack([uv, np.zeros(4)]), [[0, 1, 2], [0, 2, 3]], uv=uv)
    atlas = Atlas(np.arange(4), mesh.faces, mesh.uv, "mesh")
    texels = rasterize(mesh, atlas, 64)
    assert len(np.unique(texels.pixel)) == len(texels.pixel)
    # quad covers [0.1, 0.9]^2: conservative coverage is the texels meeting it
    lo, hi = int(np.floor(0.1 * 64)), int(np.ceil(0.9 * 64)) - 1
    assert len(texels) == (hi - lo + 1) ** 2


def test_supersample_points_map_to_their_texel():
    uv = np.array([[0.1, 0.1], [0.9, 0.2], [0.3, 0.9]])
    mesh, atlas = one_triangle_atlas(uv)
    t1 = rasterize(mesh, atlas, 16, 1)
    t3 = rasterize(mesh, atlas, 16, 3)
    # conservative at the fine level implies conservative at the coarse level, same texel set
    assert np.array_equal(np.unique(t3.texel), np.unique(t1.texel))
    assert np.array_equal(t3.coverage(), t1.coverage())


def test_center_coverage_counts_overlap():
    uv = np.array([[0.1, 0.1], [0.9, 0.1], [0.5, 0.9]])
    faces = np.array([[0, 1, 2], [0, 1, 2]])
    count = center_coverage_count(uv, faces, 32)
    assert count.max() == 2 and set(np.unique(count)) == {0, 2}
