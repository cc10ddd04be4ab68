"""Engine-ready maps: tangent-space B in the MikkTSpace frames of NAME.glb, the GLB's TANGENT
(against its own data and against Blender), conventions, presets, --pack-into, keyframes.

The client-side checks read the files with independent code (pygltflib accessors decoded here,
OpenImageIO, a texel-centre rasterizer of the GLB's own triangles) and rebuild object space the
way a glTF renderer does.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pygltflib
import pytest
import trimesh
from click.testing import CliRunner

from aobake.anim.bake import bake_keyframes
from aobake.anim.keyfile import write_keyframe_bake
from aobake.anim.sources import open_source
from aobake.batch import bake_folder
from aobake.cli import main
from aobake.config import BakeSettings
from aobake.errors import ConfigError
from aobake.exchange.engines import HDRP_MASK_DEFAULTS, PRESETS
from aobake.exchange.images import read_image
from aobake.mesh import from_arrays
from aobake.scenes import demo_scene, quad
from aobake.tangent.mikktspace import mikktspace
from tests.helpers.scenes import DATA, REPO, asset, gltf_validator_available, validate_glbs

ENGINES_PAGE = REPO / "docs" / "guides" / "engines.md"
SMALL = dict(resolution=64, samples=16, padding=4, quiet=True)


# ------------------------------------------------------------------ an independent glTF client

def glb_arrays(path):
    """NORMAL, TANGENT, TEXCOORD_0 (float64) and faces of the first primitive, decoded by hand."""
    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()

    def read(index):
        acc = g.accessors[index]
        view = g.bufferViews[acc.bufferView]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc.type]
        dtype = np.uint32 if acc.componentType == 5125 else np.float32
        data = np.frombuffer(blob, dtype, acc.count * width, view.byteOffset + (acc.byteOffset or 0))
        return data.reshape(acc.count, width)

    prim = g.meshes[0].primitives[0]
    a = prim.attributes
    return (read(a.POSITION), read(a.NORMAL), read(a.TANGENT), read(a.TEXCOORD_0),
            read(prim.indices).reshape(-1, 3).astype(np.int64))


def texel_centres(gl_uv, faces, R):
    """(row, col, face, barycentrics) of every texel centre strictly inside a UV triangle (glTF
    UVs: texel (r, c) centred at u = (c + ½)/R, v = (r + ½)/R, row 0 on top)."""
    out = []
    tri = gl_uv[faces].astype(np.float64) * R - 0.5  # texel-centre coordinates (x = column, y = row)
    for f, (a, b, c) in enumerate(tri):
        lo, hi = np.floor(np.minimum(np.minimum(a, b), c)), np.ceil(np.maximum(np.maximum(a, b), c))
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        p = np.column_stack([xs.ravel(), ys.ravel()])
        e1, e2, d = b - a, c - a, p - a
        det = e1[0] * e2[1] - e1[1] * e2[0]
        if det == 0:
            continue
        l1 = (d[:, 0] * e2[1] - d[:, 1] * e2[0]) / det
        l2 = (e1[0] * d[:, 1] - e1[1] * d[:, 0]) / det
        inside = (l1 > 1e-6) & (l2 > 1e-6) & (l1 + l2 < 1 - 1e-6) & (p >= 0).all(1) & (p < R).all(1)
        for (x, y), u, v in zip(p[inside], l1[inside], l2[inside]):
            out.append((int(y), int(x), f, 1 - u - v, u, v))
    rows = np.array(out)
    return rows[:, 0].astype(int), rows[:, 1].astype(int), rows[:, 2].astype(int), rows[:, 3:]


def client_object_space(folder, name, normalize_per_pixel, convention="opengl"):
    """Object-space B rebuilt from NAME_Bt.exr and NAME.glb's NORMAL and TANGENT, and NAME_ao.exr's
    B, at the texel centres inside the GLB's triangles: (rebuilt (n, 3), baked (n, 3))."""
    _, normal, tangent, gl_uv, faces = glb_arrays(Path(folder) / f"{name}.glb")
    bt, _ = read_image(str(Path(folder) / f"{name}_Bt.exr"))
    ao, _ = read_image(str(Path(folder) / f"{name}_ao.exr"))
    rows, cols, face, bary = texel_centres(gl_uv, faces, bt.shape[0])
    corners = faces[face]
    n = np.einsum("nk,nkd->nd", bary, normal[corners].astype(np.float64))
    t = np.einsum("nk,nkd->nd", bary, tangent[corners, :3].astype(np.float64))
    w = np.where(np.einsum("nk,nk->n", bary, tangent[corners, 3]) < 0, -1.0, 1.0)
    if normalize_per_pixel:  # the Khronos sample viewer's way
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = w[:, None] * np.cross(n, t)  # glTF: bitangent = w * cross(normal, tangent)
    v = bt[rows, cols, :3].astype(np.float64)
    if convention == "directx":
        v[:, 1] *= -1
    rebuilt = v[:, :1] * t + v[:, 1:2] * b + v[:, 2:3] * n
    rebuilt /= np.linalg.norm(rebuilt, axis=1, keepdims=True)
    return rebuilt, ao[rows, cols, :3].astype(np.float64)


