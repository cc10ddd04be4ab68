"""Map comparison: statistics with known answers, outputs, thresholds and exit codes."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.cli import main
from aobake.compare import (
    B_MIN_F,
    LEGEND_HEIGHT,
    LEGEND_MIN_WIDTH,
    angle_deg,
    check_thresholds,
    compare_maps,
    format_table,
    heatmap_rgb,
    write_heatmap,
    write_report,
)
from aobake.errors import InputError
from aobake.exchange.bakedir import write_maps
from aobake.exchange.bakeread import read_ao_exr
from aobake.exchange.images import read_image, write_exr
from aobake.maps import Maps

R = 8


def maps(F, B=None, coverage=None) -> Maps:
    F = np.asarray(F, dtype=np.float32)
    if B is None:
        B = np.zeros(F.shape + (3,), dtype=np.float32)
        B[..., 2] = 1.0
    cov = np.ones(F.shape, dtype=bool) if coverage is None else np.asarray(coverage, dtype=bool)
    return Maps(F, np.asarray(B, dtype=np.float32), np.zeros_like(F), cov)


def tilted(deg: float, shape=(R, R)) -> np.ndarray:
    """Unit vectors at `deg` degrees from +z in the xz plane, (R, R, 3)."""
    B = np.zeros(shape + (3,), dtype=np.float32)
    B[..., 0] = np.sin(np.radians(deg))
    B[..., 2] = np.cos(np.radians(deg))
    return B


def test_f_statistics_of_a_known_difference():
    """Differences 0.01 * k for k = 0..63 over an 8 x 8 map: every statistic has a closed form."""
    k = np.arange(R * R, dtype=np.float64).reshape(R, R)
    a = maps(np.full((R, R), 0.5))
    b = maps(0.5 - 0.005 * k)  # exact in float32 up to rounding of 0.5 - small multiples
    report = compare_maps(a, b)
    d = 0.005 * k.ravel()
    assert report["F"]["mae"] == pytest.approx(d.mean(), abs=1e-6)
    assert report["F"]["rmse"] == pytest.approx(np.sqrt((d * d).mean()), abs=1e-6)
    assert report["F"]["max"] == pytest.approx(0.005 * 63, abs=1e-6)
    # numpy's linear percentile of 0..63 at 99%: 0.99 * 63 = 62.37
    assert report["F"]["p99"] == pytest.approx(0.005 * 62.37, abs=1e-6)
    assert report["F"]["bias"] == pytest.approx(d.mean(), abs=1e-6)  # a - b is +d
    assert report["texels"] == {"both": R * R, "only_a": 0, "only_b": 0, "b_compared": R * R}


def test_only_texels_covered_in_both_count():
    cov_a = np.zeros((R, R), bool)
    cov_a[:, :5] = True
    cov_b = np.zeros((R, R), bool)
    cov_b[:, 3:] = True
    Fa = np.full((R, R), 0.2)
    Fb = np.full((R, R), 0.2)
    Fb[:, 3:5] = 0.3  # the shared columns differ by 0.1
    Fb[:, 5:] = 0.9  # b-only texels differ wildly but must not count
    Fa[:, :3] = 0.9
    report = compare_maps(maps(Fa, coverage=cov_a), maps(Fb, coverage=cov_b))
    assert report["texels"]["both"] == 2 * R
    assert report["texels"]["only_a"] == 3 * R
    assert report["texels"]["only_b"] == 3 * R
    assert report["F"]["max"] == pytest.approx(0.1, abs=1e-6)
    assert report["F"]["mae"] == pytest.approx(0.1, abs=1e-6)


def test_b_angle_statistics_and_the_open_mask():
    """Angles 1..64 degrees between B's; texels with F <= 0.05 in either map are left out."""
    deg = np.arange(1, R * R + 1, dtype=np.float64).reshape(R, R)
    Bb = np.zeros((R, R, 3), np.float32)
    Bb[..., 0] = np.sin(np.radians(deg))
    Bb[..., 2] = np.cos(np.radians(deg))
    Fa = np.full((R, R), 0.5)
    Fa[0, :] = B_MIN_F  # not above the threshold: excluded
    Fb = np.full((R, R), 0.5)
    Fb[1, :] = 0.0
    report = compare_maps(maps(Fa), maps(Fb, Bb))
    kept = deg[2:].ravel()
    assert report["texels"]["b_compared"] == kept.size
    assert report["B"]["mean_deg"] == pytest.approx(kept.mean(), abs=1e-4)
    assert report["B"]["median_deg"] == pytest.approx(np.median(kept), abs=1e-4)
    assert report["B"]["p95_deg"] == pytest.approx(np.percentile(kept, 95), abs=1e-4)


