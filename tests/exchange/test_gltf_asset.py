"""A glTF that comes in goes out as itself plus AO (issue 26): nodes, meshes, materials, textures,
skins and animations kept; occlusionTexture on every material naming the baked UV set; the
input's bytes unchanged; 0 validator errors; and F read through the output's own UV set equal
to a direct trace at the same surface points. Inputs are built by hand (gltf_builder)."""

import logging

import numpy as np
import pygltflib
import pytest

from aobake.batch import bake_folder
from aobake.errors import InputError
from aobake.exchange.gltfasset import expand, flatten, read_asset, scene_nodes
from aobake.exchange.gltfspec import decode_accessor
from aobake.exchange.images import read_image
from aobake.pipeline import bake
from aobake.scenes import quad
from tests.helpers.gltf_builder import GltfBuilder
from tests.helpers.gltf_roundtrip import (
    asset_buffers,
    check_round_trip,
    doc_of,
    sample_bilinear,
    settings,
    sha,
    table_cup,
    texture_png,
)
from tests.helpers.scenes import gltf_validator_available, point_F, validate_glbs


def quad_and_bare_quad(path, names: tuple[str, str], lift: float):
    """A GLB of a unit quad with TEXCOORD_0 and the same quad `lift` above it with no UV set, as
    nodes named `names`."""
    b = GltfBuilder()
    v, f, uv = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    b.mesh(v, f, uv=uv)
    b.mesh(v + [0, 0, lift], f)
    b.node(mesh=0, name=names[0])
    b.node(mesh=1, name=names[1])
    return b.write(path)


def test_scene_nodes_compose_parent_transforms(tmp_path):
    doc = doc_of(table_cup(tmp_path / "tc.glb"))
    world = dict(scene_nodes(doc))
    cup = world[1]  # holder (translate) @ cup (rotate 30 degrees, scale 0.8)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    expect = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) * 0.8
    assert np.allclose(cup[:3, :3], expect) and np.allclose(cup[:3, 3], [0.2, -0.1, 0])
    assert sorted(world) == [0, 1, 2, 3]


def test_expand_strips_and_fans_follow_the_spec():
    idx = np.arange(5)
    assert expand(idx, 5).tolist() == [[0, 1, 2], [1, 3, 2], [2, 3, 4]]
    assert expand(idx, 6).tolist() == [[1, 2, 0], [2, 3, 0], [3, 4, 0]]


def test_flatten_maps_every_face_back_to_its_primitive(tmp_path):
    a = read_asset(str(table_cup(tmp_path / "tc.glb")))
    flat = flatten(a, 1)
    assert flat.uv_set == 1 and len(a.pieces) == 2
    for f in range(0, len(flat.mesh.faces), 7):
        piece = a.pieces[flat.face_piece[f]]
        local = piece.triangles[flat.face_tri[f]]
        world = piece.positions[local] @ piece.world[:3, :3].T + piece.world[:3, 3]
        assert np.allclose(world, flat.mesh.vertices[flat.mesh.faces[f]])
    v = flat.vertex_local
    assert np.allclose(flat.mesh.uv[:, 0], np.concatenate([p.uvs[1][:, 0] for p in a.pieces])[
        v + np.where(flat.vertex_piece == 1, len(a.pieces[0].positions), 0)])


def test_lightmap_set_is_baked_as_it_is(tmp_path, caplog):
    src = table_cup(tmp_path / "tc.glb")
    before = sha(src)
    with caplog.at_level(logging.INFO, logger="aobake"):
        result = bake_folder([str(src)], str(tmp_path / "out"), settings(uv_set=1, uv="keep"))
    assert sha(src) == before
    assert result.bake.atlas.source == "mesh"
    out = check_round_trip(src, result.files["glb"], 1)
    a = doc_of(src)
    assert out["meshes"][1]["primitives"][0]["attributes"] == a["meshes"][1]["primitives"][0]["attributes"]
    assert result.manifest["gltf_asset"]["new_set"] is False


