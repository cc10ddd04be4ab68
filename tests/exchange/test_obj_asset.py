"""Issue 26.3: the OBJ/MTL a bake writes keeps the input's groups, materials and their maps."""

import hashlib
import os

import numpy as np

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.exchange.objasset import read_obj_input, triangle_keys
from tests.helpers.scenes import asset

SMALL = {"resolution": 64, "samples": 16, "padding": 2}


def face_states(path) -> dict:
    """{triangle key: (o, g, s, usemtl)} of every triangle of an OBJ."""
    source = read_obj_input(str(path))
    return {key: source.states[source.tri_state[t]] for key, t in source.keys.items()}


def mtl_blocks(text: str) -> dict:
    """{material: [its statements, stripped, comments and blank lines left out]}."""
    blocks: dict = {}
    current = None
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("newmtl "):
            current = line[7:].strip()
            blocks[current] = []
        elif current is not None:
            blocks[current].append(line)
    return blocks


def sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def test_cornell_box_keeps_its_groups_and_materials(tmp_path):
    """CornellBox-Original.obj came out as one `usemtl aobake` group: every face now carries the
    `g` and `usemtl` it had, and each material keeps every statement of the input's MTL, plus F
    as map_Ka."""
    src = asset("meshes", "CornellBox-Original.obj")
    before = sha(src), sha(src.with_suffix(".mtl"))
    res = bake_folder([str(src)], str(tmp_path / "out"), BakeSettings(**SMALL))
    given, got = face_states(src), face_states(res.files["obj"])
    assert set(got) <= set(given) and len(got) == len(res.bake.mesh.faces)
    assert all(got[k][1:] == given[k][1:] for k in got)  # g, s, usemtl (o: none in the file)
    assert len({s[3] for s in got.values()}) == 8
    a = mtl_blocks(src.with_suffix(".mtl").read_text())
    b = mtl_blocks(open(res.files["mtl"]).read())
    assert set(a) == set(b) == {s[3] for s in given.values()}
    for material, lines in a.items():
        assert b[material] == lines + [f"map_Ka {res.bake.name}_F.png"], material
    assert (sha(src), sha(src.with_suffix(".mtl"))) == before


def textured_obj(folder):
    """Two quads, materials 'red' (map_Kd with options, map_Bump, a map_Ka of its own) and 'blue'
    (map_Kd in a subfolder), one triangle with no material; the MTL and maps beside the OBJ."""
    os.makedirs(folder / "tex", exist_ok=True)
    (folder / "tex" / "blue map.png").write_bytes(b"not read")
    (folder / "red.png").write_bytes(b"not read")
    (folder / "bump.png").write_bytes(b"not read")
    (folder / "scene.mtl").write_text(
        "newmtl red\nKd 1 0 0\nNs 20\nmap_Kd -s 2 2 1 -o 0.5 0.5 red.png\nmap_Bump -bm 0.5 bump.png\n"
        "map_Ka red.png\n\nnewmtl blue\nKd 0 0 1\nmap_Kd tex/blue map.png\n")
    (folder / "scene.obj").write_text(
        "mtllib scene.mtl\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\nv 0 0 1\n"
        "vt 0.1 0.1\nvt 0.45 0.1\nvt 0.45 0.45\nvt 0.1 0.45\nvt 0.9 0.1\nvt 0.9 0.45\n"
        "vt 0.55 0.55\nvt 0.9 0.55\nvt 0.55 0.9\n"
        "o part\nf 1/7 2/8 7/9\n"
        "g left\nusemtl red\nf 1/1 2/2 3/3 4/4\n"
        "g right\nusemtl blue\nf 2/2 5/5 6/6 3/3\n")
    return folder / "scene.obj"


def test_maps_are_repointed_to_the_inputs_files(tmp_path):
    """Map paths are rewritten relative to the output folder (options kept), name the input's
    files (nothing copied), F takes map_ao where the material has its own map_Ka, and faces of no
    material take 'aobake' with the preview as their diffuse map."""
    src = textured_obj(tmp_path / "assets" / "room")
    before = {p: sha(p) for p in (src, src.with_suffix(".mtl"))}
    out = tmp_path / "bakes" / "deep"
    res = bake_folder([str(src)], str(out), BakeSettings(**SMALL, uv="keep"))
    blocks = mtl_blocks(open(res.files["mtl"]).read())
    red, blue = blocks["red"], blocks["blue"]
    assert red[:2] == ["Kd 1 0 0", "Ns 20"] and red[-1] == "map_ao scene_F.png"
    assert red[2].startswith("map_Kd -s 2 2 1 -o 0.5 0.5 ") and red[3].startswith("map_Bump -bm 0.5 ")
    assert blue == ["Kd 0 0 1", f"map_Kd {os.path.relpath(src.parent / 'tex' / 'blue map.png', out)}",
                    "map_Ka scene_F.png"]
    for line, name in ((red[2], "red.png"), (red[3], "bump.png"), (red[4], "red.png")):
        path = line.split()[-1]
        assert not os.path.isabs(path) and os.path.samefile(out / path, src.parent / name)
    assert blocks["aobake"] == ["Kd 1 1 1", "Ka 1 1 1", "map_Kd scene_F_preview.png", "map_Ka scene_F.png"]
    assert sorted(os.listdir(out)) == sorted(os.path.basename(f) for f in res.files.values())  # no map copied
    states = face_states(res.files["obj"])
    by_material: dict = {}
    for o, g, _, material in states.values():
        by_material.setdefault(material, set()).add((o, g))
    assert by_material == {"aobake": {("part", None)}, "red": {("part", "left")}, "blue": {("part", "right")}}
    assert {p: sha(p) for p in before} == before


