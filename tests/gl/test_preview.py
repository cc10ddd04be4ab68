"""Contact sheets: GL renders agree with the ray-cast ones; `aobake preview` (aobake.contact)."""

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.batch import bake_folder
from aobake.cli import main
from aobake.config import BakeSettings
from aobake.env.chain import prefilter
from aobake.env.latlong import luminance, uv_to_direction
from aobake.exchange.images import read_image, write_exr
from aobake.mesh import from_arrays
from aobake.preview.grid import GAP, ROW_LABEL_WIDTH, header_height, label_height
from aobake.preview.sheet import BACKGROUND, read_inputs
from aobake.preview.views import render_views, render_views_cpu
from aobake.scenes import combine, icosphere, quad


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    out = tmp_path_factory.mktemp("bake")
    v, f = combine(quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], n=2), icosphere([0, 1.1, 0], 1.0, 2))
    bake_folder([], str(out), BakeSettings(resolution=64, samples=64, quiet=True, name="sf"), mesh=from_arrays(v, f))
    return out


def sky_with_sun(h=64):
    """A sky brighter at the zenith with a small sun: lit pictures that depend on B and F."""
    w = 2 * h
    uv = np.stack(np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h), axis=-1)
    d = uv_to_direction(uv)
    sun = np.array([0.6, 0.6, 0.52]) / np.linalg.norm([0.6, 0.6, 0.52])
    return ((1.2 + d[..., 1:2]) * [1.0, 0.9, 0.7] + 5 * np.exp(-(1 - d @ sun) / 0.01)[..., None]).astype(np.float32)


def test_gl_render_is_the_ray_cast_render(baked, gl_ctx):
    """The fragment shader (README's lookup: NAME_latlong.exr nearest, one textureLod of the chain)
    and its numpy twin agree. Both sample at pixel centres; they differ by float32 rounding
    (uv interpolated by GL vs barycentrics from Embree: about 1e-6 of a texel, so about 1e-5 in
    F and in the lit value) except where that rounding moves a nearest latlong texel or a
    silhouette pixel: allowed on 0.5 % of the pixels."""
    inputs = read_inputs(str(baked))
    chain = prefilter(sky_with_sun())
    gl = render_views(inputs, chain, 96, supersample=1, ctx=gl_ctx)
    cpu = render_views_cpu(inputs, chain, 96, supersample=1)
    for a, b in zip(gl, cpu):
        assert ((a.coverage > 0.5) != (b.coverage > 0.5)).mean() < 0.005
        both = (a.coverage > 0.5) & (b.coverage > 0.5)
        assert both.mean() > 0.1  # the model fills a good part of the view
        assert (np.abs(a.F - b.F)[both] > 1e-4).mean() < 0.005
        lum_a, lum_b = luminance(a.lit)[both], luminance(b.lit)[both]
        assert (np.abs(lum_a - lum_b) > 1e-4 * lum_b.mean()).mean() < 0.005


def test_views_frame_the_model(baked):
    inputs = read_inputs(str(baked))
    for r in render_views_cpu(inputs, None, 64, supersample=1):
        cov = r.coverage > 0.5
        assert 0.1 < cov.mean() < 0.95  # inside the frame, not cut by it
        assert not (cov[0].any() or cov[-1].any() or cov[:, 0].any() or cov[:, -1].any())
        assert r.lit is None


COLUMNS = ["az 30, el 20", "az 150, el 25", "az -90, el 40", "F map", "B map (0.5 + 0.5 B)"]


def sheet_shape(columns, row_labels, size):
    """The grid's size: a label column, then a column per label; a header, then the rows."""
    rows = sum(max(size, label_height(t, ROW_LABEL_WIDTH)) + GAP for t in row_labels)
    return (header_height(columns, size) + rows, ROW_LABEL_WIDTH + len(columns) * (size + GAP), 3)


def test_preview_cli_sheet_layout(baked, tmp_path):
    env = tmp_path / "sky.exr"
    write_exr(str(env), sky_with_sun(), ("R", "G", "B"))
    size = 96
    runner = CliRunner()
    lit_sheet = tmp_path / "lit.png"
    r = runner.invoke(main, ["preview", str(baked), "--env", str(env), "-o", str(lit_sheet), "--size", str(size)])
    assert r.exit_code == 0, r.output
    img, _ = read_image(lit_sheet)
    # views, F map, B map; under them the lit views
    assert img.shape == sheet_shape(COLUMNS, ["F x key light", "F x env(B, level(F))\nenv: sky"], size)
    f_sheet = tmp_path / "f.png"
    r = runner.invoke(main, ["preview", str(baked), "-o", str(f_sheet), "--size", str(size), "-q"])
    assert r.exit_code == 0, r.output
    img, _ = read_image(f_sheet)
    assert img.shape == sheet_shape(COLUMNS, ["F x key light"], size)
    # the model stands out from the background in every F view
    top = header_height(COLUMNS, size) + GAP
    for k in range(3):
        x = ROW_LABEL_WIDTH + GAP + k * (size + GAP)
        panel = img[top:top + size, x:x + size, 0]
        background = BACKGROUND
        assert (np.abs(panel - background) > 0.1).mean() > 0.1


