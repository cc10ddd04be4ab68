"""Scene builders and helpers shared by the tests: analytic scenes (meshes, files, a moving GLB)
with their exact answers, the shared assets, the Monte Carlo tolerance, a point bake, and the
Khronos glTF validator. A builder used by one test file only stays in that file."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from aobake.config import BakeSettings
from aobake.exchange.obj import write_obj
from aobake.maps import PointSums
from aobake.mesh import Mesh, from_arrays
from aobake.scenes import box, combine, icosphere, quad
from aobake.surface import texels_for_points
from aobake.trace import trace
from tests.helpers.gltf_builder import GltfBuilder

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data"  # small reference files, committed
ASSETS = REPO.parent / "shared" / "assets"  # the shared real test data, never copied into the repo
VALIDATOR = REPO / ".venv" / "node" / "node_modules" / "gltf-validator"  # make install puts it there


# --- assets, tolerances, a point bake, the validator ----------------------------------------------

def asset(*parts) -> Path:
    """Path of a shared asset; skips the test when the shared folder is absent."""
    path = ASSETS.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared asset {path} not present")
    return path


def mc_tolerance(samples: int, points: int = 1) -> float:
    """4 sigma of a mean of binary visibility (sigma <= 0.5 / sqrt(N)), averaged over points."""
    return 4 * 0.5 / np.sqrt(samples * points)


def point_F(mesh: Mesh, points, samples: int = 256, **settings) -> tuple[np.ndarray, PointSums]:
    """F at surface points (traced, no atlas): (n,) float64 and the raw sums."""
    texels = texels_for_points(mesh, np.asarray(points, dtype=np.float64))
    sums, _ = trace(mesh, texels, BakeSettings(samples=samples, **settings))
    return sums.clear / sums.total, sums


def gltf_validator_available() -> bool:
    return shutil.which("node") is not None and VALIDATOR.is_dir()


def validate_glbs(paths) -> list[dict]:
    """The Khronos glTF-Validator's report of each GLB: {'path', 'errors', 'warnings', 'messages'}."""
    env = dict(os.environ, GLTF_VALIDATOR=str(VALIDATOR))
    script = Path(__file__).resolve().parent / "gltf_validator.js"
    out = subprocess.run(["node", str(script), *map(str, paths)], env=env,
                         capture_output=True, text=True, timeout=600, check=True).stdout
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def mtimes(folder) -> dict:
    """{path: st_mtime_ns} of every file under folder: equal before and after means untouched."""
    return {os.path.join(d, f): os.stat(os.path.join(d, f)).st_mtime_ns
            for d, _, files in os.walk(folder) for f in files}


# --- a sphere over a floor ------------------------------------------------------------------------

def sphere_over_floor(r: float = 1.0, d: float = 2.0, half: float = 4.0, scale: float = 1.0,
                      offset=(0.0, 0.0, 0.0)) -> Mesh:
    """A sphere of radius r centred at height d over the floor z = 0, |x|, |y| <= half, facing +z;
    all of it scaled by `scale`, then moved by `offset`. Below the centre F = 1 - (r/d)^2.

    The icosphere (4 subdivisions) has its vertices on the sphere. The floor only holds the points:
    no ray about +z from it meets it, and a small one keeps GL shadow texels small."""
    o = np.asarray(offset, float)
    floor = quad(np.array([-half, -half, 0]) * scale + o, [2 * half * scale, 0, 0], [0, 2 * half * scale, 0], n=2)
    sphere = icosphere(np.array([0, 0, d]) * scale + o, r * scale, 4)
    return from_arrays(*combine(floor[:2], sphere))


def sphere_over_yup_floor() -> Mesh:
    """A coarse y-up scene named sphere_floor: a unit icosphere (2 subdivisions) centred at y = 1.1
    over the 6 x 6 floor y = 0 facing +y (the env maps' up)."""
    v, f = combine(quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], n=2), icosphere([0, 1.1, 0], 1.0, 2))
    return from_arrays(v, f, name="sphere_floor")


MOVING_SPHERE_R = 0.25  # the radius of moving_sphere_glb's sphere


def moving_sphere_height(t):
    """moving_sphere_glb's centre height over the floor: 0.4 at t = 0 to 1.2 at t = 1 (linear keys)."""
    return 0.4 + 0.8 * np.asarray(t, float)


def moving_sphere_glb(path, keys=(0.0, 1.0), heights=None, interp="LINEAR") -> str:
    """A GLB: a 4 x 4 floor (z = 0, facing +z) and a sphere whose node moves along z, at
    moving_sphere_height(keys) unless `heights` are given; the animation is called move."""
    b = GltfBuilder()
    fv, ff, _ = quad([-2, -2, 0], [4, 0, 0], [0, 4, 0], n=8)
    sv, sf = icosphere([0, 0, 0], MOVING_SPHERE_R, 3)
    b.node(mesh=b.mesh(fv, ff))
    sphere = b.node(mesh=b.mesh(sv, sf), translation=[0, 0, 1.0])
    hs = moving_sphere_height(keys) if heights is None else heights
    b.animation([(sphere, "translation", list(keys), [[0, 0, h] for h in hs], interp)], name="move")
    return str(b.write(path))


