"""bake-anim's shared atlas as `aobake bake` makes it for the same asset: weighted and sized by
--texel-density (aobake.unwrap.weights), on the glTF's own TEXCOORD_(--uv-set).

Two scenes, written procedurally: two flat SIDE x SIDE squares "Big" and "Small" (the Small one
animated), where xatlas parameterises each square without distortion, so a mesh's texels per
unit length are one number up to the packing's snapping (about 1.5 texels over a side); and a
unit floor whose TEXCOORD_1 mirrors TEXCOORD_0 in u, under a coaxial disk of known F (a disk
with no UV area, only occluding) that rises between the keyframes.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pygltflib
import pytest
from click.testing import CliRunner

from aobake.cli import main
from aobake.exchange.images import read_image
from aobake.exchange.meshfile import read_mesh
from aobake.scenes import quad
from tests.helpers.gltf_builder import GltfBuilder
from tests.helpers.scenes import mc_tolerance, write_mesh
from tests.helpers.uvscenes import disk_F, disk_part

SIDE = 2.0
RES = 256
QUICK = ["-s", "4", "--padding", "2", "--no-cache", "-q"]


def squares_anim(path) -> str:
    """A GLB: squares Big (x in [0, 2]) and Small (x in [3, 5]) at z = 0 facing +z, no UVs; the
    Small one's node rises by 0.5 over one second (animation 'lift')."""
    b = GltfBuilder()
    nodes = []
    for k, name in enumerate(("Big", "Small")):
        v, f, _ = quad([3.0 * k, 0, 0], [SIDE, 0, 0], [0, SIDE, 0], n=8)
        nodes.append(b.node(mesh=b.mesh(v.astype(np.float32), f, normals=np.tile([0, 0, 1.0], (len(v), 1))),
                            name=name))
    b.animation([(nodes[1], "translation", [0.0, 1.0], [[0, 0, 0], [0, 0, 0.5]], "LINEAR")], name="lift")
    return str(b.write(path))


