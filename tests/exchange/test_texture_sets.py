"""Texture sets: a glTF asset whose materials each fill their own [0, 1] UV square bakes one set
of maps per material, and its NAME.glb points every material at its own map."""

import os
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pygltflib
import pytest

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.exchange.gltfasset import flatten, read_asset
from aobake.exchange.images import read_image
from aobake.gltfbake import texture_sets
from aobake.progress import Progress
from tests.helpers.scenes import gltf_validator_available, validate_glbs
from tests.helpers.uvscenes import plate, quad_part, write_material_gltf, write_material_obj

R = 16


def two_material_asset(path):
    """'open': a quad facing down into nothing (F = 1); 'shaded': a quad facing up under a plate
    1000 wide at height 0.5 (F < 4e-7), the plate in the same primitive with no UV area. Both
    quads fill [0, 1]^2 of TEXCOORD_0."""
    sv, sf, suv = quad_part(0, 1, 0, True, lambda x, y: (x, y))
    pv, pf, puv = plate(0.5)
    shaded = [(sv, sf, suv), (pv, pf, puv + 0.5)]
    return Path(write_material_gltf(path, {"open": [quad_part(-3, -2, 0, False, lambda x, y: (x + 3, y))],
                                           "shaded part": shaded}, name="pair"))


def test_each_material_bakes_its_own_set(tmp_path):
    src = two_material_asset(tmp_path / "pair.glb")
    s = BakeSettings(resolution=R, samples=32, padding=0, quiet=True, use_cache=False)
    assert texture_sets(flatten(read_asset(str(src))), s) is not None  # the materials share [0, 1]^2
    out = tmp_path / "out"
    result = bake_folder([str(src)], str(out), s)
    names = set(os.listdir(out))
    for label in ("open", "shaded_part"):
        for kind in ("F.png", "ao.exr", "B.png", "stderr.exr"):
            assert f"pair_{label}_{kind}" in names
    inner = np.zeros((R, R), bool)
    inner[1:-1, 1:-1] = True
    f_open = read_image(str(out / "pair_open_F.png"))[0][..., 0]
    f_shaded = read_image(str(out / "pair_shaded_part_F.png"))[0][..., 0]
    # each set holds its own material's faces only: not the mean of both (1/2), not unwrapped
    np.testing.assert_allclose(f_open[inner], 1.0, atol=1 / 65535)
    np.testing.assert_allclose(f_shaded[inner], 0.0, atol=1 / 32 + 1 / 65535)
    sets = result.manifest["texture_sets"]
    assert [(e["name"], e["material"]) for e in sets] == [("open", 0), ("shaded_part", 1)]
    assert result.manifest["atlas"]["source"] == "mesh"
    # NAME.glb: every material at its own map, on the asset's own TEXCOORD_0
    gltf = pygltflib.GLTF2().load(result.files["glb"])
    blob = gltf.binary_blob()
    for material, label in zip(gltf.materials, ("open", "shaded_part")):
        assert material.occlusionTexture.texCoord == 0
        image = gltf.images[gltf.textures[material.occlusionTexture.index].source]
        view = gltf.bufferViews[image.bufferView]
        with open(out / f"pair_{label}_F.png", "rb") as f:
            assert blob[view.byteOffset:view.byteOffset + view.byteLength] == f.read()
    if gltf_validator_available():
        report = validate_glbs([result.files["glb"]])[0]
        assert report["errors"] == 0, report


def test_single_keeps_one_set(tmp_path):
    src = two_material_asset(tmp_path / "pair.glb")
    s = BakeSettings(resolution=R, samples=8, padding=0, quiet=True, use_cache=False, texture_sets="single")
    result = bake_folder([str(src)], str(tmp_path / "out"), s)
    assert "texture_sets" not in result.manifest and result.bake.atlas.source == "xatlas"  # overlapping: unwrapped


class LoadTimes(Progress):
    """The wall seconds of every 'load' stage the bake reports (silent otherwise)."""

    def __init__(self):
        super().__init__(enabled=False)
        self.loads: list = []

    @contextmanager
    def stage(self, label, total=None, unit="steps"):
        t0 = time.perf_counter()
        with super().stage(label, total, unit) as me:
            yield me
        if label == "load":
            self.loads.append(time.perf_counter() - t0)


@pytest.mark.parametrize("kind", ["glb", "obj"])
def test_a_set_bake_counts_the_load_before_the_split(tmp_path, kind):
    """seconds.load of a set bake was 0: the asset is loaded once, before the bake splits into
    sets, and only the sets' own (empty) load stages were summed. Each load stage's Stopwatch
    interval holds its progress stage, so the manifest's load is at least every stage's time,
    the asset's own load (the first stage) among them."""
    if kind == "glb":
        src = str(two_material_asset(tmp_path / "pair.glb"))
    else:
        src = write_material_obj(tmp_path / "pair.obj", {"open": [quad_part(-3, -2, 0, False, lambda x, y: (x + 3, y))],
                                                         "shaded": [quad_part(0, 1, 0, True, lambda x, y: (x, y))]})
    progress = LoadTimes()
    s = BakeSettings(resolution=R, samples=4, padding=0, quiet=True, use_cache=False, texture_sets="material")
    result = bake_folder([src], str(tmp_path / "out"), s, progress=progress)
    assert len(result.bake.sets) == 2 and len(progress.loads) == 3  # the asset's, then one per set
    assert result.bake.seconds["load"] >= sum(progress.loads) > 0
    assert result.manifest["seconds"]["load"] == round(result.bake.seconds["load"], 4)