# --- a floor under a thin disk (z up) ---------------------------------------------------------------

DISK_RADIUS, DISK_HEIGHT, DISK_OFFSET, DISK_THICK = 1.0, 0.5, 0.7, 1e-3


def disk_scene() -> Mesh:
    """A floor (z = 0, 6 x 6) under a thin closed disk of radius 1 whose underside is at 0.5."""
    floor = quad([-3, -3, 0], [6, 0, 0], [0, 6, 0], n=24)[:2]
    disk = trimesh.creation.cylinder(radius=DISK_RADIUS, height=DISK_THICK, sections=96)
    disk.apply_translation([DISK_OFFSET, 0, DISK_HEIGHT + DISK_THICK / 2])
    return from_arrays(*combine(floor, (np.asarray(disk.vertices), np.asarray(disk.faces))))


def exact_floor_F(p):
    """1 - view factor from floor points p (n, 3) to disk_scene's disk above them: (n,) cosine-weighted F.

    View factor of a differential element to a parallel coaxial disk of radius a at height h,
    offset r: (1 - (h^2 + r^2 - a^2) / sqrt((h^2 + r^2 + a^2)^2 - 4 r^2 a^2)) / 2. The 96-gon
    disk is the circle to 0.05% of its area.
    """
    r = np.hypot(p[:, 0] - DISK_OFFSET, p[:, 1])
    h, a = DISK_HEIGHT, DISK_RADIUS
    view = 0.5 * (1 - (h * h + r * r - a * a) / np.sqrt((h * h + r * r + a * a) ** 2 - 4 * r * r * a * a))
    return 1 - view


# --- high-to-low projection scenes (y up) -----------------------------------------------------------

TARGET_HALF = 2.0  # write_target's plane spans [-TARGET_HALF, TARGET_HALF]^2 in x and z, at y = 0, facing +y


def write_target(path, half=TARGET_HALF, y=0.0, n=1):
    """A square plane facing +y with its own UVs (u along +x, v along -z): texel (r, c) of an
    R x R map is centred over x = -half + 2 half (c + 1/2) / R, z = -half + 2 half (r + 1/2) / R."""
    v, f, uv = quad([-half, y, half], [2 * half, 0, 0], [0, 0, -2 * half], n=n)
    write_obj(str(path), v, np.tile([0.0, 1.0, 0.0], (len(v), 1)), uv, f)
    return str(path)


def write_mesh(path, vertices, faces):
    """vertices (n, 3) and faces (m, 3) written as they are (no merging) to path, its format by suffix."""
    trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False).export(str(path))
    return str(path)


def disk(radius, height, segments=256):
    """A horizontal disk (a fan), centred on the y axis at `height`."""
    a = np.linspace(0, 2 * np.pi, segments + 1)[:-1]
    v = np.vstack([[0.0, height, 0.0], np.column_stack([radius * np.cos(a), np.full(segments, height),
                                                       radius * np.sin(a)])])
    f = np.array([[0, 1 + (i + 1) % segments, 1 + i] for i in range(segments)])
    return v, f


def floor(height, half, n=8, x0=None, x1=None):
    """A horizontal floor at `height` facing +y over [x0, x1] x [-half, half] (default [-half, half])."""
    x0 = -half if x0 is None else x0
    x1 = half if x1 is None else x1
    v, f, _ = quad([x0, height, half], [x1 - x0, 0, 0], [0, 0, -2 * half], n=n)
    return v, f


# --- a batch of assets ----------------------------------------------------------------------------

BATCH_DEFAULTS = "[defaults]\nresolution = 32\nsamples = 16\npadding = 2\n"  # a batch config's small bake


def make_assets(tmp_path, bad: bool = False):
    """tmp_path/assets.toml: a batch of ball.obj, crate.ply and scene.obj (and broken.obj, with a
    NaN, when bad) under tmp_path/meshes, at BATCH_DEFAULTS; returns the config's path."""
    meshes = tmp_path / "meshes"
    meshes.mkdir(exist_ok=True)
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 1), process=False).export(meshes / "ball.obj")
    trimesh.Trimesh(*box([0, 0, 0], [1, 2, 1]), process=False).export(meshes / "crate.ply")
    ground = quad([-2, -2, 0], [4, 0, 0], [0, 4, 0], 2)[:2]
    trimesh.Trimesh(*combine(ground, icosphere([0, 0, 1], 0.5, 1)), process=False).export(meshes / "scene.obj")
    (meshes / "broken.obj").write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    names = ("ball.obj", "crate.ply", "scene.obj")
    text = BATCH_DEFAULTS + "".join(f'[[asset]]\ninputs = ["meshes/{n}"]\n' for n in names)
    if bad:
        text += '[[asset]]\ninputs = ["meshes/broken.obj"]\n'
    cfg = tmp_path / "assets.toml"
    cfg.write_text(text)
    return cfg
