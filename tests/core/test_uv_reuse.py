"""UVs that reuse texels: overlapping (mirrored, stacked) islands baked by the mean of their
faces' points, UVs outside [0, 1] wrapped as a REPEAT sampler reads them (raster's rules)."""

import logging

import numpy as np
import pygltflib
import pytest

from aobake.atlas import Atlas
from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.errors import InputError
from aobake.mesh import from_arrays
from aobake.pipeline import bake
from aobake.raster import rasterize
from aobake.unwrap import make_atlas
from tests.helpers.scenes import point_F
from tests.helpers.uvscenes import assemble, plate, quad_part

R = 16


def mirrored_pair(first_open=True):
    """Two quads on one UV square, mirrored: the open one faces down into nothing (F = 1 exactly);
    the covered one faces up under a plate 1000 wide at height 0.5 (F < 4e-7). Right: u = x,
    left: u = -x."""
    open_half = quad_part(-1, 0, 0, False, lambda x, y: (-x, y))
    covered_half = quad_part(0, 1, 0, True, lambda x, y: (x, y))
    halves = [open_half, covered_half] if first_open else [covered_half, open_half]
    return assemble([*halves, plate(0.5)])


def keep_settings(**kw):
    return BakeSettings(**dict(dict(resolution=R, samples=64, uv="keep", padding=0, use_cache=False), **kw))


def interior(mask_res=R, margin=1):
    m = np.zeros((mask_res, mask_res), bool)
    m[margin:-margin, margin:-margin] = True
    return m


@pytest.mark.parametrize("first_open", [True, False])
def test_mirrored_halves_share_texels_by_their_mean(first_open, caplog):
    with caplog.at_level(logging.WARNING, logger="aobake"):
        result = bake([], keep_settings(), mesh=mirrored_pair(first_open))
    F = result.maps.F
    # every texel both halves' interiors cover holds (1 + 0) / 2, whichever face came first:
    # a winner by rasterization order would hold 1 or 0 (the plate's edge lets < 4e-7 through)
    np.testing.assert_allclose(F[interior()], 0.5, atol=1 / 128)
    reuse = result.extra["uv"]
    assert reuse["overlapping_texels"] >= interior().sum() and reuse["wrapped_faces"] == 0
    assert any("covered by several faces" in r.getMessage() for r in caplog.records)


def test_stacked_islands_hold_the_mean_of_all_three():
    """Three islands on one UV square: two open (F = 1), one under a plate (F = 1/9): the mean."""
    parts = [quad_part(-1, 0, 0, False, lambda x, y: (-x, y)), quad_part(0, 1, 0, True, lambda x, y: (x, y)),
             quad_part(3, 4, 0, False, lambda x, y: (4 - x, y)), plate(0.5, half=2.0)]
    parts[3] = (parts[3][0] + [0.5, 0.5, 0], parts[3][1], parts[3][2])  # over the covered quad only
    samples = 96
    result = bake([], keep_settings(samples=samples, max_distance=1.5), mesh=assemble(parts))
    # the covered quad sees the plate (height 0.5, edges >= 1.5 away) within --max-distance 1.5 only
    # for cos(theta) > 1/3: cosine-weighted, F = (1/3)^2 there; the open ones see nothing
    f_covered = 1 / 9
    sigma = np.sqrt(samples * f_covered * (1 - f_covered)) / (3 * samples)  # one point's binomial noise, pooled
    np.testing.assert_allclose(result.maps.F[interior()], (2 + f_covered) / 3, atol=4 * sigma)


def test_shared_texels_equal_the_mean_of_direct_traces():
    """F of a texel two mirrored halves share, against direct traces of both points under it."""
    left = quad_part(-1, 0, 0, True, lambda x, y: (-x, y))
    right = quad_part(0, 1, 0, True, lambda x, y: (x, y))
    box_top = quad_part(0.2, 0.7, 0.3, False, lambda x, y: (0.0, 0.0))  # a small occluder above the right half
    mesh = assemble([left, right, box_top])
    samples = 256
    result = bake([], keep_settings(samples=samples), mesh=mesh)
    rows, cols = np.nonzero(interior())
    pick = np.random.default_rng(3).choice(len(rows), 24, replace=False)
    rows, cols = rows[pick], cols[pick]
    u, v = (cols + 0.5) / R, 1 - (rows + 0.5) / R
    points_r = np.column_stack([u, v, np.zeros_like(u)])
    points_l = np.column_stack([-u, v, np.zeros_like(u)])
    reference = 4096
    f_r, _ = point_F(mesh, points_r, samples=reference)
    f_l, _ = point_F(mesh, points_l, samples=reference)
    expected = (f_r + f_l) / 2
    # sigma of the baked mean of 2 x 256 rays and of the reference's 2 x 4096 (binary, <= 0.5 / sqrt)
    sigma = 0.5 * np.sqrt(1 / (2 * samples) + 1 / (2 * reference))
    got = result.maps.F[rows, cols]
    assert np.all(np.abs(got - expected) <= 4 * sigma), np.abs(got - expected).max()
    assert np.ptp(expected) > 0.1  # the two halves differ: the test can tell a mean from one half