def test_a_udim_bake_counts_the_load_before_the_split(tmp_path):
    """The same for UDIM tiles: the mesh is read once, then each tile bakes; the manifest's
    seconds (the first tile's) hold that read."""
    src = write_material_obj(tmp_path / "tiles.obj", {"one": [quad_part(0, 1, 0, True, lambda x, y: (x, y)),
                                                              quad_part(3, 4, 0, True, lambda x, y: (x - 2, y))]})
    progress = LoadTimes()
    s = BakeSettings(resolution=R, samples=4, padding=0, quiet=True, use_cache=False, uv="keep")
    result = bake_folder([src], str(tmp_path / "out"), s, progress=progress)
    assert sorted(result.bake.tiles) == [1001, 1002] and len(progress.loads) == 3  # the file's, one per tile
    assert result.bake.seconds["load"] >= progress.loads[0] + progress.loads[1]  # the file's and the first tile's


def test_an_unwrapped_udim_bake_counts_the_load_and_unwrap(tmp_path):
    """Kept UVs on UDIM tiles that overlap inside a tile are unwrapped (--uv auto) and baked as one
    texture, after the file's read and the unwrap: their seconds were dropped (the manifest held the
    inner bake's, whose load is only a progress stage and which unwraps nothing)."""
    src = write_material_obj(tmp_path / "tiles.obj", {"one": [quad_part(0, 1, 0, True, lambda x, y: (x, y)),
                                                              quad_part(2, 3, 0, True, lambda x, y: (x - 2, y)),
                                                              quad_part(4, 5, 0, True, lambda x, y: (x - 3, y))]})
    progress = LoadTimes()
    s = BakeSettings(resolution=R, samples=4, padding=0, quiet=True, use_cache=False, uv="auto")
    result = bake_folder([src], str(tmp_path / "out"), s, progress=progress)
    assert result.bake.atlas.source == "xatlas" and not result.bake.tiles and len(progress.loads) == 2
    assert result.bake.seconds["load"] >= sum(progress.loads)  # the file's read and the inner bake's stage
    assert result.bake.seconds["unwrap"] > 0
    assert result.manifest["seconds"]["load"] == round(result.bake.seconds["load"], 4)


def counted(calls: dict, name: str, f):
    """`f` itself, each call counted in calls[name]."""
    def call(*args, **kwargs):
        calls[name] = calls.get(name, 0) + 1
        return f(*args, **kwargs)
    return call


def test_the_sets_share_one_tangents_and_occluders(tmp_path, monkeypatch):
    """Every texture set computed the whole mesh's MikkTSpace tangents and loaded the --occluder
    files anew (FlightHelmet's six sets: 1.8 s of tangents in a 10 s bake), each set keeping its own
    copy. Over a two-set bake each is computed once now, one array for all the sets; and each set's
    maps are those of the set baked by itself (texture_bake with no Shared), which computes both."""
    from aobake import pipeline

    calls: dict = {}
    monkeypatch.setattr(pipeline, "atlas_tangents", counted(calls, "tangents", pipeline.atlas_tangents))
    monkeypatch.setattr(pipeline, "scene_occluders", counted(calls, "occluders", pipeline.scene_occluders))
    src = str(two_material_asset(tmp_path / "pair.glb"))
    below = write_material_obj(tmp_path / "below.obj", {"floor": [quad_part(-3, -2, -0.5, True, lambda x, y: (0, 0))]})
    s = BakeSettings(resolution=R, samples=16, padding=0, quiet=True, use_cache=False, texture_sets="material",
                     bent_space="tangent", occluders=(below,))
    bake = bake_folder([src], str(tmp_path / "out"), s).bake
    assert len(bake.sets) == 2 and calls == {"tangents": 1, "occluders": 1}
    assert bake.sets["open"].maps.F[1:-1, 1:-1].mean() < 0.8  # the occluder below shades the open quad
    first, second = bake.sets.values()
    assert first.tangents is second.tangents
    for name, part in bake.sets.items():
        alone = pipeline.texture_bake([src], part.settings, atlas=bake.atlas, faces=bake.set_faces[name],
                                      flat=bake.asset)
        np.testing.assert_array_equal(alone.tangents, part.tangents)
        for field in ("F", "B", "stderr", "coverage"):
            np.testing.assert_array_equal(getattr(alone.maps, field), getattr(part.maps, field))
        np.testing.assert_array_equal(alone.Bt, part.Bt)
    assert calls == {"tangents": 3, "occluders": 3}  # each set by itself computed its own


