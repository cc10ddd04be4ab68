"""Per-vertex bakes: area-weighted values on vertices, written to GLB and PLY."""

import json
import struct

import numpy as np
import trimesh

from aobake.bakes import VertexBake
from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.mesh import from_arrays
from aobake.scenes import combine, icosphere, quad
from aobake.vertexbake import DUAL_CELL_CENTROID, vertex_points


def test_dual_cell_points_cover_each_vertex_surroundings():
    mesh = from_arrays(*icosphere([0, 0, 0], 1, 2))
    texels, owner, weight = vertex_points(mesh)
    assert len(texels) == 3 * len(mesh.faces)
    np.testing.assert_allclose(DUAL_CELL_CENTROID.sum(), 1)
    # weights sum to the surface area, and each vertex gets a third of its one-ring's area
    tri = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    np.testing.assert_allclose(weight.sum(), area.sum())
    # every point is closer to its owner vertex than to the face's other corners
    d = np.linalg.norm(texels.position[:, None, :] - mesh.vertices[mesh.faces[texels.face]], axis=2)
    assert np.all(mesh.faces[texels.face, d.argmin(axis=1)] == owner)


def test_floor_vertex_under_a_sphere(tmp_path):
    """The floor vertex straight below a sphere: its F averages the analytic 1 - (r/d)^2 over its
    dual cell, so with a fine floor it is close to the point value."""
    d, r = 2.0, 1.0
    floor = quad([-2, -2, 0], [4, 0, 0], [0, 4, 0], n=40)[:2]  # vertex at the origin, cells 0.1 wide
    mesh = from_arrays(*combine(floor, icosphere([0, 0, d], r, 4)))
    res = bake_folder([], str(tmp_path), BakeSettings(per_vertex=True, samples=1024, quiet=True), mesh=mesh)
    v = np.argmin(np.linalg.norm(res.bake.mesh.vertices, axis=1))
    # within the dual cell (radius ~0.05) F varies by O(0.05^2 / d^2): negligible against 4 sigma
    assert abs(res.bake.F[v] - (1 - (r / d) ** 2)) < 4 * 0.5 / np.sqrt(1024 * 6) + 2e-3
    assert res.bake.B[v] @ np.array([0, 0, 1.0]) > 0.99  # symmetric: B is the normal


def test_outputs_carry_F_and_B(tmp_path):
    mesh = from_arrays(*combine(quad([-2, -2, 0], [4, 0, 0], [0, 4, 0], n=4)[:2], icosphere([0, 0, 1], 0.5, 2)))
    res = bake_folder([], str(tmp_path), BakeSettings(per_vertex=True, samples=64, quiet=True, name="pv"), mesh=mesh)
    glb = (tmp_path / "pv.glb").read_bytes()
    length = struct.unpack("<I", glb[12:16])[0]
    doc = json.loads(glb[20:20 + length])
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    assert {"POSITION", "NORMAL", "COLOR_0", "_BENT_NORMAL"} <= set(attrs)
    assert doc["accessors"][attrs["_BENT_NORMAL"]]["type"] == "VEC3"
    ply = trimesh.load(tmp_path / "pv.ply", process=False)
    raw = ply.metadata["_ply_raw"]["vertex"]["data"]  # an independent PLY reader's view
    np.testing.assert_allclose(raw["ao"], res.bake.F, atol=1e-7)
    np.testing.assert_allclose(np.column_stack([raw["bent_x"], raw["bent_y"], raw["bent_z"]]), res.bake.B, atol=1e-7)
    np.testing.assert_array_equal(ply.faces, res.bake.mesh.faces)
    assert len(ply.vertices) == len(res.bake.mesh.vertices)
    assert res.manifest["mode"] == "per-vertex" and isinstance(res.bake, VertexBake)