def test_b_not_compared_when_nothing_is_open():
    report = compare_maps(maps(np.zeros((R, R))), maps(np.zeros((R, R)), tilted(30)))
    assert report["B"] is None
    assert check_thresholds(report, max_b_angle_deg=0.1) == []
    assert "not compared" in format_table(report, "a", "b")


def test_angle_is_accurate_at_small_angles():
    """1e-4 degrees: arccos of a float64 dot product would be off by about 20%."""
    u = np.array([[0.0, 0.0, 1.0]])
    a = np.radians(1e-4)
    v = np.array([[np.sin(a), 0.0, np.cos(a)]]) * 3.0  # lengths do not matter
    assert angle_deg(u, v)[0] == pytest.approx(1e-4, rel=1e-9)


def test_thresholds_name_what_is_exceeded():
    a = maps(np.full((R, R), 0.5))
    b = maps(np.full((R, R), 0.45), tilted(4.0))
    report = compare_maps(a, b)
    assert check_thresholds(report) == []
    assert check_thresholds(report, max_f_mae=0.06, max_f_p99=0.06, max_b_angle_deg=5) == []
    lines = check_thresholds(report, max_f_mae=0.04, max_f_p99=0.04, max_b_angle_deg=3)
    assert len(lines) == 3
    assert "F MAE" in lines[0] and "0.04" in lines[0]
    assert "p99" in lines[1]
    assert "B median angle" in lines[2] and "deg" in lines[2]


def test_mismatched_resolutions_and_disjoint_coverage_are_input_errors():
    with pytest.raises(InputError, match="different resolutions"):
        compare_maps(maps(np.zeros((4, 4))), maps(np.zeros((8, 8))), names=("x.exr", "y.exr"))
    cov = np.zeros((R, R), bool)
    cov[0] = True
    with pytest.raises(InputError, match="share no covered texel"):
        compare_maps(maps(np.zeros((R, R)), coverage=cov), maps(np.zeros((R, R)), coverage=~cov))


def test_heatmap_ramp_ends_and_gutter(tmp_path):
    cov = np.ones((R, R), bool)
    cov[0, 0] = False
    Fa = np.zeros((R, R))
    Fa[1, 1] = 1.0  # saturates at the top of the ramp
    rgb = heatmap_rgb(maps(Fa, coverage=cov), maps(np.zeros((R, R))), full_scale=0.1)
    from aobake.compare import GUTTER_RGB, RAMP

    assert np.allclose(rgb[0, 0], GUTTER_RGB)
    assert np.allclose(rgb[1, 1], RAMP[-1])
    assert np.allclose(rgb[2, 2], RAMP[0])
    Fa[2, 2] = 0.05  # half scale: the middle control point
    rgb = heatmap_rgb(maps(Fa), maps(np.zeros((R, R))), full_scale=0.1)
    assert np.allclose(rgb[2, 2], RAMP[2], atol=1e-6)
    path = tmp_path / "heat.png"
    write_heatmap(str(path), maps(Fa, coverage=cov), maps(np.zeros((R, R))))
    pixels, _ = read_image(str(path))
    assert pixels.shape == (R + LEGEND_HEIGHT, max(R, LEGEND_MIN_WIDTH), 3)
    assert np.allclose(pixels[0, 0], np.round(np.array(GUTTER_RGB) * 255) / 255, atol=1e-6)
    assert np.allclose(pixels[2, 2], np.round(RAMP[2] * 255) / 255, atol=1e-6)


