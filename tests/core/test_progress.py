"""Progress (issue 16): every long stage reports rate and ETA on a terminal, nothing when piped."""

from __future__ import annotations

import io

import numpy as np
from click.testing import CliRunner

from aobake.cli import main
from aobake.config import BakeSettings
from aobake.pipeline import bake
from aobake.progress import Progress, clock, si_rate
from aobake.scenes import demo_scene


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_nothing_when_piped(monkeypatch):
    monkeypatch.delenv("AOBAKE_PROGRESS", raising=False)
    stream = io.StringIO()  # not a terminal
    p = Progress(stream=stream)
    p.start("trace", 100)
    p.advance(100)
    p.finish()
    p.note("hello")
    assert stream.getvalue() == "" and p.mode == "off"


def test_forced_log_lines_name_the_stage_and_its_rate(monkeypatch):
    monkeypatch.setenv("AOBAKE_PROGRESS", "1")
    stream = io.StringIO()
    p = Progress(stream=stream)
    assert p.mode == "plain"
    with p.stage("raster", 4000, "triangles"):
        p.advance(4000)
    with p.stage("unwrap", None, ""):
        pass
    lines = stream.getvalue().splitlines()
    assert lines[0] == "aobake: raster: started (4,000 triangles)"
    assert lines[1].startswith("aobake: raster: done, 4,000 triangles in ") and "triangles/s" in lines[1]
    assert lines[3].startswith("aobake: unwrap: done in ")


def test_terminal_bars_show_rate_and_eta():
    stream = Terminal()
    p = Progress(enabled=True, stream=stream)
    assert p.mode == "rich"
    p.start("trace", 2_000_000, "rays")  # alone: its finished line stays, with its mean rate
    p.advance(1_000_000)
    p.advance(1_000_000)
    p.finish()
    p.overall("assets", 2, "assets")
    p.overall_advance()
    p.overall_finish()
    text = stream.getvalue()
    assert "assets" in text and "trace" in text and "ETA" in text and "rays/s" in text


def test_formats():
    assert si_rate(8.123e6, "rays") == "8.12 Mrays/s"
    assert si_rate(412.0, "lights") == "412 lights/s"
    assert clock(65) == "1:05" and clock(3725) == "1:02:05" and clock(None) == "?"


def test_every_stage_of_a_bake_reports(monkeypatch):
    """Issue 16: progress covered the trace only; load, unwrap, raster and dilate were silent."""
    monkeypatch.setenv("AOBAKE_PROGRESS", "1")
    stream = io.StringIO()
    bake([], BakeSettings(resolution=32, samples=8, use_cache=False), Progress(stream=stream), mesh=demo_scene())
    started = {line.split(":")[1].strip() for line in stream.getvalue().splitlines() if "started" in line}
    assert {"load", "unwrap", "raster", "trace", "dilate"} <= started


def test_quiet_bake_anim_and_batch_print_no_progress(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text('[[asset]]\nname = "demo"\nscene = "demo"\nresolution = 16\nsamples = 4\n')
    r = CliRunner(env={"AOBAKE_PROGRESS": "1"}).invoke(main, ["batch", str(config), "-o", str(tmp_path / "b"),
                                                               "-q"])
    assert r.exit_code == 0, r.output
    assert "started" not in r.output and np.all(["%" not in line for line in r.output.splitlines()])


def test_a_stage_cut_short_prints_no_done_line(monkeypatch):
    """Ctrl-C or SIGTERM inside a stage: its closing summary would read as success after the
    command's 'terminated' line (seen with --denoise), so a stage left by an exception prints none."""
    monkeypatch.setenv("AOBAKE_PROGRESS", "1")
    stream = io.StringIO()
    p = Progress(stream=stream)
    with p.stage("trace", 10, "rays"):
        p.advance(10)
    finished = stream.getvalue()
    try:
        with p.stage("denoise", None, ""):
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    cut = stream.getvalue()[len(finished):]
    assert "trace: done" in finished
    assert "denoise: started" in cut and "done" not in cut
