"""Scene controls end to end: command line, TOML configs, manifests, the atlas and the outputs,
bake-anim, batch rebuilds, refusals, and the GL bake's occluders and ground.

GL tolerances as in test_gl.py: with L lights of a rotated Fibonacci set the quadrature error's
standard deviation sigma_Q is measured over random rotations, and a shadow map decides a light
differently from the exact ray only within a lateral delta of a silhouette (the band)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from aobake.cli import main
from aobake.config import BakeSettings
from aobake.errors import ConfigError
from aobake.exchange.configfile import load_config
from aobake.exchange.meshfile import mesh_parts, read_mesh
from aobake.gl.bake import SPHERE_MARGIN, accumulate, ground_lights, point_frame, view_radius
from aobake.gl.lights import light_directions, light_weights, weight_sums
from aobake.mesh import from_arrays
from aobake.occlusion.occluders import occluders_from
from aobake.pipeline import bake as run_bake
from aobake.scenes import quad
from aobake.surface import texels_for_points
from tests.helpers.scenes import asset

SMALL = ["-r", "32", "-s", "16", "--padding", "2", "--no-cache", "-q"]


def disk(center, r, n=64):
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c = np.asarray(center, float)
    v = np.vstack([c, c + np.column_stack([r * np.cos(a), np.zeros(n), r * np.sin(a)])])
    return v, np.column_stack([np.zeros(n, int), 1 + np.arange(n), 1 + (np.arange(n) + 1) % n])


def write_scene(tmp_path):
    """floor.obj (2 x 2, 8 faces, facing +y), disk.obj (64 faces, 1 above), far.obj (64 faces, 10 above)."""
    v, f, _ = quad([-1, 0, 1], [2, 0, 0], [0, 0, -2], n=2)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "floor.obj")
    trimesh.Trimesh(*disk([0, 1.0, 0], 1.0), process=False).export(tmp_path / "disk.obj")
    trimesh.Trimesh(*disk([0, 10.0, 0], 1.0), process=False).export(tmp_path / "far.obj")
    return tmp_path / "floor.obj", tmp_path / "disk.obj", tmp_path / "far.obj"


def bake(args):
    r = CliRunner().invoke(main, ["bake", *map(str, args)])
    assert r.exit_code == 0, r.output
    return r


def manifest(out, name):
    with open(out / f"{name}_manifest.json") as f:
        return json.load(f)


def test_occluder_has_no_texels_charts_or_output_faces(tmp_path):
    """The atlas, NAME.obj and NAME.glb hold the baked floor only; the occluder darkens it."""
    floor, disk_obj, far = write_scene(tmp_path)
    out = tmp_path / "out"
    bake([floor, "-o", out, "--occluder", disk_obj, "--occluder", far, "--max-distance", "3", *SMALL])
    m = manifest(out, "floor")
    assert m["counts"]["triangles"] == 8
    assert m["settings"]["occluders"] == [str(disk_obj), str(far)]
    scene = m["trace"]["scene"]
    assert scene["occluder_triangles"] == 128 and scene["occluder_triangles_culled"] == 64  # far.obj is 10 up
    assert [o["path"] for o in scene["occluders"]] == [str(disk_obj), str(far)]
    assert all(o["sha256"] for o in scene["occluders"])
    obj = (out / "floor.obj").read_text()
    assert sum(line.startswith("f ") for line in obj.splitlines()) == 8
    glb = trimesh.load(out / "floor.glb", force="mesh", process=False)
    assert len(glb.faces) == 8 and glb.vertices[:, 1].max() < 1e-6  # no vertex of the occluder, 1 above
    assert m["F"]["mean"] < 0.8  # the disk's form factor is 1/2 at the centre


def test_ground_plane_and_height_from_the_command_line_and_a_config(tmp_path):
    floor, _, _ = write_scene(tmp_path)
    v, f, _ = quad([-1, 1, -1], [2, 0, 0], [0, 0, 2])  # facing -y, 1 above the floor
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "ceiling.obj")
    out = tmp_path / "out"
    bake([tmp_path / "ceiling.obj", "-o", out, "--ground-plane", *SMALL])
    m = manifest(out, "ceiling")
    assert m["settings"]["ground_plane"] is True and m["trace"]["scene"]["ground_height"] == 1.0
    assert m["F"]["max"] == 0.0  # facing down into the ground it lies on
    cfg = tmp_path / "c.toml"
    cfg.write_text('inputs = ["ceiling.obj"]\nground_height = -1.0\nmax_distance = 1.5\n'
                   'resolution = 32\nsamples = 64\npadding = 2\nuse_cache = false\n')
    r = CliRunner().invoke(main, ["bake", "--config", str(cfg), "-o", str(tmp_path / "o2"), "-q"])
    assert r.exit_code == 0, r.output
    m = manifest(tmp_path / "o2", "ceiling")
    assert m["settings"]["ground_height"] == -1.0 and m["trace"]["scene"]["ground_height"] == -1.0
    # 2 above the ground, max distance 1.5: the ground is out of reach, F = 1 everywhere
    assert m["F"]["min"] == 1.0


def test_config_occluders_are_relative_to_the_config(tmp_path):
    write_scene(tmp_path)
    cfg = tmp_path / "sub" / "c.toml"
    cfg.parent.mkdir()
    cfg.write_text('[defaults]\noccluders = ["../disk.obj"]\n[[asset]]\ninputs = ["../floor.obj"]\n'
                   'self_occlusion = "same-mesh"\nsame_mesh_suffixes = ["_low"]\nfalloff = "linear"\n'
                   'max_distance = 2.0\nspread_angle = 120\nignore_backfaces = true\n')
    (a,) = load_config(cfg)
    s = a.settings
    assert s.occluders == (str(tmp_path / "disk.obj"),) and s.same_mesh_suffixes == ("_low",)
    assert (s.self_occlusion, s.falloff, s.spread_angle, s.ignore_backfaces) == ("same-mesh", "linear", 120.0, True)
    given = load_config(cfg, overrides={"occluders": ("x.obj",)})[0].settings
    assert given.occluders == ("x.obj",)  # command-line paths stay as given


@pytest.mark.parametrize("args, message", [
    (["--occluder", "missing.obj"], "missing.obj: no such file"),
    (["--falloff", "linear"], "give --max-distance too"),
    (["--spread-angle", "200"], "--spread-angle must be a number of degrees in (0, 180]"),
    (["--method", "gl", "--ignore-backfaces"], "--ignore-backfaces is not supported by --method gl/both"),
    (["--method", "gl", "--self-occlusion", "same-mesh"], "same-mesh is not supported by --method gl/both"),
    (["--method", "both", "--spread-angle", "90"], "--spread-angle 90 is not supported by --method gl/both"),
])
def test_bad_scene_controls_are_one_line_and_exit_2(tmp_path, args, message):
    floor, _, _ = write_scene(tmp_path)
    r = CliRunner().invoke(main, ["bake", str(floor), "-o", str(tmp_path / "o"), *SMALL, *args])
    assert r.exit_code == 2 and message in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1


def test_config_errors_name_the_key(tmp_path):
    cfg = tmp_path / "c.toml"
    for text, message in (('occluders = [1]\n', "occluders must be a list of non-empty strings"),
                          ('self_occlusion = "none"\n', "self_occlusion must be one of all, same-mesh"),
                          ('ground_height = "low"\n', "ground_height must be a height in")):
        cfg.write_text('inputs = ["a.obj"]\n' + text)
        with pytest.raises(ConfigError, match=message):
            load_config(cfg)


def test_same_mesh_by_file_and_by_gltf_node(tmp_path):
    """Two files: with same-mesh the floor is not shadowed by the disk file (F = 1 on every floor
    texel); a GLB with two mesh nodes splits the same way, by node."""
    floor, disk_obj, _ = write_scene(tmp_path)
    out = tmp_path / "out"
    bake([floor, disk_obj, "-o", out, "--name", "pair", "--self-occlusion", "same-mesh", *SMALL])
    groups = manifest(out, "pair")["trace"]["scene"]["groups"]
    assert [(g["name"], g["faces"]) for g in groups] == [("floor", 8), ("disk", 64)]
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.load(floor, process=False), node_name="ground_node", geom_name="g")
    scene.add_geometry(trimesh.load(disk_obj, process=False), node_name="lid_node", geom_name="l")
    scene.export(tmp_path / "pair.glb")
    labels, names = mesh_parts([tmp_path / "pair.glb"])
    mesh = read_mesh([tmp_path / "pair.glb"])
    assert sorted(names) == ["ground_node", "lid_node"] and len(labels) == len(mesh.faces)
    lid = names.index("lid_node")
    assert np.all(mesh.vertices[mesh.faces[labels == lid]][:, :, 1] > 0.99)
    result = run_bake([tmp_path / "pair.glb"], BakeSettings(
        resolution=32, samples=16, padding=2, use_cache=False, self_occlusion="same-mesh"))
    up = result.texels.normal[:, 1] > 0.99  # floor texels (the lid faces down)
    F = result.maps.F.reshape(-1)[result.texels.texel[up]]
    assert np.all(F == 1.0)


def test_per_vertex_bakes_take_occluders(tmp_path):
    """--per-vertex: the occluder darkens the floor's vertices and adds none of its own."""
    floor, disk_obj, _ = write_scene(tmp_path)
    out = tmp_path / "pv"
    bake([floor, "-o", out, "--per-vertex", "--occluder", disk_obj, "-s", "256", "-q"])
    m = manifest(out, "floor")
    assert m["counts"]["vertices"] == 9 and m["scene"]["occluder_triangles"] == 64
    assert m["F"]["min"] < 0.6  # the centre vertex, under the disk: 1/2 by the form factor
    assert len(trimesh.load(out / "floor.glb", force="mesh", process=False).faces) == 8