def test_uv_keep_writes_the_inputs_uvs_and_auto_the_atlas(tmp_path):
    """OBJ has one UV set: NAME.obj's vt are the input's under --uv keep, aobake's atlas where it
    unwrapped (the docs say so)."""
    src = textured_obj(tmp_path / "in")
    given = read_obj_input(str(src))
    for uv in ("keep", "xatlas"):
        res = bake_folder([str(src)], str(tmp_path / uv), BakeSettings(**SMALL, uv=uv))
        text = open(res.files["obj"]).read().splitlines()
        vt = np.array([[float(x) for x in line.split()[1:]] for line in text if line.startswith("vt ")])
        inputs_uv = np.array([[0.1, 0.1], [0.45, 0.1], [0.45, 0.45], [0.1, 0.45], [0.9, 0.1], [0.9, 0.45],
                              [0.55, 0.55], [0.9, 0.55], [0.55, 0.9]])
        same = all(np.isclose(inputs_uv, t, atol=1e-12).all(axis=1).any() for t in vt)
        assert same == (uv == "keep"), uv
    assert len(given.keys) == 5


def test_triangle_keys_ignore_order_winding_and_signed_zero():
    t = np.array([[[0.0, 1, 2], [3, 4, 5], [-0.0, 7, 8]]])
    assert triangle_keys(t) == triangle_keys(t[:, ::-1])
    assert triangle_keys(t) == triangle_keys(np.array([[[0.0, 7, 8], [3, 4, 5], [0.0, 1, 2]]]))
    moved = t.copy()
    moved[0, 0, 2] += 1e-12
    assert triangle_keys(t) != triangle_keys(moved)


def test_a_missing_mtl_keeps_its_materials_with_F_alone(tmp_path):
    """mtllib names a file that is not there: the bake goes on (trimesh reads the OBJ without
    it); each material the faces name still gets a block, F as map_Ka."""
    (tmp_path / "m.obj").write_text("mtllib gone.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                                    "g top\nusemtl paint\nf 1 2 3\nf 1 3 4\n")
    res = bake_folder([str(tmp_path / "m.obj")], str(tmp_path / "out"), BakeSettings(**SMALL))
    text = open(res.files["mtl"]).read()
    assert "# gone.mtl: cannot be read" in text and mtl_blocks(text) == {"paint": ["map_Ka m_F.png"]}
    assert {s[1:] for s in face_states(res.files["obj"]).values()} == {("top", None, "paint")}


def stacked_objects_obj(path) -> str:
    """`o Floor` (material a, one quad) and `o Hero` (material b, two quads stacked on its UVs), every
    quad's UVs filling [0, 1]^2: the texture-set check reads the materials and, b being stacked on
    itself, the bake is one set, unwrapped, which --texel-density weights by the objects."""
    lines = []
    for k, (obj, material) in enumerate((("Floor", "a"), ("Hero", "b"), (None, None))):
        lines += [f"o {obj}", f"usemtl {material}"] if obj else []
        x = 3.0 * k
        lines += [f"v {x} 0 0", f"v {x + 1} 0 0", f"v {x + 1} 1 0", f"v {x} 1 0"]
        lines += ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
        lines += ["f " + " ".join(f"{4 * k + i}/{4 * k + i}" for i in tri) for tri in ((1, 2, 3), (1, 3, 4))]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return str(path)


def test_an_obj_is_parsed_once_for_its_materials_objects_and_layout(tmp_path, monkeypatch):
    """The texture-set check (`usemtl`), --texel-density's objects (`o`) and NAME.obj's layout
    each ask read_obj_input; the file's text is read once while it stays as it is, and again
    once it changes."""
    from aobake.exchange import objasset

    src = stacked_objects_obj(tmp_path / "room.obj")
    reads = []
    real = objasset.read_text
    monkeypatch.setattr(objasset, "read_text", lambda path: reads.append(path) or real(path))
    s = BakeSettings(resolution=32, samples=4, padding=1, quiet=True, use_cache=False, texel_density=("Floor=4",))
    result = bake_folder([src], str(tmp_path / "out"), s)
    assert "texture_sets" not in result.manifest and result.manifest["atlas"]["source"] == "xatlas"
    assert sorted(n.split()[0] for n in result.manifest["atlas"]["texel_density"]) == ["Floor", "Hero"]
    assert "usemtl b" in (tmp_path / "out" / "room.obj").read_text()  # the layout read the statements
    assert reads == [src]
    with open(src, "a") as f:  # another size (and mtime): parsed again, with the new statement
        f.write("o Extra\n")
    assert ("Extra", None, None, "b") in read_obj_input(src).states and reads == [src, src]


def test_an_obj_s_geometry_is_read_once_for_its_mesh_and_its_parts(tmp_path, monkeypatch):
    """read_mesh and then mesh_parts (--texel-density NAME=D's parts) each read the file's
    triangles: trimesh parsed it twice. Now once while the file stays as it is, again once it
    changes; the kept pieces are read-only."""
    from aobake.exchange import meshfile

    src = stacked_objects_obj(tmp_path / "room.obj")
    meshfile.forget_reads()
    parses = []
    real = meshfile._parsed_pieces
    monkeypatch.setattr(meshfile, "_parsed_pieces", lambda path: parses.append(path) or real(path))
    s = BakeSettings(resolution=32, samples=4, padding=1, quiet=True, use_cache=False, texel_density=("Floor=4",))
    bake_folder([src], str(tmp_path / "out"), s)
    assert parses == [src]
    pieces = meshfile.read_pieces(src)
    assert parses == [src] and not pieces[0][0].flags.writeable
    with open(src, "a") as f:  # another size (and mtime): parsed again
        f.write("o Extra\n")
    meshfile.read_pieces(src)
    assert parses == [src, src]