def angles_deg(a, b):
    """Angles between rows, by atan2 (arccos of a dot product of float32 unit vectors reads 1e-7
    of length error as 0.03 degrees)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("nd,nd->n", a, b)))


@pytest.fixture(scope="module")
def spot_bake(tmp_path_factory):
    """spot.obj (its UVs leave [0, 1] a little: kept, wrapped as REPEAT reads them) baked with tangent-space B."""
    out = tmp_path_factory.mktemp("spot")
    s = BakeSettings(resolution=96, samples=16, padding=4, quiet=True, bent_space="both", name="spot")
    return bake_folder([str(asset("meshes", "spot.obj"))], str(out), s)


def blender_spot_subset():
    """1400 faces of spot with the file's UVs (seams, mirrored charts), unindexed as Blender's
    loops, from tests/data; UVs moved into [0, 1]: v' = v/2 + 1/32 (tangents are invariant to
    UV scaling and translation). Returns (mesh, Blender's per-loop tangents (4200, 4))."""
    with np.load(DATA / "mikktspace_blender.npz") as d:
        pos, nrm, uv, blender = (d[f"spot_subset/{k}"] for k in ("positions", "normals", "uv", "blender_tangent"))
    uv = uv.astype(np.float32) * np.float32(0.5) + np.float32(1 / 32)
    return from_arrays(pos, np.arange(len(pos)).reshape(-1, 3), nrm, uv), blender


@pytest.fixture(scope="module")
def own_uv_bake(tmp_path_factory):
    """The Blender subset of spot baked on its own UVs (--uv keep) with tangent-space B."""
    out = tmp_path_factory.mktemp("own")
    s = BakeSettings(resolution=128, samples=16, padding=4, quiet=True, uv="keep", bent_space="both", name="own")
    return bake_folder([], str(out), s, mesh=blender_spot_subset()[0])


@pytest.fixture(scope="module")
def demo_bake(tmp_path_factory):
    """The demo scene (an xatlas atlas), tangent space only, DirectX convention."""
    out = tmp_path_factory.mktemp("demo")
    s = BakeSettings(**SMALL, bent_space="tangent", normal_convention="directx", name="demo")
    return bake_folder([], str(out), s, mesh=demo_scene())


@pytest.mark.parametrize("which", ["spot_bake", "own_uv_bake"])
def test_client_rebuilds_object_space_from_bt_and_the_glb(which, request):
    """A client that builds the MikkTSpace frame per pixel (T and N interpolated, B = w N x T, as
    mikktspace.h and Blender do) gets NAME_ao.exr's B back: the maps differ from its frames only
    by float32 storage (about 1e-6 rad) and by texels whose baked point is not their centre,
    which this client skips (centres strictly inside a triangle). One that also renormalises T
    and N per pixel (the Khronos sample viewer) differs by the frames' skew, a fraction of the
    tangent's turn across a triangle: well under a degree on spot at this density. Both an xatlas
    atlas and the file's own UVs (seams, mirrored charts, w = -1)."""
    bake = request.getfixturevalue(which)
    folder, name = Path(bake.files["glb"]).parent, bake.bake.name
    rebuilt, baked = client_object_space(folder, name, normalize_per_pixel=False)
    err = angles_deg(rebuilt, baked)
    assert len(err) > 500
    assert np.median(err) < 0.01 and np.percentile(err, 95) < 0.05, np.percentile(err, [50, 95, 100])
    rebuilt, baked = client_object_space(folder, name, normalize_per_pixel=True)
    err = angles_deg(rebuilt, baked)
    assert np.median(err) < 0.1 and np.percentile(err, 95) < 1.0, np.percentile(err, [50, 95, 100])


def test_directx_bake_rebuilds_with_green_flipped(demo_bake):
    """--normal-convention directx: the client flips G back and gets B (an xatlas atlas); no
    NAME_B.png with --bent-space tangent, NAME_ao.exr still object space."""
    folder = Path(demo_bake.files["glb"]).parent
    rebuilt, baked = client_object_space(folder, "demo", normalize_per_pixel=False, convention="directx")
    err = angles_deg(rebuilt, baked)
    assert np.median(err) < 0.01 and np.percentile(err, 95) < 0.05, np.percentile(err, [50, 95, 100])
    assert "B_png" not in demo_bake.files and "Bt_png" in demo_bake.files
    png, _ = read_image(demo_bake.files["Bt_png"])
    exr, _ = read_image(demo_bake.files["Bt_exr"])
    cov = demo_bake.bake.maps.coverage
    assert np.abs(png[cov] - (0.5 + 0.5 * exr[cov])).max() <= 1 / 65535  # 16-bit, 0.5 + 0.5 B
    Bt = demo_bake.bake.Bt
    assert np.allclose(exr[..., 1], -Bt[..., 1]) and np.allclose(exr[..., ::2], Bt[..., ::2])


def test_bt_is_unit_on_charts_filled_in_the_gutter_and_neutral_beyond(tmp_path):
    from scipy.ndimage import distance_transform_cdt

    r = bake_folder([], str(tmp_path), BakeSettings(**dict(SMALL, padding=1), uv="keep", bent_space="tangent"),
                    mesh=two_quads())
    far = distance_transform_cdt(~r.bake.maps.coverage, metric="chessboard") > 1
    assert np.allclose(np.linalg.norm(r.bake.Bt[~far], axis=-1), 1.0, atol=1e-5)
    assert far.any() and (r.bake.Bt[far] == [0, 0, 1]).all()
    # in front of the wall (y < 0, the side it faces) the floor's bent normals lean away from it,
    # towards -y: in the floor's tangent frame (T = +x, bitangent +y from its UVs) a negative green
    p = r.bake.texels.position
    front = r.bake.texels.texel[(np.abs(p[:, 2]) < 1e-9) & (p[:, 1] < -0.1) & (p[:, 1] > -0.5)]
    assert len(front) > 20 and np.median(r.bake.Bt.reshape(-1, 3)[front, 1]) < -0.1
    assert np.median(r.bake.Bt.reshape(-1, 3)[front, 0] ** 2) < 0.05  # no lean along x (the wall spans x)


def test_glb_tangent_is_mikktspace_of_the_glbs_own_data(spot_bake):
    """A client that computes MikkTSpace from the file (positions, normals, UVs flipped back to
    v-up in float32) gets the TANGENT the file holds, bit for bit."""
    pos, nrm, tan, gl_uv, faces = glb_arrays(spot_bake.files["glb"])
    uv = np.column_stack([gl_uv[:, 0], np.float32(1) - gl_uv[:, 1]])
    ours = mikktspace(pos, nrm, uv, faces)
    assert np.array_equal(ours, tan[faces])
    assert np.allclose(np.linalg.norm(tan[:, :3], axis=1), 1, atol=1e-6) and set(np.unique(tan[:, 3])) <= {-1, 1}


def test_glb_tangents_match_blenders_calc_tangents(own_uv_bake):
    """Blender's per-loop MikkTSpace tangents of 1400 faces of spot (tests/data, Blender 5.0.1)
    against the TANGENT of the GLB aobake writes for the same corners. The moved UVs and the
    GLB's float32 v flip round the UVs by a few 1e-8; over UV edges of about 1e-3 that turns
    tangents by up to about 1e-4 rad, so that is the tolerance; the signs agree exactly."""
    blender = blender_spot_subset()[1]
    _, _, tan, _, faces = glb_arrays(own_uv_bake.files["glb"])
    corner = tan[faces].reshape(-1, 4)  # faces kept in order: corner 3f + k is Blender's loop 3f + k
    assert np.array_equal(corner[:, 3], blender[:, 3])
    assert np.abs(corner[:, :3] - blender[:, :3]).max() < 1e-4


def test_glb_round_trips_with_tangent_through_trimesh_and_pygltflib(spot_bake, tmp_path):
    """pygltflib: load, save, load again: TANGENT (and every attribute) unchanged. trimesh reads
    no TANGENT (it keeps only '_'-prefixed custom attributes), but it keeps the vertex order and
    the UVs, so the TANGENT read beside it indexes the same vertices."""
    glb = spot_bake.files["glb"]
    pos, nrm, tan, gl_uv, faces = glb_arrays(glb)
    again = tmp_path / "again.glb"
    pygltflib.GLTF2().load(glb).save_binary(str(again))
    for a, b in zip(glb_arrays(glb), glb_arrays(again)):
        assert np.array_equal(a, b)
    loaded = trimesh.load(glb, force="mesh", process=False)
    assert np.array_equal(loaded.vertices, pos.astype(np.float64)) and np.array_equal(loaded.faces, faces)
    assert np.allclose(loaded.visual.uv, np.column_stack([gl_uv[:, 0], 1 - gl_uv[:, 1]]), atol=1e-7)
    assert len(tan) == len(loaded.vertices) >= len(spot_bake.bake.atlas.uv)  # split where tangents differ


@pytest.mark.skipif(not gltf_validator_available(), reason="node or gltf-validator not installed (make install)")
def test_glbs_with_tangents_pass_the_khronos_validator(spot_bake, own_uv_bake, demo_bake):
    reports = validate_glbs([b.files["glb"] for b in (spot_bake, own_uv_bake, demo_bake)])
    assert [r["errors"] for r in reports] == [0, 0, 0], reports


# ------------------------------------------------------------------ presets and packing

def two_quads():
    """A floor (UVs in the left half) and a wall standing on it (right half): F varies on both."""
    fv, ff, fuv = quad([-1, -1, 0], [2, 0, 0], [0, 2, 0], n=4)
    wv, wf, wuv = quad([-1, 0, 0], [2, 0, 0], [0, 0, 1], n=4)
    wf = wf[:, ::-1]  # face -y
    v = np.concatenate([fv, wv])
    f = np.concatenate([ff, wf + len(fv)])
    uv = np.concatenate([fuv * [0.4, 0.8] + 0.05, wuv * [0.4, 0.8] + [0.55, 0.05]])
    return from_arrays(v, f, None, uv)


@pytest.mark.parametrize("preset", list(PRESETS))
def test_preset_writes_its_slots_in_its_conventions(preset, tmp_path):
    s = BakeSettings(**SMALL, uv="keep", preset=preset, name="q")
    r = bake_folder([], str(tmp_path), s, mesh=two_quads())
    p = PRESETS[preset]
    stem = tmp_path / f"q_{p.prefix}_"
    bent, _ = read_image(str(stem) + f"{p.bent}.png")
    expect = r.bake.Bt * ([1, -1, 1] if p.convention == "directx" else [1, 1, 1])
    assert np.abs(bent - (0.5 + 0.5 * expect)).max() <= 1 / 65535
    if p.ao is not None:
        ao, _ = read_image(str(stem) + f"{p.ao}.png")
        assert np.abs(ao[..., 0] - r.bake.maps.F).max() <= 1 / 65535
    if p.bent_object is not None:  # Unity HDRP: object space with x mirrored as Unity imports meshes
        os_, _ = read_image(str(stem) + f"{p.bent_object}.png")
        assert np.abs(os_ - (0.5 + 0.5 * r.bake.maps.B * [-1, 1, 1])).max() <= 1 / 65535
    if p.mask is not None:
        mask, _ = read_image(str(stem) + f"{p.mask}.png", unassociated_alpha=True)
        assert np.abs(mask[..., 1] - r.bake.maps.F).max() <= 1 / 65535
        assert [np.unique(mask[..., k]).tolist() for k in (0, 2, 3)] == [[v] for v in np.take(HDRP_MASK_DEFAULTS,
                                                                                              [0, 2, 3])]
    assert "B_png" in r.files  # --bent-space object stays the default beside a preset


def test_the_engines_page_lists_every_preset_file():
    text = ENGINES_PAGE.read_text(encoding="utf-8")
    for p in PRESETS.values():
        for slot in (p.ao, p.bent, p.packed, p.bent_object, p.mask):
            if slot is not None:
                assert f"NAME_{p.prefix}_{slot}.png" in text, slot


@pytest.mark.parametrize("preset, channel", [("none", 0), ("godot", 0), ("unity-hdrp", 1)])
def test_pack_into_replaces_the_ao_channel_and_keeps_the_others(preset, channel, tmp_path):
    """An 8-bit RGBA texture of another size: the AO channel becomes F resized to it, the other
    channels come back exactly (v/255 is v*257/65535 in the 16-bit output)."""
    import OpenImageIO as oiio

    rng = np.random.default_rng(3)
    tex = rng.integers(0, 256, size=(48, 80, 4), dtype=np.uint8)
    path = str(tmp_path / "orm.png")
    out = oiio.ImageOutput.create(path)
    spec = oiio.ImageSpec(80, 48, 4, "uint8")
    spec.attribute("oiio:UnassociatedAlpha", 1)
    assert out.open(path, spec) and out.write_image(tex) and out.close()
    s = BakeSettings(**SMALL, uv="keep", preset=preset, pack_into=path, name="q")
    r = bake_folder([], str(tmp_path / "out"), s, mesh=two_quads())
    packed, _ = read_image(r.files["packed_png"], unassociated_alpha=True)
    assert packed.shape == (48, 80, 4)
    keep = [k for k in range(4) if k != channel]
    assert np.array_equal(np.round(packed[..., keep] * 65535), tex[..., keep].astype(np.float64) * 257)
    # F resized: its mean over the texture is F's mean over the map (a resize keeps the mean roughly)
    assert abs(packed[..., channel].mean() - r.bake.maps.F.mean()) < 0.02
    assert r.manifest["packed_from"]["channel"] == "RGBA"[channel]


def run(args):
    return CliRunner().invoke(main, args, catch_exceptions=False)


def test_bad_engine_options_are_one_line_exit_2_and_write_nothing(tmp_path):
    spot = str(asset("meshes", "spot.obj"))
    gray = tmp_path / "gray.png"
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(gray))
    assert out.open(str(gray), oiio.ImageSpec(8, 8, 1, "uint8")) and out.write_image(np.zeros((8, 8, 1), np.uint8))
    out.close()
    cases = [
        ([spot, "--pack-into", str(tmp_path / "missing.png")], "missing.png: no such file"),
        ([spot, "--pack-into", str(gray)], "needs an RGB or RGBA texture"),
        ([spot, "--per-vertex", "--bent-space", "tangent"], "need a texture atlas"),
        ([spot, "--preset", "unreal", "--weighting", "uniform"], "needs --weighting cosine"),
        ([spot, "--no-bent-normal", "--bent-space", "both"], "drop --no-bent-normal"),
    ]
    for i, (args, message) in enumerate(cases):
        folder = tmp_path / f"o{i}"
        r = run(["bake", *args, "-o", str(folder), "-r", "16", "-s", "2", "-q"])
        assert r.exit_code == 2 and message in r.output and len(r.output.strip().splitlines()) == 1, r.output
        assert not folder.exists() or not any(folder.iterdir())