def test_name_rule_gives_a_named_occluder_to_its_mesh_only(tmp_path):
    """same-mesh with suffixes _low / _high: the occluder panel_high.obj shadows panel_low only;
    a differently named occluder shadows every mesh."""
    from aobake.occlusion.occluders import scene_occluders

    v, f, _ = quad([-1, 0, 1], [2, 0, 0], [0, 0, -2])
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "panel_low.obj")
    trimesh.Trimesh(v + [5, 0, 0], f, process=False).export(tmp_path / "knob.obj")
    trimesh.Trimesh(*disk([0, 1.0, 0], 1.0), process=False).export(tmp_path / "panel_high.obj")
    trimesh.Trimesh(*disk([5, 1.0, 0], 1.0), process=False).export(tmp_path / "lid.obj")
    paths = [tmp_path / "panel_low.obj", tmp_path / "knob.obj"]
    settings = BakeSettings(self_occlusion="same-mesh", same_mesh_suffixes=("_low", "_high"),
                            occluders=(str(tmp_path / "panel_high.obj"), str(tmp_path / "lid.obj")))
    occ = scene_occluders(settings, read_mesh(paths), mesh_parts(paths))
    assert occ.group_names == ("panel", "knob")
    assert np.unique(occ.face_group).tolist() == [-1, 0]
    assert (occ.face_group[:64] == 0).all() and (occ.face_group[64:] == -1).all()


