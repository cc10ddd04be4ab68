"""glTF animation reading: accessor decoding, morph targets, skins, node animation and its
interpolations, checked against facts independent of the reader (hand-written files, exact
arithmetic, analytic rotations), and the shared animated assets."""

import numpy as np
import pytest
import trimesh

from aobake.anim.gltfread import read_gltf
from aobake.anim.rig import slerp_quaternion, trs_matrix
from aobake.anim.sources import check_same_topology, read_mesh_file
from aobake.errors import InputError
from aobake.exchange.gltffile import GltfFile
from aobake.exchange.meshfile import read_mesh
from tests.helpers.gltf_builder import SHORT, UBYTE, GltfBuilder, quat
from tests.helpers.scenes import asset

# A unit square in the xy plane (two triangles, facing +z); values exact in float32.
SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
SQUARE_FACES = np.array([[0, 1, 2], [0, 2, 3]])
UP = np.tile([0.0, 0.0, 1.0], (4, 1))


def square_file(tmp_path, how="glb", **mesh_args):
    b = GltfBuilder()
    mesh = b.mesh(SQUARE, SQUARE_FACES, normals=UP, **mesh_args)
    b.node(mesh=mesh)
    return b, b.write(tmp_path / f"square.{'glb' if how == 'glb' else 'gltf'}", how)


@pytest.mark.parametrize("how", ["glb", "bin", "data"])
def test_each_container_decodes_to_the_written_arrays(tmp_path, how):
    _, path = square_file(tmp_path, how)
    rest = read_gltf(str(path)).rest()
    assert np.array_equal(rest.vertices, SQUARE) and np.array_equal(rest.faces, SQUARE_FACES)
    assert np.array_equal(rest.normals, UP) and rest.uv is None


def test_rest_pose_is_what_trimesh_loads(tmp_path):
    """read_mesh (trimesh) and the animation reader agree on the rest pose's layout."""
    b = GltfBuilder()
    mesh = b.mesh(SQUARE, SQUARE_FACES, normals=UP)
    b.node(mesh=mesh, translation=[1, 2, 3], rotation=quat([1, 0, 0], 90), scale=[2, 2, 2])
    path = str(b.write(tmp_path / "placed.glb"))
    rest, loaded = read_gltf(path).rest(), read_mesh([path])
    np.testing.assert_allclose(rest.vertices, loaded.vertices, atol=1e-12)
    np.testing.assert_allclose(rest.normals, loaded.normals, atol=1e-12)
    assert np.array_equal(rest.faces, loaded.faces)


def test_strided_interleaved_accessors_with_offsets(tmp_path):
    b = GltfBuilder()
    pos, nrm = b.interleaved([SQUARE, UP], lead=12)
    idx = b.accessor(SQUARE_FACES.reshape(-1), 5125)
    b.doc["meshes"].append({"primitives": [{"attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": idx}]})
    b.node(mesh=0)
    g = GltfFile(str(b.write(tmp_path / "inter.glb")))
    assert b.doc["bufferViews"][0]["byteStride"] == 24
    assert np.array_equal(g.accessor(pos), SQUARE) and np.array_equal(g.accessor(nrm), UP)


