"""UDIM tiles: kept UVs across unit tiles bake one tile after another, one file per tile and
map, named as Blender and Mari name them (NAME_F.1001.png: tile 1001 + u + 10 v)."""

import os

import numpy as np
import pytest

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.exchange.images import read_image
from aobake.raster import udim_tiles
from tests.helpers.uvscenes import assemble, plate, quad_part

R = 16


def tile_quad(x0, number, z=0.0):
    """A unit quad at x in [x0, x0 + 1] facing up whose UVs fill UDIM tile `number`."""
    i, j = (number - 1001) % 10, (number - 1001) // 10
    return quad_part(x0, x0 + 1, z, True, lambda x, y: (x - x0 + i, y + j))


def settings(**kw):
    return BakeSettings(**dict(dict(resolution=R, samples=64, uv="keep", padding=0, use_cache=False, quiet=True), **kw))


def test_each_tile_holds_its_own_faces_F(tmp_path):
    """Four quads, each under its own plate at height h within --max-distance 1: F = h^2 exactly
    in expectation (cosine-weighted, the plate's edges beyond reach); each in its own tile."""
    heights = {1001: 0.3, 1002: 0.5, 1003: 0.7, 1011: 0.9}
    parts = []
    for k, (number, h) in enumerate(heights.items()):
        x0 = 10.0 * k
        parts.append(tile_quad(x0, number))
        v, f, t = plate(h, half=2.0)
        parts.append((v + [x0 + 0.5, 0.5, 0], f, t))
    mesh = assemble(parts)
    result = bake_folder([], str(tmp_path / "out"), settings(max_distance=1.0), mesh=mesh)
    assert sorted(result.bake.tiles) == sorted(heights) and result.manifest["udim"]["tiles"] == sorted(heights)
    inner = np.zeros((R, R), bool)
    inner[1:-1, 1:-1] = True
    for number, h in heights.items():
        path = tmp_path / "out" / f"{result.bake.name}_F.{number}.png"
        F = np.asarray(read_image(str(path))[0], dtype=np.float64)
        F = F[..., 0] if F.ndim == 3 else F
        sigma = np.sqrt(h * h * (1 - h * h) / 64)  # binomial, 64 rays per texel
        assert np.all(np.abs(F[inner] - h * h) <= 4 * sigma + 1 / 65535), number
        assert result.bake.tiles[number].maps.coverage.sum() == R * R  # the quad fills its tile


@pytest.mark.parametrize("numbers", [[1001, 1002], [1001, 1002, 1003, 1004, 1005, 1011, 1012, 1013, 1014, 1015]])
def test_files_follow_the_udim_convention(tmp_path, numbers):
    mesh = assemble([tile_quad(3.0 * k, n) for k, n in enumerate(numbers)])
    np.testing.assert_array_equal(np.unique(udim_tiles(mesh.uv, mesh.faces)), numbers)
    out = tmp_path / "out"
    result = bake_folder([], str(out), settings(samples=8, resolution=8, name="hero", uv="auto"), mesh=mesh)
    names = set(os.listdir(out))
    for n in numbers:
        for kind in ("F.{}.png", "ao.{}.exr", "B.{}.png", "stderr.{}.exr", "latlong.{}.exr"):
            assert f"hero_{kind.format(n)}" in names
    assert "hero_F.png" not in names and "hero.obj" in names and "hero.glb" not in names
    # every tile's texels are its own quad's: the faces baked into it are that quad's two
    for k, n in enumerate(numbers):
        faces = np.unique(result.bake.tiles[n].texels.face)
        np.testing.assert_array_equal(faces, [2 * k, 2 * k + 1])


def test_faces_across_tiles_are_not_udim():
    mesh = assemble([quad_part(0, 1, 0, True, lambda x, y: (x + 0.5, y))])  # u in [0.5, 1.5]
    assert udim_tiles(mesh.uv, mesh.faces) is None
    one = assemble([quad_part(0, 1, 0, True, lambda x, y: (x + 2, y))])  # one tile, not the first
    assert udim_tiles(one.uv, one.faces) is None