def test_preview_cli_bad_input(baked, tmp_path):
    runner = CliRunner()
    r = runner.invoke(main, ["preview", str(tmp_path / "nothing"), "-o", str(tmp_path / "s.png")])
    assert r.exit_code == 2 and "no such folder" in r.output
    r = runner.invoke(main, ["preview", str(tmp_path), "-o", str(tmp_path / "s.png")])
    assert r.exit_code == 2 and "no NAME_ao.exr" in r.output
    r = runner.invoke(main, ["preview", str(baked), "-o", str(tmp_path / "s.jpg")])
    assert r.exit_code == 2 and "s.jpg: the contact sheet is a PNG" in r.output
    r = runner.invoke(main, ["preview", str(baked), "--env", str(tmp_path / "none.hdr"), "-o", str(tmp_path / "s.png")])
    assert r.exit_code == 2 and "none.hdr: no such file" in r.output
    assert not (tmp_path / "s.png").exists()


def test_gl_shaded_views_are_the_ray_cast_ones(baked, gl_ctx):
    """The key light (F x (0.3 + 0.7 max(0, n.l)), n turned to the eye) is the same arithmetic in
    the fragment shader and in numpy: within float32 rounding but on silhouettes."""
    inputs = read_inputs(str(baked))
    gl = render_views(inputs, None, 96, supersample=1, ctx=gl_ctx)
    cpu = render_views_cpu(inputs, None, 96, supersample=1)
    for a, b in zip(gl, cpu):
        both = (a.coverage > 0.5) & (b.coverage > 0.5)
        assert (np.abs(a.shaded - b.shaded)[both] > 1e-3).mean() < 0.01
        assert (a.shaded[both] <= a.F[both] + 1e-6).all()  # the light only dims F


def test_preview_of_every_kind_of_bake_folder(tmp_path):
    """Issue 16: `aobake preview` could not show a bake-anim folder ('several bakes ...; pass one
    with --name', then 'Fox_k001.obj: no such file (the reference traces the bake's mesh)'). Now a
    keyframe folder gives a row per keyframe, --name NAME_kNNN one keyframe, a per-vertex bake its
    views, --method both an RT row above a GL row."""
    from aobake.preview.sheet import read_rows

    v, f = combine(quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], n=2), icosphere([0, 1.1, 0], 1.0, 1))
    for i, y in enumerate((1.1, 1.6)):  # two poses of one topology
        vv, ff = combine(quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], n=2), icosphere([0, y, 0], 1.0, 1))
        import trimesh

        trimesh.Trimesh(vv, ff, process=False).export(tmp_path / f"p{i}.obj")
    runner = CliRunner()
    anim = tmp_path / "anim"
    r = runner.invoke(main, ["bake-anim", str(tmp_path / "p0.obj"), str(tmp_path / "p1.obj"), "--times", "0,1",
                             "-o", str(anim), "-r", "32", "-s", "8", "-q"])
    assert r.exit_code == 0, r.output
    name, rows, kind = read_rows(str(anim))
    assert (name, kind, len(rows)) == ("p0", "keyframes", 2)
    size = 64
    for args, keys in ((["--name", "p0"], (0, 1)), (["--name", "p0_k001"], (1,)), ([], (0, 1))):
        out = tmp_path / f"sheet{len(args)}{len(keys)}.png"
        r = runner.invoke(main, ["preview", str(anim), "-o", str(out), "--size", str(size), *args])
        assert r.exit_code == 0, r.output
        img, _ = read_image(out)
        labels = [f"k{k:03d} t={k}s\nF x key light" for k in keys]  # posed: the pose files are there
        assert img.shape == sheet_shape(COLUMNS, labels, size)
    pv = tmp_path / "pv"
    mesh = tmp_path / "m.obj"
    import trimesh

    trimesh.Trimesh(v, f, process=False).export(mesh)
    assert runner.invoke(main, ["bake", str(mesh), "-o", str(pv), "--per-vertex", "-s", "8", "-q"]).exit_code == 0
    name, rows, kind = read_rows(str(pv))
    assert kind == "per-vertex" and rows[0].inputs.maps is None
    out = tmp_path / "pv.png"
    r = runner.invoke(main, ["preview", str(pv), "-o", str(out), "--size", str(size), "-q"])
    assert r.exit_code == 0, r.output
    assert read_image(out)[0].shape == sheet_shape(COLUMNS[:3], ["per vertex\nF x key light"], size)  # no maps
    both = tmp_path / "both"
    r = runner.invoke(main, ["bake", str(mesh), "-o", str(both), "--method", "both", "-r", "32", "-s", "8",
                             "--lights", "16", "--shadow-resolution", "256", "-q"])
    if r.exit_code == 2 and "EGL" in r.output:
        pytest.skip("no GL for --method both")
    assert r.exit_code == 0, r.output
    name, rows, kind = read_rows(str(both))
    assert [row.label for row in rows] == ["rt", "gl"]


