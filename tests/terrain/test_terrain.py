"""Terrain from a density: conventions, marching cubes in blocks without seams, the density AO
and the RT per-vertex bake against exact answers, the files and the CLI.

Exact answers used (all cosine-weighted, unbounded rays):
* open flat ground: F = 1 (nothing above the tangent plane);
* a planet (a ball): F = 1 (convex);
* a hemispherical pit of radius r: F = 1/2 at its bottom (the opening is a 45-degree cone,
  sin^2 45 = 1/2) and, more, at every point of its spherical wall: from a point on a sphere the
  cosine-weighted view factor of any part of the sphere is that part's share of the sphere's
  area, and the opening lets through exactly the rays that would reach the missing upper
  hemisphere, half the area.
Tolerances: RT, 4 sigma of binary visibility over its rays (sigma <= 0.5 / sqrt(N)) plus the
marching-cubes geometry (the sharp rim is cut by at most one cell h, which widens the opening:
F = 1/2 + cut / 2r); the density estimator, the issue's acceptance bound 0.1 (its bias is a
documented property of the sample pattern and soft decision, measured by
scripts/bench/bench_terrain.py, not a noise term).
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.cli import main
from aobake.errors import ConfigError, InputError
from aobake.terrain import (
    DensityAOSettings,
    Flat,
    Grid,
    Pit,
    Planet,
    TerrainSettings,
    bake_terrain,
    compare_vertex_ao,
    preset,
    write_terrain_folder,
)
from aobake.terrain.ao import Pattern, density_ao, occupancy
from aobake.terrain.density import Noisy
from aobake.terrain.grid import signed_distance
from aobake.terrain.noise import perlin, perlin_table
from aobake.terrain.polygonise import Lattice, block_indices, lattice_of, polygonise_block, sample_block, weld

DENSITY_BOUND = 0.1  # the issue's acceptance bound for density sampling


def grid_of(fn, bounds, shape) -> Grid:
    """A sampled volume of `fn` whose first and last samples lie on `bounds`."""
    b = np.asarray(bounds, dtype=np.float64)
    axes = [np.linspace(b[0, a], b[1, a], shape[a]) for a in range(3)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return Grid.from_array(fn(p.reshape(-1, 3)).reshape(p.shape[:3]), b)


def polygonise(density, lattice: Lattice, block: int):
    blocks = [polygonise_block(sample_block(density, lattice, i, block, 2), lattice, i, block, 2)
              for i in block_indices(lattice, block)]
    return weld(blocks, lattice.cell)


def edges_used_once(faces: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return u[c == 1]


def rt_tolerance(samples: int, cell: float, radius: float) -> float:
    """4 sigma of one surface point's binary visibility plus the rim cut of at most a cell."""
    return 4 * 0.5 / np.sqrt(samples) + cell / (2 * radius)


# --- density conventions --------------------------------------------------------------------

def test_sign_convention_rock_is_positive():
    p = np.array([[0.0, -0.1, 0.0], [0.0, 0.1, 0.0]])
    assert np.all(Flat()(p) == [0.1, -0.1])  # rock below y = 0
    assert Planet()(np.zeros((1, 3)))[0] == 1.0 and Planet()(np.array([[2.0, 0, 0]]))[0] == -1.0
    pit = Pit(radius=0.5)
    assert pit(pit.bottom[None] + [0, 0.01, 0])[0] < 0 < pit(pit.bottom[None] - [0, 0.01, 0])[0]
    assert pit(np.array([[2.0, -0.01, 0.0]]))[0] > 0  # ground away from the pit is rock below 0


def test_grid_reproduces_samples_and_extends_its_border():
    g = grid_of(Flat(), [[-1, -1, -1], [1, 1, 1]], (5, 9, 5))
    lattice = Lattice.of_grid(g)
    pts = lattice.points([0, 0, 0], lattice.shape).reshape(-1, 3)
    np.testing.assert_allclose(g(pts), -pts[:, 1], atol=1e-12)
    # beyond the box the border values extend: flat ground stays flat, sky above stays the top row
    far = np.array([[5.0, 0.25, -7.0], [0.0, 3.0, 0.0]])
    np.testing.assert_allclose(g(far), [-0.25, -1.0], atol=1e-12)
    assert g.outside(far).all() and not g.outside(pts).any()