def test_pack_into_refuses_an_unwrapped_atlas_before_tracing(tmp_path):
    """The texture is laid out on the mesh's UVs: F on an xatlas atlas would land elsewhere."""
    rgb = tmp_path / "rgb.png"
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(rgb))
    assert out.open(str(rgb), oiio.ImageSpec(8, 8, 3, "uint8")) and out.write_image(np.zeros((8, 8, 3), np.uint8))
    out.close()
    with pytest.raises(ConfigError, match="unwrapped the mesh"):
        bake_folder([], str(tmp_path / "o"), BakeSettings(**SMALL, uv="xatlas", pack_into=str(rgb)),
                    mesh=two_quads())
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ keyframes

def test_keyframe_tangent_maps_survive_a_rigid_motion_object_maps_do_not(tmp_path):
    """Two poses of one topology, the second the first turned 90° about x: B in object space
    turns with the model, B in tangent space stays (up to the noise of two 64-ray estimates in
    differently oriented sampling frames), which is why a deforming mesh takes the tangent form."""
    fv, ff, _ = quad([-1, -1, 0], [2, 0, 0], [0, 2, 0], n=6)
    wv, wf, _ = quad([-1, 0, 0], [2, 0, 0], [0, 0, 1], n=6)
    v = np.concatenate([fv, wv])
    f = np.concatenate([ff, wf[:, ::-1] + len(fv)])
    turn = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    paths = []
    for k, verts in enumerate([v, v @ turn.T]):
        paths.append(str(tmp_path / f"pose{k}.obj"))
        trimesh.Trimesh(verts, f, process=False).export(paths[-1])
    s = BakeSettings(resolution=48, samples=64, padding=2, quiet=True, bent_space="both")
    r = write_keyframe_bake(str(tmp_path / "out"), bake_keyframes(
        open_source(paths, times=[0, 1]), s))
    k0, k1 = r.bake.keyframes
    cov = k0.maps.coverage & (k0.maps.F < 0.9) & (k0.maps.F > 0.1)  # where B bends
    assert cov.sum() > 50
    object_turn = angles_deg(k0.maps.B[cov].astype(float), k1.maps.B[cov].astype(float))
    tangent_turn = angles_deg(k0.Bt[cov].astype(float), k1.Bt[cov].astype(float))
    assert np.median(object_turn) > 60 and np.median(tangent_turn) < 6, (np.median(object_turn),
                                                                         np.median(tangent_turn))
    names = {Path(p).name for p in r.files.values()}
    assert {"pose0_k000_Bt.exr", "pose0_k001_Bt.png", "pose0_k000_B.png"} <= names
    _, _, tan, _, _ = glb_arrays(r.files["glb"])  # the rest pose's GLB carries TANGENT too
    assert len(tan) and re.fullmatch(r"pose0\.glb", Path(r.files["glb"]).name)