def obj_densities(obj: str, resolution: int) -> dict:
    """{'Big', 'Small': median texels per scene unit} of a bake's NAME.obj (the rest pose on the
    atlas) at `resolution`: resolution * sqrt(UV area / area) per face, the mesh told by x."""
    mesh = read_mesh([obj])
    p, t = mesh.vertices[mesh.faces], mesh.uv[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    d = resolution * np.sqrt(uv_area / area)
    big = p[:, :, 0].mean(axis=1) < 2.5
    return {"Big": float(np.median(d[big])), "Small": float(np.median(d[~big]))}


def packing_tolerance(density: float) -> float:
    """Relative error of a chart's density from snapping its SIDE-long side to whole texels."""
    return 1.5 / (density * SIDE)


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def squares(tmp_path_factory):
    return squares_anim(tmp_path_factory.mktemp("squares") / "squares.glb")


def test_texel_density_weights_and_sizes_the_shared_atlas_as_bake_does(squares, tmp_path):
    """--texel-density 40 --texel-density Big=10: Big at a quarter of Small's density (weights
    10 / 40), at the smallest of -r halved that reaches 40 (xatlas's estimate: 128 here); the
    keyframe manifest reports what was reached, and `bake` of the same asset made the same atlas."""
    density = ["--texel-density", "40", "--texel-density", "Big=10"]
    r = run("bake-anim", squares, "-o", tmp_path / "anim", "--uv", "xatlas", "-r", RES, "-k", "2", *density, *QUICK)
    assert r.exit_code == 0, r.output
    manifest = json.loads((tmp_path / "anim" / "squares_keyframes.json").read_text())
    chosen = manifest["settings"]["resolution"]
    assert chosen < RES and RES % chosen == 0 and (RES // chosen) & (RES // chosen - 1) == 0  # RES / 2^k
    for key in manifest["keyframes"]:
        pixels, _ = read_image(str(tmp_path / "anim" / key["files"]["ao_exr"]))
        assert pixels.shape[:2] == (chosen, chosen)
    got = obj_densities(str(tmp_path / "anim" / "squares.obj"), chosen)
    tol = packing_tolerance(got["Big"]) + packing_tolerance(got["Small"])
    assert got["Big"] / got["Small"] == pytest.approx(0.25, rel=tol)
    assert got["Small"] >= 40 * (1 - tol)
    assert manifest["atlas"]["texel_density"] == pytest.approx(got, rel=1e-3)  # the achieved texels/unit

    plain = run("bake-anim", squares, "-o", tmp_path / "plain", "--uv", "xatlas", "-r", RES, "-k", "2", *QUICK)
    assert plain.exit_code == 0, plain.output
    unweighted = obj_densities(str(tmp_path / "plain" / "squares.obj"), RES)
    assert unweighted["Big"] / unweighted["Small"] == pytest.approx(1.0, rel=2 * packing_tolerance(unweighted["Big"]))
    # the weighting moved the ratio by 10 / 40, the packing's tolerance aside
    ratio = (got["Big"] / got["Small"]) / (unweighted["Big"] / unweighted["Small"])
    assert ratio == pytest.approx(0.25, rel=tol + 2 * packing_tolerance(unweighted["Big"]))

    b = run("bake", squares, "-o", tmp_path / "bake", "--uv", "xatlas", "-r", RES, *density, *QUICK)
    assert b.exit_code == 0, b.output
    baked = json.loads((tmp_path / "bake" / "squares_manifest.json").read_text())
    assert baked["settings"]["resolution"] == chosen
    assert baked["atlas"]["texel_density"] == pytest.approx(manifest["atlas"]["texel_density"], rel=1e-9)


def test_kept_uvs_report_their_density_at_the_resolution_bake_gives_them(tmp_path):
    """Kept UVs: the unit floor on half the unit square has R / sqrt(2) texels per unit; bake-anim
    reports it at the resolution `bake` bakes kept UVs at, for the same options."""
    path = mirrored_floor(tmp_path / "floor.glb")
    args = ["--uv", "keep", "-r", "64", "--texel-density", "20", *QUICK]
    r = run("bake-anim", path, "-o", tmp_path / "anim", "-k", "2", *args)
    assert r.exit_code == 0, r.output
    b = run("bake", path, "-o", tmp_path / "bake", *args)
    assert b.exit_code == 0, b.output
    anim = json.loads((tmp_path / "anim" / "floor_keyframes.json").read_text())
    baked = json.loads((tmp_path / "bake" / "floor_manifest.json").read_text())
    assert anim["settings"]["resolution"] == baked["settings"]["resolution"]
    R = anim["settings"]["resolution"]
    assert anim["atlas"]["texel_density"]["floor"] == pytest.approx(R / np.sqrt(2), rel=1e-6)
    assert anim["atlas"]["texel_density"] == baked["atlas"]["texel_density"]


# --- TEXCOORD_1 --------------------------------------------------------------------------------------

A, CX, CY = 0.2, 0.25, 0.5  # the disk's radius and the floor point under its axis
HEIGHTS = (0.1, 0.2)  # its height at t = 0 and t = 1


DISK_UV = 0.2  # the disk's UV radius, about (0.75, 0.5) in both sets


def floor_x(u, mirrored: bool):
    """The floor's x at u: TEXCOORD_0 = (x / 2, y), TEXCOORD_1 = ((1 - x) / 2, y)."""
    return 1 - 2 * np.asarray(u) if mirrored else 2 * np.asarray(u)


def mirrored_floor(path) -> str:
    """A GLB: a unit floor (z = 0, facing +z, node 'floor') whose TEXCOORD_0 lays it on the left half
    of the unit square and TEXCOORD_1 mirrors that in u (floor_x; OBJ convention, stored with
    glTF's v down), and a downward disk of radius A over (CX, CY), mapped flat onto the right
    half in both sets, whose node rises from HEIGHTS[0] to HEIGHTS[1] (animation 'rise')."""
    b = GltfBuilder()
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    sets = {0: np.column_stack([v[:, 0] / 2, v[:, 1]]), 1: np.column_stack([(1 - v[:, 0]) / 2, v[:, 1]])}
    floor = b.mesh(v, f, normals=np.tile([0, 0, 1.0], (4, 1)))
    dv, df, _ = disk_part(CX, CY, A, 0.0, segments=128)
    duv = np.column_stack([0.75 + (dv[:, 0] - CX) * DISK_UV / A, 0.5 + (dv[:, 1] - CY) * DISK_UV / A])
    disk = b.mesh(dv, df, normals=np.tile([0, 0, -1.0], (len(dv), 1)))
    for m, uvs in ((floor, sets), (disk, {0: duv, 1: duv})):
        attrs = b.doc["meshes"][m]["primitives"][0]["attributes"]
        for k, uv in uvs.items():
            attrs[f"TEXCOORD_{k}"] = b.accessor(np.column_stack([uv[:, 0], 1 - uv[:, 1]]).astype(np.float32))
    b.node(mesh=floor, name="floor")
    node = b.node(mesh=disk, name="disk", translation=[0, 0, HEIGHTS[0]])
    b.animation([(node, "translation", [0.0, 1.0], [[0, 0, h] for h in HEIGHTS], "LINEAR")], name="rise")
    return str(b.write(path))


def window_F(F: np.ndarray, u: float, v: float, half: int, mirrored: bool, height: float):
    """(baked mean, analytic mean, texels) of F over the (2 half + 1)^2 texels around UV (u, v):
    each texel centre's floor point through the set baked on (floor_x), and its F under the
    disk (uvscenes.disk_F)."""
    R = F.shape[0]
    col, row = int(u * R), int((1 - v) * R)  # image row 0 is the top
    rows, cols = np.mgrid[row - half:row + half + 1, col - half:col + half + 1]
    tu, tv = (cols + 0.5) / R, 1 - (rows + 0.5) / R
    expected = disk_F(np.hypot(floor_x(tu, mirrored) - CX, tv - CY), height, A)
    return float(F[rows, cols].mean()), float(expected.mean()), rows.size


@pytest.mark.parametrize("uv_set", [1, 0])
def test_the_keyframes_follow_the_uv_set_bake_uses(tmp_path, uv_set):
    """--uv-set 1 bakes on TEXCOORD_1: the dark texels under the disk sit at u = (1 - CX) / 2 (at
    CX / 2 with the default set 0), for every keyframe, F as the analytic disk gives it within 4
    sigma; NAME.glb's occlusion texture names the set."""
    samples, R = 256, 64
    path = mirrored_floor(tmp_path / "floor.glb")
    out = tmp_path / "out"
    r = run("bake-anim", path, "-o", out, "--uv", "keep", "--uv-set", uv_set, "-r", R, "-s", samples,
            "--padding", "2", "-k", "2", "--no-cache", "-q")
    assert r.exit_code == 0, r.output
    manifest = json.loads((out / "floor_keyframes.json").read_text())
    assert manifest["atlas"]["source"] == "mesh" and manifest["settings"]["uv_set"] == uv_set
    mirrored = uv_set == 1
    for key, height in zip(manifest["keyframes"], HEIGHTS):
        F = read_image(str(out / key["files"]["ao_exr"]))[0][..., 3]
        here, there = (1 - CX) / 2, CX / 2  # u under the disk in the set baked, and in the other set
        here, there = (here, there) if mirrored else (there, here)
        for u in (here, there):
            got, expected, n = window_F(F, u, CY, 2, mirrored, height)
            assert abs(got - expected) < mc_tolerance(samples, n), (u, height, got, expected)
        under, _, n = window_F(F, here, CY, 2, mirrored, height)
        beside, _, _ = window_F(F, there, CY, 2, mirrored, height)
        assert beside - under > 10 * mc_tolerance(samples, n)  # the two sets' answers are far apart
    glb = pygltflib.GLTF2().load(str(out / "floor.glb"))
    assert {m.occlusionTexture.texCoord for m in glb.materials} == {uv_set}
    assert manifest["gltf_asset"]["texCoord"] == uv_set and not manifest["gltf_asset"]["new_set"]


def one_line(result) -> str:
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1, result.output
    return lines[0]


def test_an_unusable_set_is_refused_with_bake_s_one_line_error(tmp_path):
    path = mirrored_floor(tmp_path / "floor.glb")
    args = ["--uv", "keep", "--uv-set", "2", "-r", "32", *QUICK]
    anim = one_line(run("bake-anim", path, "-o", tmp_path / "a", "-k", "2", *args))
    bake = one_line(run("bake", path, "-o", tmp_path / "b", *args))
    assert anim == bake and "--uv keep: TEXCOORD_2 missing on 2 of 2 primitives" in anim and path in anim
    assert not os.path.exists(tmp_path / "a" / "floor_keyframes.json")


def test_under_uv_auto_an_unusable_set_becomes_a_new_atlas_as_in_bake(tmp_path, caplog):
    path = mirrored_floor(tmp_path / "floor.glb")
    r = run("bake-anim", path, "-o", tmp_path / "a", "--uv-set", "2", "-r", "32", "-k", "2", "-s", "4",
            "--padding", "1", "--no-cache")
    assert r.exit_code == 0, r.output
    assert "TEXCOORD_2 is unusable for the bake" in r.output + caplog.text
    manifest = json.loads((tmp_path / "a" / "floor_keyframes.json").read_text())
    assert manifest["atlas"]["source"] == "xatlas"
    glb = pygltflib.GLTF2().load(str(tmp_path / "a" / "floor.glb"))
    assert {m.occlusionTexture.texCoord for m in glb.materials} == {2}  # the asset's own sets 0 and 1 kept
    assert manifest["gltf_asset"]["texCoord"] == 2 and manifest["gltf_asset"]["new_set"]


@pytest.mark.parametrize("args,words", [
    (["--texel-density", "Big=x"], "--texel-density"),
    (["--texture-sets", "material"], "--texture-sets material is not supported"),
])
def test_options_bake_anim_cannot_honour_are_refused_in_one_line(squares, tmp_path, args, words):
    line = one_line(run("bake-anim", squares, "-o", tmp_path / "o", "-r", "32", "-k", "2", *args, *QUICK))
    assert words in line
    assert not os.path.exists(tmp_path / "o")


def test_pose_files_are_sized_as_bake_sizes_the_first_file(tmp_path):
    """Pose files: the rest pose is the first file, named by its stem, and --texel-density sizes
    its atlas as `bake` of that file does; --uv-set gets bake's warning (one UV set per file)."""
    paths = []
    for k, lift in enumerate((0.0, 0.5)):
        v, f, _ = quad([0, 0, lift], [SIDE, 0, 0], [0, SIDE, 0], n=8)
        paths.append(str(tmp_path / f"pose{k}.obj"))
        write_mesh(paths[-1], v, f)
    args = ["--uv", "xatlas", "-r", RES, "--texel-density", "20", *QUICK]
    r = run("bake-anim", *paths, "--times", "0,1", "-o", tmp_path / "anim", "--uv-set", "1", *args)
    assert r.exit_code == 0, r.output
    assert "--uv-set 1 applies to a single glTF/GLB input" in r.output
    b = run("bake", paths[0], "-o", tmp_path / "bake", *args)
    assert b.exit_code == 0, b.output
    anim = json.loads((tmp_path / "anim" / "pose0_keyframes.json").read_text())
    baked = json.loads((tmp_path / "bake" / "pose0_manifest.json").read_text())
    assert anim["settings"]["resolution"] == baked["settings"]["resolution"] < RES
    assert anim["atlas"]["texel_density"] == pytest.approx(baked["atlas"]["texel_density"], rel=1e-9)
    assert anim["atlas"]["texel_density"]["pose0"] >= 20 * (1 - packing_tolerance(20))