def test_signed_distance_is_scale_free_and_exact_at_planes():
    h = 0.1
    plane = lambda p: 0.3 * p[:, 0] - p[:, 1] + 0.05  # noqa: E731  rock below a tilted plane
    g = grid_of(plane, [[-1, -1, -1], [1, 1, 1]], (21, 21, 21))
    exact = grid_of(lambda p: plane(p) / np.hypot(0.3, 1.0), [[-1, -1, -1], [1, 1, 1]], (21, 21, 21)).values
    sd = signed_distance(g.values, np.full(3, h))
    assert np.all(np.sign(sd) == np.sign(exact))
    # samples with a neighbour across the surface: exact (linear density); all others: within half a cell
    rock = g.values > 0
    near = np.zeros_like(rock)
    for a in range(3):
        change = np.diff(rock, axis=a)
        near[tuple(slice(0, -1) if b == a else slice(None) for b in range(3))] |= change
        near[tuple(slice(1, None) if b == a else slice(None) for b in range(3))] |= change
    np.testing.assert_allclose(sd[near], exact[near], atol=1e-9)
    assert np.abs(sd - exact).max() <= 0.5 * h
    np.testing.assert_allclose(signed_distance(100 * g.values, np.full(3, h)), sd, rtol=1e-12, atol=1e-12)
    # a binary rock mask: the surface is half way between samples, as marching cubes puts it
    mask = np.where(g.values > 0, 1.0, -1.0)
    sd_mask = signed_distance(mask, np.full(3, h))
    assert np.abs(sd_mask - exact).max() <= h


def test_perlin_noise_is_seeded_and_zero_on_the_lattice():
    perm = perlin_table(3)
    lattice_points = np.random.default_rng(0).integers(-50, 50, (100, 3)).astype(float)
    assert np.abs(perlin(lattice_points, perm)).max() < 1e-6
    p = np.random.default_rng(1).uniform(-20, 20, (2000, 3))
    a, b = perlin(p, perm), perlin(p, perlin_table(4))
    assert np.array_equal(a, perlin(p, perlin_table(3))) and not np.allclose(a, b)
    assert np.abs(a).max() <= 1.1 and a.std() > 0.1


def test_noise_octaves_below_the_detail_are_left_out():
    n = Noisy(octaves=8, seed=2)
    p = np.random.default_rng(2).uniform(-1, 1, (500, 3))
    three = Noisy(octaves=3, seed=2)
    # detail between octave 2's and octave 3's wavelengths: exactly the first three octaves
    np.testing.assert_array_equal(n(p, detail=0.5 * (n.wavelength(2) + n.wavelength(3))), three(p))
    assert not np.allclose(n(p), three(p))


# --- polygonisation -------------------------------------------------------------------------

