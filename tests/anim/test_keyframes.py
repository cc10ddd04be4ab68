"""Keyframe bakes on one atlas and their interpolation: a sphere moving over a floor (analytic
F), repeated poses, pose files, the pure interpolation rules, the CLI and the shared animations."""

import json
import os

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from aobake.anim.bake import PoseBaker, bake_keyframes
from aobake.anim.keyfile import read_keyframes, write_keyframe_bake
from aobake.anim.keyframes import (
    OPPOSITE_DEG,
    frame_times,
    interpolate_maps,
    interpolation_error,
    keyframe_times,
    posed_mesh,
    rest_layout,
    segment,
    segment_pairs,
    slerp_unit,
    texels_at_pose,
)
from aobake.anim.rig import Pose, RawMesh
from aobake.anim.sources import open_source
from aobake.cli import main
from aobake.config import BakeSettings
from aobake.errors import ConfigError, InputError
from aobake.exchange.bakeread import read_maps
from aobake.exchange.images import read_image
from aobake.exchange.meshfile import read_mesh
from aobake.maps import Maps
from aobake.mesh import from_arrays
from aobake.raster import rasterize
from aobake.scenes import icosphere, quad
from aobake.unwrap import make_atlas
from tests.helpers.scenes import MOVING_SPHERE_R as R
from tests.helpers.scenes import asset, mc_tolerance, moving_sphere_glb
from tests.helpers.scenes import moving_sphere_height as height

SMALL = dict(resolution=64, samples=64, padding=2, quiet=True)


def analytic_F(x, d):
    """Cosine-weighted F of a floor point at lateral distance x from below a sphere of radius R
    centred at height d: 1 - sin^2(a) cos(theta_c), with sin a = R / D, cos theta_c = d / D."""
    D = np.hypot(x, d)
    return 1.0 - (R / D) ** 2 * (d / D)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return moving_sphere_glb(tmp_path_factory.mktemp("scene") / "sphere.glb")


def floor_texels_near_origin(result, radius=0.3):
    """(texel indices into the maps, lateral distances) of floor points within `radius` of the origin."""
    tx = result.texels
    p = tx.position
    near = (np.abs(p[:, 2]) < 1e-9) & (np.hypot(p[:, 0], p[:, 1]) < radius)
    return tx.texel[near], np.hypot(p[near, 0], p[near, 1])


def test_keyframe_F_under_a_moving_sphere_is_analytic(scene, tmp_path):
    samples = 256
    result = write_keyframe_bake(str(tmp_path), bake_keyframes(
        open_source([scene]), BakeSettings(**dict(SMALL, samples=samples)), keyframes=3))
    texel, x = floor_texels_near_origin(result.bake)
    assert len(texel) >= 10
    for key in result.bake.keyframes:
        F = key.maps.F.reshape(-1)[texel]
        expected = analytic_F(x, height(key.time))
        assert abs(F.mean() - expected.mean()) < mc_tolerance(samples, len(texel)), key.time


def test_measured_midpoint_error_is_the_true_interpolation_error(scene):
    """At the floor under the sphere, F(mid) - (F(0) + F(1)) / 2 is known analytically; the
    mid-point bake minus the interpolated keyframes must measure it."""
    samples = 256
    settings = BakeSettings(**dict(SMALL, samples=samples))
    source = open_source([scene])
    layout = rest_layout(source.rest())
    atlas = make_atlas(layout.mesh, "auto", settings.resolution)
    texels = rasterize(layout.mesh, atlas, settings.resolution)
    baker = PoseBaker(source, layout, texels, settings)
    k0, k1, mid = baker.bake(0.0), baker.bake(1.0), baker.bake(0.5)
    near = (np.abs(texels.position[:, 2]) < 1e-9) & (np.hypot(*texels.position[:, :2].T) < 0.3)
    texel, x = texels.texel[near], np.hypot(*texels.position[near, :2].T)
    predicted = interpolate_maps(k0.maps, k1.maps, 0.5).F.reshape(-1)[texel]
    measured = (mid.maps.F.reshape(-1)[texel] - predicted).mean()
    true = (analytic_F(x, height(0.5)) - 0.5 * (analytic_F(x, height(0.0)) + analytic_F(x, height(1.0)))).mean()
    assert true > 0.05  # F is concave in t here: interpolation underestimates it clearly
    # three independent estimates enter the difference: sqrt(1 + 1/4 + 1/4) of one's sigma
    assert abs(measured - true) < np.sqrt(1.5) * mc_tolerance(samples, len(texel))