def test_a_truncated_pack_into_png_is_one_line_without_libpng(tmp_path, capfd):
    """A truncated --pack-into PNG gave aobake's error plus libpng's own 'libpng error: ...' line
    on stderr (written by the C library, past Python). Now the chunk walk finds the cut first."""
    from aobake.errors import InputError
    from aobake.exchange.images import write_png8

    full = tmp_path / "orm.png"
    write_png8(str(full), np.random.default_rng(0).random((64, 64, 3)).astype(np.float32))
    data = full.read_bytes()
    for cut in (len(data) // 2, len(data) - 6, 20):
        cut_path = tmp_path / f"cut{cut}.png"
        cut_path.write_bytes(data[:cut])
        with pytest.raises(InputError, match="truncated PNG"):
            read_image(str(cut_path))
    assert "libpng" not in capfd.readouterr().err
    pixels, _ = read_image(str(full))  # a whole file still reads
    assert pixels.shape == (64, 64, 3)


def test_unity_hdrp_pack_into_an_rgb_texture_warns_of_its_green(tmp_path):
    """Issue 29: --preset unity-hdrp --pack-into orm.png wrote F over G (an ORM's roughness)
    without a word. An RGB texture is no HDRP mask map (those keep smoothness in A): warn."""
    import OpenImageIO as oiio

    from aobake.cli.bake import pack_warning

    rgb = tmp_path / "orm.png"
    out = oiio.ImageOutput.create(str(rgb))
    assert out.open(str(rgb), oiio.ImageSpec(8, 8, 3, "uint8")) and out.write_image(np.zeros((8, 8, 3), np.uint8))
    out.close()
    mesh = tmp_path / "two.obj"
    m = two_quads()
    trimesh.Trimesh(m.vertices, m.faces, process=False,
                    visual=trimesh.visual.TextureVisuals(uv=m.uv)).export(mesh)
    r = CliRunner().invoke(main, ["bake", str(mesh), "-o", str(tmp_path / "o"), "-r", "16", "-s", "2", "--uv", "keep",
                                  "--preset", "unity-hdrp", "--pack-into", str(rgb), "--no-cache"])
    assert r.exit_code == 0, r.output
    assert "orm.png" in r.output and "roughness" in r.output
    assert pack_warning("m.png", "unity-hdrp", 4) is None and pack_warning("m.png", "godot", 3) is None
