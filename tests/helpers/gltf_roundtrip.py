"""Assets for the glTF round-trip tests, built by hand (gltf_builder), and the checks every round
trip must pass: counts, names, transforms, materials' own fields, occlusionTexture, the validator."""

import hashlib

import numpy as np

from aobake.config import BakeSettings
from aobake.exchange.gltfasset import read_asset
from aobake.exchange.gltfspec import read_container
from aobake.exchange.images import write_png8
from aobake.scenes import quad
from tests.helpers.gltf_builder import GltfBuilder, quat
from tests.helpers.scenes import gltf_validator_available, validate_glbs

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


def json_targets(doc) -> list:
    """The morph target attribute names of every primitive (their accessors are copied along a split)."""
    return [[sorted(t) for t in p.get("targets", [])] for m in doc["meshes"] for p in m["primitives"]]
