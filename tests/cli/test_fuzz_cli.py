"""Every command driven by hypothesis with random argument lists and random, truncated or mutated
inputs (meshes, glTF, TOML, keyframe JSON, EXR, env maps). A run may succeed (0), fail a
threshold (1) or refuse its input (2); it never prints a traceback, never writes outside its
-o, and leaves no temporary file behind; a refused run leaves -o as it was."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aobake.cli import main
from aobake.exchange.images import write_exr
from aobake.scenes import icosphere
from tests.helpers.scenes import moving_sphere_glb

EXAMPLES = 25
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """Valid inputs of every kind, baked once: the fuzzer mutates copies of them."""
    root = tmp_path_factory.mktemp("seeds")
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 1), process=False).export(root / "m.obj")
    trimesh.Trimesh(*icosphere([0, 0, 0], 1, 1), process=False).export(root / "m.ply")
    moving_sphere_glb(root / "anim.glb")
    (root / "c.toml").write_text('resolution = 8\nsamples = 2\npadding = 1\ninputs = ["m.obj"]\n')
    write_exr(str(root / "env.exr"), np.ones((32, 64, 3), np.float32), ("R", "G", "B"))
    runner = CliRunner()
    assert runner.invoke(main, ["bake", str(root / "m.obj"), "-o", str(root / "bake"), "-r", "8", "-s", "2",
                                "--padding", "1", "-q", "--no-cache"]).exit_code == 0
    assert runner.invoke(main, ["bake-anim", str(root / "anim.glb"), "-o", str(root / "keys"), "-k", "2", "-r", "8",
                                "-s", "2", "--padding", "1", "-q"]).exit_code == 0
    return root


def mutate(data: bytes, draw) -> bytes:
    """Truncated, bit-flipped, spliced or replaced bytes (or left whole)."""
    how = draw(st.sampled_from(["whole", "truncate", "flip", "splice", "random"]))
    if how == "truncate" and data:
        return data[: draw(st.integers(0, len(data) - 1))]
    if how == "flip" and data:
        b = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(b)
    if how == "splice":
        cut = draw(st.integers(0, len(data)))
        return data[:cut] + draw(st.binary(max_size=64)) + data[cut:]
    if how == "random":
        return draw(st.binary(max_size=256))
    return data


def mutate_json(text: str, draw) -> str:
    """A JSON document with one value replaced by something hostile."""
    doc = json.loads(text)
    hostile = st.sampled_from([None, -1, 0, 1e308, float("nan"), "../../x", "/etc/passwd", "a\u0000b", [], {},
                               "x" * 300, True, 2 ** 63])
    key = draw(st.sampled_from(["name", "start", "end", "loop", "keyframes", "times", "time", "ao_exr", "stderr_exr"]))
    value = draw(hostile)
    if key in ("time", "ao_exr", "stderr_exr") and isinstance(doc.get("keyframes"), list) and doc["keyframes"]:
        k = doc["keyframes"][draw(st.integers(0, len(doc["keyframes"]) - 1))]
        if key == "time":
            k["time"] = value
        else:
            k["files"][key] = value
    else:
        doc[key] = value
    return json.dumps(doc)


TOML_LINES = st.sampled_from([
    "resolution = 8", "resolution = -1", "resolution = 99999999", "samples = 0", 'samples = "x"', "padding = 1",
    "max_distance = -inf", "max_distance = nan", 'max_distance = "inf"', 'name = "../x"', 'name = "a\\u0000"',
    'inputs = ["m.obj"]', 'inputs = ["missing.obj"]', 'inputs = ["/dev/zero"]', "inputs = [1]", 'scene = "demo"',
    "asset = [1, 2]", "[defaults]", "[[asset]]", 'name = "dup"', "bogus = 1", "a = [[[[[[[[[[]]]]]]]]]]",
    "supersample = 16", "seed = -3", "threads = true", 'uv = "keep"',
])


def options(draw) -> list[str]:
    """A few options from those every baking command shares, with odd values."""
    pool = [["-r", draw(st.sampled_from(["8", "0", "-5", "x", "100000"]))],
            ["-s", draw(st.sampled_from(["2", "0", "nan"]))],
            ["--max-distance", draw(st.sampled_from(["0.5", "-inf", "nan", "inf", "0"]))],
            ["--name", draw(st.sampled_from(["n", "../..", "/abs", "a\u0000", "x" * 240, ""]))],
            ["--padding", draw(st.sampled_from(["1", "-1"]))], ["--seed", draw(st.sampled_from(["1", "-1"]))],
            ["--supersample", draw(st.sampled_from(["1", "17"]))], ["--uv", draw(st.sampled_from(["keep", "auto"]))],
            ["--bogus"]]
    chosen = draw(st.lists(st.sampled_from(range(len(pool))), max_size=3, unique=True))
    out = ["-q", "--padding", "1", "-s", "2", "-r", "8"]
    for i in chosen:
        out += pool[i]
    return out


def check_run(work: Path, out: Path, args: list[str]) -> None:
    """Run `aobake ARGS` in-process; the exit code, the output and the files are what the module
    docstring promises."""
    inputs_before = {p: p.read_bytes() for p in work.rglob("*") if p.is_file() and out not in p.parents}
    out_before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} if out.exists() else None
    r = CliRunner().invoke(main, args, catch_exceptions=True)
    assert r.exception is None or isinstance(r.exception, SystemExit), (args, r.exc_info)
    assert r.exit_code in (0, 1, 2), (args, r.exit_code, r.output)
    assert "Traceback" not in r.output, (args, r.output)
    after = {p: p.read_bytes() for p in work.rglob("*") if p.is_file() and out not in p.parents}
    assert after == inputs_before, (args, "a file outside -o changed", set(after) ^ set(inputs_before))
    assert not [p for p in work.rglob("*") if ".tmp-" in p.name], args
    if r.exit_code == 2 and "Usage" not in r.output:
        now = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} if out.exists() else None
        assert now == out_before, (args, "a refused run changed -o", r.output)


def fresh(tmp_path: Path, seeds: Path) -> Path:
    work = tmp_path / "w"
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(seeds, work)
    return work


@FUZZ
@given(data=st.data())
def test_fuzz_bake(tmp_path, seeds, data):
    work = fresh(tmp_path, seeds)
    kind = data.draw(st.sampled_from(["m.obj", "m.ply", "anim.glb"]))
    (work / kind).write_bytes(mutate((work / kind).read_bytes(), data.draw))
    args = ["bake", str(work / kind), "-o", str(work / "out"), "--no-cache", *options(data.draw)]
    check_run(work, work / "out", args)


@FUZZ
@given(data=st.data())
def test_fuzz_batch(tmp_path, seeds, data):
    work = fresh(tmp_path, seeds)
    lines = data.draw(st.lists(TOML_LINES, max_size=8))
    cfg = work / "fuzz.toml"
    cfg.write_bytes(mutate("\n".join(lines).encode(), data.draw))
    extra = data.draw(st.sampled_from([[], ["--dry-run"], ["--force"], ["--scheduler", "foo://"], ["--cluster", "x"]]))
    check_run(work, work / "build", ["batch", str(cfg), "-o", str(work / "build"), "-q", *extra])


@FUZZ
@given(data=st.data())
def test_fuzz_bake_anim(tmp_path, seeds, data):
    work = fresh(tmp_path, seeds)
    glb = work / "anim.glb"
    glb.write_bytes(mutate(glb.read_bytes(), data.draw))
    extra = data.draw(st.sampled_from([["-k", "2"], ["-k", "0"], ["--times", "0,nan"], ["--times", "1,0"],
                                       ["--animation", "nope"], ["-k", "2", "--loop"]]))
    args = ["bake-anim", str(glb), "-o", str(work / "out"), "-r", "8", "-s", "2", "--padding", "1", "-q", *extra]
    check_run(work, work / "out", args)


@FUZZ
@given(data=st.data())
def test_fuzz_interpolate(tmp_path, seeds, data):
    work = fresh(tmp_path, seeds)
    manifest = next((work / "keys").glob("*_keyframes.json"))
    if data.draw(st.booleans()):
        manifest.write_text(mutate_json(manifest.read_text(), data.draw))
    else:
        manifest.write_bytes(mutate(manifest.read_bytes(), data.draw))
    when = data.draw(st.sampled_from([["--time", "0.3"], ["--time", "nan"], ["--fps", "4"], ["--fps", "inf"],
                                      ["--fps", "-1"], ["--fps", "1e12"], ["--fps", "2", "--loop"]]))
    out = work / "frames" if "--fps" in when else work / "frames" / "one.exr"
    check_run(work, work / "frames", ["interpolate", str(manifest), *when, "-o", str(out), "-q"])


@FUZZ
@given(data=st.data())
def test_fuzz_shade_compare_preview(tmp_path, seeds, data):
    work = fresh(tmp_path, seeds)
    target = data.draw(st.sampled_from(["bake/m_ao.exr", "env.exr", "bake/m_manifest.json", "bake/m.obj"]))
    (work / target).write_bytes(mutate((work / target).read_bytes(), data.draw))
    exposure = data.draw(st.sampled_from(["0", "2000", "-inf", "nan", "3"]))
    ao, out = str(work / "bake" / "m_ao.exr"), work / "out"
    command = data.draw(st.sampled_from(["shade", "compare", "preview"]))
    if command == "shade":
        args = ["shade", ao, "--env", str(work / "env.exr"), "-o", str(out / "lit.exr"), "--png",
                str(out / "lit.png"), "--exposure", exposure, "-q"]
        out.mkdir()
    elif command == "compare":
        args = ["compare", ao, ao, "--json", str(out / "r.json"), "--heatmap",
                str(out / data.draw(st.sampled_from(["h.png", "no/h.png"]))), "--max-f-mae", "0.5"]
        out.mkdir()
    else:
        args = ["preview", str(work / "bake"), "-o", str(out / "s.png"), "--exposure", exposure, "--size", "64", "-q"]
        out.mkdir()
    check_run(work, out, args)


@pytest.mark.slow  # each example bakes a whole demo scene; the other commands are fuzzed in make test
@settings(max_examples=5, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_demo(tmp_path, data):
    out = tmp_path / "demo"
    if out.exists():
        shutil.rmtree(out)
    opts = [o for o in options(data.draw) if o != "--uv" and o not in ("keep", "auto")]
    check_run(tmp_path, out, ["demo", "-o", str(out), "--no-cache", *opts])


@settings(max_examples=10, deadline=None, derandomize=True)
@given(argv=st.lists(st.sampled_from(["bake", "batch", "compare", "interpolate", "shade", "preview",
                                      "bake-anim", "-o", "-r", "0", "--fps", "--help", "x.obj", "--", "-",
                                      "--config", "--tiles", "3", "\u0000", "nan"]), max_size=6))
def test_fuzz_argument_lists(tmp_path_factory, argv):
    """Random argument lists (no valid inputs: nothing may be baked, nothing may crash)."""
    import os

    work = tmp_path_factory.mktemp("argv")
    here = os.getcwd()
    os.chdir(work)  # relative outputs (batch's default build/) land here, if anywhere
    try:
        r = CliRunner().invoke(main, argv, catch_exceptions=True)
    finally:
        os.chdir(here)
    assert r.exception is None or isinstance(r.exception, SystemExit), (argv, r.exc_info)
    assert r.exit_code in (0, 1, 2) and "Traceback" not in r.output, (argv, r.output)
    assert not list(work.iterdir())


@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_terrain(tmp_path, data):
    """terrain with odd presets, volumes (random, truncated, 2-D, NaN) and names."""
    work = tmp_path / "w"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    out = work / "out"
    args = ["terrain", "-o", str(out), "-q", "--resolution", data.draw(st.sampled_from(["8", "0", "-3"])),
            "-s", "4", "--ao", data.draw(st.sampled_from(["rt", "density"]))]
    if data.draw(st.booleans()):
        args += ["--preset", data.draw(st.sampled_from(["flat", "pit", "planet"]))]
    else:
        vol = work / "v.npy"
        grid = data.draw(st.sampled_from([np.linspace(-1, 1, 6 ** 3).reshape(6, 6, 6), np.zeros((4, 4)),
                                          np.full((5, 5, 5), np.nan)]))
        np.save(vol, grid)
        vol.write_bytes(mutate(vol.read_bytes(), data.draw))
        args += ["--volume", str(vol), "--bounds", data.draw(st.sampled_from(["-1,-1,-1,1,1,1", "0,0,0,0,0,0", "x"]))]
    if data.draw(st.booleans()):
        args += ["--name", data.draw(st.sampled_from(["t", "../t", "a\u0000", "x" * 240]))]
    check_run(work, out, args)


# --- issue 30: outputs over inputs, absurd finite values ---------------------------------------

def snapshot(root: Path) -> dict:
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


@FUZZ
@given(data=st.data())
def test_fuzz_output_over_an_input_or_another_bake(tmp_path, seeds, data):
    """An output path equal to an input, or to a file (or into the folder) of another bake, is
    refused in one line, before any work, and every file keeps its bytes."""
    work = fresh(tmp_path, seeds)
    ao, env, keys = work / "bake" / "m_ao.exr", work / "env.exr", work / "keys" / "anim_keyframes.json"
    other = [work / "bake" / "new.exr", *sorted((work / "bake").iterdir()), *sorted((work / "keys").iterdir())]
    command = data.draw(st.sampled_from(["shade", "shade-png", "compare", "preview", "interpolate", "bake"]))
    own = {"shade": [ao, env], "shade-png": [ao, env], "compare": [ao], "interpolate": [keys], "preview": [env],
           "bake": [work / "m.obj"]}[command]
    target = data.draw(st.sampled_from(own + other))
    r8 = ["-r", "8", "-s", "2", "--padding", "1", "-q", "--no-cache"]
    command = {"shade": ["shade", ao, "--env", env, "-o", target],
               "shade-png": ["shade", ao, "--env", env, "-o", work / "lit.exr", "--png", target],
               "compare": ["compare", ao, ao, data.draw(st.sampled_from(["--json", "--heatmap"])), target],
               "preview": ["preview", work / "bake", "--env", env, "-o", target, "--size", "64"],
               "interpolate": ["interpolate", keys, "-t", "0", "-o", target],
               "bake": ["bake", work / "m.obj", "-o", target.parent, "--config", work / "c.toml",
                        "--name", "m" if target.parent == work else data.draw(st.sampled_from(["other", "anim"])),
                        *r8]}[command]
    command = [str(a) for a in command]
    before = snapshot(work)
    r = CliRunner().invoke(main, command)
    assert r.exit_code == 2, (command, r.output)
    assert len(r.output.strip().splitlines()) == 1, (command, r.output)
    assert snapshot(work) == before, command


def absurd_settings() -> list[tuple[str, list[str]]]:
    """Every declared float setting of `bake` (its flag) with the partners its rules ask for."""
    from aobake.config import specs

    partners = {"cage_distance": ["--from", "{mesh}"], "cage_front": ["--from", "{mesh}", "--cage-back", "0.1"],
                "cage_back": ["--from", "{mesh}", "--cage-front", "0.1"]}
    return [(spec.flags(name)[0], partners.get(name, [])) for name, spec in specs().items()
            if spec.kind == "real" and (spec.commands is None or "bake" in spec.commands)]


ABSURD = [1e300, -1e300, 1e-300, -1e-300, 5e-324, 3.5e38, -3.5e38, 1e30, -1e30, 1e-30, 0.0, -0.0, 1e15, 2.0 ** 64]


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_fuzz_absurd_finite_float_settings(tmp_path, seeds, data):
    """Issue 30.10: --cage-distance 1e300 gave float32 overflow warnings and an F = 0 map, rc 0.
    Every float setting with an absurd finite value is refused in one line, or bakes without a
    traceback or a Python warning."""
    import warnings

    work = fresh(tmp_path, seeds)
    flag, partners = data.draw(st.sampled_from(absurd_settings()))
    value = data.draw(st.sampled_from(ABSURD))
    mesh = str(work / "m.obj")
    args = ["bake", mesh, "-o", str(work / "out"), "-r", "8", "-s", "2", "--padding", "1", "-q", "--no-cache",
            flag, repr(value), *(p.format(mesh=mesh) for p in partners)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = CliRunner().invoke(main, args)
    assert r.exception is None or isinstance(r.exception, SystemExit), (args, r.exc_info)
    assert r.exit_code in (0, 2), (args, r.output)
    assert "Traceback" not in r.output and not caught, (args, r.output, [str(w.message) for w in caught])
    if r.exit_code == 2:
        assert len(r.output.strip().splitlines()) == 1 and not (work / "out").exists(), (args, r.output)