def test_interpolating_at_a_keyframe_time_returns_its_maps_exactly(scene, tmp_path):
    out = str(tmp_path / "anim")  # the CLI's output below goes beside it: a bake folder is only its own
    result = write_keyframe_bake(out, bake_keyframes(
        open_source([scene]), BakeSettings(**SMALL), keyframes=4))
    keys = read_keyframes(result.files["manifest"])
    for i, key in enumerate(result.bake.keyframes):
        files = result.manifest["keyframes"][i]["files"]
        stored = read_maps(os.path.join(out, files["ao_exr"]), os.path.join(out, files["stderr_exr"]))
        got = keys.at(key.time)
        for a, b, c in ((got.F, stored.F, key.maps.F), (got.B, stored.B, key.maps.B),
                        (got.coverage, stored.coverage, key.maps.coverage)):
            assert np.array_equal(a, b) and np.array_equal(b, c)
    # the CLI writes the same pixels
    run = CliRunner().invoke(main, ["interpolate", result.files["manifest"], "-t", str(result.bake.keyframes[2].time),
                                    "-o", str(tmp_path / "at.exr")])
    assert run.exit_code == 0, run.output
    written, _ = read_image(str(tmp_path / "at.exr"))
    reference, _ = read_image(os.path.join(out, result.manifest["keyframes"][2]["files"]["ao_exr"]))
    assert np.array_equal(written, reference)


def test_midpoint_error_falls_as_keyframes_grow(scene, tmp_path):
    mae = []
    for k in (2, 3, 5):
        r = write_keyframe_bake(str(tmp_path / str(k)), bake_keyframes(
            open_source([scene]), BakeSettings(**SMALL), keyframes=k, check_error=True))
        assert len(r.bake.segments) == k - 1
        mae.append(max(s["F_mae"] for s in r.bake.segments))
    assert mae[0] > mae[1] > mae[2], mae


def test_repeated_poses_are_baked_once(tmp_path):
    """Up and back down: the poses at t and 2 - t are one pose, baked once and listed as reused."""
    path = moving_sphere_glb(tmp_path / "bob.glb", keys=(0.0, 1.0, 2.0), heights=(0.5, 1.0, 0.5))
    r = write_keyframe_bake(str(tmp_path / "out"), bake_keyframes(
        open_source([path]), BakeSettings(**SMALL), times=[0, 0.5, 1, 1.5, 2]))
    m = r.manifest
    assert m["counts"]["poses_baked"] == 3 and m["counts"]["keyframes"] == 5
    assert {(e["keyframe"], e["reuses_keyframe"]) for e in m["reused"]} == {(3, 1), (4, 0)}
    assert r.bake.keyframes[4].maps is r.bake.keyframes[0].maps
    on_disk = json.load(open(r.files["manifest"]))
    assert on_disk["keyframes"][3]["reused_from"] == 1 and os.path.isfile(tmp_path / "out" / "bob_k004_ao.exr")


def write_pose_files(tmp_path, heights):
    fv, ff, _ = quad([-2, -2, 0], [4, 0, 0], [0, 4, 0], n=8)
    sv, sf = icosphere([0, 0, 0], R, 2)
    paths = []
    for i, h in enumerate(heights):
        v = np.concatenate([fv, sv + [0, 0, h]])
        f = np.concatenate([ff, sf + len(fv)])
        paths.append(str(tmp_path / f"pose{i}.obj"))
        trimesh.Trimesh(v, f, process=False).export(paths[-1])
    return paths


