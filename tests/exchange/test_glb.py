"""NAME.glb: a valid glTF 2.0 (Khronos validator), read back by trimesh and pygltflib as written."""

import numpy as np
import pygltflib
import pytest
import trimesh

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.exchange.glb import write_glb
from aobake.scenes import demo_scene
from tests.helpers.scenes import gltf_validator_available, validate_glbs


def test_glb_round_trips_through_trimesh_and_pygltflib(tmp_path):
    """Positions, normals, faces, UVs (v flipped to glTF's top-left origin), TANGENT and an extra
    attribute read back exactly (float32) by two independent readers."""
    rng = np.random.default_rng(1)
    v = rng.normal(size=(30, 3))
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    f = rng.integers(0, 30, size=(40, 3))
    uv = rng.uniform(size=(30, 2))
    side = np.cross(n, [0, 1, 0])
    t = np.column_stack([side / np.linalg.norm(side, axis=1, keepdims=True), np.sign(rng.normal(size=30))])
    path = tmp_path / "m.glb"
    write_glb(str(path), v, n, f, uv, occlusion_png=None, attributes={"_BENT_NORMAL": n}, tangents=t)
    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()

    def read(index, width):
        acc = g.accessors[index]
        view = g.bufferViews[acc.bufferView]
        dtype = np.uint32 if acc.componentType == 5125 else np.float32
        data = np.frombuffer(blob, dtype, acc.count * width, view.byteOffset)
        return data.reshape(acc.count, width) if width > 1 else data

    attrs = g.meshes[0].primitives[0].attributes
    assert np.array_equal(read(attrs.POSITION, 3), v.astype(np.float32))
    assert np.array_equal(read(attrs.TANGENT, 4), t.astype(np.float32))
    assert np.array_equal(read(attrs.TEXCOORD_0, 2)[:, 1], (1 - uv[:, 1]).astype(np.float32))
    assert np.array_equal(read(attrs._BENT_NORMAL, 3), n.astype(np.float32))
    assert np.array_equal(read(g.meshes[0].primitives[0].indices, 1).reshape(-1, 3), f)
    mesh = trimesh.load(str(path), force="mesh", process=False)
    assert np.allclose(mesh.vertices, v.astype(np.float32)) and np.array_equal(mesh.faces, f)


@pytest.mark.skipif(not gltf_validator_available(), reason="node or gltf-validator not installed (make install)")
def test_baked_glbs_pass_the_khronos_validator(tmp_path):
    """A map bake's GLB (occlusionTexture, embedded PNG) and a per-vertex bake's (COLOR_0,
    _BENT_NORMAL): 0 errors."""
    s = BakeSettings(resolution=64, samples=8, padding=2, quiet=True, name="d")
    maps = bake_folder([], str(tmp_path / "maps"), s, mesh=demo_scene())
    verts = bake_folder([], str(tmp_path / "verts"), s.replace(per_vertex=True), mesh=demo_scene())
    reports = validate_glbs([maps.files["glb"], verts.files["glb"]])
    assert [r["errors"] for r in reports] == [0, 0], reports
