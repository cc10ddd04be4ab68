"""Geometry at any size and place, through the whole bake (unwrap included, no file UVs).

The unwrap and the trace each see the mesh in a frame of its own size (unwrap.unwrap_frame,
trace.frame_scale), so a scaled or moved copy of a mesh must cover the same texels and bake the
same F as the mesh itself. Scaling by a power of ten is not exact in binary, and moving a mesh
rounds its coordinates at the new magnitude: float32 copies of the two can differ in a last bit,
rarely. So coverage may differ in at most 0.1 % of the covered texels, and F on the texels both
cover by no more than the noise of a mean over them (4 sigma of binary visibility).
"""

import logging

import numpy as np
import pytest

from aobake.config import BakeSettings
from aobake.errors import InputError
from aobake.exchange.meshfile import read_mesh
from aobake.mesh import Mesh, from_arrays
from aobake.pipeline import bake
from aobake.raster import rasterize, require_coverage
from aobake.unwrap import Atlas, flat_faces, xatlas_atlas
from tests.helpers.scenes import asset, mc_tolerance

SMALL = dict(resolution=64, samples=32, quiet=True, padding=2, use_cache=False, uv="xatlas")
CASES = [(1e-6, 0.0), (1e-6, 1e3), (1e9, 0.0), (1e9, -1e3)]  # (scale, offset in sizes of the mesh)


def moved(mesh: Mesh, scale: float, offset_sizes: float) -> Mesh:
    """The mesh scaled about the origin and moved `offset_sizes` of its own size along (1, -1, 1),
    rebuilt from positions only (normals recomputed, as a file without them would be)."""
    size = float(np.ptp(mesh.vertices, axis=0).max())
    shift = offset_sizes * size * scale * np.array([1.0, -1.0, 1.0])
    return from_arrays(mesh.vertices * scale + shift, mesh.faces, name=f"x{scale:g}+{offset_sizes:g}")


@pytest.fixture(scope="module", params=["spot.obj", "fandisk.obj", "teapot.obj", "CornellBox-Original.obj"])
def unit_bake(request):
    mesh = read_mesh([asset("meshes", request.param)])
    mesh = from_arrays(mesh.vertices, mesh.faces, name=request.param)  # no file UVs or normals
    return mesh, bake([], BakeSettings(**SMALL), mesh=mesh)


@pytest.mark.parametrize("scale, offset", CASES)
def test_scaled_and_moved_meshes_cover_the_same_texels_with_the_same_F(unit_bake, scale, offset):
    mesh, ref = unit_bake
    res = bake([], BakeSettings(**SMALL), mesh=moved(mesh, scale, offset))
    assert len(flat_faces(res.atlas)) == 0
    cov, ref_cov = res.maps.coverage, ref.maps.coverage
    assert (cov != ref_cov).sum() <= 1e-3 * ref_cov.sum()
    both = cov & ref_cov
    dF = np.abs(res.maps.F[both] - ref.maps.F[both]).mean()
    assert dF <= mc_tolerance(SMALL["samples"], int(both.sum()))


@pytest.mark.slow  # the scaled-and-moved meshes check small scales in make test
def test_bunny_at_5_cm_keeps_every_face():
    """Story: the Stanford bunny scaled by 0.3 (5 cm across) baked with exit 0, but xatlas gave
    67,669 of its 69,451 faces zero UV area (its float32 area tolerance, FLT_EPSILON square
    units); unscaled it lost the 13 faces under that area. Unwrapped at one size, none is lost."""
    mesh = read_mesh([asset("meshes", "stanford-bunny.obj")])
    small = Mesh(mesh.vertices * 0.3, mesh.faces, mesh.normals, None, ("bunny x0.3",))
    assert len(flat_faces(xatlas_atlas(small, 256))) == 0


@pytest.mark.parametrize("scale", [1e-3, 1e10])
def test_tiny_and_huge_meshes_unwrap(scale):
    """Story: below 1e-3 units the bake crashed (IndexError: Atlas index 0 out of bounds: xatlas
    had dropped every face) and at 1e10 xatlas never returned (100 % CPU, Ctrl-C ignored)."""
    mesh = read_mesh([asset("meshes", "spot.obj")])
    atlas = xatlas_atlas(Mesh(mesh.vertices * scale, mesh.faces, mesh.normals, None, ("spot",)), 128)
    assert len(flat_faces(atlas)) == 0 and atlas.utilization() > 0.3


@pytest.mark.parametrize("scale, message", [(1e200, "beyond 1e+38"), (1e-200, "below 1e-30")])
def test_sizes_float_cannot_hold_are_refused_in_one_line(tmp_path, scale, message):
    """Story: at 1e200 units the bake ended in an OverflowError traceback. What the outputs'
    float32 cannot hold is refused, naming the file."""
    path = tmp_path / "far.obj"
    path.write_text("".join(f"v {x * scale!r} {y * scale!r} 0\n" for x, y in ((0, 0), (1, 0), (0, 1))) + "f 1 2 3\n")
    with pytest.raises(InputError) as exc:
        read_mesh([path])
    assert str(exc.value).startswith(str(path)) and message in str(exc.value) and "\n" not in str(exc.value)


def test_faces_without_uv_area_are_counted_and_named(caplog):
    """--uv keep bakes the file's UVs even where a face has none (it is not baked, and a warning
    counts and names it); with no UV area anywhere it refuses."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [1, 0]], float)  # face 2: corners 1 and 4 share a UV
    mesh = from_arrays(v, f, uv=uv * 0.9 + 0.05)
    with caplog.at_level(logging.WARNING, logger="aobake"):
        res = bake([], BakeSettings(**dict(SMALL, uv="keep")), mesh=mesh)
    assert "1 of 3 faces have no area in the file's atlas and are not baked (faces 2)" in caplog.text
    assert res.maps.coverage.any()
    flat = from_arrays(v, f, uv=np.full((5, 2), 0.5))
    with pytest.raises(InputError, match="all 3 faces have zero area"):
        bake([], BakeSettings(**dict(SMALL, uv="keep")), mesh=flat)


def test_a_bake_covering_no_texel_is_an_error():
    """Story: a bake whose atlas covered no texel ended with exit 0 and empty maps."""
    mesh = from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], name="lost.obj")
    atlas = Atlas(np.arange(3), mesh.faces, np.full((3, 2), 0.25), "xatlas")
    with pytest.raises(InputError, match=r"lost\.obj: the xatlas atlas covers no texel at 64²"):
        require_coverage(mesh, atlas, rasterize(mesh, atlas, 64))