def test_overlapping_set_warns_and_becomes_a_new_set(tmp_path, caplog):
    src = table_cup(tmp_path / "tc.gltf", how="bin", texture_uri="glaze.png")
    (tmp_path / "glaze.png").write_bytes(texture_png(tmp_path / "g"))
    files = {p.name: sha(p) for p in tmp_path.iterdir() if p.is_file()}
    with caplog.at_level(logging.INFO, logger="aobake"):
        result = bake_folder([str(src)], str(tmp_path / "out"), settings())
    assert {p.name: sha(p) for p in tmp_path.iterdir() if p.is_file() and p.name in files} == files
    warned = [r for r in caplog.records if r.levelno == logging.WARNING and "TEXCOORD_0" in r.getMessage()]
    assert warned and "overlap" in warned[0].getMessage() and "TEXCOORD_2" in warned[0].getMessage()
    check_round_trip(src, result.files["glb"], 2)
    # the image named by URI is embedded byte for byte
    gltf = pygltflib.GLTF2().load(result.files["glb"])
    blob = gltf.binary_blob()
    view = gltf.bufferViews[gltf.images[1].bufferView]
    assert blob[view.byteOffset:view.byteOffset + view.byteLength] == (tmp_path / "glaze.png").read_bytes()
    # TEXCOORD_0 and _1 kept per vertex through the split
    a, buffers = asset_buffers(src)
    b, b_buffers = asset_buffers(result.files["glb"])
    for m in range(2):
        pa, pb = a["meshes"][m]["primitives"][0], b["meshes"][m]["primitives"][0]
        for key in ("TEXCOORD_0", "TEXCOORD_1", "NORMAL"):
            old = decode_accessor(a, buffers, pa["attributes"][key])
            new = decode_accessor(b, b_buffers, pb["attributes"][key])
            pos_old = decode_accessor(a, buffers, pa["attributes"]["POSITION"])
            pos_new = decode_accessor(b, b_buffers, pb["attributes"]["POSITION"])
            for i in range(0, len(new), 5):  # each new vertex holds the values of an old one at its position
                match = np.flatnonzero(np.all(pos_old == pos_new[i], axis=1))
                assert np.any(np.all(old[match] == new[i], axis=1))


@pytest.mark.parametrize("uv_set, uv", [(1, "keep"), (0, "auto")])
def test_F_through_the_output_uv_set_matches_a_direct_trace(tmp_path, uv_set, uv):
    src = table_cup(tmp_path / "tc.glb")
    samples, ref_samples = 256, 1024
    result = bake_folder([str(src)], str(tmp_path / "out"), settings(uv_set=uv_set, uv=uv, samples=samples))
    out = read_asset(result.files["glb"])
    tex_coord = out.doc["materials"][0]["occlusionTexture"]["texCoord"]
    image = out.doc["images"][out.doc["textures"][out.doc["materials"][0]["occlusionTexture"]["index"]]["source"]]
    view = out.doc["bufferViews"][image["bufferView"]]
    png = tmp_path / "embedded.png"
    png.write_bytes(out.buffers[0][view.get("byteOffset", 0):view.get("byteOffset", 0) + view["byteLength"]])
    F = read_image(str(png))[0][..., 0]
    rng = np.random.default_rng(3)
    points, uvs = [], []
    for piece in out.pieces:
        tri = piece.triangles[rng.integers(0, len(piece.triangles), 40)]
        w = rng.dirichlet([4, 4, 4], len(tri))[:, :, None]  # inside the triangles, away from their edges
        local = (piece.positions[tri] * w).sum(1)
        points.append(local @ piece.world[:3, :3].T + piece.world[:3, 3])
        uvs.append((piece.uvs[tex_coord][tri] * w).sum(1))
    points, uvs = np.concatenate(points), np.concatenate(uvs)
    baked, spread = sample_bilinear(F, uvs)
    direct, _ = point_F(result.bake.mesh, points, samples=ref_samples)
    # a texel's F is a mean of `samples` binary visibilities; the point lies among its 4 texels
    tol = 4 * np.hypot(0.5 / np.sqrt(samples), 0.5 / np.sqrt(ref_samples)) + spread + 1 / 65535
    assert (np.abs(baked - direct) <= tol).all(), np.abs(baked - direct).max()
    assert direct.min() < 0.9  # the cup shadows the table: the comparison is not of ones


