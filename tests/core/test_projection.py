"""High-to-low projection (`aobake bake LOW --from HIGH`): analytic scenes, misses, an independent
Embree reference, the cage forms, configs and the refusals.

Tolerances are 4 sigma of the binary estimator (2 / sqrt(N) at worst) unless a test says more.
"""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.batch import run_batch
from aobake.cli import main
from aobake.config import BakeSettings
from aobake.errors import ConfigError, InputError
from aobake.exchange.configfile import load_config
from aobake.exchange.images import read_image
from aobake.exchange.meshfile import read_mesh
from aobake.exchange.obj import write_obj
from aobake.pipeline import bake
from aobake.projection import smooth_normals
from aobake.scenes import combine, quad
from tests.helpers.scenes import TARGET_HALF as HALF
from tests.helpers.scenes import disk, floor, mc_tolerance, write_mesh, write_target


def disk_view_factor(r, h, a):
    """Cosine-weighted fraction of the hemisphere of an upward floor point that a parallel disk of
    radius r at height h above the floor covers, the point a from the disk's axis (the differential
    element-to-disk view factor)."""
    s = h * h + a * a
    return 0.5 * (1.0 - (s - r * r) / np.sqrt((s + r * r) ** 2 - 4 * a * a * r * r))


def texel_xz(res, half=HALF):
    """(R*R, 2) x and z of every texel centre of write_target's plane, row-major."""
    c = -half + 2 * half * (np.arange(res) + 0.5) / res
    x, z = np.meshgrid(c, c)
    return x.ravel(), z.ravel()


def settings(**kw):
    base = dict(resolution=32, samples=1024, uv="keep", quiet=True, padding=2, use_cache=False)
    base.update(kw)
    return BakeSettings(**base)


# --- analytic: a lifted floor under a disk ---------------------------------------------------------


@pytest.mark.parametrize("lift", [0.05, -0.05], ids=["source-above", "source-below"])
def test_lifted_floor_under_a_disk_projects_exactly_and_bakes_the_view_factor(tmp_path, lift):
    """Target: the plane y = 0. Source: a floor at y = lift (above or below it: the symmetric
    cage reaches both ways) under a disk of radius 0.8 at y = 1. The cage (0.2) is shorter than
    the way to the disk, so every ray lands on the floor straight under its texel: the source
    point is the texel's point lifted by exactly `lift`, and F there is 1 minus the disk's view
    factor from height 1 - lift."""
    r, top = 0.8, 1.0
    high = write_mesh(tmp_path / "high.obj", *combine(floor(lift, 3.0), disk(r, top)))
    low = write_target(tmp_path / "low.obj")
    res = 32
    result = bake([low], settings(resolution=res, sources=(high,), cage_distance=0.2))
    proj = result.extra["projection"]
    assert proj["texels_missed"] == 0 and proj["points_missed"] == 0 and proj["texels"] == res * res
    assert abs(proj["height"]["min"] - lift) < 1e-6 and abs(proj["height"]["max"] - lift) < 1e-6
    assert result.misses is not None and not result.misses.any()
    # the result is the target's: its mesh, atlas and texels; the points traced lie on the source
    assert len(result.mesh.faces) == 2 and np.allclose(result.texels.position[:, 1], 0.0)
    x, z = texel_xz(res)
    a = np.hypot(x, z)
    expected = 1.0 - disk_view_factor(r, top - lift, a)
    F = result.maps.F.ravel()
    # the 256-gon disk is inscribed: its area is short by (1 - sin(2 pi/256) 256 / 2 pi) = 1e-4
    tol = mc_tolerance(1024) + 1e-4
    assert np.all(np.abs(F - expected) < tol), np.abs(F - expected).max()
    assert abs(np.mean(F - expected)) < mc_tolerance(1024, res * res) + 1e-4
    # B: on the axis by symmetry straight up; off it, tilted away from the disk's centre
    B = result.maps.B.reshape(-1, 3)
    side = (a < r) & (np.abs(x) > 0.3)
    assert np.all(np.sign(B[side, 0]) == np.sign(x[side]))


