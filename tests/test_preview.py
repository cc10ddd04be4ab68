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
