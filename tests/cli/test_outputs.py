"""Issue 30.1/30.2: the user's files are never written. Every command refuses, in one line
(exit 2) and before any work, an output that resolves (links followed) to one of its inputs or
lands in another bake's folder; the refused files keep their bytes."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest
from click.testing import CliRunner

from aobake.cli import main
from aobake.exchange.images import write_exr, write_png8

SMALL = ["-r", "16", "-s", "4", "--padding", "1", "--no-cache", "-q"]

QUAD_OBJ = """mtllib quad.mtl
v 0 0 0
v 1 0 0
v 1 0 1
v 0 0 1
vt 0.05 0.05
vt 0.95 0.05
vt 0.95 0.95
vt 0.05 0.95
vn 0 1 0
usemtl a
f 1/1/1 4/4/1 3/3/1 2/2/1
"""


def sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def snapshot(folder) -> dict:
    return {f: sha(os.path.join(folder, f)) for f in sorted(os.listdir(folder))
            if os.path.isfile(os.path.join(folder, f))}


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(r, *words) -> None:
    assert r.exit_code == 2, r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
    for w in words:
        assert w in r.output, r.output


@pytest.fixture
def assets(tmp_path):
    """A folder of user files: quad.obj with its MTL and texture, an ORM texture, an env map."""
    s = tmp_path / "s"
    s.mkdir()
    (s / "quad.obj").write_text(QUAD_OBJ)
    (s / "quad.mtl").write_text("newmtl a\nmap_Kd quad_albedo.png\n")
    write_png8(str(s / "quad_albedo.png"), np.full((4, 4), 0.5))
    write_png8(str(s / "quad_ORM.png"), np.full((8, 8, 3), 0.25))
    write_exr(str(s / "env.exr"), np.ones((8, 16, 3), np.float32), ("R", "G", "B"))
    return s


@pytest.fixture
def bake_b(assets, tmp_path):
    """Bake folder B of quad."""
    b = tmp_path / "B"
    r = run("bake", assets / "quad.obj", "-o", b, *SMALL)
    assert r.exit_code == 0, r.output
    return b


def test_bake_into_the_mesh_folder_keeps_the_obj_mtl_and_texture(assets):
    before = snapshot(assets)
    refused(run("bake", assets / "quad.obj", "-o", assets, *SMALL), "quad.obj", "would replace this input")
    assert snapshot(assets) == before
    # through a link to the folder, and with a name that only hits the texture the MTL names
    os.symlink(assets, assets.parent / "link")
    refused(run("bake", assets / "quad.obj", "-o", assets.parent / "link", *SMALL), "would replace this input")
    os.rename(assets / "quad_albedo.png", assets / "q_albedo.png")
    (assets / "quad.mtl").write_text("newmtl a\nmap_Kd q_albedo.png\n")
    before = snapshot(assets)
    refused(run("bake", assets / "quad.obj", "-o", assets, "--name", "q", *SMALL), "q_albedo.png")
    assert snapshot(assets) == before


def test_pack_into_source_in_the_output_folder_is_refused(assets, tmp_path):
    o = tmp_path / "o"
    o.mkdir()
    src = o / "quad_ORM.png"
    src.write_bytes((assets / "quad_ORM.png").read_bytes())
    refused(run("bake", assets / "quad.obj", "-o", o, "--uv", "keep", "--pack-into", src, *SMALL), "quad_ORM.png")
    assert sha(src) == sha(assets / "quad_ORM.png")
    godot = o / "quad_godot_orm.png"
    godot.write_bytes(src.read_bytes())
    refused(run("bake", assets / "quad.obj", "-o", o, "--uv", "keep", "--preset", "godot", "--pack-into", godot,
                *SMALL), "quad_godot_orm.png")
    assert sha(godot) == sha(src)


def test_commands_do_not_write_into_another_bake(assets, bake_b, tmp_path):
    before = snapshot(bake_b)
    env = assets / "env.exr"
    cases = [
        ["preview", bake_b, "-o", bake_b / "quad_F.png", "--size", "64"],
        ["preview", bake_b, "-o", bake_b / "sheet.png", "--size", "64"],
        ["shade", bake_b / "quad_ao.exr", "--env", env, "-o", bake_b / "quad_ao.exr"],
        ["shade", bake_b / "quad_ao.exr", "--env", env, "-o", tmp_path / "lit.exr", "--png", bake_b / "quad_B.png"],
        ["shade", bake_b / "quad_ao.exr", "--env", env, "-o", tmp_path / "lit.exr", "--save-env-mips", env],
        ["compare", bake_b / "quad_ao.exr", bake_b / "quad_ao.exr", "--json", bake_b / "r.json"],
        ["bake", assets / "quad.obj", "-o", bake_b, "--name", "other", *SMALL],
        ["bake", assets / "quad.obj", "-o", bake_b, "--config", bake_b / "quad_manifest.json", *SMALL],
        ["demo", "-o", bake_b, "--no-terrain", *SMALL],
    ]
    for args in cases:
        refused(run(*args))
        assert snapshot(bake_b) == before, args
    assert snapshot(assets)["env.exr"] == sha(env)
    # its own bake again is allowed: the same NAME replaces its own earlier set
    assert run("bake", assets / "quad.obj", "-o", bake_b, *SMALL).exit_code == 0


def test_batch_refuses_an_asset_that_bakes_over_an_input(assets, tmp_path):
    build = tmp_path / "build"
    (build / "quad").mkdir(parents=True)
    mesh = build / "quad" / "quad.obj"
    mesh.write_text(QUAD_OBJ.replace("mtllib quad.mtl\n", ""))
    config = tmp_path / "c.toml"
    config.write_text(f'[defaults]\nresolution = 16\nsamples = 4\n\n[[asset]]\nname = "quad"\ninputs = ["{mesh}"]\n')
    before = sha(mesh)
    refused(run("batch", config, "-o", build, "-q"), "quad.obj")
    assert sha(mesh) == before


def test_interpolate_never_replaces_a_file_of_its_keyframe_bake(assets, tmp_path):
    """Issue 30.2: `interpolate ... -o A/NAME_k000_ao.exr` replaced a keyframe map. New frames may
    go beside their keyframes (issue 29: STEM_frames.json names the bake and `preview A` shows
    them on its mesh), but never over one of the bake's files, and no other bake writes there."""
    a = tmp_path / "A"
    p1 = tmp_path / "p1.obj"
    p1.write_text(QUAD_OBJ.replace("mtllib quad.mtl\n", "").replace("v 1 0 1", "v 1 0.2 1"))
    p0 = tmp_path / "p0.obj"
    p0.write_text(QUAD_OBJ.replace("mtllib quad.mtl\n", ""))
    r = run("bake-anim", p0, p1, "--times", "0,1", "-o", a, *SMALL)
    assert r.exit_code == 0, r.output
    before = snapshot(a)
    manifest = a / "p0_keyframes.json"
    refused(run("interpolate", manifest, "-t", "0.5", "-o", a / "p0_k000_ao.exr"), "p0_k000_ao.exr")
    refused(run("bake", p0, "-o", a, "--name", "p0_k000", *SMALL))
    assert snapshot(a) == before
    assert run("interpolate", manifest, "-t", "0.5", "-o", a / "p0_t0.5_ao.exr").exit_code == 0
    after = snapshot(a)
    assert {k: after[k] for k in before} == before  # every file of the bake as it was
    assert run("interpolate", manifest, "-t", "0.5", "-o", tmp_path / "mid.exr").exit_code == 0