def test_heatmap_carries_its_scale():
    """Issue 16: the heat map's full scale (dF = 0.1) was only in the code; the PNG had no legend.
    The legend's ramp runs from RAMP[0] at its left end to RAMP[-1] at its right end."""
    from aobake.compare import RAMP, heatmap_legend

    strip = heatmap_legend(LEGEND_MIN_WIDTH)
    assert strip.shape == (LEGEND_HEIGHT, LEGEND_MIN_WIDTH, 3)
    assert np.allclose(strip[10, 8], RAMP[0], atol=1e-6)
    assert np.allclose(strip[10, LEGEND_MIN_WIDTH - 9], RAMP[-1], atol=0.01)
    assert (strip[22:40].max(axis=-1) > 0.5).any()  # labels drawn under the ramp


def test_report_is_json(tmp_path):
    report = compare_maps(maps(np.full((R, R), 0.5)), maps(np.full((R, R), 0.4)))
    path = tmp_path / "r.json"
    write_report(str(path), report)
    back = json.loads(path.read_text())
    assert back["F"]["mae"] == pytest.approx(report["F"]["mae"])
    assert back["texels"]["both"] == R * R


def bake_files(folder, name, F, B=None, coverage=None) -> str:
    """NAME_ao.exr (and the other map files) written by the pipeline's own writer."""
    folder.mkdir(parents=True, exist_ok=True)
    return write_maps(str(folder), name, maps(F, B, coverage))["ao_exr"]


def test_read_ao_exr_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    F = rng.random((R, R)).astype(np.float32)
    B = rng.normal(size=(R, R, 3)).astype(np.float32)
    B /= np.linalg.norm(B, axis=-1, keepdims=True)
    cov = rng.random((R, R)) < 0.7
    back = read_ao_exr(bake_files(tmp_path, "x", F, B, cov))
    assert np.array_equal(back.F, F)
    assert np.array_equal(back.B, B)
    assert np.array_equal(back.coverage, cov)


def test_read_ao_exr_rejects_bad_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_ao_exr(str(tmp_path / "missing.exr"))
    wrong = tmp_path / "wrong.exr"
    write_exr(str(wrong), np.zeros((R, R, 1), np.float32), ("Y",))
    with pytest.raises(InputError, match=r"wrong\.exr.*missing R, G, B, A, coverage"):
        read_ao_exr(str(wrong))
    wide = tmp_path / "wide.exr"
    write_exr(str(wide), np.zeros((4, 8, 5), np.float32), ("R", "G", "B", "A", "coverage"))
    with pytest.raises(InputError, match="8 x 4"):
        read_ao_exr(str(wide))
    nan = np.zeros((R, R, 5), np.float32)
    nan[..., 4] = 1.0
    nan[3, 3, 3] = np.nan
    path = tmp_path / "nan.exr"
    write_exr(str(path), nan, ("R", "G", "B", "A", "coverage"))
    with pytest.raises(InputError, match="NaN"):
        read_ao_exr(str(path))


def test_cli_exit_codes_and_outputs(tmp_path):
    """0 within thresholds, 1 outside, 2 on bad input; JSON and heat map written."""
    a = bake_files(tmp_path / "a", "m", np.full((R, R), 0.5))
    b = bake_files(tmp_path / "b", "m", np.full((R, R), 0.47), tilted(2.0))
    runner = CliRunner()
    out_json, out_png = tmp_path / "r.json", tmp_path / "h.png"
    ok = runner.invoke(main, ["compare", a, b, "--json", str(out_json), "--heatmap", str(out_png),
                              "--max-f-mae", "0.05", "--max-f-p99", "0.05", "--max-b-angle-deg", "3"])
    assert ok.exit_code == 0, ok.output
    assert "MAE 0.0300" in ok.output
    report = json.loads(out_json.read_text())
    assert report["failures"] == []
    assert report["F"]["mae"] == pytest.approx(0.03, abs=1e-6)
    assert read_image(str(out_png))[0].shape[0] == R + LEGEND_HEIGHT
    bad = runner.invoke(main, ["compare", a, b, "--max-f-mae", "0.01", "--max-b-angle-deg", "1"])
    assert bad.exit_code == 1
    assert "F MAE" in bad.output and "B median angle" in bad.output
    missing = runner.invoke(main, ["compare", a, str(tmp_path / "nope.exr")])
    assert missing.exit_code == 2
    assert "nope.exr" in missing.output
    c = bake_files(tmp_path / "c", "m", np.full((4, 4), 0.5))
    mismatch = runner.invoke(main, ["compare", a, c])
    assert mismatch.exit_code == 2
    assert "different resolutions" in mismatch.output