def test_planet_is_closed_and_faces_the_air():
    lattice = Lattice.covering([[-1.25] * 3, [1.25] * 3], 24)
    mesh = polygonise(Planet(), lattice, 8)
    assert len(edges_used_once(mesh.faces)) == 0  # watertight: 27 blocks weld without seams
    tri = mesh.positions[mesh.faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("fd,fd->f", cross, tri.mean(axis=1)) > 0)  # every face looks outwards
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-12)
    radial = mesh.positions / np.linalg.norm(mesh.positions, axis=1, keepdims=True)
    assert np.einsum("vd,vd->v", mesh.normals, radial).min() > 0.99
    volume = np.einsum("fd,fd->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    # the mesh lies inside the ball: vertices by at most h^2 / 8R (linear interpolation of a
    # concave d along an edge), facets by at most 3h^2 / 8R more (each lies in one cube of side h,
    # so within sqrt(3) h / 2 of its vertices): a deficit of at most 4 pi R^2 * h^2 / 2R
    h = lattice.cell
    assert 0 < 4 / 3 * np.pi - volume < 2 * np.pi * h * h


@pytest.mark.parametrize("density", [Planet(), Pit(radius=0.4), preset("noise", octaves=4, seed=1)],
                         ids=["planet", "pit", "noise"])
def test_block_size_does_not_change_the_mesh(density):
    lattice = lattice_of(density, resolution=20)
    ref = polygonise(density, lattice, 64)
    for block in (4, 7):
        other = polygonise(density, lattice, block)
        np.testing.assert_array_equal(other.keys, ref.keys)
        np.testing.assert_array_equal(other.positions, ref.positions)
        np.testing.assert_array_equal(other.normals, ref.normals)
        assert {tuple(r) for r in _rotate_min_first(other.faces)} == {tuple(r) for r in _rotate_min_first(ref.faces)}


def _rotate_min_first(f: np.ndarray) -> np.ndarray:
    """Faces as cyclic tuples starting at their smallest index (same winding, same tuple)."""
    k = f.argmin(axis=1)
    return np.stack([f[np.arange(len(f)), (k + i) % 3] for i in range(3)], axis=1)


def test_open_ground_has_borders_only_at_the_lattice_edge():
    lattice = Lattice.covering([[-1, -0.5, -1], [1, 0.5, 1]], 16)
    mesh = polygonise(Pit(radius=0.4), lattice, 5)
    border = mesh.positions[np.unique(edges_used_once(mesh.faces))]
    lo, hi = lattice.bounds
    on_rim = np.isclose(border[:, 0], lo[0]) | np.isclose(border[:, 0], hi[0]) | \
        np.isclose(border[:, 2], lo[2]) | np.isclose(border[:, 2], hi[2])
    assert on_rim.all()  # no seam between blocks, no hole inside


def test_flat_ground_lies_on_its_plane_even_through_zero_samples():
    lattice = Lattice.covering([[-1, -0.5, -1], [1, 0.5, 1]], 8)  # y = 0 is a lattice plane: d = 0 there
    mesh = polygonise(Flat(), lattice, 3)
    assert np.all(mesh.positions[:, 1] == 0.0)
    assert np.all(mesh.normals == [0.0, 1.0, 0.0])


# --- the density AO -------------------------------------------------------------------------

def _density_F(density, points, normals, cell, diagonal, **kw):
    s = DensityAOSettings(**kw)
    read = lambda p, detail, near: density.distance(p, detail)  # noqa: E731
    return density_ao(np.asarray(points, float), np.asarray(normals, float), np.arange(len(points)), read,
                      Pattern.make(s, cell, diagonal), s)


def test_density_ao_exact_on_open_ground_and_planets():
    rng = np.random.default_rng(5)
    ground = np.column_stack([rng.uniform(-1, 1, 50), np.zeros(50), rng.uniform(-1, 1, 50)])
    F, B = _density_F(Flat(), ground, np.tile([0.0, 1.0, 0.0], (50, 1)), 0.05, 4.0)
    assert np.all(F == 1.0)  # the soft width never exceeds the clearance above the tangent plane
    np.testing.assert_allclose(B, np.tile([0, 1, 0], (50, 1)), atol=4 * 0.5 / np.sqrt(64))
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    F, _ = _density_F(Planet(), n, n, 0.05, 4.0)
    assert np.all(F == 1.0)  # convex: every sample is at least as far from rock as on the plane


def test_density_ao_pit_wall_is_one_half():
    pit = Pit(radius=0.5)
    phi = np.linspace(0.0, 1.2, 12)  # polar angle from the bottom, up to 69 degrees
    p = np.column_stack([0.5 * np.sin(phi), -0.5 * np.cos(phi), np.zeros_like(phi)])
    n = -p / 0.5  # towards the pit's centre
    F, B = _density_F(pit, p, n, 1 / 32, 3.0, rays=256)
    assert np.abs(F - 0.5).max() < DENSITY_BOUND
    assert B[0] @ [0, 1, 0] > 0.99  # symmetric at the bottom: B is the normal


def test_soft_decisions():
    d = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(occupancy(d, 1.0, "smooth"), [0, 0, 0.5, 1, 1])
    np.testing.assert_allclose(occupancy(d, 1.0, "inside"), [0, 0, 0, 0.5, 1])
    np.testing.assert_array_equal(occupancy(d, 1.0, "hard"), [0, 0, 0, 1, 1])
    np.testing.assert_array_equal(occupancy(np.array([-np.inf, np.inf]), 0.3, "smooth"), [0, 1])


# --- bakes against exact answers ---------------------------------------------------------------

@pytest.fixture(scope="module")
def pit_volume():
    """A hemispherical pit of radius 0.5 in flat ground, as a sampled volume (h = 1/16)."""
    pit = Pit(radius=0.5)
    return pit, grid_of(pit, [[-1, -0.75, -1], [1, 0.25, 1]], (33, 17, 33))


@pytest.fixture(scope="module")
def pit_both(pit_volume):
    return bake_terrain(pit_volume[1], TerrainSettings(ao="both", samples=64, block=8))


def test_pit_volume_by_both_methods(pit_volume, pit_both):
    pit, g = pit_volume
    v = pit_both.mesh.vertices
    bottom = np.argmin(np.linalg.norm(v - pit.bottom, axis=1))
    assert np.linalg.norm(v[bottom] - pit.bottom) < 1e-9  # a lattice edge crosses the bottom
    h = Lattice.of_grid(g).cell
    rt, dens = pit_both.ao["rt"], pit_both.ao["density"]
    points = 6  # the bottom vertex's dual-cell points (six faces around it), 64 rays each
    assert abs(rt.F[bottom] - 0.5) < rt_tolerance(64 * points, h, pit.radius)
    assert abs(dens.F[bottom] - 0.5) < DENSITY_BOUND
    wall = v[:, 1] < -0.1
    # the wall's vertices own disjoint dual-cell points: their mean is over all those rays
    assert abs(rt.F[wall].mean() - 0.5) < rt_tolerance(64 * 6 * int(wall.sum()), h, pit.radius)
    assert np.abs(dens.F[wall] - 0.5).max() < DENSITY_BOUND
    ground = np.linalg.norm(v[:, [0, 2]], axis=1) > pit.radius + 2 * h
    assert np.all(rt.F[ground] == 1.0) and np.all(dens.F[ground] == 1.0)


@pytest.mark.slow  # the pit runs both methods in make test
def test_planet_volume_is_open_everywhere():
    g = grid_of(Planet(radius=0.8), [[-1, -1, -1], [1, 1, 1]], (21, 21, 21))
    r = bake_terrain(g, TerrainSettings(ao="both", samples=32, block=8))
    mesh = r.mesh
    # RT: a ray about a smooth normal can only hit a convex mesh below a face's plane: at most
    # sin^2 of the largest angle between a vertex normal and its faces' normals (cosine weighted)
    fn = mesh.face_normals()
    tilt = np.arccos(np.clip(np.einsum("fkd,fd->fk", mesh.normals[mesh.faces], fn), -1, 1)).max()
    assert r.ao["rt"].F.min() >= 1 - np.sin(tilt) ** 2 - 1e-6
    assert r.ao["density"].F.min() > 1 - DENSITY_BOUND


def test_density_ao_does_not_depend_on_blocks():
    d = preset("noise", octaves=4, seed=3)
    a = bake_terrain(d, TerrainSettings(ao="density", samples=16, resolution=16, block=16))
    b = bake_terrain(d, TerrainSettings(ao="density", samples=16, resolution=16, block=5))
    np.testing.assert_array_equal(a.keys, b.keys)
    np.testing.assert_allclose(a.ao["density"].F, b.ao["density"].F, atol=1e-6)
    np.testing.assert_allclose(a.ao["density"].B, b.ao["density"].B, atol=1e-5)


def test_comparison_statistics():
    from aobake.terrain.bake import VertexAO

    B = np.tile([0.0, 1.0, 0.0], (4, 1)).astype(np.float32)
    ref = VertexAO("rt", np.array([1.0, 0.5, 0.5, 0.25], np.float32), B, None, 2.0, {})
    other = VertexAO("density", np.array([1.0, 0.6, 0.4, 0.25], np.float32), B, None, 1.0, {})
    c = compare_vertex_ao(ref, other)
    assert c["F_mae"] == pytest.approx(0.05) and c["F_max"] == pytest.approx(0.1)
    assert c["F_bias"] == pytest.approx(0.0, abs=1e-7) and c["speedup"] == 2.0


# --- files and CLI ---------------------------------------------------------------------------

def read_ply(path):
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii")
    n = int(header.split("element vertex ")[1].split("\n")[0])
    dtype = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3), ("ao", "<f4"), ("b", "<f4", 3)])
    return header, np.frombuffer(data[end:end + n * dtype.itemsize], dtype=dtype)