def test_preview_and_compare_read_the_tile_set(tmp_path):
    from click.testing import CliRunner

    from aobake.cli import main
    from aobake.preview.sheet import read_inputs
    from aobake.preview.views import sample_map

    numbers = [1001, 1003, 1012]
    parts = [tile_quad(3.0 * k, n) for k, n in enumerate(numbers)]
    v, f, t = plate(0.6, half=0.8)
    parts.append((v + [3.5, 0.5, 0], f, t))  # shades tile 1003's quad only
    mesh = assemble(parts)
    out = tmp_path / "out"
    result = bake_folder([], str(out), settings(samples=16, name="hero"), mesh=mesh)
    inputs = read_inputs(str(out))
    assert inputs.maps.F.shape == (2 * R, 2 * R)  # three tiles in a 2 x 2 mosaic
    # a point inside each quad, through the mosaic's UVs, reads its own tile's texel
    for k, n in enumerate(numbers):
        own = mesh.uv[mesh.faces[2 * k]] - [(n - 1001) % 10, (n - 1001) // 10]  # (3, 2) in the unit tile
        col, row = 9, 12  # a texel whose centre is inside the quad's first triangle, at (0.59, 0.22)
        centre = np.array([(col + 0.5) / R, 1 - (row + 0.5) / R])
        bary = np.linalg.solve(np.vstack([own.T, np.ones(3)]), np.append(centre, 1.0))
        assert np.all(bary > 0)
        mosaic_uv = bary @ inputs.atlas.uv[6 * k:6 * k + 3]  # the preview atlas: one vertex per face corner
        got = sample_map(inputs.maps.F, mosaic_uv[None])[0]
        assert abs(got - result.bake.tiles[n].maps.F[row, col]) < 1e-6, (n, got)
    assert result.bake.tiles[1003].maps.F.mean() < result.bake.tiles[1001].maps.F.mean() - 0.1  # the plate's shade
    run = CliRunner().invoke(main, ["compare", str(out / "hero_ao.<UDIM>.exr"), str(out / "hero_ao.exr")])
    assert run.exit_code == 0, run.output


def test_the_manifest_counts_every_tile(tmp_path):
    """The manifest of a UDIM bake described tile 1001 only: its counts, F, stderr and seconds were
    the first tile's. Tile 1001: a quad filling the tile under a plate at h = 0.5; tile 1002: a
    quad filling the tile's left half under a plate at h = 0.8 (F = h^2 within --max-distance 1).
    The totals are the tiles' sums, F's mean the texel-weighted mean of both, near the exact one."""
    heights = {1001: 0.5, 1002: 0.8}
    half = quad_part(10.0, 11.0, 0, True, lambda x, y: ((x - 10.0) / 2 + 1, y))  # u in [1, 1.5]
    parts = [tile_quad(0.0, 1001), half]
    for x0, h in zip((0.0, 10.0), heights.values()):
        v, f, t = plate(h, half=2.0)
        parts.append((v + [x0 + 0.5, 0.5, 0], f, t))
    samples = 64
    result = bake_folder([], str(tmp_path / "out"), settings(max_distance=1.0, samples=samples), mesh=assemble(parts))
    tiles = [result.bake.tiles[n] for n in heights]
    n = np.array([t.maps.coverage.sum() for t in tiles])
    assert n[0] == R * R and 0 < n[1] < R * R  # unequal: a mean of the two tiles' means is not the answer
    counts = result.manifest["counts"]
    assert counts["texels_covered"] == n.sum()
    assert counts["points"] == sum(t.n_points for t in tiles)
    assert counts["rays"] == sum(t.info["rays"] for t in tiles) == samples * counts["points"]
    F = np.concatenate([t.maps.F[t.maps.coverage] for t in tiles])
    assert result.manifest["F"] == {"mean": float(F.mean()), "min": float(F.min()), "max": float(F.max())}
    err = np.concatenate([t.maps.stderr[t.maps.coverage] for t in tiles])
    assert result.manifest["stderr_mean"] == float(err.mean())
    exact = np.array([h * h for h in heights.values()])
    sigma = np.sqrt((n * exact * (1 - exact) / samples).sum()) / n.sum()  # binomial texels, weighted by count
    assert abs(result.manifest["F"]["mean"] - (n * exact).sum() / n.sum()) <= 4 * sigma
    for stage in ("raster", "trace"):
        assert abs(result.manifest["seconds"][stage] - sum(t.seconds[stage] for t in tiles)) <= 1e-4
    assert [u["tile"] for u in result.manifest["uv"]] == [1001, 1002]
    trace = result.manifest["trace"]  # was the first tile's too
    assert (trace["rays"], trace["parts"]) == (counts["rays"], 2)
    assert trace["embree_seconds"] == round(sum(t.info["embree_seconds"] for t in tiles), 4)
    assert trace["rays_per_second"] == round(counts["rays"] / sum(t.seconds["trace"] for t in tiles))


def test_the_tiles_share_one_tangents(tmp_path, monkeypatch):
    """Each tile computed the whole mesh's MikkTSpace tangents anew: once now, one array for all."""
    from aobake import pipeline

    calls = []
    real = pipeline.atlas_tangents
    monkeypatch.setattr(pipeline, "atlas_tangents", lambda *args: calls.append(args) or real(*args))
    mesh = assemble([tile_quad(0.0, 1001), tile_quad(3.0, 1002)])
    result = bake_folder([], str(tmp_path / "out"), settings(samples=4, bent_space="tangent"), mesh=mesh)
    assert sorted(result.bake.tiles) == [1001, 1002] and len(calls) == 1
    assert result.bake.tiles[1001].tangents is result.bake.tiles[1002].tangents
    assert "tangents" in result.manifest["seconds"]