def test_pose_files_bake_each_distinct_pose_once(tmp_path):
    paths = write_pose_files(tmp_path, [0.5, 1.0, 0.5])
    r = write_keyframe_bake(str(tmp_path / "out"), bake_keyframes(
        open_source(paths, times=[0, 1, 2]), BakeSettings(**SMALL)))
    assert r.manifest["counts"]["poses_baked"] == 2 and r.manifest["reused"][0]["reuses_keyframe"] == 0
    texel, x = floor_texels_near_origin(r.bake)
    k0, k1 = r.bake.keyframes[:2]
    assert k0.maps.F.reshape(-1)[texel].mean() < k1.maps.F.reshape(-1)[texel].mean() - 0.1
    with pytest.raises(ConfigError, match="need poses between keyframes"):
        write_keyframe_bake(str(tmp_path / "o2"), bake_keyframes(
            open_source(paths, times=[0, 1, 2]), BakeSettings(**SMALL), check_error=True))
    with pytest.raises(ConfigError, match="3 pose files need --times with 3 times"):
        open_source(paths, times=[0, 1])


def test_pose_file_with_another_topology_is_named(tmp_path):
    paths = write_pose_files(tmp_path, [0.5, 1.0])
    v, f = trimesh.creation.icosphere(1).vertices, trimesh.creation.icosphere(1).faces
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "other.obj")
    with pytest.raises(InputError, match="other.obj: topology differs"):
        open_source(paths + [str(tmp_path / "other.obj")], times=[0, 1, 2])


def test_max_error_inserts_keyframes_until_under_or_capped(scene, tmp_path):
    loose = write_keyframe_bake(str(tmp_path / "a"), bake_keyframes(
        open_source([scene]), BakeSettings(**SMALL), keyframes=2, max_error=1.0))
    assert len(loose.bake.keyframes) == 2 and not any(k.inserted for k in loose.bake.keyframes)
    first = loose.bake.segments[0]["F_mae"]
    target = 0.5 * first
    r = write_keyframe_bake(str(tmp_path / "b"), bake_keyframes(
        open_source([scene]), BakeSettings(**SMALL), keyframes=2, max_error=target, max_keyframes=9))
    inserted = [k.time for k in r.bake.keyframes if k.inserted]
    assert inserted and 0.5 in inserted  # the first over-threshold mid-point becomes a keyframe
    assert all(s["F_mae"] <= target for s in r.bake.segments) or len(r.bake.keyframes) == 9
    capped = write_keyframe_bake(str(tmp_path / "c"), bake_keyframes(
        open_source([scene]), BakeSettings(**SMALL), keyframes=2, max_error=1e-9, max_keyframes=4))
    assert len(capped.bake.keyframes) == 4
    assert capped.manifest["error"]["max_error"] == 1e-9
    assert [e["inserted"] for e in capped.manifest["keyframes"]].count(True) == 2


def test_loop_places_keys_over_one_cycle_and_wraps(tmp_path):
    path = moving_sphere_glb(tmp_path / "loop.glb", keys=(0.0, 1.0, 2.0), heights=(0.5, 1.0, 0.5))
    r = write_keyframe_bake(str(tmp_path / "out"), bake_keyframes(
        open_source([path]), BakeSettings(**SMALL), keyframes=4, loop=True, check_error=True))
    assert [k.time for k in r.bake.keyframes] == [0.0, 0.5, 1.0, 1.5]
    assert [(s["from"], s["to"], s["mid"]) for s in r.bake.segments][-1] == (1.5, 0.0, 1.75)
    keys = read_keyframes(r.files["manifest"])
    wrapped, direct = keys.at(2.0 + 0.25), keys.at(0.25)  # one period later
    assert np.array_equal(wrapped.F, direct.F) and np.array_equal(wrapped.B, direct.B)
    assert np.array_equal(keys.at(-5.0, loop=False).F, keys.maps(0).F)  # unlooped: clamp