def test_bent_normal_matches_quadrature_off_axis(tmp_path):
    """B under the disk, off its axis, against the mean unoccluded cosine-weighted direction
    integrated over the disk by quadrature: (2 pi / 3) n minus the disk's integral of w cos(theta)
    over its solid angle, normalized."""
    r, h = 0.8, 0.95
    high = write_mesh(tmp_path / "high.obj", *combine(floor(0.05, 3.0), disk(r, 1.0)))
    low = write_target(tmp_path / "low.obj")
    res, n = 16, 4096
    result = bake([low], settings(resolution=res, samples=n, sources=(high,), cage_distance=0.2))
    x, z = texel_xz(res)
    # quadrature over the disk in polar coordinates (midpoint rule, fine enough for 1e-4)
    rho = (np.arange(400) + 0.5) / 400 * r
    phi = (np.arange(800) + 0.5) / 800 * 2 * np.pi
    R, P = np.meshgrid(rho, phi)
    dA = (r / 400) * (2 * np.pi / 800) * R
    qx, qz = (R * np.cos(P)).ravel(), (R * np.sin(P)).ravel()
    B = result.maps.B.reshape(-1, 3)
    for i in np.flatnonzero(np.hypot(x, z) < 1.2)[::7]:
        d = np.column_stack([qx - x[i], np.full(qx.size, h), qz - z[i]])
        dist = np.linalg.norm(d, axis=1)
        w = d / dist[:, None]
        # dω = cos(θ_disk) dA / d², cos θ at the floor = cos θ_disk = h / d
        blocked = (w * ((h / dist) ** 2 / dist ** 2 * dA.ravel())[:, None]).sum(axis=0)
        m = np.array([0.0, 2 * np.pi / 3, 0.0]) - blocked
        expected = m / np.linalg.norm(m)
        angle = np.degrees(np.arccos(np.clip(B[i] @ expected, -1, 1)))
        # the mean of N unit vectors: each component's standard error <= 1/sqrt(N), over |m|/pi
        sigma = np.degrees(1 / np.sqrt(n) / (np.linalg.norm(m) / np.pi))
        assert angle < 4 * sigma, (i, angle, sigma)


# --- misses ------------------------------------------------------------------------------------------


def test_cage_too_short_for_half_the_source_reports_those_misses(tmp_path):
    """The source is a floor at y = 0.05 over x < 0 and at y = 0.3 over x > 0, under a low roof
    (F about 0.3). A cage of 0.1 reaches the first half only: exactly the texels over x > 0 (R/2
    columns) are misses, counted in the manifest, white in NAME_misses.png, and filled from their
    neighbours: F there is the hit side's (about 0.3), never F = 1."""
    res = 16
    roof = floor(0.6, 3.0)
    roof = (roof[0], roof[1][:, ::-1])  # facing down
    high = write_mesh(tmp_path / "high.obj", *combine(floor(0.05, 3.0, x1=0.0), floor(0.3, 3.0, x0=0.0), roof))
    low = write_target(tmp_path / "low.obj")
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", low, "--from", high, "--cage-distance", "0.1", "-o", str(out), "-r",
                                  str(res), "-s", "64", "--uv", "keep", "--padding", "2", "--no-cache"])
    assert r.exit_code == 0, r.output
    assert "found no source within the cage" in r.output
    manifest = json.loads((out / "low_manifest.json").read_text())
    proj = manifest["projection"]
    assert proj["texels_missed"] == res * res // 2 and proj["points_missed"] == res * res // 2
    assert proj["texels"] == res * res and proj["miss_fraction"] == 0.5
    assert manifest["files"]["misses_png"] == "low_misses.png"
    mask, _ = read_image(str(out / "low_misses.png"))
    x, _ = texel_xz(res)
    assert np.array_equal(mask[..., 0].ravel() > 0.5, x > 0)
    ao, _ = read_image(str(out / "low_ao.exr"))
    F = ao[..., 3].ravel()
    assert np.all(F[x > 0] < 0.6) and abs(F[x > 0].mean() - F[x < 0].mean()) < 0.1


