"""A glTF that comes in goes out as itself plus AO (issue 26): nodes, meshes, materials, textures,
skins and animations kept; occlusionTexture on every material naming the baked UV set; the
input's bytes unchanged; 0 validator errors; and F read through the output's own UV set equal
to a direct trace at the same surface points. Inputs are built by hand (gltf_builder)."""

import hashlib
import logging

import numpy as np
import pygltflib
import pytest
from conftest import asset, gltf_validator_available, point_F, validate_glbs
from gltf_builder import GltfBuilder, quat

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.errors import InputError
from aobake.exchange.gltfasset import expand, flatten, read_asset, scene_nodes
from aobake.exchange.gltfspec import decode_accessor, read_container
from aobake.exchange.images import read_image, write_png8
from aobake.pipeline import bake
from aobake.scenes import quad

COUNTED = ("nodes", "meshes", "materials", "skins", "animations", "cameras", "scenes")


def cup_sides(h: float = 0.25):
    """Five quads (no top) of a cube of half size h on z = 0: (positions, faces, normals, uv0, tile)."""
    sides = []
    for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1), (2, -1)):
        n = sign * np.eye(3)[axis]
        u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
        if sign < 0:
            u, v = v, u
        corner = h * n - h * u - h * v + [0, 0, h]
        sides.append((*quad(corner, 2 * h * u, 2 * h * v, 2), n))
    return sides


