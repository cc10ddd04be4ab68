"""Loading and validation: one-line errors naming the file, degenerate faces dropped."""

import logging

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from aobake.errors import InputError
from aobake.exchange.meshfile import read_mesh
from aobake.mesh import from_arrays
from aobake.scenes import box
from aobake.topology import crease_split_normals


def write_obj(path, vertices, faces):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_nan_vertex_is_an_error_naming_the_file(tmp_path):
    p = write_obj(tmp_path / "bad.obj", [(0, 0, 0), (1, 0, 0), (float("nan"), 1, 0)], [(0, 1, 2)])
    with pytest.raises(InputError, match=r"bad\.obj.*non-finite"):
        read_mesh([p])


def test_inf_vertex_is_an_error(tmp_path):
    p = write_obj(tmp_path / "inf.obj", [(0, 0, 0), (1, 0, 0), (0, float("inf"), 0)], [(0, 1, 2)])
    with pytest.raises(InputError, match="inf.obj"):
        read_mesh([p])


def test_only_degenerate_faces_is_an_error(tmp_path):
    p = write_obj(tmp_path / "flat.obj", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1, 2), (0, 0, 1)])
    with pytest.raises(InputError, match=r"flat\.obj.*no area"):
        read_mesh([p])


def test_empty_file_is_an_error(tmp_path):
    p = tmp_path / "empty.obj"
    p.write_text("# nothing\n")
    with pytest.raises(InputError, match="empty.obj"):
        read_mesh([p])


def test_missing_file_and_wrong_extension(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_mesh([tmp_path / "nope.obj"])
    p = tmp_path / "mesh.xyz"
    p.write_text("hello")
    with pytest.raises(InputError, match="unsupported extension"):
        read_mesh([p])


def test_degenerate_faces_dropped_with_a_count(tmp_path, caplog):
    v, f = box([0, 0, 0], [1, 1, 1])
    f = np.concatenate([f, [[0, 0, 1], [0, 1, 1], [2, 2, 2]]])
    p = write_obj(tmp_path / "box.obj", v, f)
    with caplog.at_level(logging.WARNING, logger="aobake"):
        mesh = read_mesh([p])
    assert len(mesh.faces) == 12
    assert "dropped 3 degenerate faces" in caplog.text


def test_crease_normals_keep_a_cube_flat():
    v, f = box([0, 0, 0], [1, 2, 3])
    verts, faces, normals, source = crease_split_normals(np.asarray(v, float), f)
    assert len(verts) == 24  # each corner split into its three faces
    face_n = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    face_n /= np.linalg.norm(face_n, axis=1, keepdims=True)
    for k in range(3):
        np.testing.assert_allclose(normals[faces[:, k]], face_n, atol=1e-12)
    np.testing.assert_array_equal(verts, np.asarray(v, float)[source])


def test_smooth_surface_gets_smooth_normals():
    s = trimesh.creation.icosphere(subdivisions=3)
    mesh = from_arrays(s.vertices, s.faces)
    assert len(mesh.vertices) == len(s.vertices)  # no crease anywhere
    np.testing.assert_allclose(mesh.normals, mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True),
                               atol=2e-2)


def test_scene_graph_transforms_are_applied(tmp_path):
    """A GLB whose node moves and mirrors its mesh: the loaded mesh is in world space with
    outward winding kept (a mirroring transform flips triangle order)."""
    part = trimesh.creation.box(extents=[1, 1, 1])
    scene = trimesh.Scene()
    m = np.diag([-1.0, 1.0, 1.0, 1.0])
    m[:3, 3] = [10, 0, 0]
    scene.add_geometry(part, transform=m)
    path = tmp_path / "scene.glb"
    scene.export(path)
    mesh = read_mesh([path])
    np.testing.assert_allclose(mesh.center, [10, 0, 0], atol=1e-6)
    # outward normals: face normal points away from the centre
    centroids = mesh.vertices[mesh.faces].mean(1)
    assert np.all(np.einsum("nd,nd->n", mesh.face_normals(), centroids - mesh.center) > 0)


def test_several_files_form_one_scene(tmp_path):
    a = write_obj(tmp_path / "a.obj", *box([0, 0, 0], [1, 1, 1]))
    b = write_obj(tmp_path / "b.obj", *box([2, 0, 0], [3, 1, 1]))
    mesh = read_mesh([a, b])
    assert len(mesh.faces) == 24
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [3, 1, 1]])


finite = st.floats(-1e6, 1e6, allow_nan=False)
anything = st.one_of(finite, st.just(float("nan")), st.just(float("inf")))


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(anything, anything, anything), min_size=3, max_size=12),
       st.lists(st.tuples(st.integers(0, 11), st.integers(0, 11), st.integers(0, 11)), min_size=1, max_size=12))
def test_validator_either_accepts_a_bakeable_mesh_or_raises_input_error(vertices, faces):
    faces = [f for f in faces if max(f) < len(vertices)]
    if not faces:
        return
    try:
        mesh = from_arrays(vertices, faces, name="fuzz")
    except InputError as exc:
        assert str(exc).startswith("fuzz:") and "\n" not in str(exc)
        return
    assert np.isfinite(mesh.vertices).all() and len(mesh.faces) > 0
    assert np.allclose(np.linalg.norm(mesh.normals, axis=1), 1.0)
    assert mesh.faces.max() < len(mesh.vertices)


