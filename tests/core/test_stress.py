"""Numerical stability and bad input: each guarantee of docs/guarantees.md's list is a test here.

Slow cases (a 1M-triangle mesh) are in scripts/bench/stress.py and marked slow.
"""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import trimesh

from aobake.config import BakeSettings
from aobake.errors import ConfigError, InputError
from aobake.exchange.meshfile import read_mesh
from aobake.mesh import from_arrays
from aobake.scenes import box, combine, icosphere, quad
from aobake.topology import inverted_parts
from tests.helpers.scenes import REPO, mc_tolerance, point_F, sphere_over_floor

# --- 1. scale ------------------------------------------------------------------------------------

@pytest.mark.parametrize("scale", [1e-4, 1e-2, 1.0, 1e2, 1e4])
def test_scaled_scenes_give_the_same_F(scale):
    """Offsets and biases scale with the scene: F = 1 - (r/d)^2 below the sphere at every scale,
    and F = 0.5 at the foot of a wall."""
    mesh = sphere_over_floor(half=50.0, scale=scale)
    F, _ = point_F(mesh, [[0.0, 0.0, 0.0]], 4096)
    assert abs(F[0] - 0.75) < mc_tolerance(4096) + 2e-3
    floor = quad([0, -500 * scale, 0], [500 * scale, 0, 0], [0, 1000 * scale, 0], n=2)
    wall = quad([0, -500 * scale, 0], [0, 1000 * scale, 0], [0, 0, 500 * scale], n=2)
    F, _ = point_F(from_arrays(*combine(floor, wall)), [[1e-3 * scale, 0.0, 0.0]], 4096)
    assert abs(F[0] - 0.5) < mc_tolerance(4096) + 1e-3


# --- 2. position ---------------------------------------------------------------------------------

@pytest.mark.parametrize("offset", [1e5, 1e6])
def test_far_from_the_origin_no_acne_no_leaks(offset):
    """float32 keeps about 0.06 units at 1e6: without recentring every ray would self-hit (acne)
    or start below the surface (leaks). Open points stay exactly 1, the analytic one holds."""
    mesh = sphere_over_floor(half=50.0, offset=(offset, -offset, offset))
    o = np.array([offset, -offset, offset])
    F, _ = point_F(mesh, [o + [0.0, 0.0, 0.0]], 4096)
    assert abs(F[0] - 0.75) < mc_tolerance(4096) + 2e-3
    rng = np.random.default_rng(3)
    far_floor = o + np.column_stack([rng.uniform(20, 45, 32), rng.uniform(-45, 45, 32), np.zeros(32)])
    F, _ = point_F(mesh, far_floor, 256)
    # from 20 units the sphere subtends at most (1/20)^2 * cos: the floor is open to within that
    assert np.all(F >= 1 - 4 * mc_tolerance(256) - 1.0 / 400)
    top = o + [0.0, 0.0, 3.0]  # the sphere's top: convex, nothing above
    F, _ = point_F(mesh, [top], 1024)
    assert F[0] == 1.0


# --- 3. thin geometry ----------------------------------------------------------------------------

@pytest.mark.parametrize("gap", [1e-2, 1e-3, 1e-4, 1e-5])
def test_parallel_plates_do_not_leak(gap):
    """Two 1 x 1 plates a gap apart (fraction of the scene size): at the centre of the lower
    plate only the rim lets light in, a cosine-weighted fraction below 2 * gap / (L/2)."""
    lower = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 4)[:2]  # faces +z
    upper = quad([0, 0, gap], [0, 1, 0], [1, 0, 0], 4)[:2]  # faces -z
    mesh = from_arrays(*combine(lower, upper))
    pts = np.column_stack([np.linspace(0.3, 0.7, 8), np.full(8, 0.5), np.zeros(8)])
    F, _ = point_F(mesh, pts, 1024)
    assert F.max() <= 4 * gap + mc_tolerance(1024) / 4
    # and the upper plate's underside, facing down at the lower one, is just as closed
    F, _ = point_F(mesh, pts + [0, 0, gap], 1024)
    assert F.max() <= 4 * gap + mc_tolerance(1024) / 4


