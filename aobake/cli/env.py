"""`aobake shade` and `preview`: a bake lit by an environment map, and its contact sheet."""

from __future__ import annotations

import os

import click

from ..anim.keyfile import keyframe_poser
from ..env.shade import check_exposure, write_shade
from ..exchange.bakeread import read_obj_atlas, split_ao_path
from ..paths import check_name
from ..preview.sheet import find_bake, keyframes_source, write_sheet
from .errors import Command, ImageCommand, UserError, session
from .outputs import check_outputs, folder_files


@click.command(cls=ImageCommand)
@click.argument("ao_exr", type=click.Path(dir_okay=False))
@click.option("--env", "env_path", required=True, type=click.Path(dir_okay=False),
              help="Lat-long environment map (.hdr or .exr, OpenEXR LATLONG convention).")
@click.option("--output", "-o", required=True, type=click.Path(dir_okay=False),
              help="LIT.exr: linear radiance per texel of a white diffuse surface.")
@click.option("--png", type=click.Path(dir_okay=False), help="Also LIT.png (sRGB, scaled by 2^EXPOSURE).")
@click.option("--exposure", type=float, default=0.0, show_default=True, help="EV for the PNG.")
@click.option("--reference", is_flag=True,
              help="Also the Monte Carlo reference per texel (LIT_reference.exr) and the approximation's "
                   "error (LIT_error.json); needs NAME.obj and NAME_manifest.json beside NAME_ao.exr.")
@click.option("--reference-samples", type=click.IntRange(2, 1 << 16), default=1024, show_default=True,
              help="Rays per surface point for --reference (half cosine-, half luminance-distributed).")
@click.option("--reference-texels", type=click.IntRange(0, None), default=16384, show_default=True,
              help="Texels estimated by --reference, evenly spread (0 = every covered texel).")
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Where to write the error report.")
@click.option("--threads", "-j", type=int, default=0, show_default=True, help="Reference trace threads, 0 = all.")
@click.option("--save-env-mips", type=click.Path(dir_okay=False),
              help="Also write the prefiltered chain as a MIP-mapped lat-long EXR (for the shader of the "
                   "environment-lighting guide).")
@click.option("--quiet", "-q", is_flag=True, help="No progress or info messages; only the written paths.")
def shade(ao_exr, env_path, output, png, exposure, reference, reference_samples, reference_texels, json_out,
          threads, save_env_mips, quiet):
    """Light a bake by an environment map: per texel radiance = F x env(B, level(F)), from a
    prefiltered mip chain of the map (docs: the environment-lighting guide).

    With --reference, also the same by Monte Carlo integration over the unoccluded directions,
    and the approximation's relative error (mean, median, p95 of luminance).
    """
    check_shade_outputs(ao_exr, env_path, output, png, reference, json_out, save_env_mips)
    result = write_shade(ao_exr, env_path, output, png, exposure, reference, reference_samples,
                         reference_texels or None, json_out, threads, save_env_mips, session().progress)
    report = result["report"]
    if report is not None and not quiet:
        e = report["luminance"]
        click.echo(f"approximation vs reference ({report['reference_texels']} texels, "
                   f"{report['reference_samples']} rays each): relative error mean {e['rel_mean']:.4f}, "
                   f"median {e['rel_median']:.4f}, p95 {e['rel_p95']:.4f}; reference noise "
                   f"{e['reference_rel_stderr_mean']:.4f}", err=True)
    for path in result["files"].values():
        click.echo(path)


@click.command(cls=Command)
@click.argument("outdir", type=click.Path())
@click.option("--env", "env_path", type=click.Path(dir_okay=False),
              help="Lat-long environment map (.hdr or .exr): adds a row lit by F x env(B, level(F)).")
@click.option("--output", "-o", required=True, type=click.Path(dir_okay=False), help="SHEET.png")
@click.option("--name", default=None,
              help="Which bake of OUTDIR: NAME of NAME_ao.exr, NAME_keyframes.json (or one keyframe, "
                   "NAME_kNNN) or NAME.ply.  [default: the only one]")
@click.option("--size", type=click.IntRange(64, 2048), default=320, show_default=True, help="Panel size in pixels.")
@click.option("--exposure", type=float, default=0.0, show_default=True,
              help="EV added to the automatic exposure of the lit views.")
@click.option("--quiet", "-q", is_flag=True, help="No progress or info messages; only the written path.")
def preview(outdir, env_path, output, name, size, exposure, quiet):
    """Contact sheet of a bake in OUTDIR (or of the one map OUTDIR/NAME_ao.exr): the model from
    three views shaded by F (times a key light, no display gamma: gray = F on a lit face) and lit
    by --env, next to the F and B maps.

    Any bake folder: one row for `aobake bake`; RT above GL for --method both; a row per
    keyframe of `aobake bake-anim` (posed by the animation when its file is still there; --name
    NAME_kNNN shows one keyframe; frames `interpolate` wrote beside them are theirs, --name STEM
    shows one on the keyframes' mesh); a folder of `interpolate --fps` frames as a strip (up to 8,
    evenly spaced); the per-vertex values of --per-vertex. With --bent-space tangent the B map
    column shows Bt. Rendered offscreen with OpenGL (EGL), else ray cast with Embree.
    """
    check_exposure(exposure)
    if os.path.isfile(outdir):  # one map of a folder: OUT/NAME_ao.exr is OUT --name NAME
        if name is not None:
            raise UserError(f"{outdir}: a map names its bake; give the folder with --name, or the map alone")
        outdir, name, _ = split_ao_path(outdir)
        outdir = outdir or "."
    if name is not None:
        check_name(name, "--name", UserError)
    check_outputs([*folder_files(outdir), env_path], files=[output])
    found, kind = find_bake(outdir, name)
    poser = None
    source = keyframes_source(outdir, found, kind)
    if source is not None:  # keyframes and frames are posed by the animation: its rest mesh and keyframe file
        manifest, obj = source
        mesh, _ = read_obj_atlas(obj)
        poser = keyframe_poser(manifest, mesh)
    result = write_sheet(outdir, output, env_path, found, size, exposure, poser, session().progress)
    if not quiet:
        click.echo(f"{result['name']} ({result['kind']}, {result['rows']} row{'s' * (result['rows'] > 1)}): "
                   f"rendered by {result['renderer']}", err=True)
    click.echo(result["path"])


def check_shade_outputs(ao_exr, env_path, output, png, reference, json_out, save_env_mips) -> None:
    """Refuse shade outputs that would replace its inputs (the bake's NAME_ao.exr, and with
    --reference NAME.obj, .mtl and NAME_manifest.json beside it; the env map) or land in a bake
    folder (`shade B/spot_ao.exr -o B/spot_ao.exr`, `--png B/spot_B.png`)."""
    folder, base = os.path.split(os.fspath(ao_exr))
    name = base[:-len("_ao.exr")] if base.endswith("_ao.exr") else os.path.splitext(base)[0]
    inputs = [ao_exr, env_path, *(os.path.join(folder, f"{name}{end}") for end in (".obj", ".mtl", "_manifest.json"))]
    stem = os.path.splitext(os.fspath(output))[0]
    derived = [f"{stem}_reference.exr", json_out or f"{stem}_error.json"] if reference else [json_out]
    check_outputs(inputs, files=[p for p in (output, png, *derived, save_env_mips) if p])