def test_an_asset_chooses_its_sets_once(tmp_path, monkeypatch):
    """The sets were chosen twice a bake (gltfbake.load_asset's check, then pipeline.bake): 0.33 s
    each on FlightHelmet. load_asset hands its choice to the bake; the sets' own bakes choose none."""
    from aobake import gltfbake
    from aobake.pipeline import bake

    calls = []
    real = gltfbake.select
    monkeypatch.setattr(gltfbake, "select", lambda *a, **k: calls.append(1) or real(*a, **k))
    src = two_material_asset(tmp_path / "pair.glb")
    result = bake([str(src)], BakeSettings(resolution=R, samples=8, padding=0, quiet=True, use_cache=False))
    assert len(result.sets) == 2 and len(calls) == 1


def test_a_set_bake_accounts_for_every_set_s_adaptive_rays_and_denoising(tmp_path):
    """The manifest's trace.adaptive and trace.denoise of a set bake were the first set's alone.
    Now they hold all the sets: rays against the whole budget, the RMSE over every point (the
    parts' mean squares weighted by their points), the stderr means over every covered texel;
    each set's entry keeps its own."""
    src = two_material_asset(tmp_path / "pair.glb")
    s = BakeSettings(resolution=R, samples=64, min_samples=8, target_error=0.02, denoise=True, padding=0,
                     quiet=True, use_cache=False, texture_sets="material")
    m = bake_folder([str(src)], str(tmp_path / "out"), s).manifest
    sets, trace = m["texture_sets"], m["trace"]
    assert trace["parts"] == 2 and all("adaptive" in e and "denoise" in e for e in sets)
    ad = [e["adaptive"] for e in sets]
    points = [a["rays_fixed_budget"] / 64 for a in ad]
    assert trace["adaptive"]["rays_fixed_budget"] == sum(a["rays_fixed_budget"] for a in ad)
    assert trace["adaptive"]["rays_per_point"] == pytest.approx(m["counts"]["rays"] / sum(points))
    rmse = np.sqrt(np.dot(points, [a["predicted_error"] ** 2 for a in ad]) / sum(points))
    assert trace["adaptive"]["predicted_error"] == pytest.approx(rmse, abs=1e-6)
    texels = [e["texels_covered"] for e in sets]
    after = np.dot(texels, [e["denoise"]["stderr_mean_after"] for e in sets]) / sum(texels)
    assert trace["denoise"]["stderr_mean_after"] == pytest.approx(after)
    assert trace["denoise"]["seconds"] == pytest.approx(sum(e["denoise"]["seconds"] for e in sets), abs=2e-4)


def test_a_udim_bake_lists_each_tile_s_denoising(tmp_path):
    """A UDIM bake's manifest: `udim` lists each tile's own denoise account, in tile order;
    trace.denoise holds both tiles (their seconds summed)."""
    src = write_material_obj(tmp_path / "tiles.obj", {"one": [quad_part(0, 1, 0, True, lambda x, y: (x, y)),
                                                              quad_part(3, 4, 0, True, lambda x, y: (x - 2, y))]})
    s = BakeSettings(resolution=R, samples=8, padding=0, quiet=True, use_cache=False, uv="keep", denoise=True)
    m = bake_folder([src], str(tmp_path / "out"), s).manifest
    tiles = m["udim"]["denoise"]
    assert m["udim"]["tiles"] == [1001, 1002] and len(tiles) == 2 and m["trace"]["parts"] == 2
    assert m["trace"]["denoise"]["seconds"] == pytest.approx(sum(t["seconds"] for t in tiles), abs=2e-4)


def test_a_high_to_low_set_bake_builds_its_source_s_scene_once(tmp_path, monkeypatch):
    """Each texture set of a high-to-low bake cast its projection rays into an Embree scene of
    the source built for it alone (1.3 s a million triangles); the sets now share one."""
    from aobake import embreescene

    parts = {"open": [quad_part(-3, -2, 0, True, lambda x, y: (x + 3, y))],
             "shaded": [quad_part(0, 1, 0, True, lambda x, y: (x, y))]}
    low = write_material_obj(tmp_path / "pair.obj", parts)
    high = write_material_obj(tmp_path / "high.obj", parts)
    robust = []
    real = embreescene.OcclusionScene.__init__

    def counted(self, mesh, *args, **kw):
        robust.append(kw.get("robust", False))
        real(self, mesh, *args, **kw)

    monkeypatch.setattr(embreescene.OcclusionScene, "__init__", counted)
    embreescene.forget_scenes()
    s = BakeSettings(resolution=R, samples=4, padding=0, quiet=True, use_cache=False, texture_sets="material",
                     sources=(high,), cage_distance=0.1)
    result = bake_folder([low], str(tmp_path / "out"), s)
    assert len(result.bake.sets) == 2 and robust.count(True) == 1