def glb_attributes(path):
    glb = open(path, "rb").read()
    length = struct.unpack("<I", glb[12:16])[0]
    return set(json.loads(glb[20:20 + length])["meshes"][0]["primitives"][0]["attributes"])


def test_written_files(tmp_path, pit_both):
    files = write_terrain_folder(str(tmp_path), "pit", pit_both)
    header, v = read_ply(files["ply"])
    assert header.startswith("ply\nformat binary_little_endian") and "property float ao" in header
    assert all(f"property float bent_{c}" in header for c in "xyz")
    np.testing.assert_array_equal(v["ao"], pit_both.ao["rt"].F)  # --ao both: NAME.ply holds RT
    _, vd = read_ply(files["density_ply"])
    np.testing.assert_array_equal(vd["ao"], pit_both.ao["density"].F)
    for key in ("glb", "density_glb"):
        assert {"POSITION", "NORMAL", "COLOR_0", "_BENT_NORMAL"} <= glb_attributes(files[key])
    m = json.loads(open(files["manifest"]).read())
    assert m["mode"] == "terrain" and m["primary"] == "rt" and m["comparison"]["vertices"] == len(v)
    assert set(m["F"]) == {"rt", "density"} and m["density"]["kind"] == "volume"


def test_cli_preset_both_with_preview(tmp_path):
    r = CliRunner().invoke(main, ["terrain", "--preset", "pit", "-o", str(tmp_path), "--resolution", "16",
                                  "--ao", "both", "-s", "16", "-q"])
    assert r.exit_code == 0, r.output
    assert "density against rt" in r.output
    for name in ("pit.ply", "pit.glb", "pit_density.ply", "pit_manifest.json", "pit_preview.png"):
        assert (tmp_path / name).is_file(), name