def test_demo_preview_is_the_sheet_renderer(tmp_path):
    """Issue 16: the demo's 'shaded by F' views looked almost white (gamma 1/2.2 on F, no light).
    Its preview is now the contact sheet's renderer: F x key light, no display encoding, so a
    texel's gray is at most its F."""
    r = CliRunner().invoke(main, ["demo", "-o", str(tmp_path), "-r", "32", "-s", "8", "-q", "--name", "d"])
    assert r.exit_code == 0, r.output
    img, _ = read_image(tmp_path / "d_preview.png")
    top = header_height(COLUMNS, 320) + GAP
    views = img[top:top + 320, ROW_LABEL_WIDTH + GAP: ROW_LABEL_WIDTH + 3 * (320 + GAP), 0]
    assert (views < BACKGROUND - 0.1).mean() > 0.02  # creases and shadowed faces are dark


@pytest.fixture(scope="module")
def interpolated(tmp_path_factory):
    """Two poses (a unit sphere at y = 1.1 and 1.6 over a floor) baked with --bent-space tangent,
    then `interpolate` at t = 0.3 into the bake folder and at 10 fps into anim/frames."""
    import trimesh

    tmp = tmp_path_factory.mktemp("interp")
    for i, y in enumerate((1.1, 1.6)):
        vv, ff = combine(quad([-3, 0, -3], [0, 0, 6], [6, 0, 0], n=2), icosphere([0, y, 0], 1.0, 1))
        trimesh.Trimesh(vv, ff, process=False).export(tmp / f"p{i}.obj")
    anim = tmp / "anim"
    runner = CliRunner()
    for args in (["bake-anim", str(tmp / "p0.obj"), str(tmp / "p1.obj"), "--times", "0,1", "-o", str(anim),
                  "-r", "32", "-s", "16", "--bent-space", "tangent", "-q"],
                 ["interpolate", str(anim / "p0_keyframes.json"), "-t", "0.3", "-o", str(anim / "p0_t0.3_ao.exr")],
                 ["interpolate", str(anim / "p0_keyframes.json"), "--fps", "10", "-o", str(anim / "frames"), "-q"]):
        r = runner.invoke(main, args)
        assert r.exit_code == 0, r.output
    return anim


def test_interpolated_frames_preview_on_the_keyframes_mesh(interpolated, tmp_path):
    """Issue 29: after `interpolate -o out/fox/Fox_t0.3_ao.exr`, `preview out/fox` said 'several
    bakes (Fox, Fox_t0.3); pass one with --name', and --name Fox_t0.3 failed with 'Fox_t0.3.obj:
    no such file (the reference traces the bake's mesh)'. The frame is the keyframe bake's; by
    name it shows on the keyframes' mesh, posed between the two key poses: the sphere's top at
    t = 0.3 is 0.3 of the way from 2.1 to 2.6."""
    from aobake.preview.sheet import read_rows

    runner = CliRunner()
    r = runner.invoke(main, ["preview", str(interpolated), "-o", str(tmp_path / "all.png"), "--size", "64"])
    assert r.exit_code == 0 and "p0 (keyframes, 2 rows)" in r.output, r.output
    r = runner.invoke(main, ["preview", str(interpolated), "--name", "p0_t0.3", "-o", str(tmp_path / "t.png"),
                             "--size", "64"])
    assert r.exit_code == 0 and "p0_t0.3 (frame, 1 row)" in r.output, r.output
    from aobake.anim.keyfile import keyframe_poser
    from aobake.exchange.bakeread import read_obj_atlas

    mesh, _ = read_obj_atlas(str(interpolated / "p0.obj"))
    poser = keyframe_poser(str(interpolated / "p0_keyframes.json"), mesh)
    name, rows, kind = read_rows(str(interpolated), "p0_t0.3", poser)
    assert (name, kind, len(rows)) == ("p0_t0.3", "frame", 1)
    assert rows[0].inputs.mesh.vertices[:, 1].max() == pytest.approx(2.1 + 0.3 * 0.5, abs=1e-5)


