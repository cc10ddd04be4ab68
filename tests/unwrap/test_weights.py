"""Atlas weighting by --texel-density (aobake.unwrap.weights): each mesh's share of an unwrap.

The scene is two flat 2 x 2 squares, "Hero" and "Floor": xatlas parameterises a flat chart
without distortion, so a mesh's texels per unit length are one number, and with Floor=25 against
the asset's 100 the Floor gets a quarter of the Hero's density, a sixteenth of its UV area. The
tolerance is the packing's: xatlas snaps each chart to whole texels, so a chart's density is off
by up to about one texel over its side.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.atlas import uv_double_areas
from aobake.cache import Cache
from aobake.cli import main
from aobake.config import BakeSettings
from aobake.exchange.images import read_image
from aobake.exchange.meshfile import read_mesh
from aobake.gltfbake import load_asset
from aobake.pipeline import layout
from aobake.scenes import quad
from aobake.unwrap import UnwrapOptions, Weighting, atlas_key, flat_faces, make_atlas
from aobake.unwrap.split import face_areas, fitted_density
from tests.helpers.gltf_builder import GltfBuilder
from tests.helpers.scenes import write_mesh

RES = 512
SIDE = 2.0  # each square's side: area 4, equal for both meshes


def squares_glb(path, nodes=("Hero", "Floor"), meshes=(None, None)):
    """A GLB of two flat SIDE x SIDE squares (8 x 8 grids) side by side, nodes and meshes named."""
    b = GltfBuilder()
    for k, (node, mesh_name) in enumerate(zip(nodes, meshes)):
        v, f, _ = quad([3.0 * k, 0, 0], [SIDE, 0, 0], [0, SIDE, 0], n=8)
        m = b.mesh(v.astype(np.float32), f)
        if mesh_name:
            b.doc["meshes"][m]["name"] = mesh_name
        b.node(mesh=m, name=node)
    return str(b.write(path))


def densities(mesh, atlas, resolution=RES) -> np.ndarray:
    """(F,) texels per scene unit length of each face in the atlas at `resolution`."""
    return resolution * np.sqrt(uv_double_areas(atlas.uv, atlas.faces) / 2 / face_areas(mesh))


def per_mesh(path, atlas, mesh, resolution=RES) -> dict:
    """{node name: (median density, UV area)} of the atlas of the mesh read from `path`, at the
    atlas's resolution where --texel-density chose one, else `resolution`."""
    names = Weighting.of(("1",), [path]).face_names(mesh)
    d = densities(mesh, atlas, atlas.resolution or resolution)
    uv_area = uv_double_areas(atlas.uv, atlas.faces) / 2
    return {n[0]: (float(np.median(d[names.labels == k])), float(uv_area[names.labels == k].sum()))
            for k, n in enumerate(names.names)}


def packing_tolerance(density: float) -> float:
    """Relative error of a chart's density from snapping its SIDE-long side to whole texels."""
    return 1.5 / (density * SIDE)


def unwrap(path, entries, resolution=RES, options=None, cache=None):
    mesh = read_mesh([path])
    settings = BakeSettings(uv="xatlas", resolution=resolution, texel_density=tuple(entries), use_cache=False)
    if options is None and cache is None:
        return mesh, layout(mesh, settings, weighting=Weighting.of(settings.texel_density, [path]))
    return mesh, make_atlas(mesh, "xatlas", resolution, options=options or UnwrapOptions(), cache=cache,
                            weighting=Weighting.of(settings.texel_density, [path]))


@pytest.fixture(scope="module")
def squares(tmp_path_factory):
    return squares_glb(tmp_path_factory.mktemp("weights") / "squares.glb")


def test_floor_at_a_quarter_density_gets_a_sixteenth_of_the_uv_area(squares):
    mesh, atlas = unwrap(squares, ["100", "Floor=25"])
    got = per_mesh(squares, atlas, mesh)
    (hero, hero_area), (floor, floor_area) = got["Hero"], got["Floor"]
    tol = packing_tolerance(floor) + packing_tolerance(hero)
    assert hero / floor == pytest.approx(4.0, rel=tol)
    assert floor_area / hero_area == pytest.approx(1 / 16, rel=2 * tol)
    assert atlas.stats["texel_density"] == pytest.approx({"Hero": hero, "Floor": floor}, rel=1e-4)


def test_without_the_option_equal_areas_get_equal_shares(squares):
    mesh, atlas = unwrap(squares, [])
    got = per_mesh(squares, atlas, mesh)
    (hero, hero_area), (floor, floor_area) = got["Hero"], got["Floor"]
    assert hero / floor == pytest.approx(1.0, rel=2 * packing_tolerance(hero))
    assert floor_area / hero_area == pytest.approx(1.0, rel=4 * packing_tolerance(hero))
    assert "texel_density" not in atlas.stats


