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
from aobake.preview.sheet import BACKGROUND, LABEL_HEIGHT, read_inputs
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


def test_preview_cli_sheet_layout(baked, tmp_path):
    env = tmp_path / "sky.exr"
    write_exr(str(env), sky_with_sun(), ("R", "G", "B"))
    size, gap, label = 96, 4, LABEL_HEIGHT
    runner = CliRunner()
    lit_sheet = tmp_path / "lit.png"
    r = runner.invoke(main, ["preview", str(baked), "--env", str(env), "-o", str(lit_sheet), "--size", str(size)])
    assert r.exit_code == 0, r.output
    img, _ = read_image(lit_sheet)
    assert img.shape == (2 * (label + size) + gap, 4 * size + 3 * gap, 3)  # views + F map; lit views + B map
    f_sheet = tmp_path / "f.png"
    r = runner.invoke(main, ["preview", str(baked), "-o", str(f_sheet), "--size", str(size), "-q"])
    assert r.exit_code == 0, r.output
    img, _ = read_image(f_sheet)
    assert img.shape == (label + size, 5 * size + 4 * gap, 3)  # views, F map, B map
    # the model stands out from the background in every F view
    for k in range(3):
        panel = img[label:, k * (size + gap):k * (size + gap) + size, 0]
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
    for args, expect_rows in ((["--name", "p0"], 2), (["--name", "p0_k001"], 1), ([], 2)):
        out = tmp_path / f"sheet{len(args)}{expect_rows}.png"
        r = runner.invoke(main, ["preview", str(anim), "-o", str(out), "--size", str(size), *args])
        assert r.exit_code == 0, r.output
        img, _ = read_image(out)
        assert img.shape[0] == expect_rows * (LABEL_HEIGHT + size) + (expect_rows - 1) * 4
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
    assert read_image(out)[0].shape == (LABEL_HEIGHT + size, 3 * size + 2 * 4, 3)  # views only, no maps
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
    views = img[LABEL_HEIGHT:, : 3 * 320 + 8, 0]
    assert (views < BACKGROUND - 0.1).mean() > 0.02  # creases and shadowed faces are dark