def test_single_sided_sheet_occludes_from_both_sides():
    """A sheet facing up is open on top (F = 1) and, seen from below, still an occluder: every
    triangle occludes whichever way it faces (embree does not cull back faces)."""
    sheet = quad([-50, -50, 1], [100, 0, 0], [0, 100, 0], 2)[:2]  # faces +z
    floor = quad([-5, -5, 0], [10, 0, 0], [0, 10, 0], 2)[:2]
    mesh = from_arrays(*combine(sheet, floor))
    F_top, _ = point_F(mesh, [[0.0, 0.0, 1.0]], 256)
    F_under, _ = point_F(mesh, [[0.0, 0.0, 0.0]], 1024)
    assert F_top[0] == 1.0
    assert F_under[0] < 1e-3 + mc_tolerance(1024) / 4  # the rim at 50 units: (1/50)^2 -> 4e-4


def test_coplanar_duplicate_triangles_do_not_self_occlude(caplog):
    """Duplicates are dropped with a count on loading; traced as they are (a Mesh built
    directly), they still do not shadow each other."""
    import logging

    from aobake.mesh import Mesh

    v, f, _ = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 2)
    with caplog.at_level(logging.WARNING, logger="aobake"):
        mesh = from_arrays(np.concatenate([v, v]), np.concatenate([f, f + len(v)]))
    assert len(mesh.faces) == len(f) and f"dropped {len(f)} duplicate faces" in caplog.text
    n = len(mesh.vertices)
    doubled = Mesh(np.concatenate([mesh.vertices, mesh.vertices]), np.concatenate([mesh.faces, mesh.faces + n]),
                   np.concatenate([mesh.normals, mesh.normals]), None)
    F, _ = point_F(doubled, [[0.3, 0.4, 0.0], [0.7, 0.2, 0.0]], 512)
    assert np.all(F == 1.0)


def test_inverted_normals_are_detected_and_F_is_the_inside_view(caplog):
    import logging

    with caplog.at_level(logging.WARNING, logger="aobake"):
        mesh = from_arrays(*icosphere([0, 0, 0], 1, 2)[:1], icosphere([0, 0, 0], 1, 2)[1][:, ::-1])
    assert inverted_parts(mesh) == (1, len(mesh.faces)) and "face inwards" in caplog.text
    F, _ = point_F(mesh, [[0.0, 0.0, 1.0]], 256)
    assert F[0] == 0.0  # its normals look into the closed interior
    outward = from_arrays(*icosphere([0, 0, 0], 1, 2))
    assert inverted_parts(outward) == (0, 0)


# --- 4. degenerate input -------------------------------------------------------------------------

def test_non_manifold_isolated_and_single_triangle_bake(tmp_path):
    from aobake.batch import bake_folder

    # three faces on one edge (non-manifold), an isolated vertex, a duplicate and a zero-area face
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1], [9, 9, 9], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [0, 1, 2], [0, 1, 6]])
    settings = BakeSettings(resolution=32, samples=16, quiet=True)
    res = bake_folder([], str(tmp_path / "a"), settings, mesh=from_arrays(v, f))
    # the zero-area face and the duplicate dropped
    assert len(res.bake.mesh.faces) == 3 and res.bake.maps.coverage.any()
    assert len(res.bake.mesh.vertices) < 2 * len(v)
    one = from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    res = bake_folder([], str(tmp_path / "b"), BakeSettings(resolution=16, samples=16, quiet=True), mesh=one)
    assert np.all(res.bake.maps.F[res.bake.maps.coverage] == 1.0)


# --- 5. accumulation -----------------------------------------------------------------------------

def test_sums_are_exact_counts_and_F_hits_0_and_1_exactly():
    """Counts are int64 and direction sums float64: F is exactly k/N, 0 and 1 included; where
    F = 0, B is the shading normal."""
    mesh = from_arrays(*combine(box([-1, -1, -1], [1, 1, 1], inward=True), box([3, 3, 3], [4, 4, 4])))
    F, sums = point_F(mesh, [[0.0, 0.0, -1.0], [3.5, 3.5, 4.0]], 1000)
    assert sums.clear.dtype == np.int64 and sums.direction.dtype == np.float64
    assert F[0] == 0.0 and F[1] == 1.0
    from aobake.maps import reduce_to_maps

    maps = reduce_to_maps(np.array([0, 1]), sums, 2)
    np.testing.assert_allclose(maps.B.reshape(-1, 3)[0], [0, 0, 1], atol=1e-6)  # normal of the floor inside