def test_an_asset_density_that_needs_the_full_resolution_leaves_the_atlas_byte_identical(squares, caplog):
    mesh, plain = unwrap(squares, [])
    full = per_mesh(squares, plain, mesh)["Hero"][0]  # texels per unit at RES (about 180)
    _, needs_all = unwrap(squares, [repr(0.75 * full)])  # half RES would give about 0.5 * full
    _, unreachable = unwrap(squares, [repr(10 * full)])
    _, unmatched = unwrap(squares, [repr(0.75 * full), "Nothing*=25"])
    for other in (needs_all, unreachable, unmatched):
        assert other.resolution is None
        for a, b in ((plain.vmapping, other.vmapping), (plain.faces, other.faces), (plain.uv, other.uv)):
            assert np.array_equal(a, b)
    assert set(needs_all.stats["texel_density"]) == {"Hero", "Floor"}  # reported, not weighted
    assert "reached at -r 512" in caplog.text  # the unreachable one says so


def test_an_asset_density_picks_the_smallest_halved_resolution_that_reaches_it(squares):
    mesh, atlas = unwrap(squares, ["10"])
    r = atlas.resolution
    assert r is not None and r < RES and RES % r == 0 and (RES // r) & (RES // r - 1) == 0  # RES / 2^k
    assert min(atlas.stats["texel_density"].values()) >= 10
    below = make_atlas(mesh, "xatlas", r // 2)  # the next halving, unwrapped for its own size, falls short
    assert np.median(densities(mesh, below, r // 2)) < 10


def test_without_an_asset_density_a_name_is_read_against_the_unweighted_atlas(squares):
    mesh, atlas = unwrap(squares, ["Floor=25"])
    (hero, _), (floor, _) = per_mesh(squares, atlas, mesh)["Hero"], per_mesh(squares, atlas, mesh)["Floor"]
    natural = fitted_density(float(face_areas(mesh).sum()), RES, UnwrapOptions().padding)
    tol = packing_tolerance(floor) + packing_tolerance(hero)
    assert hero / floor == pytest.approx(natural / 25, rel=tol)


def test_the_split_path_weights_too_and_stays_deterministic(squares):
    split = UnwrapOptions(split_faces=16, split_groups=4, split_piece_faces=32)
    mesh, atlas = unwrap(squares, ["100", "Floor=25"], options=split)
    assert atlas.stats["groups"] == 4
    got = per_mesh(squares, atlas, mesh)
    (hero, _), (floor, _) = got["Hero"], got["Floor"]
    assert hero / floor == pytest.approx(4.0, rel=packing_tolerance(floor) + packing_tolerance(hero))
    _, again = unwrap(squares, ["100", "Floor=25"], options=split)
    assert np.array_equal(atlas.uv, again.uv) and np.array_equal(atlas.faces, again.faces)


def test_the_mesh_name_and_the_file_stem_match_too(tmp_path):
    by_mesh = squares_glb(tmp_path / "named.glb", nodes=(None, None), meshes=("HeroMesh", "FloorMesh"))
    settings = BakeSettings(uv="xatlas", resolution=RES, texel_density=("100", "Floor*=25"), use_cache=False)
    flat, _ = load_asset(by_mesh, settings)  # a single glTF input is baked as an asset: its meshes' names are known
    atlas = layout(flat.mesh, settings, weighting=Weighting.of(settings.texel_density, [by_mesh], flat))
    report = atlas.stats["texel_density"]  # unnamed nodes report as 'node N'
    assert report["node 0"] / report["node 1"] == pytest.approx(
        4.0, rel=packing_tolerance(report["node 0"]) + packing_tolerance(report["node 1"]))
    files = []
    for k, stem in enumerate(("hero", "floor")):
        v, f, _ = quad([3.0 * k, 0, 0], [SIDE, 0, 0], [0, SIDE, 0], n=8)
        files.append(write_mesh(tmp_path / f"{stem}.obj", v, f))
    mesh = read_mesh(files)
    settings = BakeSettings(uv="xatlas", resolution=RES, texel_density=("100", "floor=25"), use_cache=False)
    atlas = layout(mesh, settings, weighting=Weighting.of(settings.texel_density, files))
    report = atlas.stats["texel_density"]
    assert report["hero"] / report["floor"] == pytest.approx(
        4.0, rel=packing_tolerance(report["floor"]) + packing_tolerance(report["hero"]))


def test_the_cache_misses_when_the_weights_change(squares, tmp_path):
    cache = Cache(str(tmp_path / "cache"))

    def entries():
        return len(list(tmp_path.rglob("*.npz")))

    _, first = unwrap(squares, ["Floor=25"], cache=cache)  # NAME=D alone: one unwrap, at RES
    assert entries() == 1
    _, again = unwrap(squares, ["Floor=25"], cache=cache)
    assert entries() == 1 and np.array_equal(first.uv, again.uv)
    mesh, other = unwrap(squares, ["Floor=50"], cache=cache)
    assert entries() == 2
    got = per_mesh(squares, other, mesh)
    natural = fitted_density(float(face_areas(mesh).sum()), RES, UnwrapOptions().padding)
    assert got["Hero"][0] / got["Floor"][0] == pytest.approx(natural / 50, rel=0.05)
    unwrap(squares, [], cache=cache)
    assert entries() == 3
    weights = np.linspace(0.5, 1.0, len(mesh.faces))
    assert atlas_key(mesh, RES, UnwrapOptions()) != atlas_key(mesh, RES, UnwrapOptions(), weights)
    assert atlas_key(mesh, RES, UnwrapOptions(), weights) != atlas_key(mesh, RES, UnwrapOptions(), weights**2)


def test_a_config_table_weights_the_bake_and_the_manifest_reports_it(squares, tmp_path):
    config = tmp_path / "bake.toml"
    config.write_text(f'[[asset]]\ninputs = ["{squares}"]\ntexel_density = {{ "*" = 100, Floor = 25 }}\n')
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", "-o", str(out), "-c", str(config), "--uv", "xatlas",
                                  "-r", "128", "-s", "4", "--no-cache"])
    assert r.exit_code == 0, r.output
    report = json.loads((out / "squares_manifest.json").read_text())["atlas"]["texel_density"]
    tol = packing_tolerance(report["Floor"]) + packing_tolerance(report["Hero"])
    assert report["Hero"] / report["Floor"] == pytest.approx(4.0, rel=tol)


def test_a_density_far_below_the_rest_is_raised_so_no_face_is_lost(squares, caplog):
    # 1e-6 of the Hero's density put the Floor at 2e-6 of the unwrap frame: xatlas's float32
    # tolerances dropped all its faces; raised to 1/256 of the largest, every face keeps UV area
    mesh, atlas = unwrap(squares, ["1e6", "Floor=1"], resolution=4096)  # the Floor's chart some 16 texels wide
    assert len(flat_faces(atlas)) == 0
    assert "raised to 1/256" in caplog.text
    got = per_mesh(squares, atlas, mesh, 4096)
    hero, floor = got["Hero"][0], got["Floor"][0]
    assert hero / floor == pytest.approx(256, rel=packing_tolerance(floor) + packing_tolerance(hero))


def test_the_maps_are_written_at_the_resolution_an_asset_density_chose(squares, tmp_path):
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["bake", squares, "-o", str(out), "--uv", "xatlas", "-r", str(RES), "-s", "4",
                                  "--texel-density", "10", "--no-cache"])
    assert r.exit_code == 0, r.output
    manifest = json.loads((out / "squares_manifest.json").read_text())
    chosen = manifest["settings"]["resolution"]
    assert chosen < RES and min(manifest["atlas"]["texel_density"].values()) >= 10
    for name in ("squares_F.png", "squares_ao.exr"):
        pixels, _ = read_image(str(out / name))
        assert pixels.shape[:2] == (chosen, chosen)


def test_an_obj_s_objects_are_weighted_by_their_o_and_g_names(tmp_path):
    """One OBJ holding both squares as `o Hero` and `o Floor` (a `g` under the floor too): the
    objects are told apart by position-matched faces, each answering to its o, its g and the
    file's stem, so Floor=25 against 100 gives the floor a sixteenth of the hero's UV area."""
    lines = []
    for k, (obj, group) in enumerate((("Hero", None), ("Floor", "ground"))):
        v, f, _ = quad([3.0 * k, 0, 0], [SIDE, 0, 0], [0, SIDE, 0], n=8)
        base = sum(1 for line in lines if line.startswith("v "))
        lines.append(f"o {obj}")
        if group:
            lines.append(f"g {group}")
        lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v]
        lines += [f"f {a + base + 1} {b + base + 1} {c + base + 1}" for a, b, c in f]
    path = tmp_path / "room.obj"
    path.write_text("\n".join(lines) + "\n")
    for entries in (["100", "Floor=25"], ["100", "ground=25"]):
        mesh, atlas = unwrap(str(path), entries)
        names = Weighting.of(("1",), [str(path)]).face_names(mesh)
        assert sorted(n[0] for n in names.names) == ["Floor", "Hero"]
        d = densities(mesh, atlas)
        area = uv_double_areas(atlas.uv, atlas.faces) / 2
        got = {n[0]: (float(np.median(d[names.labels == k])), float(area[names.labels == k].sum()))
               for k, n in enumerate(names.names)}
        (hero, hero_area), (floor, floor_area) = got["Hero"], got["Floor"]
        tol = packing_tolerance(floor) + packing_tolerance(hero)
        assert hero / floor == pytest.approx(4.0, rel=tol)
        assert floor_area / hero_area == pytest.approx(1 / 16, rel=2 * tol)