def test_cage_that_reaches_no_source_reports_every_texel_missed(tmp_path):
    """A source 0.3 above the target and a cage of 0.1: every texel is a miss. The bake is still
    written, and says so: a warning, the manifest's counts, a white NAME_misses.png, and F = 0
    with B the target's normal (nothing to fill from), never F = 1."""
    high = write_mesh(tmp_path / "high.obj", *floor(0.3, 3.0))
    low = write_target(tmp_path / "low.obj")
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", low, "--from", high, "--cage-distance", "0.1", "-o", str(out), "-r",
                                  "8", "-s", "8", "--uv", "keep", "--no-cache"])
    assert r.exit_code == 0, r.output
    assert "every texel is a miss" in r.output and "high.obj" in r.output
    manifest = json.loads((out / "low_manifest.json").read_text())
    assert manifest["projection"]["texels_missed"] == manifest["projection"]["texels"] == 64
    assert manifest["projection"]["miss_fraction"] == 1.0 and manifest["counts"]["texels_missed"] == 64
    assert manifest["counts"]["rays"] == 0
    mask, _ = read_image(str(out / "low_misses.png"))
    assert np.all(mask == 1.0)
    ao, _ = read_image(str(out / "low_ao.exr"))
    assert np.all(ao[..., 3] == 0.0) and np.allclose(ao[..., 1], 1.0)


def test_front_and_back_distances_are_separate(tmp_path):
    """A source 0.1 below the target: found with a back distance of 0.15 whatever the front,
    missed with a back distance of 0.05 even with a long front."""
    high = write_mesh(tmp_path / "high.obj", *floor(-0.1, 3.0))
    low = write_target(tmp_path / "low.obj")
    hit = bake([low], settings(resolution=8, samples=8, sources=(high,), cage_front=0.01, cage_back=0.15))
    assert hit.extra["projection"]["texels_missed"] == 0
    miss = bake([low], settings(resolution=8, samples=8, sources=(high,), cage_front=1.0, cage_back=0.05))
    assert miss.extra["projection"]["texels_missed"] == 64


# --- an independent Embree reference -----------------------------------------------------------------


def corrugated(amplitude=0.25, lift=0.3, k=4.0, half=2.5, n=100):
    """A heightfield y = lift + amplitude sin(k x) cos(k z / 2) over [-half, half]^2, facing up."""
    v, f, _ = quad([-half, 0, half], [2 * half, 0, 0], [0, 0, -2 * half], n=n)
    v = v.copy()
    v[:, 1] = lift + amplitude * np.sin(k * v[:, 0]) * np.cos(k * v[:, 2] / 2)
    return v, f