# --- 6. bad files and settings -------------------------------------------------------------------

def _good_obj(tmp_path):
    p = tmp_path / "ok.obj"
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 2), process=False).export(p)
    return p


@pytest.mark.parametrize("kind", ["obj_truncated", "obj_garbage", "ply_truncated", "glb_truncated",
                                  "glb_garbage", "ply_as_obj", "empty_glb"])
def test_truncated_or_corrupt_files_are_one_line_errors(tmp_path, kind):
    src = trimesh.Trimesh(*icosphere([0, 0, 0], 1, 2), process=False)
    ext = {"obj": ".obj", "ply": ".ply", "glb": ".glb", "empty": ".glb"}[kind.split("_")[0]]
    good = tmp_path / f"good{ext}"
    src.export(good)
    data = good.read_bytes()
    bad = tmp_path / f"bad{ext}"
    if kind.endswith("truncated"):
        bad.write_bytes(data[: len(data) // 3] if ext != ".obj" else b"v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    elif kind.endswith("garbage"):
        bad.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8)))
    elif kind == "ply_as_obj":
        src.export(tmp_path / "x.ply")
        bad = tmp_path / "bad.obj"
        bad.write_bytes((tmp_path / "x.ply").read_bytes())
    else:
        bad.write_bytes(b"")
    with pytest.raises(InputError) as exc:
        read_mesh([bad])
    assert str(exc.value).startswith(str(bad)) and "\n" not in str(exc.value)


def test_unreadable_file(tmp_path):
    p = _good_obj(tmp_path)
    os.chmod(p, 0)
    if os.access(p, os.R_OK):
        pytest.skip("running as a user who can read anything (root)")
    with pytest.raises(InputError, match="permission denied"):
        read_mesh([p])


def test_absurd_resolution_says_how_much_memory_before_allocating():
    with pytest.raises(ConfigError, match=r"resolution 100000 would need about [\d,]+ GiB"):
        BakeSettings(resolution=100000)
    for bad in (0, -5):
        with pytest.raises(ConfigError, match="resolution must be"):
            BakeSettings(resolution=bad)
    with pytest.raises(ConfigError, match="samples must be"):
        BakeSettings(samples=0)


def _cli(args, **kw):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "aobake.cli", *args], capture_output=True, text=True, env=env,
                          timeout=120, **kw)


def _no_partial_files(folder):
    if not os.path.isdir(folder):
        return True
    return not any(".tmp-" in name for name in os.listdir(folder))


def test_output_folder_that_cannot_be_written(tmp_path):
    p = _good_obj(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("a file where the folder should be")
    r = _cli(["bake", str(p), "-o", str(blocker / "out"), "-r", "16", "-s", "4", "-q"])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "cannot create" in r.stderr


def test_full_disk_leaves_no_partial_output(tmp_path):
    """A write that runs out of space (a file-size limit: EFBIG, as ENOSPC would be) is a
    one-line error, exit code 2, and every temporary file is gone."""
    p = _good_obj(tmp_path)
    out = tmp_path / "out"
    code = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000)); "
            "from aobake.cli import main; sys.argv = ['aobake'] + sys.argv[1:]; main()")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-c", code, "bake", str(p), "-o", str(out), "-r", "128", "-s", "4", "-q"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "cannot write" in r.stderr or "write failed" in r.stderr
    assert not out.exists()  # all or nothing: no file, no temporary, not even the new folder


def test_ctrl_c_during_the_trace_exits_130_with_no_output(tmp_path):
    p = tmp_path / "scene.obj"
    m = sphere_over_floor(half=50.0)
    trimesh.Trimesh(m.vertices, m.faces, process=False).export(p)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO), AOBAKE_PROGRESS="1")
    proc = subprocess.Popen([sys.executable, "-m", "aobake.cli", "bake", str(p), "-o", str(out), "-r", "256",
                             "-s", "4096", "--no-cache"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    seen = b""
    deadline = time.time() + 90
    while b"trace:" not in seen and time.time() < deadline and proc.poll() is None:
        seen += os.read(proc.stderr.fileno(), 256)  # progress lines say when the trace has begun
    assert b"trace:" in seen, seen
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"interrupted" in err
    assert not out.exists() or os.listdir(out) == []