def test_keep_names_the_primitives_without_the_set(tmp_path):
    path = quad_and_bare_quad(tmp_path / "two.glb", ("lid", "bare"), 1.0)
    with pytest.raises(InputError, match=r"missing on 1 of 2 primitives \(node 1 \(bare\) mesh 1 primitive 0"):
        bake([str(path)], settings(uv="keep"))
    with pytest.raises(InputError, match="TEXCOORD_3 missing on 2 of 2"):
        bake([str(path)], settings(uv="keep", uv_set=3))


def test_keep_bakes_a_set_with_some_faces_without_uv_area(tmp_path, caplog):
    """--uv keep on a glTF whose set gives a few faces no UV area (a disk above a floor, its UVs
    at one point) was refused ("2 faces have zero area"), while any other mesh under --uv keep
    bakes and warns (unwrap.make_atlas): now the glTF does the same, and F at the floor's centre
    under the disk is the disk's view factor (4 sigma of the binomial estimator)."""
    from tests.helpers.uvscenes import disk_F, disk_part, square_part, write_material_gltf

    src = write_material_gltf(tmp_path / "floor.glb", {"floor": [square_part(-1, -1, 2), disk_part(0, 0, 0.5, 0.5)]})
    samples = 256
    with caplog.at_level(logging.WARNING, logger="aobake"):
        result = bake([src], settings(uv="keep", samples=samples, resolution=32))
    assert "256 of 258 faces have no area in the file's atlas" in caplog.text
    F = result.maps.F
    centre = F[15:17, 15:17].mean()  # the 4 texels around the floor's centre (uv 0.5, 0.5)
    expected = disk_F(np.hypot(1 / 32, 1 / 32), 0.5, 0.5)  # texel centres 1/32 off the centre, in x and y
    assert abs(centre - expected) < 4 * np.sqrt(expected * (1 - expected) / (4 * samples))


def test_sparse_positions_bake_their_true_shape(tmp_path):
    """SimpleSparseAccessor's layout: a strip of 14 vertices, 3 of them lifted by sparse values."""
    b = GltfBuilder()
    base = np.array([[x, y, 0] for y in (0, 1) for x in range(7)], np.float32)
    iv = b.view(base.tobytes())
    pos = b._accessor(iv, 0, 5126, 14, 3, sparse={
        "count": 3, "indices": {"bufferView": b.view(np.array([8, 10, 12], "<u2").tobytes()), "componentType": 5123},
        "values": {"bufferView": b.view(np.array([[1, 2, 0], [3, 3, 0], [5, 4, 0]], "<f4").tobytes())}})
    faces = np.array([[i, i + 1, i + 8] for i in range(6)] + [[i, i + 8, i + 7] for i in range(6)])
    indices = b.accessor(faces.ravel(), 5125)
    b.doc["meshes"].append({"primitives": [{"attributes": {"POSITION": pos}, "indices": indices}]})
    b.node(mesh=0)
    path = b.write(tmp_path / "sparse.glb")
    assert flatten(read_asset(str(path))).mesh.bounds[1].tolist() == [6, 4, 0]
    result = bake_folder([str(path)], str(tmp_path / "out"), settings(resolution=64, samples=8))
    out = doc_of(result.files["glb"])
    assert out["accessors"][out["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["max"][1] == 4


def test_missing_image_is_named_before_the_bake(tmp_path):
    src = table_cup(tmp_path / "tc.gltf", how="bin", texture_uri="nowhere.png")
    with pytest.raises(InputError, match=r"tc.gltf: cannot read image nowhere.png"):
        bake([str(src)], settings())


def test_uv_set_outside_an_asset_bake_is_said(tmp_path, caplog):
    v, f, uv = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    path = tmp_path / "q.obj"
    path.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v) + "".join(f"f {a+1} {b+1} {c+1}\n" for a, b, c in f))
    with caplog.at_level(logging.WARNING, logger="aobake"):
        bake([str(path)], settings(uv_set=1, resolution=32, samples=4))
    assert any("--uv-set 1 applies to a single glTF" in r.getMessage() for r in caplog.records)