def test_terrain_defaults_to_rt_and_a_labelled_picture(tmp_path):
    """Issue 29: --ao density was the default (15x slower than rt here, and biased) and no picture
    came without --preview. The default is rt, in NAME.ply; NAME_preview.png is written, a row
    of three views under a header of labels (not only panels: the top strip is label background
    with light text on it); --no-preview skips it."""
    from aobake.exchange.images import read_image
    from aobake.preview.grid import GAP, LABEL_BACKGROUND, ROW_LABEL_WIDTH, header_height

    r = CliRunner().invoke(main, ["terrain", "--preset", "pit", "-o", str(tmp_path), "--resolution", "12", "-s", "8",
                                  "-q"])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "pit_manifest.json").read_text())
    assert m["settings"]["ao"] == "rt" and set(m["F"]) == {"rt"} and not (tmp_path / "pit_density.ply").exists()
    img, _ = read_image(tmp_path / "pit_preview.png")
    head = header_height(["az 35, el 30"], 320)
    assert img.shape == (head + 320 + GAP, ROW_LABEL_WIDTH + 3 * (320 + GAP), 3)
    strip = img[:head, ROW_LABEL_WIDTH + GAP:ROW_LABEL_WIDTH + GAP + 320, 0]
    assert abs(np.median(strip) - LABEL_BACKGROUND) < 0.01 and strip.max() > 0.5  # text on the label strip
    row_label = img[head + GAP:head + GAP + 60, :ROW_LABEL_WIDTH, 0]
    assert row_label.max() > 0.5
    r = CliRunner().invoke(main, ["terrain", "--preset", "pit", "-o", str(tmp_path / "np"), "--resolution", "12",
                                  "-s", "8", "--no-preview", "-q"])
    assert r.exit_code == 0 and not (tmp_path / "np" / "pit_preview.png").exists()