def test_corrugated_source_over_a_plane_against_an_independent_embree_reference(tmp_path):
    """F and B of a corrugated source baked onto a flat target, checked at the projected points
    against a reference written here: the hit found by a plain embreex INTERSECT straight down
    from the cage, then 8192 random cosine rays per point about the source's interpolated normal,
    traced with embreex OCCLUDED from a point lifted 1e-4 off the triangle."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    v, f = corrugated()
    high = write_mesh(tmp_path / "high.obj", v, f)
    low = write_target(tmp_path / "low.obj")
    res, n_bake, n_ref = 16, 2048, 8192
    result = bake([low], settings(resolution=res, samples=n_bake, sources=(high,), cage_distance=0.7))
    assert result.extra["projection"]["texels_missed"] == 0
    source = read_mesh([high])
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, source.vertices.astype(np.float32), source.faces.astype(np.int32))
    x, z = texel_xz(res)
    pick = np.arange(0, res * res, 3)
    origins = np.column_stack([x[pick], np.full(len(pick), 0.7), z[pick]]).astype(np.float32)
    down = np.tile(np.float32([0, -1, 0]), (len(pick), 1))
    hit = scene.run(origins, down, output=1)
    face = np.asarray(hit["primID"])
    assert np.all(face >= 0)
    u, w = np.asarray(hit["u"], float), np.asarray(hit["v"], float)
    bary = np.column_stack([1 - u - w, u, w])
    corners = source.faces[face]
    p = np.einsum("nk,nkd->nd", bary, source.vertices[corners])
    normal = np.einsum("nk,nkd->nd", bary, source.normals[corners])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tri = source.vertices[corners]
    geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    geo /= np.linalg.norm(geo, axis=1, keepdims=True)
    assert np.allclose(p[:, [0, 2]], origins[:, [0, 2]], atol=1e-5)
    rng = np.random.default_rng(5)
    F_ref, B_ref = np.empty(len(pick)), np.empty((len(pick), 3))
    for i in range(len(pick)):
        nn = normal[i]
        t = np.cross(nn, [1.0, 0, 0] if abs(nn[0]) < 0.9 else [0, 1.0, 0])
        t /= np.linalg.norm(t)
        b = np.cross(nn, t)
        u1, u2 = rng.random(n_ref), rng.random(n_ref)
        rr, ph = np.sqrt(u1), 2 * np.pi * u2
        d = (rr * np.cos(ph))[:, None] * t + (rr * np.sin(ph))[:, None] * b + np.sqrt(1 - u1)[:, None] * nn
        o = np.tile((p[i] + 1e-4 * geo[i]).astype(np.float32), (n_ref, 1))
        clear = scene.run(o, d.astype(np.float32), query="OCCLUDED") == -1
        F_ref[i] = clear.mean()
        m = d[clear].sum(axis=0)
        B_ref[i] = m / np.linalg.norm(m)
    F = result.maps.F.ravel()[pick]
    assert F_ref.min() < 0.8  # the corrugation occludes: the test sees something
    tol = mc_tolerance(n_bake) + mc_tolerance(n_ref)
    assert np.all(np.abs(F - F_ref) < tol), np.abs(F - F_ref).max()
    assert abs(np.mean(F - F_ref)) < mc_tolerance(n_bake, len(pick)) + mc_tolerance(n_ref, len(pick))
    B = result.maps.B.reshape(-1, 3)[pick]
    angle = np.degrees(np.arccos(np.clip(np.einsum("nd,nd->n", B, B_ref), -1, 1)))
    # each estimate's mean direction: component error <= 1/sqrt(N) over its length (about 2F/3)
    sigma = np.degrees(np.hypot(1 / np.sqrt(n_bake), 1 / np.sqrt(n_ref)) / (2 * F_ref / 3))
    assert np.all(angle < 4 * sigma), (angle / sigma).max()


# --- cage forms, occlusion by the target, normals ------------------------------------------------------


def test_cage_mesh_equals_the_same_cage_distance(tmp_path):
    """A cage mesh that is the target moved 0.2 along its normal casts the rays --cage-distance
    0.2 casts (mirrored below by default): the same points, the same maps; and a cage mesh with
    other faces is refused, naming it."""
    high = write_mesh(tmp_path / "high.obj", *combine(floor(0.05, 3.0), disk(0.8, 1.0, 64)))
    low = write_target(tmp_path / "low.obj", n=3)
    cage = write_target(tmp_path / "cage.obj", y=0.2, n=3)
    a = bake([low], settings(resolution=16, samples=64, sources=(high,), cage_distance=0.2))
    b = bake([low], settings(resolution=16, samples=64, sources=(high,), cage=cage))
    assert b.extra["projection"]["texels_missed"] == 0
    assert np.abs(a.maps.F - b.maps.F).max() <= 1 / 64
    assert b.extra["projection"]["cage"]["mesh"] == cage
    inner = write_target(tmp_path / "inner.obj", y=-0.2, n=3)
    records: list = []
    handler = logging.Handler()
    handler.emit = records.append  # type: ignore[method-assign]
    logging.getLogger("aobake").addHandler(handler)
    try:
        bake([low], settings(resolution=8, samples=8, sources=(high,), cage=inner, cage_back=0.5))
    finally:
        logging.getLogger("aobake").removeHandler(handler)
    assert any("18 of 18 cage faces lie inside the target" in r.getMessage() for r in records)
    other = write_target(tmp_path / "other.obj", y=0.2, n=2)
    with pytest.raises(InputError, match="other.obj: a cage needs the target's topology"):
        bake([low], settings(resolution=8, samples=8, sources=(high,), cage=other))


def test_low_occludes_blocks_a_source_below_the_target(tmp_path):
    """A source floor 0.05 below the target: by default nothing is above it (F = 1); with
    --low-occludes the 4 x 4 target plane covers its hemisphere but for a thin rim (F < 0.01 at
    the centre: the view factor of the plane's outside from depth 0.05 is below 1e-3)."""
    high = write_mesh(tmp_path / "high.obj", *floor(-0.05, 3.0))
    low = write_target(tmp_path / "low.obj")
    free = bake([low], settings(resolution=8, samples=128, sources=(high,), cage_distance=0.1))
    assert np.all(free.maps.F == 1.0)
    shut = bake([low], settings(resolution=8, samples=128, sources=(high,), cage_distance=0.1, low_occludes=True))
    assert shut.maps.F[3:5, 3:5].max() < 0.01
    assert shut.extra["projection"]["low_occludes"] is True


def test_smooth_normals_weld_crease_splits():
    """A cube's crease-split corners (three normals each) share one averaged normal: the
    diagonal, so the rays of faces meeting at an edge do not part; a smooth mesh keeps its own."""
    import trimesh

    from aobake.mesh import from_arrays

    box = trimesh.creation.box()
    mesh = from_arrays(box.vertices, box.faces)
    assert len(mesh.vertices) == 24  # split at the 90 degree creases
    n = smooth_normals(mesh)
    corner = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    assert np.allclose(n, corner, atol=1e-12)
    # a smooth mesh (one normal per position) keeps its own shading normals, bit for bit
    sphere = trimesh.creation.icosphere(subdivisions=2)
    ball = from_arrays(sphere.vertices, sphere.faces)
    assert np.array_equal(smooth_normals(ball), ball.normals)


# --- settings, configs, batch, refusals ---------------------------------------------------------------


@pytest.mark.parametrize("kw, message", [
    (dict(cage_distance=0.1), "give --from HIGH"),
    (dict(sources=("h.obj",), cage_distance=0.1, cage_front=0.1, cage_back=0.1), "not both"),
    (dict(sources=("h.obj",), cage_front=0.1), "go together"),
    (dict(sources=("h.obj",), cage="c.obj", cage_distance=0.1), "drop --cage-distance"),
    (dict(sources=("h.obj",), cage_distance=0.0), "no depth"),
    (dict(sources=("h.obj",), cage_distance=-1.0), r"a distance in \[0, 1e\+30\]"),
    (dict(sources=("h.obj",), per_vertex=True), "not with --per-vertex"),
    (dict(from_rule="_low"), "LOW:HIGH"),
    (dict(from_rule="_low:_high", sources=("h.obj",)), "not both"),
])
def test_bad_projection_settings(kw, message):
    with pytest.raises(ConfigError, match=message):
        BakeSettings(**kw)


def test_cli_refusals_are_one_line_exit_2(tmp_path):
    low = write_target(tmp_path / "low.obj")
    runner = CliRunner()
    r = runner.invoke(main, ["bake", low, "--cage-distance", "0.1", "-o", str(tmp_path / "o"), "-q"])
    assert r.exit_code == 2 and "give --from HIGH" in r.output
    r = runner.invoke(main, ["bake", low, "--from", str(tmp_path / "missing.obj"), "-o", str(tmp_path / "o"), "-q",
                             "--uv", "keep", "-r", "8"])
    assert r.exit_code == 2 and "missing.obj" in r.output
    r = runner.invoke(main, ["bake-anim", low, "--from", low, "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--from" in r.output


def test_bake_anim_refuses_projection():
    from aobake.anim.bake import bake_keyframes

    with pytest.raises(ConfigError, match="not supported for keyframes"):
        bake_keyframes(None, BakeSettings(sources=("h.obj",)))


def test_config_from_and_cage_keys_resolve_against_the_config(tmp_path):
    (tmp_path / "m").mkdir()
    cfg = tmp_path / "hero.toml"
    cfg.write_text('[[asset]]\nname = "hero"\ninputs = ["m/hero_low.obj"]\nfrom = ["m/hero_high.obj"]\n'
                   'cage = "m/cage.obj"\ncage_back = 0.05\nlow_occludes = true\n')
    (asset,) = load_config(cfg)
    s = asset.settings
    assert s.sources == (str(tmp_path / "m" / "hero_high.obj"),) and s.cage == str(tmp_path / "m" / "cage.obj")
    assert s.cage_back == 0.05 and s.low_occludes
    assert s.to_dict()["sources"] == [str(tmp_path / "m" / "hero_high.obj")]
    bad = tmp_path / "bad.toml"
    bad.write_text('[[asset]]\ninputs = ["a.obj"]\nfrom = 3\n')
    with pytest.raises(ConfigError, match="bad.toml"):
        load_config(bad)


def test_batch_name_rule_bakes_high_onto_low_and_rebuilds_when_the_source_changes(tmp_path):
    """[defaults] from_rule = "_low:_high": each NAME_low bakes from NAME_high beside it; the
    source's bytes are part of the build key, so editing it rebakes that asset (and says why)."""
    for name, lift in (("rock", 0.05), ("crate", 0.08)):
        write_target(tmp_path / f"{name}_low.obj")
        write_mesh(tmp_path / f"{name}_high.obj", *combine(floor(lift, 3.0), disk(0.8, 1.0, 32)))
    cfg = tmp_path / "props.toml"
    cfg.write_text('[defaults]\nfrom_rule = "_low:_high"\ncage_distance = 0.2\nresolution = 8\nsamples = 16\n'
                   'uv = "keep"\nuse_cache = false\n\n[[asset]]\ninputs = ["rock_low.obj"]\n\n'
                   '[[asset]]\ninputs = ["crate_low.obj"]\n')
    build = tmp_path / "build"
    rows = run_batch(load_config(cfg), str(build), echo=lambda m: None)
    assert [r.status for r in rows] == ["baked", "baked"], [r.reason for r in rows]
    manifest = json.loads((build / "rock_low" / "rock_low_manifest.json").read_text())
    assert manifest["projection"]["sources"][0]["path"] == str(tmp_path / "rock_high.obj")
    assert abs(manifest["projection"]["height"]["mean"] - 0.05) < 1e-6
    rows = run_batch(load_config(cfg), str(build), echo=lambda m: None)
    assert [r.status for r in rows] == ["up to date", "up to date"]
    write_mesh(tmp_path / "rock_high.obj", *combine(floor(0.06, 3.0), disk(0.8, 1.0, 32)))
    rows = run_batch(load_config(cfg), str(build), echo=lambda m: None)
    assert [r.status for r in rows] == ["baked", "up to date"]
    assert "rock_high.obj" in rows[0].reason


def test_name_rule_needs_the_namesake(tmp_path):
    low = write_target(tmp_path / "rock_low.obj")
    with pytest.raises(InputError, match="finds no rock_high"):
        bake([low], settings(resolution=8, samples=8, from_rule="_low:_high"))
    plain = write_target(tmp_path / "rock.obj")
    with pytest.raises(InputError, match="does not end in '_low'"):
        bake([plain], settings(resolution=8, samples=8, from_rule="_low:_high"))


def test_adaptive_sampling_works_on_projected_points(tmp_path):
    high = write_mesh(tmp_path / "high.obj", *combine(floor(0.05, 3.0), disk(0.8, 1.0, 64)))
    low = write_target(tmp_path / "low.obj")
    result = bake([low], settings(resolution=16, samples=1024, min_samples=32, target_error=0.02,
                                  sources=(high,), cage_distance=0.2))
    x, z = texel_xz(16)
    expected = 1.0 - disk_view_factor(0.8, 0.95, np.hypot(x, z))
    report = result.info["adaptive"]
    assert report["rays_saved"] > 0
    # each texel stops once its binomial standard error is below 0.02: 4 of those, plus noise
    assert np.all(np.abs(result.maps.F.ravel() - expected) < 4 * 0.02 + 0.01)


def test_gl_bake_projects_too(tmp_path, gl_ctx):
    """--method gl shades the same projected source points: F within the shadow maps' band of
    the analytic view factor (a coarse check; ci_compare holds the RT-vs-GL theory)."""
    high = write_mesh(tmp_path / "high.obj", *combine(floor(0.05, 3.0), disk(0.8, 1.0, 64)))
    low = write_target(tmp_path / "low.obj")
    result = bake([low], settings(resolution=16, method="gl", lights=256, shadow_resolution=1024,
                                  sources=(high,), cage_distance=0.2))
    x, z = texel_xz(16)
    expected = 1.0 - disk_view_factor(0.8, 0.95, np.hypot(x, z))
    assert result.extra["projection"]["texels_missed"] == 0
    # 256 lights: a Fibonacci set's quadrature error of a disk's cosine-weighted cap is a few 1e-2
    assert np.abs(result.maps.F.ravel() - expected).mean() < 0.02


def test_reference_refuses_a_projected_bake_folder(tmp_path):
    """`aobake shade --reference` re-traces a bake's texels from NAME.obj, the target: a high-to-low
    bake's F was traced on the source, so the folder cannot give them; one clear error."""
    from aobake.exchange.bakeread import read_bake

    high = write_mesh(tmp_path / "high.obj", *floor(0.05, 3.0))
    low = write_target(tmp_path / "low.obj")
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", low, "--from", high, "--cage-distance", "0.1", "-o", str(out), "-r", "8",
                                  "-s", "8", "--uv", "keep", "-q", "--no-cache"])
    assert r.exit_code == 0, r.output
    read_bake(str(out / "low_ao.exr"))  # the maps alone are fine
    with pytest.raises(InputError, match="high-to-low bake"):
        read_bake(str(out / "low_ao.exr"), geometry=True)


def test_tangent_space_B_of_a_projection_is_in_the_target_frame(tmp_path):
    """--bent-space tangent on a high-to-low bake converts B in the TARGET's MikkTSpace frames:
    on write_target's plane (u along +x, v along -z, normal +y) the frame is T = +x, bitangent
    = +v = -z, N = +y, so Bt = (B.x, -B.z, B.y) at every texel, while the corrugated source
    bends B texel by texel: the flat low-poly's tangent-space map carries the source's detail."""
    v, f = corrugated()
    high = write_mesh(tmp_path / "high.obj", v, f)
    low = write_target(tmp_path / "low.obj")
    result = bake([low], settings(resolution=16, samples=64, sources=(high,), cage_distance=0.7,
                                  bent_space="tangent"))
    B = result.maps.B[result.maps.coverage]
    Bt = result.Bt[result.maps.coverage]
    assert np.allclose(Bt, np.column_stack([B[:, 0], -B[:, 2], B[:, 1]]), atol=1e-5)
    assert np.degrees(np.arccos(np.clip(Bt[:, 2], -1, 1))).max() > 10  # the detail is there


def test_supersampled_texels_count_partial_misses(tmp_path):
    """With --supersample 2 on an odd resolution (15), the step of the source at x = 0 (reached
    over x < 0, out of reach 0.3 below over x > 0) runs through the middle column of texels: 2 of
    its 4 points miss there (fraction 0.5, a partial miss that keeps the value of its hit points),
    the 7 columns beyond are whole misses: 105 texels. Nothing occludes the floor that is hit."""
    high = write_mesh(tmp_path / "high.obj", *combine(floor(0.05, 3.0, x1=0.0), floor(-0.3, 3.0, x0=0.0)))
    low = write_target(tmp_path / "low.obj")
    result = bake([low], settings(resolution=15, samples=16, supersample=2, sources=(high,), cage_distance=0.1))
    p = result.extra["projection"]
    assert p["texels_missed"] == 105 and p["texels_partly_missed"] == 15 and p["points_missed"] == 105 * 4 + 15 * 2
    assert np.all(result.misses[:, 7] == 0.5) and np.all(result.misses[:, 8:] == 1.0)
    assert np.all(result.misses[:, :7] == 0)
    assert np.all(result.maps.F[:, :8] == 1.0)  # an open floor, and the misses filled from it (push-pull
    assert np.all(result.maps.F[:, 8:] > 1 - 1e-6)  # averages in float32)


def test_method_both_projects_both_bakes(tmp_path, gl_ctx):
    high = write_mesh(tmp_path / "high.obj", *combine(floor(0.05, 3.0), disk(0.8, 1.0, 64)))
    low = write_target(tmp_path / "low.obj")
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", low, "--from", high, "--cage-distance", "0.2", "-o", str(out), "-r", "16",
                                  "-s", "64", "--method", "both", "--lights", "64", "--shadow-resolution", "512",
                                  "--uv", "keep", "-q", "--no-cache"])
    assert r.exit_code == 0, r.output
    manifest = json.loads((out / "low_manifest.json").read_text())
    assert manifest["projection"]["texels_missed"] == 0
    assert (out / "low_gl_ao.exr").is_file() and (out / "low_misses.png").is_file()