def test_obj_tabs_and_relative_indices(tmp_path):
    """Regression: trimesh skips `v<TAB>x y z` lines; the shared CornellBox-Original.obj mixes
    tabs and spaces and indexes faces relatively, and loaded as eight copies of one small quad.
    Two groups of quads, tab-separated, with relative indices must give both quads."""
    text = ("v 0 0 0\nv\t1 0 0\nv\t1 1 0\nv 0 1 0\r\ng a\nf -4 -3 -2 -1\n"
            "v\t0 0 5\nv 2 0 5\nv 2\t2 5\nv 0 2 5\ng b\nf -4 -3 -2 -1\n")
    p = tmp_path / "rel.obj"
    p.write_text(text)
    mesh = read_mesh([p])
    tri = mesh.vertices[mesh.faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum() / 2
    assert len(mesh.faces) == 4 and np.isclose(area, 1 + 4)
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [2, 2, 5]])


ASCII_TRIANGLES = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nusemtl {name}\nf 1 2 3\nf 2 4 3\n"


@pytest.mark.parametrize("encoding", ["latin-1", "cp1252", "utf-8-sig", "utf-16", "utf-16-le", "utf-32", "shift_jis"])
def test_obj_and_mtl_in_any_byte_encoding_load(tmp_path, encoding):
    """Story: one Latin-1 byte in an OBJ comment failed the load with "No module named
    'charset_normalizer'" (trimesh's encoding detection, not a dependency). Names and comments
    in any encoding (byte-order marks, UTF-16 without one, legacy code pages) leave the geometry
    as the ASCII file's; the MTL is read the same way."""
    name = "caf\u00e9" if encoding != "shift_jis" else "\u6728\u6750"
    obj = tmp_path / "scene.obj"
    obj.write_bytes((f"# {name} \u00b0\nmtllib scene.mtl\n" + ASCII_TRIANGLES.format(name=name)).encode(encoding))
    (tmp_path / "scene.mtl").write_bytes(f"# {name}\nnewmtl {name}\nKd 1 1 1\n".encode(encoding))
    mesh = read_mesh([obj])
    ascii_obj = tmp_path / "ascii.obj"
    ascii_obj.write_text(ASCII_TRIANGLES.format(name="plain"))
    reference = read_mesh([ascii_obj])
    assert np.array_equal(mesh.vertices, reference.vertices) and np.array_equal(mesh.faces, reference.faces)


def test_cornell_box_duplicates_are_dropped_with_a_count(caplog):
    """Story: the Cornell box's relative indices repeat two quads (4 triangles); they baked twice
    over without the warning the README promises. A reversed copy (a two-sided sheet) is kept."""
    from tests.helpers.scenes import asset

    with caplog.at_level(logging.WARNING, logger="aobake"):
        mesh = read_mesh([asset("meshes", "CornellBox-Original.obj")])
    assert len(mesh.faces) == 32 and "dropped 4 duplicate faces" in caplog.text
    caplog.clear()
    v, f = box([0, 0, 0], [1, 1, 1])
    with caplog.at_level(logging.WARNING, logger="aobake"):
        two_sided = from_arrays(v, np.concatenate([f, f[:, ::-1], np.roll(f[:2], 1, axis=1)]))
    assert len(two_sided.faces) == 24 and "dropped 2 duplicate faces" in caplog.text


def test_a_binary_ply_mixing_quads_and_triangles_loads(tmp_path):
    """A valid binary PLY whose faces mix quads and triangles was rejected ("cannot read mesh
    (ValueError: PLY is unexpected length!)", trimesh's fixed-length list reader). Now its
    polygons are fan-triangulated: a unit square as one quad plus a triangle beside it."""
    import struct

    v = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0)]
    faces = [(0, 1, 2, 3), (1, 4, 2)]
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
              b"property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n")
    body = b"".join(struct.pack("<3f", *p) for p in v)
    body += b"".join(struct.pack(f"<B{len(f)}i", len(f), *f) for f in faces)
    (tmp_path / "mixed.ply").write_bytes(header + body)
    mesh = read_mesh([str(tmp_path / "mixed.ply")])
    assert len(mesh.faces) == 3
    cross = np.cross(mesh.vertices[mesh.faces[:, 1]] - mesh.vertices[mesh.faces[:, 0]],
                     mesh.vertices[mesh.faces[:, 2]] - mesh.vertices[mesh.faces[:, 0]])
    assert np.isclose(0.5 * np.linalg.norm(cross, axis=1).sum(), 1.5)  # the square and a half


def test_unique_rows_and_weld_first_are_np_unique():
    """The fast paths of topology (one int64 key per row, one lexsort of positions) give
    np.unique(axis=0)'s rows, first indices, inverse and counts exactly, -0.0 welded to 0.0."""
    from aobake.topology import unique_rows, weld_first

    rng = np.random.default_rng(7)
    for _ in range(20):
        n, k, hi = int(rng.integers(1, 3000)), int(rng.integers(2, 4)), int(rng.integers(1, 40))
        rows = rng.integers(0, hi, (n, k))
        expect = np.unique(rows, axis=0, return_index=True, return_inverse=True, return_counts=True)
        got = unique_rows(rows, return_index=True, return_inverse=True, return_counts=True)
        for a, b in zip(expect, got):
            assert np.array_equal(a.reshape(b.shape), b)
        v = rng.integers(-3, 3, (n, 3)).astype(float) * 0.5
        v[rng.random(n) < 0.2] *= -1.0  # zeros of both signs
        _, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
        f, w = weld_first(v)
        assert np.array_equal(first, f) and np.array_equal(inverse.reshape(-1), w)
    big = np.array([[2**40, 2**40], [0, 1]])  # keys past int64: np.unique itself
    assert np.array_equal(unique_rows(big)[0], np.unique(big, axis=0))