def test_bake_anim_same_mesh_groups_by_gltf_node():
    from aobake.anim.keyframes import rest_layout
    from aobake.anim.sources import GltfSource, source_parts

    source = GltfSource(str(asset("animated", "AnimatedMorphCube.gltf")))
    labels, names = source_parts(source)
    assert len(labels) == len(rest_layout(source.rest()).mesh.faces) and len(names) == labels.max() + 1


def test_high_to_low_bakes_take_occluders_and_the_ground(tmp_path):
    """--from HIGH: the source's points are traced in the occluding scene too (occluder and ground
    framed by the source); same-mesh is refused, a projection traces one source."""
    floor, disk_obj, _ = write_scene(tmp_path)
    v, f, _ = quad([-1, 0, 1], [2, 0, 0], [0, 0, -2], n=4)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "floor_high.obj")
    out = tmp_path / "h2l"
    bake([floor, "--from", tmp_path / "floor_high.obj", "-o", out, "--occluder", disk_obj, "--ground-plane",
          *SMALL])
    m = manifest(out, "floor")
    assert m["trace"]["scene"]["occluder_triangles"] == 64 and m["trace"]["scene"]["ground_height"] == 0.0
    assert m["F"]["mean"] < 0.8
    r = CliRunner().invoke(main, ["bake", str(floor), "--from", str(tmp_path / "floor_high.obj"), "-o", str(out),
                                  "--self-occlusion", "same-mesh", *SMALL])
    assert r.exit_code == 2 and "a high-to-low bake traces one source" in r.output, r.output