@pytest.mark.parametrize("scale", [1e-12, 1e12])
def test_projection_at_extreme_scales(tmp_path, scale):
    """Regression: the projection rays must be put in the Embree scene's own frame (recentred and
    power-of-two scaled, trace.frame_scale, which main gained while this was written); recentred
    only, at 1e12 and 1e-12 every ray missed the scaled source. The lifted floor scaled by
    `scale` projects as at scale 1: no misses, height 0.05 scale, and the same F."""
    v, f = combine(floor(0.05, 3.0), disk(0.8, 1.0, 64))
    high = str(tmp_path / "high.obj")
    with open(high, "w") as out:  # full precision: trimesh's OBJ writer rounds to 8 decimals
        out.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in np.asarray(v) * scale)
        out.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    tv, tf, uv = quad([-HALF * scale, 0, HALF * scale], [2 * HALF * scale, 0, 0], [0, 0, -2 * HALF * scale], n=1)
    low = str(tmp_path / "low.obj")
    write_obj(low, tv, np.tile([0.0, 1.0, 0.0], (len(tv), 1)), uv, tf)
    result = bake([low], settings(resolution=8, samples=64, sources=(high,), cage_distance=0.2 * scale))
    p = result.extra["projection"]
    assert p["texels_missed"] == 0
    assert abs(p["height"]["mean"] / scale - 0.05) < 1e-6
    plain = write_mesh(tmp_path / "plain.obj", v, f)
    ref = bake([write_target(tmp_path / "low1.obj")], settings(resolution=8, samples=64, sources=(plain,),
                                                               cage_distance=0.2))
    assert np.abs(result.maps.F - ref.maps.F).max() <= 2 / 64