# --- pure rules -------------------------------------------------------------------------------------


def test_segment_clamps_and_wraps():
    times = np.array([0.0, 1.0, 3.0])
    assert segment(times, -1.0) == (0, 0, 0.0) and segment(times, 9.0) == (2, 2, 0.0)
    assert segment(times, 1.0) == (1, 1, 0.0) and segment(times, 2.0) == (1, 2, 0.5)
    i, j, a = segment(times, 3.5, loop=True, period=(0.0, 4.0))  # last key -> first key of the next cycle
    assert (i, j) == (2, 0) and a == pytest.approx(0.5)
    assert segment(times, 5.0, loop=True, period=(0.0, 4.0)) == (1, 1, 0.0)
    np.testing.assert_allclose(keyframe_times(0, 2, 4, loop=True), [0, 0.5, 1, 1.5])
    np.testing.assert_allclose(keyframe_times(0, 2, 3), [0, 1, 2])
    np.testing.assert_allclose(frame_times(0, 1, 4), [0, 0.25, 0.5, 0.75, 1])
    np.testing.assert_allclose(frame_times(0, 1, 4, loop=True), [0, 0.25, 0.5, 0.75])
    assert segment_pairs([0.0, 1.0, 3.0], False, (0.0, 4.0)) == [(0, 1, 0.5), (1, 2, 2.0)]
    assert segment_pairs([0.0, 1.0, 3.0], True, (0.0, 4.0))[-1] == (2, 0, 3.5)
    assert segment_pairs([0.5, 1.0, 3.0], True, (0.0, 4.0))[-1] == (2, 0, 3.75)
    assert segment_pairs([1.5, 2.0, 3.0], True, (0.0, 4.0))[-1] == (2, 0, 0.25)  # the mid wraps past the end
    assert len(segment_pairs([0.0, 4.0], True, (0.0, 4.0))) == 1  # keys on both ends: no wrap stretch