def test_a_folder_of_frames_previews_as_a_strip(interpolated, tmp_path):
    """Issue 29: `preview out/fox/frames` asked for --name and each name failed. 11 frames at
    10 fps over [0, 1] s show as a strip of 8 evenly spaced ones, the first and last among them;
    one frame by name shows on its own."""
    from aobake.preview.sheet import read_rows

    frames = interpolated / "frames"
    name, rows, kind = read_rows(str(frames))
    assert (name, kind) == ("p0", "frames")
    assert [row.label.split()[0] for row in rows] == ["f0000", "f0001", "f0003", "f0004", "f0006", "f0007",
                                                     "f0009", "f0010"]
    size = 64
    out = tmp_path / "strip.png"
    r = CliRunner().invoke(main, ["preview", str(frames), "-o", str(out), "--size", str(size), "-q"])
    assert r.exit_code == 0, r.output
    assert read_image(out)[0].shape[1] == ROW_LABEL_WIDTH + 8 * (size + GAP)
    r = CliRunner().invoke(main, ["preview", str(frames), "--name", "p0_f0004", "-o", str(tmp_path / "one.png"),
                                  "--size", str(size), "-q"])
    assert r.exit_code == 0, r.output
    for ao in (frames / "p0_f0004_ao.exr", interpolated / "p0_t0.3_ao.exr"):  # a map by its own path
        r = CliRunner().invoke(main, ["preview", str(ao), "-o", str(tmp_path / "map.png"), "--size", str(size)])
        assert r.exit_code == 0 and "(frame, 1 row)" in r.output, r.output


def test_interpolate_carries_the_tangent_space_maps(interpolated):
    """Issue 29: `interpolate` wrote no Bt. Bt at t = 0.3 lies on the great circle between the
    keyframes' Bt, 0.3 of the angle from k000 (where the two are apart by over 2 degrees); at a
    keyframe's time it is that keyframe's Bt bit for bit."""
    from aobake.compare import angle_deg

    k0, k1 = (read_image(interpolated / f"p0_k00{i}_Bt.exr")[0] for i in (0, 1))
    bt = read_image(interpolated / "p0_t0.3_Bt.exr")[0]
    theta = angle_deg(k0.reshape(-1, 3), k1.reshape(-1, 3))
    apart = (theta > 2) & (theta < 170)
    assert apart.sum() > 20
    to0 = angle_deg(k0.reshape(-1, 3)[apart], bt.reshape(-1, 3)[apart])
    to1 = angle_deg(bt.reshape(-1, 3)[apart], k1.reshape(-1, 3)[apart])
    assert np.allclose(to0, 0.3 * theta[apart], atol=0.05) and np.allclose(to1, 0.7 * theta[apart], atol=0.05)
    assert np.array_equal(read_image(interpolated / "frames" / "p0_f0000_Bt.exr")[0], k0)


def test_tangent_bakes_preview_their_tangent_space_map(interpolated):
    """Issue 29: with --bent-space tangent, the B map column showed the object-space B."""
    from aobake.preview.sheet import read_rows

    _, rows, _ = read_rows(str(interpolated))
    assert all(row.tangent is not None for row in rows)
    assert np.array_equal(rows[1].tangent, read_image(interpolated / "p0_k001_Bt.exr")[0])


@pytest.mark.parametrize("text, width", [
    ("F x env(B, level(F))\nenv: venice_sunset_verylong_studio_name_4k", 96),
    ("Bt map (tangent space, 0.5 + 0.5 Bt)", 64),
    ("k012 t=0.375s = k003 (rest pose)", 150),
])
def test_labels_are_wrapped_never_cut(text, width):
    """Issue 29: the sheet cut 'F x env(B, level(F))  ver...' at the panel's edge. Every line
    of a label fits its strip, and the lines hold every word."""
    from aobake.preview.grid import MARGIN, text_width, wrap

    lines, size = wrap(text, width - 2 * MARGIN)
    assert all(text_width(line, size) <= width - 2 * MARGIN for line in lines)
    assert "".join("".join(lines).split()) == "".join(text.split())