def test_miss_warning_names_the_file_and_suggests_the_cage_it_needs(tmp_path):
    """Issue 29: the warning said 'shown in NAME_misses.png' with the literal word NAME, and
    suggested no cage. Half the source at y = 0.05 and half at 0.3 under a roof at 0.6, a cage of
    0.1: the missed texels' nearest source lies 0.3 above, so the advice is a front of 1.25 x 0.3
    rounded up (0.38, short of the roof) and the back as it was; a bake with it misses nothing."""
    roof = floor(0.6, 3.0)
    high = write_mesh(tmp_path / "high.obj", *combine(floor(0.05, 3.0, x1=0.0), floor(0.3, 3.0, x0=0.0),
                                                      (roof[0], roof[1][:, ::-1])))
    low = write_target(tmp_path / "low.obj")
    args = ["bake", low, "--from", high, "-r", "8", "-s", "8", "--uv", "keep", "--no-cache", "--name", "rock"]
    r = CliRunner().invoke(main, [*args, "--cage-distance", "0.1", "-o", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    assert "shown in rock_misses.png" in r.output and "NAME_misses" not in r.output
    assert "lies up to 0.3 above the target: try --cage-front 0.38 --cage-back 0.1" in r.output
    r = CliRunner().invoke(main, [*args, "--cage-front", "0.38", "--cage-back", "0.1", "-o", str(tmp_path / "b"), "-q"])
    assert r.exit_code == 0, r.output
    proj = json.loads((tmp_path / "b" / "rock_manifest.json").read_text())["projection"]
    assert proj["texels_missed"] == 0 and proj["height"]["max"] == pytest.approx(0.3, abs=1e-6)


def test_a_cage_of_the_wrong_topology_fails_before_the_source_loads(tmp_path):
    """Issue 29: a wrong cage was reported after a 327k-face source had loaded (15 s in). With a
    source that cannot load at all, the error is the cage's: it was checked first."""
    low = write_target(tmp_path / "low.obj")
    cage = write_mesh(tmp_path / "cage.obj", *floor(0.1, 2.0, n=3))  # 18 faces, the target has 2
    broken = tmp_path / "high.obj"
    broken.write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    r = CliRunner().invoke(main, ["bake", low, "--from", str(broken), "--cage", cage, "-o", str(tmp_path / "o"),
                                  "-r", "8", "-s", "4", "--uv", "keep", "--no-cache", "-q"])
    assert r.exit_code == 2 and "cage.obj: a cage needs the target's topology" in r.output, r.output