def unit_rows(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_slerp_unit_follows_the_great_circle_and_stays_unit():
    rng = np.random.default_rng(1)
    b0, b1 = unit_rows(rng.normal(size=(500, 3))), unit_rows(rng.normal(size=(500, 3)))
    angle = np.arccos(np.clip((b0 * b1).sum(1), -1, 1))
    ok = angle < np.radians(OPPOSITE_DEG)
    for a in (0.25, 0.5, 0.9):
        m = slerp_unit(b0, b1, a)
        np.testing.assert_allclose(np.linalg.norm(m, axis=1), 1, atol=1e-12)
        to0 = np.arccos(np.clip((m * b0).sum(1), -1, 1))
        to1 = np.arccos(np.clip((m * b1).sum(1), -1, 1))
        np.testing.assert_allclose(to0[ok], a * angle[ok], atol=1e-6)  # constant speed along the arc
        np.testing.assert_allclose(to1[ok], (1 - a) * angle[ok], atol=1e-6)


def test_slerp_unit_of_nearly_opposite_and_zero_vectors():
    b0 = np.array([[0.0, 0.0, 1.0]])
    e = np.radians(180 - 0.5 * (180 - OPPOSITE_DEG))  # inside the "opposite" band
    b1 = np.array([[np.sin(e), 0.0, np.cos(e)]])
    assert np.array_equal(slerp_unit(b0, b1, 0.3), b0) and np.allclose(slerp_unit(b0, b1, 0.7), b1)
    exact = slerp_unit(b0, -b0, 0.5)
    assert np.isfinite(exact).all() and np.allclose(np.linalg.norm(exact), 1)
    zero = np.zeros((1, 3))
    assert np.array_equal(slerp_unit(zero, zero, 0.5), zero)
    assert np.array_equal(slerp_unit(zero, b0, 0.5), b0) and np.array_equal(slerp_unit(b0, zero, 0.5), b0)


def test_interpolate_maps_blends_F_linearly_and_returns_endpoints_as_they_are():
    rng = np.random.default_rng(2)
    cov = rng.random((8, 8)) > 0.3

    def maps():
        return Maps(rng.random((8, 8)).astype(np.float32), unit_rows(rng.normal(size=(8, 8, 3))).astype(np.float32),
                    rng.random((8, 8)).astype(np.float32) * 0.01, cov)

    m0, m1 = maps(), maps()
    assert interpolate_maps(m0, m1, 0.0) is m0 and interpolate_maps(m0, m1, 1.0) is m1
    mid = interpolate_maps(m0, m1, 0.25)
    np.testing.assert_allclose(mid.F, 0.75 * m0.F + 0.25 * m1.F, atol=1e-7)
    assert interpolation_error(m0, m0)["F_mae"] == 0.0
    bad = Maps(m1.F, m1.B, m1.stderr, ~cov)
    with pytest.raises(InputError, match="cover different texels"):
        interpolate_maps(m0, bad, 0.5)


def test_texels_at_the_rest_pose_are_the_rasterized_texels():
    """Re-evaluating (face, barycentrics) on the rest pose reproduces rasterize() bit for bit:
    the per-pose evaluation and the rasterizer agree."""
    v, f = icosphere([0, 0, 0], 1.0, 2)
    raw = RawMesh(v, f, None, None, "sphere")
    layout = rest_layout(raw)
    atlas = make_atlas(layout.mesh, "auto", 64)
    texels = rasterize(layout.mesh, atlas, 64)
    again = texels_at_pose(texels, posed_mesh(layout, Pose(v, None)))
    for name in ("position", "normal", "geo_normal"):
        np.testing.assert_allclose(getattr(again, name), getattr(texels, name), rtol=0, atol=1e-12)
    assert np.array_equal(texels_at_pose(texels, layout.mesh).position, texels.position)


def test_rest_layout_is_from_arrays_and_maps_poses_through_splits():
    """A cube without normals is split at its creases (24 vertices from 8) plus one degenerate
    face dropped; poses of the raw 8 vertices follow through the mapping."""
    v, f = trimesh.creation.box().vertices, trimesh.creation.box().faces
    f = np.concatenate([f, [[0, 0, 1]]])  # degenerate
    layout = rest_layout(RawMesh(v, f, None, None, "box"))
    ref = from_arrays(v, f)
    assert np.array_equal(layout.mesh.vertices, ref.vertices) and np.array_equal(layout.mesh.faces, ref.faces)
    assert len(layout.mesh.vertices) == 24 and len(layout.mesh.faces) == 12
    moved = posed_mesh(layout, Pose(2.0 * v + [1, 0, 0], None))
    np.testing.assert_allclose(moved.vertices, 2.0 * layout.mesh.vertices + [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(moved.normals, layout.mesh.normals, atol=1e-12)  # scaling keeps directions


# --- the shared animations ---------------------------------------------------------------------------

SHARED = [("AnimatedMorphCube.gltf", None), ("AnimatedMorphSphere.gltf", None), ("Fox.glb", "Walk")]


@pytest.mark.parametrize("name,animation", SHARED)
def test_shared_animations_bake_end_to_end(name, animation, tmp_path):
    path = str(asset("animated", name))
    r = write_keyframe_bake(str(tmp_path), bake_keyframes(
        open_source([path], animation), BakeSettings(**dict(SMALL, samples=32)), keyframes=3, check_error=True))
    stem = os.path.splitext(name)[0]
    for i in range(3):
        assert os.path.isfile(tmp_path / f"{stem}_k{i:03d}_ao.exr")
    for ext in (".glb", ".obj", "_keyframes.json"):
        assert os.path.isfile(tmp_path / f"{stem}{ext}")
    np.testing.assert_allclose(r.bake.layout.mesh.vertices, read_mesh([path]).vertices, rtol=0, atol=1e-12)  # rest pose
    m = json.load(open(r.files["manifest"]))
    assert len(m["error"]["segments"]) == 2 and m["times"][0] == 0.0
    keys = read_keyframes(r.files["manifest"])
    assert np.array_equal(keys.at(m["times"][1]).F, r.bake.keyframes[1].maps.F)
    if "Cube" in name:
        check_convex_cube(r.bake, path)


def check_convex_cube(r, path):
    """Every pose of the morphing cube is convex, so only rays below a face's own plane can be
    blocked: the file's morphed normals tilt up to a few degrees off the faces, and the cosine-
    weighted share of a hemisphere beyond a plane tilted by d is (1 - cos d) / 2 (the wedge
    result of test_trace). Where the normals match the faces, F is exactly 1."""
    source = open_source([path])
    for key in r.keyframes:
        posed = posed_mesh(r.layout, source.pose(key.time))
        assert trimesh.Trimesh(posed.vertices, posed.faces).is_convex
        tx = texels_at_pose(r.texels, posed)
        tilt = np.arccos(np.clip(np.einsum("nd,nd->n", tx.normal, tx.geo_normal), -1, 1))
        F = key.maps.F.reshape(-1)[tx.texel]
        assert np.all(F[tilt < 1e-7] == 1.0)
        bound = ((1 - np.cos(tilt)) / 2).mean()
        assert (1 - F).mean() <= bound + mc_tolerance(r.settings.samples, len(F))


@pytest.mark.parametrize("name,animation", SHARED[1:])
def test_shared_midpoint_error_falls_as_keyframes_grow(name, animation, tmp_path):
    path = str(asset("animated", name))
    mae = []
    for k in (3, 9):
        r = write_keyframe_bake(str(tmp_path / str(k)), bake_keyframes(
            open_source([path], animation), BakeSettings(**SMALL), keyframes=k, check_error=True))
        mae.append(np.mean([s["F_mae"] for s in r.bake.segments]))
    assert mae[1] < 0.6 * mae[0], mae


# --- command line ---------------------------------------------------------------------------------


def test_cli_bake_anim_and_interpolate_a_sequence(scene, tmp_path):
    out = str(tmp_path / "out")
    run = CliRunner().invoke(main, ["bake-anim", scene, "-o", out, "-k", "3", "--check-error", "-r", "32",
                                    "-s", "16", "--padding", "1", "--loop"])
    assert run.exit_code == 0, run.output
    assert "F MAE" in run.output and "sphere_keyframes.json" in run.output
    run = CliRunner().invoke(main, ["interpolate", os.path.join(out, "sphere_keyframes.json"), "--fps", "4",
                                    "-o", str(tmp_path / "seq")])
    assert run.exit_code == 0, run.output
    assert sorted(os.listdir(tmp_path / "seq")) == [f"sphere_f{n:04d}_ao.exr" for n in range(4)] + [
        "sphere_frames.json"]


def test_cli_errors_are_one_line_and_exit_2(scene, tmp_path):
    runner = CliRunner()
    r = runner.invoke(main, ["bake-anim", scene, "-o", str(tmp_path), "-k", "3", "--times", "0,1"])
    assert r.exit_code == 2 and "not both" in r.output
    r = runner.invoke(main, ["bake-anim", scene, "-o", str(tmp_path), "--animation", "jump"])
    assert r.exit_code == 2 and "no animation 'jump'; it has 'move'" in r.output
    r = runner.invoke(main, ["bake-anim", scene, "-o", str(tmp_path), "--times", "0,x"])
    assert r.exit_code == 2 and "--times" in r.output
    r = runner.invoke(main, ["interpolate", str(tmp_path / "none.json"), "-t", "0", "-o", str(tmp_path / "a.exr")])
    assert r.exit_code == 2 and "no such file" in r.output
    paths = write_pose_files(tmp_path, [0.5, 1.0])
    r = runner.invoke(main, ["bake-anim", *paths, "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and "need --times" in r.output