def flat_square(uv):
    """A unit square in z = 0 whose positions are (x, y) = its UVs minus their floor per face."""
    uv = np.asarray(uv, float)
    return from_arrays(np.column_stack([uv, np.zeros(len(uv))]), [[0, 1, 2], [0, 2, 3]], np.tile([0, 0, 1.0], (4, 1)),
                       uv)


def test_a_face_in_a_neighbouring_tile_moves_into_the_unit_tile():
    base = np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]])
    mesh0 = flat_square(base)
    mesh1 = from_arrays(mesh0.vertices, mesh0.faces, mesh0.normals, base + [1.0, -2.0])
    t0 = rasterize(mesh0, Atlas(np.arange(4), mesh0.faces, mesh0.uv, "mesh"), R)
    t1 = rasterize(mesh1, Atlas(np.arange(4), mesh1.faces, mesh1.uv, "mesh"), R)
    assert np.array_equal(t0.pixel, t1.pixel) and np.allclose(t0.position, t1.position)


def test_faces_across_a_tile_edge_wrap_as_repeat_reads_them():
    """u in [-0.25, 0.75]: the texels of u in [0.75, 1] hold the points of u in [-0.25, 0]."""
    uv = np.array([[-0.25, 0.1], [0.75, 0.1], [0.75, 0.9], [-0.25, 0.9]])
    mesh = flat_square(uv)  # position x = u
    texels = rasterize(mesh, Atlas(np.arange(4), mesh.faces, mesh.uv, "mesh"), R)
    r, c = np.divmod(texels.pixel, R)
    centre_u = (c + 0.5) / R
    inside = np.all(texels.bary > 1e-9, axis=1)
    assert inside.sum() > 100 and len(np.unique(texels.pixel)) == len(texels.pixel)
    # each interior point is where a REPEAT sampler reads its texel: u mod 1 at the centre
    np.testing.assert_allclose(np.mod(texels.position[inside, 0], 1.0), centre_u[inside], atol=1e-12)
    assert (texels.position[:, 0] < 0).sum() > 10  # the wrapped part is there


def test_strict_uv_refuses_what_keep_bakes():
    mesh = mirrored_pair()
    make_atlas(mesh, "keep", R)  # overlaps are baked by their mean
    with pytest.raises(InputError, match="overlap"):
        make_atlas(mesh, "keep", R, strict=True)
    out = flat_square([[-0.05, 0.1], [0.9, 0.1], [0.9, 0.9], [-0.05, 0.9]])
    assert make_atlas(out, "auto", R).source == "mesh"  # slightly out of range: wrapped, kept
    with pytest.raises(InputError, match="leave"):
        make_atlas(out, "keep", R, strict=True)


def test_wrapped_bake_writes_a_repeat_sampler(tmp_path, caplog):
    uv = np.array([[-0.05, 0.1], [0.9, 0.1], [0.9, 0.9], [-0.05, 0.9]])
    mesh = flat_square(uv)
    with caplog.at_level(logging.WARNING, logger="aobake"):
        result = bake_folder([], str(tmp_path / "out"), keep_settings(uv="auto", padding=2), mesh=mesh)
    assert result.manifest["uv"]["wrapped_faces"] == 2
    assert any("2 of 2 faces have UVs outside [0, 1]" in r.getMessage() for r in caplog.records)
    sampler = pygltflib.GLTF2().load(result.files["glb"]).samplers[0]
    assert sampler.wrapS == sampler.wrapT == 10497  # REPEAT: the file reads the texels the bake wrote