def test_sides_are_told_apart_by_the_shortest_path_end():
    """Issue 29: both sides were labelled by basename, 'spot_ao.exr vs spot_ao.exr'."""
    from aobake.compare import side_labels

    assert side_labels("out/rt/spot_ao.exr", "out/gl/spot_ao.exr") == ("rt/spot_ao.exr", "gl/spot_ao.exr")
    assert side_labels("x/a_ao.exr", "x/b_ao.exr") == ("a_ao.exr", "b_ao.exr")
    assert side_labels("q/m_ao.exr", "q/./m_ao.exr") == ("A: m_ao.exr", "B: m_ao.exr")


def test_the_table_names_the_sides_and_says_the_sign(tmp_path):
    a = bake_files(tmp_path / "one", "m", np.full((R, R), 0.6))
    b = bake_files(tmp_path / "two", "m", np.full((R, R), 0.5))
    r = CliRunner().invoke(main, ["compare", a, b])
    assert r.exit_code == 0, r.output
    assert "mean F(one/m_ao.exr) - F(two/m_ao.exr) = +0.1000: one/m_ao.exr is more open" in r.output


def test_bakes_sharing_under_half_their_texels_are_refused_unless_forced(tmp_path):
    """Coverage 5 of 8 columns and 5 of 8 offset by 3: both cover 2 of 8, under half."""
    cov_a, cov_b = np.zeros((R, R), bool), np.zeros((R, R), bool)
    cov_a[:, :5], cov_b[:, 3:] = True, True
    a = bake_files(tmp_path / "a", "m", np.full((R, R), 0.5), coverage=cov_a)
    b = bake_files(tmp_path / "b", "m", np.full((R, R), 0.5), coverage=cov_b)
    r = CliRunner().invoke(main, ["compare", a, b])
    assert r.exit_code == 2 and "covered by both" in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert CliRunner().invoke(main, ["compare", a, b, "--force"]).exit_code == 0


def test_bakes_of_different_meshes_are_refused_unless_forced(tmp_path):
    """Issue 29: comparing bakes of two meshes exited 0. Two boxes of other sizes keep UVs that
    cover the same texels, so only their manifests tell them apart."""
    import trimesh

    from aobake.scenes import box

    runner = CliRunner()
    paths = []
    for name, size in (("small", 1.0), ("tall", 2.0)):
        mesh = tmp_path / name / "box.obj"
        mesh.parent.mkdir()
        trimesh.Trimesh(*box([0, 0, 0], [1, size, 1]), process=False).export(mesh)
        r = runner.invoke(main, ["bake", str(mesh), "-o", str(tmp_path / name / "out"), "-r", "16", "-s", "4",
                                 "--no-cache", "-q"])
        assert r.exit_code == 0, r.output
        paths.append(str(tmp_path / name / "out" / "box_ao.exr"))
    r = runner.invoke(main, ["compare", *paths])
    assert r.exit_code == 2 and "different meshes" in r.output and "--force" in r.output, r.output
    assert runner.invoke(main, ["compare", *paths, "--force"]).exit_code == 0
    assert runner.invoke(main, ["compare", paths[0], paths[0]]).exit_code == 0