def test_bake_anim_with_an_occluder_and_the_ground(tmp_path):
    """bake-anim: the rest pose's lowest y is the ground, the occluder stays put, and each
    keyframe's manifest entry reports the occluding scene."""
    src = asset("animated", "AnimatedMorphCube.gltf")
    floor, disk_obj, _ = write_scene(tmp_path)
    out = tmp_path / "anim"
    r = CliRunner().invoke(main, ["bake-anim", str(src), "-o", str(out), "-k", "2", "--ground-plane",
                                  "--occluder", str(disk_obj), "--max-distance", "0.5", *SMALL])
    assert r.exit_code == 0, r.output
    m = json.loads(next(out.glob("*_keyframes.json")).read_text())
    assert m["settings"]["ground_plane"] and m["settings"]["occluders"] == [str(disk_obj)]
    for entry in m["keyframes"]:
        assert "scene" in entry or entry["reused_from"] is not None
    baked = [e for e in m["keyframes"] if "scene" in e]
    assert baked and baked[0]["scene"]["ground_height"] is not None
    assert baked[0]["scene"]["occluder_triangles"] == 64


def test_batch_rebakes_when_an_occluder_changes(tmp_path):
    floor, disk_obj, _ = write_scene(tmp_path)
    cfg = tmp_path / "b.toml"
    cfg.write_text('[defaults]\nresolution = 16\nsamples = 8\npadding = 1\noccluders = ["disk.obj"]\n'
                   '[[asset]]\ninputs = ["floor.obj"]\n')
    build = tmp_path / "build"
    r = CliRunner().invoke(main, ["batch", str(cfg), "-o", str(build)])
    assert r.exit_code == 0 and "1 baked" in r.output, r.output
    r = CliRunner().invoke(main, ["batch", str(cfg), "-o", str(build)])
    assert "up to date" in r.output, r.output
    trimesh.Trimesh(*disk([0, 1.5, 0], 1.0), process=False).export(disk_obj)
    r = CliRunner().invoke(main, ["batch", str(cfg), "-o", str(build), "--dry-run"])
    assert "input changed" in r.output and "disk.obj" in r.output, r.output


def test_tiles_refuse_scene_controls(tmp_path):
    from aobake.distributed import bake_tiled

    with pytest.raises(ConfigError, match="not traced on Dask tiles"):
        bake_tiled(None, [], BakeSettings(ground_plane=True), 2)


# --- GL: occluders in the depth maps, the ground exact ---------------------------------------------


def gl_point_F(mesh, points, occ, lights=512, seed=0, weighting="cosine", shadow_resolution=2048):
    """GL F at surface points with an occluding scene, as compute_gl_maps computes it: occluder triangles
    in the depth maps, lights behind the ground left out, points under it closed."""
    texels = texels_for_points(mesh, np.asarray(points, float))
    s = BakeSettings(method="gl", lights=lights, seed=seed, weighting=weighting, shadow_resolution=shadow_resolution)
    frame = point_frame(mesh, texels)
    d = light_directions(lights, seed)
    total, _ = weight_sums(frame.normal, d, weighting)
    drawn, under = d, np.zeros(len(texels), bool)
    if occ.ground is not None:
        drawn, under = ground_lights(frame, d, occ.ground - mesh.center[1])
    accum, _ = accumulate(mesh, frame, drawn, s, extra=(occ.vertices, occ.faces) if len(occ.faces) else None)
    accum[under] = 0
    return accum[:, 3] / total, d, frame


def quadrature(normal, visible, weighting, seed, lights=512):
    d = light_directions(lights, seed)
    w = light_weights(np.asarray(normal, float)[None], d, weighting)[0]
    return float((w * visible(d)).sum() / w.sum())