def test_normalized_integers_follow_the_spec(tmp_path):
    b = GltfBuilder()
    u8 = b.accessor(np.array([[0, 51, 255, 128]]), UBYTE, normalized=True)
    i16 = b.accessor(np.array([[-32768, -32767, 0, 32767]]), SHORT, normalized=True)
    raw = b.accessor(np.array([[3, 0, 1, 2]]), UBYTE)
    b.node()
    g = GltfFile(str(b.write(tmp_path / "ints.glb")))
    np.testing.assert_allclose(g.accessor(u8), [[0, 0.2, 1, 128 / 255]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(g.accessor(i16), [[-1, -1, 0, 1]], rtol=0, atol=1e-15)
    assert g.accessor(raw).dtype == np.int64 and g.accessor(raw).tolist() == [[3, 0, 1, 2]]


def morph_square(tmp_path, interp="LINEAR", times=(0.0, 1.0), values=((0, 0), (1, 0)), sparse=False):
    """The square with two position targets (lift corner 2; slide everything in x); the weights
    animated. Target values are exact binary fractions, so base + w * target is exact."""
    b = GltfBuilder()
    lift = np.zeros((4, 3))
    lift[2, 2] = 0.5
    slide = np.tile([0.25, 0, 0], (4, 1))
    t0 = b.sparse(4, [2], [[0, 0, 0.5]]) if sparse else b.accessor(lift)
    mesh = b.mesh(SQUARE, SQUARE_FACES, targets=[{"POSITION": t0}, slide])
    node = b.node(mesh=mesh)
    b.animation([(node, "weights", list(times), list(values), interp)], name="morph")
    return read_gltf(str(b.write(tmp_path / "morph.glb"))), lift, slide


@pytest.mark.parametrize("sparse", [False, True])
def test_morph_weight_zero_is_rest_and_one_is_base_plus_target(tmp_path, sparse):
    anim, lift, slide = morph_square(tmp_path, sparse=sparse)
    clip = anim.clip("morph")
    assert np.array_equal(anim.pose(0.0, clip).positions, anim.rest().vertices)
    assert np.array_equal(anim.pose(1.0, clip).positions, SQUARE + lift)
    assert np.array_equal(anim.pose(0.25, clip).positions, SQUARE + 0.25 * lift)


def test_step_holds_each_key_until_the_next(tmp_path):
    anim, lift, slide = morph_square(tmp_path, "STEP", times=(0, 1, 2), values=((0, 0), (1, 0), (0, 1)))
    clip = anim.clip(None)
    assert np.array_equal(anim.pose(0.999, clip).positions, SQUARE)
    assert np.array_equal(anim.pose(1.0, clip).positions, SQUARE + lift)
    assert np.array_equal(anim.pose(1.5, clip).positions, SQUARE + lift)
    assert np.array_equal(anim.pose(7.0, clip).positions, SQUARE + slide)  # after the keys: the last value
    assert np.array_equal(anim.pose(-3.0, clip).positions, SQUARE)


def translated_square(tmp_path, times, values, interp, rotation=None):
    b = GltfBuilder()
    mesh = b.mesh(SQUARE, SQUARE_FACES)
    node = b.node(mesh=mesh)
    b.animation([(node, "translation" if rotation is None else "rotation", times, values, interp)])
    return read_gltf(str(b.write(tmp_path / "moving.glb")))


def test_cubic_spline_reproduces_a_cubic_exactly(tmp_path):
    """Hermite interpolation with the true tangents reproduces a cubic polynomial; uneven key gaps
    check that tangents are scaled by the gap, as the glTF spec says."""
    def p(t):
        return t**3 - 2 * t

    def dp(t):
        return 3 * t**2 - 2

    keys = [0.0, 0.5, 1.5, 2.0]
    values = []
    for t in keys:  # in-tangent, value, out-tangent per key, as x of a translation
        values += [[dp(t), 0, 0], [p(t), 0, 0], [dp(t), 0, 0]]
    anim = translated_square(tmp_path, keys, values, "CUBICSPLINE")
    clip = anim.clip(None)
    for t in (0.1, 0.5, 0.9, 1.2, 1.75, 1.999):
        x = anim.pose(t, clip).positions[:, 0] - SQUARE[:, 0]
        np.testing.assert_allclose(x, p(t), rtol=0, atol=1e-12)


def test_rotation_slerps_the_short_way_at_constant_speed(tmp_path):
    """Keys: identity, then 90 degrees about z stored as -q (the same rotation): the path is
    the 90-degree one, and a quarter of the time turns a quarter of it."""
    q = -np.asarray(quat([0, 0, 1], 90))
    anim = translated_square(tmp_path, [0.0, 1.0], [[0, 0, 0, 1], q], "LINEAR", rotation=True)
    clip = anim.clip(None)
    for t, deg in ((0.5, 45.0), (0.25, 22.5), (1.0, 90.0)):
        corner = anim.pose(t, clip).positions[1]  # (1, 0, 0) at rest
        a = np.radians(deg)
        np.testing.assert_allclose(corner, [np.cos(a), np.sin(a), 0], atol=1e-7)  # float32 keys


def test_slerp_and_trs_helpers():
    q0, q1 = np.array([0, 0, 0, 1.0]), np.array(quat([0, 1, 0], 120))
    mid = slerp_quaternion(q0, q1, 0.5)
    np.testing.assert_allclose(mid, quat([0, 1, 0], 60), atol=1e-15)
    m = trs_matrix([1, 2, 3], quat([0, 0, 1], 90), [2, 3, 4])
    np.testing.assert_allclose(m @ [1, 0, 0, 1], [1, 4, 3, 1], atol=1e-15)  # scale x 2, turn to +y, move


def test_node_hierarchy_composes_parent_then_child(tmp_path):
    b = GltfBuilder()
    mesh = b.mesh(SQUARE, SQUARE_FACES)
    child = b.node(root=False, mesh=mesh, rotation=quat([0, 0, 1], 90))
    matrix = np.eye(4)
    matrix[:3, 3] = [0, 0, 5]
    b.node(children=[child], matrix=matrix.T.reshape(-1).tolist())  # column-major, as glTF stores it
    rest = read_gltf(str(b.write(tmp_path / "tree.glb"))).rest()
    np.testing.assert_allclose(rest.vertices[1], [0, 1, 5], atol=1e-7)


def skinned_strip(tmp_path, how="glb"):
    """A strip along x (y = 0, normals +y) with joint 0 at the origin and joint 1 at x = 1 (its
    child). Vertices at x <= 1 follow joint 0, x = 1.5 half each, x = 2 joint 1. Joint 1 turns
    90 degrees about z from t = 0 (bind pose) to t = 1."""
    xs = [0.0, 1.0, 1.5, 2.0]
    positions = np.array([[x, 0, z] for x in xs for z in (0.0, 0.25)])
    faces = np.array([[2 * i, 2 * i + 1, 2 * i + 3] for i in range(3)]
                     + [[2 * i, 2 * i + 3, 2 * i + 2] for i in range(3)])
    w1 = np.repeat([0.0, 0.0, 0.5, 1.0], 2)
    weights = np.column_stack([1 - w1, w1, np.zeros(8), np.zeros(8)])
    joints = np.tile([0, 1, 0, 0], (8, 1))
    normals = np.tile([0.0, 1.0, 0.0], (8, 1))
    b = GltfBuilder()
    mesh = b.mesh(positions, faces, normals=normals, joints=joints, skin_weights=weights)
    j1 = b.node(root=False, translation=[1, 0, 0])
    j0 = b.node(children=[j1])
    bind1 = np.eye(4)
    bind1[0, 3] = -1.0  # inverse of joint 1's bind world (a move by +1 in x)
    skin = b.skin([j0, j1], [np.eye(4), bind1])
    b.node(mesh=mesh, skin=skin)
    b.animation([(j1, "rotation", [0.0, 1.0], [[0, 0, 0, 1], quat([0, 0, 1], 90)], "LINEAR")], name="bend")
    return read_gltf(str(b.write(tmp_path / f"strip.{'glb' if how == 'glb' else 'gltf'}", how))), positions


def test_skin_at_its_bind_pose_gives_the_rest_positions(tmp_path):
    anim, positions = skinned_strip(tmp_path)
    pose = anim.pose(0.0, anim.clip("bend"))
    np.testing.assert_allclose(pose.positions, positions, atol=1e-12)
    np.testing.assert_allclose(pose.normals, anim.rest().normals, atol=1e-12)


def test_linear_blend_skinning_of_a_bent_joint(tmp_path):
    """Joint 1 turned 90 degrees about z around (1, 0, 0): (2, 0, z) goes to (1, 1, z), its normal
    +y to -x; the half-and-half vertex at 1.5 lands midway between its two images, (1.25, 0.25),
    and its normal is the inverse transpose of the blend (a 45-degree turn)."""
    anim, _ = skinned_strip(tmp_path, how="bin")
    pose = anim.pose(1.0, anim.clip("bend"))
    p, n = pose.positions, pose.normals
    np.testing.assert_allclose(p[6:8], [[1, 1, 0], [1, 1, 0.25]], atol=1e-7)
    np.testing.assert_allclose(p[4:6], [[1.25, 0.25, 0], [1.25, 0.25, 0.25]], atol=1e-7)
    np.testing.assert_allclose(p[:4], [[0, 0, 0], [0, 0, 0.25], [1, 0, 0], [1, 0, 0.25]], atol=1e-7)
    np.testing.assert_allclose(n[6], [-1, 0, 0], atol=1e-7)
    np.testing.assert_allclose(n[4], [-np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-7)


def test_errors_name_the_file_and_the_problem(tmp_path):
    _, path = square_file(tmp_path, "bin")
    with pytest.raises(InputError, match="has no animation"):
        read_gltf(str(path)).clip(None)
    anim, _, _ = morph_square(tmp_path)
    with pytest.raises(InputError, match="no animation 'walk'; it has 'morph'"):
        anim.clip("walk")
    path.with_suffix(".bin").unlink()
    with pytest.raises(InputError, match=r"square.gltf: cannot read buffer square.bin"):
        read_gltf(str(path)).rest()
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(InputError, match="bad.glb"):
        read_gltf(str(bad))


def test_pose_files_of_another_topology_are_named(tmp_path):
    v, f = trimesh.creation.icosphere(1).vertices, trimesh.creation.icosphere(1).faces
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "a.obj")
    trimesh.Trimesh(v * 2, f, process=False).export(tmp_path / "b.obj")
    trimesh.Trimesh(v, f[:, [0, 2, 1]], process=False).export(tmp_path / "c.obj")
    a, b, c = (read_mesh_file(str(tmp_path / n)) for n in ("a.obj", "b.obj", "c.obj"))
    check_same_topology(a, b)
    np.testing.assert_allclose(b.vertices, 2 * a.vertices, atol=1e-6)
    with pytest.raises(InputError, match="c.obj: topology differs from .*a.obj"):
        check_same_topology(a, c)


ANIMATED = {"AnimatedMorphCube.gltf": ["Square"], "AnimatedMorphSphere.gltf": ["Globe"],
            "Fox.glb": ["Survey", "Walk", "Run"]}


@pytest.mark.parametrize("name", sorted(ANIMATED))
def test_shared_animations_rest_pose_and_layout(name):
    path = str(asset("animated", name))
    anim, loaded = read_gltf(path), read_mesh([path])
    rest = anim.rest()
    np.testing.assert_allclose(rest.vertices, loaded.vertices, rtol=0, atol=1e-12)
    assert np.array_equal(rest.faces, loaded.faces)
    if name == "Fox.glb":  # textured: glTF's v is flipped to OBJ's, as trimesh does
        np.testing.assert_allclose(rest.uv, loaded.uv, rtol=0, atol=1e-7)
    assert [c.name for c in anim.clips] == ANIMATED[name]
    for clip in anim.clips:
        assert clip.end > clip.start == 0.0
        for t in np.linspace(clip.start, clip.end, 5):
            pose = anim.pose(t, clip)
            assert pose.positions.shape == rest.vertices.shape and np.isfinite(pose.positions).all()


def test_fox_skin_at_its_own_node_transforms_is_its_bind_shape():
    """With no animation applied, every joint sits where the inverse bind matrices expect it, so
    skinning returns the stored positions (to float32 precision of the scene's 80-unit radius)."""
    anim = read_gltf(str(asset("animated", "Fox.glb")))
    rest = anim.rest()
    pose = anim.pose(0.0, None)
    radius = np.linalg.norm(rest.vertices - rest.vertices.mean(0), axis=1).max()
    assert np.abs(pose.positions - rest.vertices).max() < 1e-6 * radius
    walk = anim.clip("Walk")
    assert np.abs(anim.pose(walk.start, walk).positions - anim.pose(walk.end, walk).positions).max() < 1e-6 * radius


def test_morph_sphere_moves_only_along_its_targets():
    """Each pose minus the rest lies in the span of the two position targets (node-transformed)."""
    anim = read_gltf(str(asset("animated", "AnimatedMorphSphere.gltf")))
    clip = anim.clip(None)
    p = anim.primitives[0]
    world = anim.world_matrices(anim.local)[p.node][:3, :3]
    basis = np.stack([(t @ world.T).reshape(-1) for t in p.target_positions], axis=1)  # (3n, 2)
    delta = (anim.pose(0.37 * clip.end, clip).positions - anim.rest().vertices).reshape(-1)
    w, *_ = np.linalg.lstsq(basis, delta, rcond=None)
    assert np.abs(basis @ w - delta).max() < 1e-12 and np.abs(delta).max() > 0.1
