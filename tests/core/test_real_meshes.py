"""Bakes of the shared real meshes (skipped when ../shared/assets is absent)."""

import numpy as np
import pytest

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.preview.views import sample_map
from tests.helpers.scenes import asset

MESHES = ["spot.obj", "stanford-bunny.obj", "fandisk.obj", "teapot.obj", "CornellBox-Original.obj"]


def concavity(mesh):
    """(V,) mean offset of a vertex's 1-ring neighbours along its normal, in units of the mean
    edge length: > 0 in valleys (neighbours rise above the tangent plane), < 0 on bumps."""
    edges = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    d = mesh.vertices[edges[:, 1]] - mesh.vertices[edges[:, 0]]
    rise = np.einsum("nd,nd->n", d, mesh.normals[edges[:, 0]])
    total = np.bincount(edges[:, 0], weights=rise, minlength=len(mesh.vertices))
    count = np.bincount(edges[:, 0], minlength=len(mesh.vertices))
    return total / np.maximum(count, 1) / np.linalg.norm(d, axis=1).mean()


@pytest.fixture(scope="module", params=MESHES)
def baked(request, tmp_path_factory):
    path = asset("meshes", request.param)
    out = tmp_path_factory.mktemp(request.param.split(".")[0])
    return bake_folder([str(path)], str(out), BakeSettings(resolution=256, samples=64, quiet=True, padding=4)).bake


def test_bakes_without_error(baked):
    F = baked.maps.F[baked.maps.coverage]
    assert F.size > 1000 and 0 <= F.min() and F.max() <= 1 and 0.05 < F.mean() < 1.0  # Cornell: a room, 0.16


def test_crevices_are_darker_than_bumps(baked):
    """F sampled from the map at each vertex's atlas UV: the most concave tenth of the vertices
    are less accessible than the most convex tenth."""
    if "Cornell" in baked.mesh.sources[0]:
        pytest.skip("the Cornell box is flat panels: no vertex curvature to rank")
    mesh, atlas, maps = baked.mesh, baked.atlas, baked.maps
    F_vertex = sample_map(maps.F, atlas.uv)  # per atlas vertex
    c = concavity(mesh)[atlas.vmapping]
    lo, hi = np.quantile(c, [0.1, 0.9])
    assert F_vertex[c >= hi].mean() < F_vertex[c <= lo].mean() - 0.05


def test_no_black_texels_at_chart_borders(baked):
    """A border texel (covered, with an uncovered 4-neighbour) is black (F < 0.05) while its
    covered neighbours are open (mean F > 0.5): the seam a non-conservative rasterizer or an
    off-surface sample point leaves. Count them: there must be none."""
    F, cov = baked.maps.F, baked.maps.coverage
    pad = np.pad(cov, 1)
    Fp = np.pad(F, 1)
    neighbours = [(pad[1 + dy:pad.shape[0] - 1 + dy, 1 + dx:pad.shape[1] - 1 + dx],
                   Fp[1 + dy:Fp.shape[0] - 1 + dy, 1 + dx:Fp.shape[1] - 1 + dx])
                  for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0))]
    border = cov & ~np.logical_and.reduce([c for c, _ in neighbours])
    n_cov = sum(c.astype(float) for c, _ in neighbours)
    mean_cov_F = sum(c * f for c, f in neighbours) / np.maximum(n_cov, 1)
    black = border & (F < 0.05) & (mean_cov_F > 0.5)
    assert border.sum() > 100
    # a point inside another closed part (the Newell teapot's spout and handle pierce its body)
    # is black by right: its ray along the normal meets a back face; so is a point in contact
    # with another part, where no lift clears it (aobake.clearance: F = 0 without rays)
    black_pixels = np.flatnonzero(black.ravel())
    inside = points_inside_geometry(baked, black_pixels)
    assert int((~inside).sum()) == 0, f"{int((~inside).sum())} black border texels"


def points_inside_geometry(baked, pixels):
    """(k,) bool: the texel point is in contact, or its ray along its normal first meets a back face."""
    if len(pixels) == 0:
        return np.zeros(0, bool)
    from aobake.occlusion.clearance import cleared_origins
    from aobake.trace import OcclusionScene

    scene = OcclusionScene(baked.mesh)
    sub = baked.texels.subset(np.searchsorted(baked.texels.pixel, pixels))
    origins, contact = cleared_origins(baked.mesh, sub, scene.clearance(baked.mesh))
    d = sub.normal.astype(np.float32)
    hits = scene.first_hits(origins, d)
    backface = np.einsum("nd,nd->n", hits.geo_normal, d) > 0
    return contact | ((hits.face >= 0) & backface)