def test_gl_ground_is_exact_per_light(gl_ctx):
    """A plate tilted 60 degrees above the ground: the GL value equals the quadrature of the
    exact visibility (l_y >= 0) to float32 rounding, and the truth (1 + cos theta) / 2 within
    4 sigma_Q."""
    t = math.radians(60.0)
    v, f, _ = quad([-0.5 * math.cos(t), 2.0 + 0.5 * math.sin(t), -0.5], [0, 0, 1], [math.cos(t), -math.sin(t), 0])
    plate = from_arrays(v, f)
    occ = occluders_from(ground=0.0)
    n = [math.sin(t), math.cos(t), 0.0]
    F, _, _ = gl_point_F(plate, [v.mean(axis=0)], occ)
    F_L = quadrature(n, lambda d: d[:, 1] >= 0, "cosine", 0)
    assert abs(F[0] - F_L) <= 1e-4
    values = [quadrature(n, lambda d: d[:, 1] >= 0, "cosine", s) for s in range(1, 65)]
    assert abs(F[0] - (1 + math.cos(t)) / 2) <= 4 * np.std(values, ddof=1) + 1e-4


@pytest.mark.slow  # test_gl_ground_is_exact_per_light checks GL occluders in make test
def test_gl_occluder_disk_over_a_floor_point(gl_ctx):
    """An occluder-only disk in the depth maps: within the shadow band (lights whose ray meets the
    disk's plane within delta / l_y of its rim) of the exact-visibility quadrature, and within
    4 sigma_Q + band of the form factor."""
    h, r, segments = 1.0, 0.8, 256
    v, f, _ = quad([-1, 0, 1], [2, 0, 0], [0, 0, -2])
    base = from_arrays(v, f)
    occ = occluders_from([from_arrays(*disk([0, h, 0], r, segments))])
    F, d, _ = gl_point_F(base, [[0.0, 0.0, 0.0]], occ)
    radius = view_radius(base, occ.vertices)
    delta = math.sqrt(2.0) * 2.0 * SPHERE_MARGIN * radius / 2048
    inscribed = r * math.cos(math.pi / segments)

    def rho(dirs):
        return np.where(dirs[:, 1] > 0, h * np.hypot(dirs[:, 0], dirs[:, 2]) / np.maximum(dirs[:, 1], 1e-300), np.inf)

    def visible(dirs):
        return rho(dirs) > r

    w = light_weights(np.array([[0.0, 1.0, 0.0]]), d, "cosine")[0]
    near = (rho(d) > inscribed - delta / np.maximum(d[:, 1], 1e-9)) & (rho(d) < r + delta / np.maximum(d[:, 1], 1e-9))
    band = float((w * near).sum() / w.sum())
    F_L = quadrature([0, 1, 0], visible, "cosine", 0)
    assert abs(F[0] - F_L) <= band + 1e-4
    sigma = np.std([quadrature([0, 1, 0], visible, "cosine", s) for s in range(1, 65)], ddof=1)
    assert abs(F[0] - h * h / (h * h + r * r)) <= 4 * sigma + band + 1e-4


def test_gl_bake_of_occluder_and_ground_through_the_cli(tmp_path, gl_ctx):
    """--method both with an occluder and the ground: both bakes run, the manifest reports the
    scene, and the maps agree within the GL bake's own error at this size."""
    floor, disk_obj, _ = write_scene(tmp_path)
    out = tmp_path / "both"
    r = CliRunner().invoke(main, ["bake", str(floor), "-o", str(out), "--method", "both", "--occluder",
                                  str(disk_obj), "--ground-plane", "--lights", "128", "--shadow-resolution", "512",
                                  "-r", "16", "-s", "256", "--padding", "1", "--no-cache", "-q"])
    assert r.exit_code == 0, r.output
    m = manifest(out, "floor")
    assert m["trace"]["scene"]["occluder_triangles"] == 64
    assert m["trace"]["gl"]["scene"]["occluder_triangles"] == 64 and m["trace"]["gl"]["scene"]["lights_drawn"] < 128
    from aobake.compare import compare_maps
    from aobake.exchange.bakeread import read_ao_exr

    report = compare_maps(read_ao_exr(out / "floor_ao.exr"), read_ao_exr(out / "floor_gl_ao.exr"))
    assert report["F"]["mae"] < 0.05  # 256 rays (sigma <= 0.031) against 128 lights: a coarse, loud check
