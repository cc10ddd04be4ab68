"""The glTF round trip of animated and tangent-framed assets (issue 26): skins, animations and
morph targets kept by bake and bake-anim; TANGENT added only where missing; tangent-space B in
the asset's own frame."""

import numpy as np
import pytest

from aobake.batch import bake_folder
from aobake.exchange.gltfspec import decode_accessor
from tests.helpers.gltf_roundtrip import (
    asset_buffers,
    check_round_trip,
    contains,
    doc_of,
    json_targets,
    settings,
    sha,
    table_cup,
)
from tests.helpers.scenes import asset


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
    from aobake.anim.keyfile import write_keyframe_bake
    from aobake.anim.sources import open_source

    src = asset("animated", name)
    before = sha(src)
    result = write_keyframe_bake(str(tmp_path / "anim"), bake_keyframes(
        open_source([str(src)]), settings(resolution=64, samples=8), keyframes=2))
    assert sha(src) == before
    glb = result.files["glb"]
    out = check_round_trip(src, glb, 0)
    a = doc_of(src)
    assert contains(out["animations"], a["animations"]) and out.get("skins") == a.get("skins")
    assert json_targets(out) == json_targets(a)


def test_tangent_space_B_is_in_the_assets_own_frame(tmp_path):
    """The table's TANGENT is +y (MikkTSpace would give +x, along u): with N = +z and w = 1 the
    bitangent is N x T = -x, so tangent-space B = (B_y, -B_x, B_z) on the table's texels."""
    src = table_cup(tmp_path / "tc.glb", table_tangent=[0, 1, 0, 1])
    result = bake_folder([str(src)], str(tmp_path / "out"), settings(uv_set=1, bent_space="both", samples=16))
    texels = result.bake.texels
    on_table = (result.bake.asset.face_piece[texels.face] == 0) & (texels.normal[:, 2] > 0.999)
    where = texels.texel[on_table]
    B = result.bake.maps.B.reshape(-1, 3)[where]
    Bt = result.bake.Bt.reshape(-1, 3)[where]
    assert (np.abs(B[:, :2]).sum(1) > 0.05).sum() > 20  # B leans off the normal there: the frames differ
    assert np.allclose(Bt, np.column_stack([B[:, 1], -B[:, 0], B[:, 2]]), atol=2e-3)
    out, buffers = asset_buffers(result.files["glb"])
    t = decode_accessor(out, buffers, out["meshes"][0]["primitives"][0]["attributes"]["TANGENT"])
    assert np.array_equal(t, np.tile([0, 1, 0, 1], (len(t), 1)))  # the file's TANGENT is not replaced