def test_tls_files_with_a_local_cluster_are_refused(assets, tmp_path):
    """Issue 30.15: --tls-* with --cluster local:N were accepted and unused (the local cluster
    makes its own certificates)."""
    pem = tmp_path / "ca.pem"
    pem.write_text("x")
    refused(run("bake", assets / "quad.obj", "-o", tmp_path / "o", "--cluster", "local:1", "--tiles", "2",
                "--tls-ca", pem, *SMALL), "--tls-ca")
    assert not (tmp_path / "o").exists()


def test_name_given_with_a_config_is_the_bake_name(assets, tmp_path):
    """`bake --config c.toml --name new` baked as the config's asset name: the asset's name was
    set after the command-line overrides, so --name was dropped without a word (found by the
    fuzz of outputs over another bake: the run then replaced that bake's own set)."""
    config = tmp_path / "c.toml"
    config.write_text(f'resolution = 16\nsamples = 4\npadding = 1\ninputs = ["{assets / "quad.obj"}"]\n')
    out = tmp_path / "o"
    r = run("bake", "--config", config, "--name", "new", "-o", out, "--no-cache", "-q")
    assert r.exit_code == 0, r.output
    assert (out / "new_manifest.json").exists() and not (out / "quad_manifest.json").exists()


def test_a_bake_never_takes_over_a_bake_anim_folder_of_its_name(tmp_path):
    """A bake NAME owns NAME_manifest.json, not a bake-anim's NAME_keyframes.json: baking NAME
    into that folder would replace its rest pose NAME.obj/.glb beside the keyframes."""
    p0, p1 = tmp_path / "p0.obj", tmp_path / "p1.obj"
    p0.write_text(QUAD_OBJ.replace("mtllib quad.mtl\n", ""))
    p1.write_text(QUAD_OBJ.replace("mtllib quad.mtl\n", "").replace("v 1 0 1", "v 1 0.2 1"))
    a = tmp_path / "A"
    assert run("bake-anim", p0, p1, "--times", "0,1", "-o", a, *SMALL).exit_code == 0
    before = snapshot(a)
    refused(run("bake", p0, "-o", a, *SMALL), "p0_keyframes.json")
    assert snapshot(a) == before
    assert run("bake-anim", p0, p1, "--times", "0,1", "-o", a, *SMALL).exit_code == 0  # its own again