def test_new_set_keeps_every_primitives_sets_contiguous(tmp_path):
    """One primitive has TEXCOORD_0, the other none: the atlas goes to TEXCOORD_1 of both, and the
    bare one's TEXCOORD_0 takes the atlas too (glTF wants sets numbered from 0 without gaps)."""
    path = quad_and_bare_quad(tmp_path / "two.glb", ("floor", "roof"), 0.5)
    result = bake_folder([str(path)], str(tmp_path / "out"), settings(samples=16))
    out, buffers = asset_buffers(result.files["glb"])
    first, second = (m["primitives"][0]["attributes"] for m in out["meshes"])
    assert {"TEXCOORD_0", "TEXCOORD_1"} <= set(first) and {"TEXCOORD_0", "TEXCOORD_1"} <= set(second)
    assert np.array_equal(decode_accessor(out, buffers, second["TEXCOORD_0"]),
                          decode_accessor(out, buffers, second["TEXCOORD_1"]))
    a, a_buf = asset_buffers(path)
    assert np.allclose(np.unique(decode_accessor(out, buffers, first["TEXCOORD_0"]), axis=0),
                       np.unique(decode_accessor(a, a_buf, a["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]),
                                 axis=0))
    assert all(m["occlusionTexture"]["texCoord"] == 1 for m in out["materials"])
    if gltf_validator_available():
        assert validate_glbs([result.files["glb"]])[0]["errors"] == 0


def test_a_bake_beside_its_input_never_replaces_it(tmp_path):
    """`aobake bake tc.glb -o .` wrote NAME.glb over tc.glb itself; an image a .gltf names is an
    input too (here one called like the bake's NAME_F.png)."""
    from click.testing import CliRunner

    from aobake.cli import main

    src = table_cup(tmp_path / "tc.glb")
    before = sha(src)
    r = CliRunner().invoke(main, ["bake", str(src), "-o", str(tmp_path), "-r", "16", "-s", "4"])
    assert r.exit_code == 2 and "would replace this input" in r.output and sha(src) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tc.glb", "tc.glb.tex.png"]
    sub = tmp_path / "sub"
    sub.mkdir()
    gltf = table_cup(sub / "scene.gltf", how="bin", texture_uri="scene_F.png")
    (sub / "scene_F.png").write_bytes(texture_png(sub / "t"))
    r = CliRunner().invoke(main, ["bake", str(gltf), "-o", str(sub), "-r", "16", "-s", "4"])
    assert r.exit_code == 2 and "scene_F.png: the output files scene_*" in r.output
    r = CliRunner().invoke(main, ["bake", str(gltf), "-o", str(sub), "--name", "other", "-r", "16", "-s", "4"])
    assert r.exit_code == 0, r.output  # other names beside the input are fine


def test_a_mesh_outside_the_scene_keeps_its_shared_material_as_it_was(tmp_path):
    """Found on bevy's AlienCake/cakeBirthday.glb (29 validator errors): meshes no node of the
    scene instances shared the baked meshes' materials, so the occlusionTexture on a new
    TEXCOORD_1 was read by primitives that have no TEXCOORD_1. The unbaked ones now point at a
    copy of the material as it was; the baked one keeps the material's index."""
    b = GltfBuilder()
    v, f, uv = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    uv = uv * 3.0 - 1.0  # a tiling set (outside [0, 1] on every face): the bake unwraps a new set
    b.mesh(v, f, uv=uv)
    b.mesh(v + [0, 0, 0.5], f, uv=uv)
    b.doc["materials"] = [{"name": "paint", "pbrMetallicRoughness": {"roughnessFactor": 0.25}}]
    for mesh in b.doc["meshes"]:
        mesh["primitives"][0]["material"] = 0
    b.node(mesh=0, name="floor")  # mesh 1 is in no scene
    path = b.write(tmp_path / "spare.glb")
    result = bake_folder([str(path)], str(tmp_path / "out"), settings(samples=16, uv="xatlas"))
    out, _ = asset_buffers(result.files["glb"])
    baked, spare = (m["primitives"][0] for m in out["meshes"])
    assert baked["material"] == 0 and "TEXCOORD_1" in baked["attributes"]
    assert out["materials"][0]["occlusionTexture"]["texCoord"] == 1
    assert "TEXCOORD_1" not in spare["attributes"]
    copy = out["materials"][spare["material"]]
    assert spare["material"] == 1 and "occlusionTexture" not in copy
    assert copy["name"] == "paint" and copy["pbrMetallicRoughness"]["roughnessFactor"] == 0.25
    if gltf_validator_available():
        assert validate_glbs([result.files["glb"]])[0]["errors"] == 0