def test_name_ply_always_holds_rt(tmp_path, pit_volume):
    """Issue 29: what NAME.ply held depended on --ao (density with --ao density, RT otherwise). A
    file's name says its estimator: --ao density writes NAME_density.* and no NAME.*."""
    d = bake_terrain(pit_volume[1], TerrainSettings(ao="density", samples=8, block=8))
    files = write_terrain_folder(str(tmp_path), "pit", d, preview=False)
    assert set(files) == {"density_ply", "density_glb", "manifest"}
    _, v = read_ply(files["density_ply"])
    np.testing.assert_array_equal(v["ao"], d.ao["density"].F)


def test_terrain_picture_is_not_washed_out(tmp_path, pit_both):
    """Issue 29: the picture was F^(1/2.2) (F = 0.5 shown as 0.73) with no light. Now a gray value
    is F x (0.3 + 0.7 max(0, n.l)): with F = 0.5 everywhere no pixel of the model is above 0.5
    (one 8-bit step), and the faces turned from the light are darker still."""
    import dataclasses

    from aobake.exchange.images import read_image
    from aobake.preview.grid import GAP, ROW_LABEL_WIDTH, header_height
    from aobake.terrain.preview import BACKGROUND, write_terrain_preview

    half = dataclasses.replace(pit_both.ao["rt"], F=np.full(len(pit_both.mesh.vertices), 0.5))
    path = write_terrain_preview(str(tmp_path / "p.png"), dataclasses.replace(pit_both, ao={"rt": half}), 96)
    img, _ = read_image(path)
    top = header_height(["az 35, el 30"], 96) + GAP
    for k in range(3):
        x = ROW_LABEL_WIDTH + GAP + k * (96 + GAP)
        panel = img[top:top + 96, x:x + 96, 0]
        model = np.abs(panel - BACKGROUND) > 1.5 / 255
        assert model.mean() > 0.1 and panel[model].max() <= 0.5 + 1 / 255


def test_cli_volume(tmp_path, pit_volume):
    path = tmp_path / "pit.npy"
    np.save(path, pit_volume[1].values)
    r = CliRunner().invoke(main, ["terrain", "--volume", str(path), "--bounds", "-1,-0.75,-1,1,0.25,1",
                                  "-o", str(tmp_path / "out"), "--ao", "rt", "-s", "16", "-q"])
    assert r.exit_code == 0, r.output
    _, v = read_ply(tmp_path / "out" / "pit.ply")
    far = np.linalg.norm(v["p"][:, [0, 2]], axis=1) > 0.7
    assert np.all(v["ao"][far] == 1.0)


@pytest.mark.parametrize("args, message", [
    ([], "--volume FILE.npy"),
    (["--preset", "flat", "--volume", "x.npy"], "one of them"),
    (["--volume", "VOL"], "needs --bounds"),
    (["--volume", "VOL", "--bounds", "0,0,0,1,1"], "six"),
    (["--volume", "VOL", "--bounds", "0,0,0,1,-1,1"], "y1 > y0"),
    (["--volume", "VOL", "--bounds", "0,0,0,1,1,1", "--octaves", "3"], "only for --preset"),
    (["--volume", "missing.npy", "--bounds", "0,0,0,1,1,1"], "no such file"),
    (["--volume", "BAD", "--bounds", "0,0,0,1,1,1"], "cannot read"),
    (["--volume", "NAN", "--bounds", "0,0,0,1,1,1"], "NaN"),
    (["--volume", "FLAT2D", "--bounds", "0,0,0,1,1,1"], "3-D"),
    (["--volume", "AIR", "--bounds", "0,0,0,1,1,1"], "no surface"),
    (["--preset", "flat", "--block", "1"], "block"),
    (["--preset", "flat", "--samples", "0"], "samples"),
])
def test_cli_errors_are_one_line(tmp_path, args, message):
    files = {"VOL": np.zeros((3, 3, 3)), "NAN": np.full((3, 3, 3), np.nan), "FLAT2D": np.zeros((3, 3)),
             "AIR": -np.ones((3, 3, 3))}
    for key, array in files.items():
        np.save(tmp_path / f"{key}.npy", array)
    (tmp_path / "BAD.npy").write_bytes(b"not a numpy file")
    args = [str(tmp_path / f"{a}.npy") if a in (*files, "BAD") else a for a in args]
    r = CliRunner().invoke(main, ["terrain", "-o", str(tmp_path / "out"), "-q", *args])
    assert r.exit_code == 2, r.output
    assert message in r.output and len(r.output.strip().splitlines()) == 1, r.output