def table_cup(path, how: str = "glb", texture_uri: str | None = None, table_tangent=None):
    """Two nodes ('table' a 2 x 2 plane, 'cup' an open box on it under a rotated, scaled parent),
    two textured materials; TEXCOORD_0 overlaps (every side of the cup covers [0, 1]^2),
    TEXCOORD_1 is a lightmap set (table on the left half, cup sides tiled on the right)."""
    b = GltfBuilder()
    png = texture_png(path)
    b.doc.update(images=[], textures=[], materials=[], samplers=[{}])
    for i, name in enumerate(("wood", "glaze")):
        if texture_uri and i == 1:
            b.doc["images"].append({"uri": texture_uri})
        else:
            b.doc["images"].append({"bufferView": b.view(png), "mimeType": "image/png"})
        b.doc["textures"].append({"source": i, "sampler": 0})
        b.doc["materials"].append({"name": name, "pbrMetallicRoughness": {
            "baseColorTexture": {"index": i}, "roughnessFactor": 0.5 + 0.2 * i},
            "extras": {"kind": name}})
    tv, tf, tuv = quad([-1, -1, 0], [2, 0, 0], [0, 2, 0], 4)
    table = primitive(b, tv, tf, np.tile([0, 0, 1.0], (len(tv), 1)), tuv, 0.02 + 0.46 * tuv, 0)
    if table_tangent is not None:
        table["attributes"]["TANGENT"] = b.accessor(np.tile(np.asarray(table_tangent, np.float32), (len(tv), 1)))
    parts = cup_sides()
    offset, pos, faces, nrm, uv0, uv1 = 0, [], [], [], [], []
    for k, (v, f, st, n) in enumerate(parts):
        pos.append(v), faces.append(f + offset), nrm.append(np.tile(n, (len(v), 1))), uv0.append(st)
        uv1.append([0.52 + 0.16 * (k % 3), 0.1 + 0.4 * (k // 3)] + 0.14 * st)
        offset += len(v)
    cup = primitive(b, np.concatenate(pos), np.concatenate(faces), np.concatenate(nrm), np.concatenate(uv0),
                    np.concatenate(uv1), 1)
    b.doc["meshes"] = [{"name": "table", "primitives": [table]}, {"name": "cup", "primitives": [cup]}]
    b.node(mesh=0, name="table", extras={"note": "kept"})
    cup_node = b.node(root=False, mesh=1, name="cup", rotation=quat([0, 0, 1], 30), scale=[0.8, 0.8, 0.8])
    b.node(name="holder", translation=[0.2, -0.1, 0.0], children=[cup_node])
    b.doc["cameras"] = [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.01}}]
    b.node(name="eye", camera=0, translation=[0, -3, 1])
    return b.write(path, how)


def primitive(b: GltfBuilder, v, f, n, uv0, uv1, material) -> dict:
    return {"attributes": {"POSITION": b.accessor(np.asarray(v, np.float32)), "NORMAL": b.accessor(n),
                           "TEXCOORD_0": b.accessor(uv0), "TEXCOORD_1": b.accessor(np.asarray(uv1))},
            "indices": b.accessor(np.asarray(f).reshape(-1), 5125), "material": material}


def texture_png(path) -> bytes:
    name = str(path) + ".tex.png"
    write_png8(name, np.linspace(0, 1, 8 * 8 * 3).reshape(8, 8, 3))
    with open(name, "rb") as f:
        return f.read()


def sha(path) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def doc_of(path) -> dict:
    return read_container(str(path))[0]


def counts(doc: dict) -> dict:
    return {k: len(doc.get(k, [])) for k in COUNTED}


def settings(**kw) -> BakeSettings:
    return BakeSettings(**{"resolution": 128, "samples": 64, "padding": 4, **kw})


def check_round_trip(src, out_glb, tex_coord: int, added_textures: int = 1) -> dict:
    """What every round trip keeps: counts, names, transforms, materials' own fields, occlusion."""
    a, b = doc_of(src), doc_of(out_glb)
    assert counts(a) == counts(b)
    assert len(b.get("textures", [])) == len(a.get("textures", [])) + added_textures
    assert [n.get("name") for n in a["nodes"]] == [n.get("name") for n in b["nodes"]]
    for na, nb in zip(a["nodes"], b["nodes"]):
        for key in ("translation", "rotation", "scale", "matrix", "children", "mesh", "skin", "camera", "extras"):
            assert na.get(key) == nb.get(key), key
    for ma, mb in zip(a.get("materials", []), b["materials"]):
        assert mb["occlusionTexture"]["texCoord"] == tex_coord
        assert contains(mb, {k: v for k, v in ma.items() if k != "occlusionTexture"})
    for ta, tb in zip(a.get("textures", []), b["textures"]):
        assert ta.get("source") == tb.get("source")
    for ma, mb in zip(a["meshes"], b["meshes"]):
        assert len(ma["primitives"]) == len(mb["primitives"])
        for pa, pb in zip(ma["primitives"], mb["primitives"]):
            assert pa.get("material") == pb.get("material")
            assert len(pa.get("targets", [])) == len(pb.get("targets", []))
            assert set(pa["attributes"]) <= set(pb["attributes"])
            assert f"TEXCOORD_{tex_coord}" in pb["attributes"]
    if gltf_validator_available():
        report = validate_glbs([out_glb])[0]
        assert report["errors"] == 0, report["messages"][:5]
    return b


def contains(big, small) -> bool:
    """Every key and value of `small` is in `big` (which may add the spec's defaults, as pygltflib writes)."""
    if isinstance(small, dict):
        return isinstance(big, dict) and all(k in big and contains(big[k], v) for k, v in small.items())
    if isinstance(small, list):
        return isinstance(big, list) and len(big) == len(small) and all(map(contains, big, small))
    return big == small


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
    assert result.atlas.source == "mesh"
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


def asset_buffers(path):
    a = read_asset(str(path))
    return a.doc, a.buffers


def sample_bilinear(F: np.ndarray, uv_gl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """F (R, R), row 0 the top, at glTF UVs (v down): bilinear values and the spread of the 4 texels."""
    r = F.shape[0]
    x, y = uv_gl[:, 0] * r - 0.5, uv_gl[:, 1] * r - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    x0, y0 = np.clip(x0, 0, r - 2), np.clip(y0, 0, r - 2)
    q = np.stack([F[y0, x0], F[y0, x0 + 1], F[y0 + 1, x0], F[y0 + 1, x0 + 1]])
    value = (q[0] * (1 - fx) + q[1] * fx) * (1 - fy) + (q[2] * (1 - fx) + q[3] * fx) * fy
    return value, q.max(axis=0) - q.min(axis=0)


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
    direct, _ = point_F(result.mesh, points, samples=ref_samples)
    # a texel's F is a mean of `samples` binary visibilities; the point lies among its 4 texels
    tol = 4 * np.hypot(0.5 / np.sqrt(samples), 0.5 / np.sqrt(ref_samples)) + spread + 1 / 65535
    assert (np.abs(baked - direct) <= tol).all(), np.abs(baked - direct).max()
    assert direct.min() < 0.9  # the cup shadows the table: the comparison is not of ones


def test_keep_names_the_primitives_without_the_set(tmp_path):
    b = GltfBuilder()
    v, f, uv = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    b.mesh(v, f, uv=uv)
    b.mesh(v + [0, 0, 1], f)
    b.node(mesh=0, name="lid")
    b.node(mesh=1, name="bare")
    path = b.write(tmp_path / "two.glb")
    with pytest.raises(InputError, match=r"missing on 1 of 2 primitives \(node 1 \(bare\) mesh 1 primitive 0"):
        bake([str(path)], settings(uv="keep"))
    with pytest.raises(InputError, match="TEXCOORD_3 missing on 2 of 2"):
        bake([str(path)], settings(uv="keep", uv_set=3))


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


def test_fox_keeps_its_skin_animations_and_texture(tmp_path):
    src = asset("animated", "Fox.glb")
    before = sha(src)
    result = bake_folder([str(src)], str(tmp_path / "out"), settings(uv="xatlas", samples=16, bent_space="both"))
    assert sha(src) == before
    out = check_round_trip(src, result.files["glb"], 1)
    a = doc_of(src)
    assert out["skins"] == a["skins"] and len(out["animations"]) == 3
    prim = out["meshes"][0]["primitives"][0]
    assert {"JOINTS_0", "WEIGHTS_0", "TEXCOORD_0", "TEXCOORD_1"} <= set(prim["attributes"])
    assert "TANGENT" not in prim["attributes"]  # the Fox has no NORMAL: a client makes both, flat
    assert out["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["index"] == 0
    assert contains(out["animations"], a["animations"])


def test_tangent_added_where_missing_and_kept_where_present(tmp_path):
    src = table_cup(tmp_path / "tc.glb")
    result = bake_folder([str(src)], str(tmp_path / "out"), settings(uv_set=1, bent_space="both"))
    out, buffers = asset_buffers(result.files["glb"])
    for mesh in out["meshes"]:
        prim = mesh["primitives"][0]
        t = decode_accessor(out, buffers, prim["attributes"]["TANGENT"])
        n = decode_accessor(out, buffers, prim["attributes"]["NORMAL"])
        assert np.allclose(np.linalg.norm(t[:, :3], axis=1), 1, atol=1e-5)
        assert np.abs((t[:, :3] * n).sum(1)).max() < 1e-5 and set(np.unique(t[:, 3])) <= {-1.0, 1.0}
    check_round_trip(src, result.files["glb"], 1)
    morph = asset("animated", "AnimatedMorphCube.gltf")
    result = bake_folder([str(morph)], str(tmp_path / "morph"), settings(bent_space="both", samples=16))
    a, a_buf = asset_buffers(morph)
    b, b_buf = asset_buffers(result.files["glb"])
    check_round_trip(morph, result.files["glb"], 0)
    pa, pb = a["meshes"][0]["primitives"][0], b["meshes"][0]["primitives"][0]
    old = {k: decode_accessor(a, a_buf, i) for k, i in pa["attributes"].items()}
    new = {k: decode_accessor(b, b_buf, i) for k, i in pb["attributes"].items()}
    for i in range(len(new["POSITION"])):  # the file's TANGENT, per vertex, through the split
        match = np.flatnonzero(np.all(old["POSITION"] == new["POSITION"][i], axis=1) &
                               np.all(old["NORMAL"] == new["NORMAL"][i], axis=1))
        assert np.any(np.all(old["TANGENT"][match] == new["TANGENT"][i], axis=1))
    for ta, tb in zip(pa["targets"], pb["targets"]):
        assert set(ta) == set(tb)


@pytest.mark.parametrize("name", ["Fox.glb", "AnimatedMorphCube.gltf"])
def test_bake_anim_writes_the_asset_itself(tmp_path, name):
    from aobake.anim.bake import bake_keyframes
    from aobake.anim.sources import open_source

    src = asset("animated", name)
    before = sha(src)
    result = bake_keyframes(open_source([str(src)]), str(tmp_path / "anim"),
                            settings(resolution=64, samples=8), keyframes=2)
    assert sha(src) == before
    glb = result.files["glb"]
    out = check_round_trip(src, glb, 0)
    a = doc_of(src)
    assert contains(out["animations"], a["animations"]) and out.get("skins") == a.get("skins")
    assert json_targets(out) == json_targets(a)


def json_targets(doc) -> list:
    """The morph target attribute names of every primitive (their accessors are copied along a split)."""
    return [[sorted(t) for t in p.get("targets", [])] for m in doc["meshes"] for p in m["primitives"]]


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


def test_tangent_space_B_is_in_the_assets_own_frame(tmp_path):
    """The table's TANGENT is +y (MikkTSpace would give +x, along u): with N = +z and w = 1 the
    bitangent is N x T = -x, so tangent-space B = (B_y, -B_x, B_z) on the table's texels."""
    src = table_cup(tmp_path / "tc.glb", table_tangent=[0, 1, 0, 1])
    result = bake_folder([str(src)], str(tmp_path / "out"), settings(uv_set=1, bent_space="both", samples=16))
    texels = result.texels
    on_table = (result.asset.face_piece[texels.face] == 0) & (texels.normal[:, 2] > 0.999)
    where = texels.texel[on_table]
    B = result.maps.B.reshape(-1, 3)[where]
    Bt = result.Bt.reshape(-1, 3)[where]
    assert (np.abs(B[:, :2]).sum(1) > 0.05).sum() > 20  # B leans off the normal there: the frames differ
    assert np.allclose(Bt, np.column_stack([B[:, 1], -B[:, 0], B[:, 2]]), atol=2e-3)
    out, buffers = asset_buffers(result.files["glb"])
    t = decode_accessor(out, buffers, out["meshes"][0]["primitives"][0]["attributes"]["TANGENT"])
    assert np.array_equal(t, np.tile([0, 1, 0, 1], (len(t), 1)))  # the file's TANGENT is not replaced


def test_new_set_keeps_every_primitives_sets_contiguous(tmp_path):
    """One primitive has TEXCOORD_0, the other none: the atlas goes to TEXCOORD_1 of both, and the
    bare one's TEXCOORD_0 takes the atlas too (glTF wants sets numbered from 0 without gaps)."""
    b = GltfBuilder()
    v, f, uv = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    b.mesh(v, f, uv=uv)
    b.mesh(v + [0, 0, 0.5], f)
    b.node(mesh=0, name="floor")
    b.node(mesh=1, name="roof")
    path = b.write(tmp_path / "two.glb")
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
    assert r.exit_code == 2 and "scene_F.png: the bake's scene.* files" in r.output
    r = CliRunner().invoke(main, ["bake", str(gltf), "-o", str(sub), "--name", "other", "-r", "16", "-s", "4"])
    assert r.exit_code == 0, r.output  # other names beside the input are fine
