"""glTF read as the specification says: quantized accessors decoded (KHR_mesh_quantization),
required extensions that cannot be honoured refused. Files are written by hand (gltf_builder),
so the expected values are the specification's arithmetic, not another reader's output."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from aobake.anim.gltfread import read_gltf
from aobake.config import BakeSettings
from aobake.errors import InputError
from aobake.exchange.meshfile import read_mesh
from aobake.pipeline import bake
from aobake.scenes import combine, quad
from tests.helpers.gltf_builder import BYTE, SHORT, UBYTE, USHORT, GltfBuilder
from tests.helpers.scenes import REPO


def cube_faces():
    """(positions (24, 3) in [-0.25, 0.25], faces (12, 3), normals (24, 3)): a 0.5 cube, a quad per side."""
    parts, normals = [], []
    h = 0.25
    for axis in range(3):
        for sign in (-1, 1):
            u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
            if sign < 0:
                u, v = v, u
            n = sign * np.eye(3)[axis]
            corner = h * n - h * u - h * v
            parts.append(quad(corner, 2 * h * u, 2 * h * v, 1)[:2])
            normals.append(np.tile(n, (4, 1)))
    v, f = combine(*parts)
    return v, f, np.concatenate(normals)


def quantized(values, bits: int = 16) -> np.ndarray:
    """Signed normalized integers of [-1, 1] values (round to nearest)."""
    top = 2 ** (bits - 1) - 1
    return np.round(np.asarray(values) * top).astype(np.int64)


def quantized_cube_file(path, floor: bool = False, how: str = "glb"):
    """The cube with SHORT normalized positions, BYTE normalized normals and UNSIGNED_SHORT
    normalized texture coordinates, requiring KHR_mesh_quantization (optionally over a float floor)."""
    v, f, n = cube_faces()
    uv = np.tile([[0.1, 0.2], [0.9, 0.2], [0.9, 0.8], [0.1, 0.8]], (6, 1))
    b = GltfBuilder()
    attrs = {"POSITION": b.padded_accessor(quantized(v), SHORT, normalized=True),
             "NORMAL": b.padded_accessor(quantized(n, 8), BYTE, normalized=True),
             "TEXCOORD_0": b.accessor(np.round(uv * 65535).astype(np.int64), USHORT, normalized=True)}
    b.doc["meshes"].append({"primitives": [{"attributes": attrs,
                                            "indices": b.accessor(f.reshape(-1), 5125)}]})
    b.node(mesh=len(b.doc["meshes"]) - 1)
    if floor:
        fv, ff, _ = quad([-2, -2, -0.25], [4, 0, 0], [0, 4, 0], 2)
        b.node(mesh=b.mesh(fv, ff))
    b.doc["extensionsUsed"] = b.doc["extensionsRequired"] = ["KHR_mesh_quantization"]
    return b.write(path, how)


def test_quantized_cube_decodes_as_the_spec_says(tmp_path):
    """Story: trimesh read `normalized: true` SHORT positions as raw integers, so a 0.5-unit cube
    came out 16,384 units wide. Signed normalized c decodes to max(c / 32767, -1): the cube's
    corners are +-8192 / 32767, its normals +-127 / 127, its texture coordinates c / 65535."""
    path = quantized_cube_file(tmp_path / "cube.glb")
    mesh = read_mesh([path])
    q = 8192 / 32767
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), 2 * q, rtol=1e-7)
    assert set(np.round(np.abs(mesh.vertices).ravel() / q, 6)) == {1.0}
    assert np.allclose(np.abs(mesh.normals).max(axis=1), 1.0) and np.allclose(np.linalg.norm(mesh.normals, axis=1), 1)
    # written u, v in 0.1 ... 0.9 as c / 65535; read back in the OBJ convention (v -> 1 - v); the
    # primitive has no material, which must not lose them (trimesh dropped them without one)
    c = np.round(np.array([0.1, 0.2, 0.8, 0.9]) * 65535)
    allowed = np.concatenate([c / 65535, 1 - c / 65535])
    assert mesh.uv is not None and np.abs(mesh.uv.ravel()[:, None] - allowed[None]).min(axis=1).max() < 1e-7


def test_quantized_and_float_scenes_bake_alike(tmp_path):
    """Story: a float floor under the quantized cube baked F 0.9999 (the cube 16,384 units wide,
    far above the floor's 4) instead of 0.9174. The same scene written in float32 with the
    decoded positions is the same geometry bit for bit: same atlas, same rays, the same F."""
    path = quantized_cube_file(tmp_path / "mixed.glb", floor=True)
    b = GltfBuilder()
    v, f, n = cube_faces()
    b.node(mesh=b.mesh((quantized(v) / 32767).astype(np.float32), f, normals=(quantized(n, 8) / 127.0)))
    fv, ff, _ = quad([-2, -2, -0.25], [4, 0, 0], [0, 4, 0], 2)
    b.node(mesh=b.mesh(fv, ff))
    float_path = b.write(tmp_path / "float.glb")
    settings = BakeSettings(resolution=64, samples=64, quiet=True, use_cache=False, uv="xatlas")
    quant = bake([str(path)], settings)
    ref = bake([str(float_path)], settings)
    assert np.array_equal(quant.mesh.vertices, ref.mesh.vertices)
    assert np.array_equal(quant.maps.F, ref.maps.F)
    assert quant.maps.F[quant.maps.coverage].mean() < 0.95  # the cube shadows the floor


def test_unnormalized_integer_positions_keep_their_values(tmp_path):
    """KHR_mesh_quantization also allows plain integer positions, scaled by the node: UNSIGNED_BYTE
    corners 0 and 2 under a node scale of 0.5 are a unit square."""
    b = GltfBuilder()
    pos = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]])
    attrs = {"POSITION": b.padded_accessor(pos, UBYTE),
             "NORMAL": b.padded_accessor(np.tile([0, 0, 127], (4, 1)), BYTE, normalized=True)}
    b.doc["meshes"].append({"primitives": [{"attributes": attrs, "indices": b.accessor([0, 1, 2, 0, 2, 3], 5125)}]})
    b.node(mesh=0, scale=[0.5, 0.5, 0.5])
    b.doc["extensionsUsed"] = b.doc["extensionsRequired"] = ["KHR_mesh_quantization"]
    mesh = read_mesh([b.write(tmp_path / "bytes.glb")])
    np.testing.assert_array_equal(np.sort(np.unique(mesh.vertices[:, :2])), [0.0, 1.0])


def compressed_file(tmp_path, extension: str, how: str = "glb"):
    """A triangle whose file requires `extension` (Draco: the primitive's data lives in the
    extension; meshopt: the bufferView's). The payload is junk: it must not be read."""
    b = GltfBuilder()
    b.node(mesh=b.mesh(np.eye(3), [[0, 1, 2]]))
    junk = b.view(b"\x01\x02\x03\x04" * 8)
    if extension == "KHR_draco_mesh_compression":
        draco = {"bufferView": junk, "attributes": {"POSITION": 0}}
        b.doc["meshes"][0]["primitives"][0]["extensions"] = {extension: draco}
        b.doc["accessors"][0].pop("bufferView")
    else:
        b.doc["bufferViews"][0]["extensions"] = {extension: {"buffer": 0, "byteOffset": 0, "byteLength": 32,
                                                             "byteStride": 12, "count": 3, "mode": "ATTRIBUTES"}}
    b.doc["extensionsUsed"] = b.doc["extensionsRequired"] = [extension]
    return b.write(tmp_path / f"{extension}.{'glb' if how == 'glb' else 'gltf'}", how)


@pytest.mark.parametrize("extension", ["KHR_draco_mesh_compression", "EXT_meshopt_compression"])
@pytest.mark.parametrize("how", ["glb", "bin"])
def test_required_extensions_that_cannot_be_decoded_are_refused(tmp_path, extension, how):
    """Story: Draco and meshopt files baked silently (trimesh skips what it cannot decode). A
    loader must not load an asset whose required extension it does not support: one line,
    naming the file and the extension, for `bake` and for `bake-anim` alike; exit code 2."""
    path = compressed_file(tmp_path, extension, how)
    with pytest.raises(InputError) as exc:
        read_mesh([path])
    message = str(exc.value)
    assert message.startswith(str(path)) and extension in message and "\n" not in message
    with pytest.raises(InputError, match=extension):
        read_gltf(str(path))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-m", "aobake.cli", "bake", str(path), "-o", str(tmp_path / "out"), "-q"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and extension in r.stderr


def test_extensions_used_but_not_required_still_load(tmp_path):
    """An optional extension (here an unknown one) leaves the file loadable: only required ones refuse."""
    b = GltfBuilder()
    b.node(mesh=b.mesh(np.eye(3), [[0, 1, 2]]))
    b.doc["extensionsUsed"] = ["EXT_something_optional"]
    mesh = read_mesh([b.write(tmp_path / "optional.glb")])
    assert len(mesh.faces) == 1


def test_a_quantized_gltf_whose_buffer_is_a_fifo_is_refused_not_read(tmp_path):
    """The quantized-mesh rewrite and the animation reader load buffers the same way
    (exchange.gltfspec.load_buffer): an external buffer that is a FIFO would block a read forever;
    both refuse it in one line naming the file."""
    path = quantized_cube_file(tmp_path / "cube.gltf", how="bin")
    with open(path) as f:
        doc = json.load(f)
    doc["buffers"][0]["uri"] = "pipe.bin"
    path.write_text(json.dumps(doc))
    os.mkfifo(tmp_path / "pipe.bin")
    for read in (lambda: read_mesh([path]), lambda: read_gltf(str(path))):
        with pytest.raises(InputError, match=r"cube\.gltf: cannot read buffer pipe\.bin"):
            read()