def test_cli_texture_runs_the_atlas_pipeline(tmp_path):
    r = CliRunner().invoke(main, ["terrain", "--preset", "planet", "-o", str(tmp_path), "--resolution", "8",
                                  "--ao", "rt", "-s", "8", "--texture", "--texture-resolution", "64", "-q"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "planet_tex_ao.exr").is_file() and (tmp_path / "planet.ply").is_file()


def test_demo_terrain(tmp_path):
    from aobake.terrain.demo import demo_terrain

    out = demo_terrain(str(tmp_path), resolution=12, samples=8)
    for key in ("ply", "glb", "density_ply", "manifest", "preview"):
        assert out["files"][key] and (tmp_path / out["files"][key].split("/")[-1]).is_file()
    assert out["comparison"]["vertices"] > 0


def test_blocks_as_dask_tasks_equal_the_local_bake():
    pytest.importorskip("distributed")
    from aobake.cluster import connect

    d = preset("noise", octaves=3, seed=4)
    settings = TerrainSettings(ao="density", samples=8, resolution=12, block=6)
    local = bake_terrain(d, settings)
    with connect(cluster="local:2") as client:
        remote = bake_terrain(d, settings, client=client)
    np.testing.assert_array_equal(remote.keys, local.keys)
    np.testing.assert_array_equal(remote.mesh.faces, local.mesh.faces)
    np.testing.assert_allclose(remote.ao["density"].F, local.ao["density"].F, atol=1e-6)


# --- issue 30: internal errors and misleading messages on absurd inputs --------------------------

def ball_values(n: int = 12) -> np.ndarray:
    """(n, n, n) density of a ball of radius 0.5 sampled on [-1, 1]^3 (rock inside)."""
    x = np.linspace(-1, 1, n)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    return 0.5 - np.sqrt(X**2 + Y**2 + Z**2)


@pytest.mark.parametrize("factor", [1e300, 1e-300])
def test_density_magnitude_does_not_change_the_surface(factor):
    """Densities around 1e300 gave 9-11 numpy warnings, then an "unexpected IndexError" (float32
    marching cubes overflowed to inf); around 1e-300 they sank to zero. Only the sign and the
    ratios of a density decide its surface, so a scaled volume gives the same mesh, silently."""
    box = [[-1, -1, -1], [1, 1, 1]]
    settings = TerrainSettings(ao="density", samples=8)
    ref = bake_terrain(Grid.from_array(ball_values(), box), settings)
    with np.errstate(all="raise"):
        got = bake_terrain(Grid.from_array(ball_values() * factor, box), settings)
    # x 1e300 rounds each sample once (1 ulp): the vertices move by float64 rounding, no more
    assert got.mesh.faces.shape == ref.mesh.faces.shape
    np.testing.assert_allclose(got.mesh.vertices, ref.mesh.vertices, rtol=0, atol=1e-12)
    F, F_ref = got.ao["density"].F, ref.ao["density"].F
    assert abs(F.mean() - F_ref.mean()) <= 4 * 0.5 / np.sqrt(8 * len(F))  # 4 sigma of the ray mean


@pytest.mark.parametrize("args, message", [
    (["--preset", "noise", "--warp", "1e300"], "warp"),
    (["--preset", "planet", "--warp", "-1e300"], "warp"),
    (["--preset", "planet", "--bounds", "-1e300,-1e300,-1e300,1e300,1e300,1e300"], "--bounds"),
    (["--preset", "pit", "--bounds", "-1e300,-1,-1,1e300,1,1"], "--bounds"),
    (["--preset", "planet", "--bounds", "0,0,0,1e-300,1e-300,1e-300"], "--bounds"),
    (["--volume", "NPZ", "--bounds", "0,0,0,1,1,1"], ".npz"),
    (["--volume", "FIFO", "--bounds", "0,0,0,1,1,1"], "FIFO"),
])
def test_absurd_terrain_inputs_are_one_line_errors(tmp_path, args, message):
    """An .npz named .npy gave "unexpected AttributeError"; --warp 1e300 an "unexpected
    IndexError" after numpy warnings; --bounds of +-1e300 up to 29 warning lines and a wrong "no
    sign change"; a FIFO volume was "no such file". Each is now one line naming the problem."""
    np.savez(tmp_path / "NPZ.npy.npz", a=ball_values())
    (tmp_path / "NPZ.npy.npz").rename(tmp_path / "NPZ.npy")
    import os
    os.mkfifo(tmp_path / "FIFO.npy")
    args = [str(tmp_path / f"{a}.npy") if a in ("NPZ", "FIFO") else a for a in args]
    r = CliRunner().invoke(main, ["terrain", "-o", str(tmp_path / "out"), "-q", *args])
    assert r.exit_code == 2, r.output
    assert message in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert "unexpected" not in r.output


def test_a_surface_finer_than_the_lattice_is_not_called_absent():
    """A planet of radius 1 in bounds a million units wide falls inside one cell: the message said
    the density has no sign change, as if it had no surface at all. It now names the cell size."""
    with pytest.raises(InputError, match="cells of"):
        bake_terrain(preset("planet"), TerrainSettings(resolution=8), bounds=[[-1e6] * 3, [1.5e6] * 3])


def test_a_checkerboard_volume_is_refused_before_the_work():
    """A 256 KB checkerboard volume (every cell changes sign) made 2 M faces and 400 s of density
    AO, with no bound. A surface is at most 16 sheets across its lattice (2 triangles per cell
    each); a volume with more crossing cells than that is refused at once, saying why."""
    import time

    n = 40
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    board = np.where((i + j + k) % 2 == 0, 1.0, -1.0)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="sheets across the 39x39x39 lattice"):
        bake_terrain(Grid.from_array(board, [[0, 0, 0], [1, 1, 1]]), TerrainSettings(ao="density", samples=8))
    assert time.perf_counter() - t0 < 10  # refused before polygonising, not after
    # a real surface of that lattice is far below the bound
    r = bake_terrain(Grid.from_array(ball_values(n), [[-1, -1, -1], [1, 1, 1]]), TerrainSettings(ao="rt", samples=4))
    assert 0 < len(r.mesh.faces) < 2 * 16 * 39 * 39


def test_the_block_loop_reports_progress():
    """A large surface's density AO ran for minutes with no progress estimate. bake_terrain now
    reports each block to a Progress (the rate and the time left come from it)."""
    from aobake.progress import Progress

    class Counting(Progress):  # a real, silent Progress that remembers what it was told
        def __init__(self):
            super().__init__(enabled=False)
            self.seen = []

        def start(self, label, total, unit="rays"):
            self.seen.append((label, total))
            super().start(label, total, unit)

        def advance(self, n):
            self.seen.append(n)
            super().advance(n)

    progress = Counting()
    lattice = lattice_of(preset("planet"), None, 16)
    bake_terrain(preset("planet"), TerrainSettings(ao="density", samples=4, resolution=16, block=8),
                 progress=progress)
    blocks = len(block_indices(lattice, 8))
    assert progress.seen[0] == ("terrain blocks", blocks) and progress.seen[1:] == [1] * blocks
