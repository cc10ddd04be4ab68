"""`aobake bake`, `demo` and `batch`: a bake folder from meshes, from the built-in scene, or for
every asset of TOML configs."""

from __future__ import annotations

import logging
import os
import sys

import click

from ..batch import bake_folder, format_summary, run_batch
from ..cluster import TlsFiles, connect
from ..compare import compare_maps, format_table
from ..config import BakeSettings
from ..distributed import bake_tiled
from ..distributed import run_batch as run_dask_batch
from ..exchange.bakedir import write_bake
from ..exchange.configfile import load_configs
from ..exchange.engines import ORM, ao_channel, read_pack_texture
from ..preview.sheet import Row, write_image
from ..preview.views import PreviewInputs
from ..scenes import demo_scene
from ..terrain.demo import DEMO_NAME, demo_terrain
from .errors import Command, session
from .options import check_cluster_options, cluster_options, setting_options, settings_for_bake, settings_from_options
from .outputs import Claim, bake_inputs, check_bake_outputs, check_outputs

log = logging.getLogger("aobake")


@click.command(cls=Command)
@click.argument("meshes", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--output", "-o", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created if missing).")
@click.option("--config", "-c", type=click.Path(dir_okay=False),
              help="A TOML config with one asset (see configs/default.toml); options given here override it.")
@setting_options(BakeSettings, "bake")
@click.option("--tiles", type=click.IntRange(1, 1 << 20), default=None,
              help="Split the texels into N tiles traced by Dask workers (with --scheduler or --cluster); "
                   "the maps are bit-identical to an untiled bake's.")
@cluster_options(command="bake")
@click.pass_context
def bake(ctx, meshes, outdir, config, tiles, scheduler, cluster, tls_ca, tls_cert, tls_key, **opts):
    """Bake F and B for MESH... (OBJ, PLY, STL, OFF, glTF/GLB) into OUTDIR.

    Several meshes form one scene: they all occlude each other and are baked into one atlas.
    Writes NAME_ao.exr (RGB = bent normal B, A = F), NAME_F.png, NAME_B.png, NAME_stderr.exr,
    NAME_F_preview.png (sRGB, the OBJ's diffuse map), NAME_latlong.exr (B's lat-long uv, mip
    level, cone angle and solid angle, for environment lighting), NAME.obj + NAME.mtl, NAME.glb
    (F as occlusionTexture, MikkTSpace TANGENT) and NAME_manifest.json (last); with --bent-space
    tangent|both NAME_Bt.exr/.png (B in NAME.glb's tangent frames), with --method both NAME_gl_*,
    with --preset NAME_PRESET_*.png and --pack-into NAME_ORM.png (an engine's material slots; see
    the engines guide; --pack-into orm: NAME_ORM_N.png per glTF image), with --from
    NAME_misses.png, with --per-vertex NAME.ply and NAME.glb instead of the maps.

    Writes outside OUTDIR too: the atlas of a mesh is cached in ~/.cache/aobake
    ($XDG_CACHE_HOME/aobake where that is set, $AOBAKE_CACHE or --cache-dir DIR elsewhere,
    --no-cache for none), so the next bake of that mesh skips the unwrap.
    """
    distributed = check_cluster_options(scheduler, cluster, tiles, tiled=True, tls=(tls_ca, tls_cert, tls_key))
    meshes, settings = settings_for_bake(ctx, meshes, config, opts)
    check_bake_outputs(meshes, settings, outdir, extra=[config])
    if settings.pack_into not in (None, ORM):
        texture = read_pack_texture(settings.pack_into)  # a bad texture fails now, not after the trace
        warning = pack_warning(settings.pack_into, settings.preset, texture.shape[2])
        if warning is not None:
            log.warning(warning)
    if distributed:
        with connect(scheduler, cluster, TlsFiles(tls_ca, tls_cert, tls_key)) as client:
            result = write_bake(outdir, bake_tiled(client, meshes, settings, tiles, session().progress))
    else:
        result = bake_folder(meshes, outdir, settings, session().progress)
    report(result, settings.quiet)
    if settings.method == "both":  # a TextureBake with GL beside RT (per-vertex bakes are RT only)
        click.echo(format_table(compare_maps(result.bake.maps, result.bake.gl_maps), "rt", "gl"))


def pack_warning(path: str, preset: str, channels: int) -> str | None:
    """Why packing F into `path` may destroy data, or None: with an AO channel other than R
    (unity-hdrp: G of a mask map, whose A is smoothness) a 3-channel texture is no mask map but
    likely an ORM, whose G is the roughness F would overwrite."""
    channel = ao_channel(preset)
    if channel == 0 or channels == 4:
        return None
    return (f"--pack-into {path}: --preset {preset} writes F into {'RGBA'[channel]}, a mask map's occlusion "
            f"channel, but this texture has no alpha (a mask map holds smoothness there): if it is an ORM, "
            f"the packed copy loses its {'RGBA'[channel]} (roughness)")


def report(result, quiet: bool) -> None:
    """A bake's summary line (stderr, unless quiet) and its files, one path a line (stdout)."""
    if quiet:
        return
    m = result.manifest
    f = m["F"] or {}
    what = (f"{m['counts']['vertices']} vertices" if "vertices" in m["counts"]
            else f"{m['counts']['texels_covered']} texels")
    click.echo(f"baked {what}, {m['counts']['rays']} rays; "
               f"F mean {f.get('mean', float('nan')):.4f}; "
               + ", ".join(f"{k} {v:.2f}s" for k, v in m["seconds"].items()), err=True)
    for path in result.files.values():
        click.echo(path)


@click.command(cls=Command)
@click.argument("configs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--output", "-o", "build", default="build", show_default=True, type=click.Path(file_okay=False),
              help="Build folder: each asset bakes into BUILD/NAME/.")
@click.option("--force", is_flag=True, help="Bake every asset, up to date or not.")
@click.option("--dry-run", is_flag=True, help="Only say what would be baked and why.")
@click.option("--quiet", "-q", is_flag=True, help="Only the summary table.")
@cluster_options(command="batch")
def batch(configs, build, force, dry_run, quiet, scheduler, cluster, tls_ca, tls_cert, tls_key):
    """Bake every asset of the TOML CONFIG files into BUILD, skipping those that are up to date.

    An asset is up to date when the hash of its inputs' bytes, its effective settings and the
    aobake version equals the one in its manifest and all its outputs exist; its mesh is then
    not even loaded. Files whose bytes do not change are not rewritten. A failing asset does not
    stop the others; the exit code is 1 when any failed. With --scheduler or --cluster each
    asset is a Dask task, baked by a worker into the shared BUILD folder.
    """
    distributed = check_cluster_options(scheduler, cluster, tls=(tls_ca, tls_cert, tls_key))
    assets = load_configs(configs)
    check_outputs([*configs, *(p for a in assets for p in bake_inputs(list(a.inputs), a.settings))],
                  claims=[Claim.bake(os.path.join(build, a.name), a.name) for a in assets])
    echo = (lambda m: None) if quiet else (lambda m: click.echo(f"aobake: {m}", err=True))
    if distributed:
        with connect(scheduler, cluster, TlsFiles(tls_ca, tls_cert, tls_key)) as client:
            rows = run_dask_batch(client, assets, build, force=force, dry_run=dry_run, echo=echo)
    else:
        rows = run_batch(assets, build, force=force, dry_run=dry_run, progress=session().progress, echo=echo)
    click.echo(format_summary(rows))
    sys.exit(1 if any(r.status == "failed" for r in rows) else 0)


@click.command(cls=Command)
@click.option("--output", "-o", "outdir", default=os.path.join("build", "demo"), show_default=True,
              type=click.Path(file_okay=False), help="Output folder.")
@click.option("--terrain/--no-terrain", default=True, show_default=True,
              help="Also a small noise terrain with its per-vertex AO by ray tracing and by density sampling "
                   "(terrain_preview.png: RT row above the density row).")
@setting_options(BakeSettings, "demo")
def demo(outdir, terrain, **opts):
    """Bake the built-in procedural scene (objects on a ground plane) and write a preview; and a small
    terrain from a density function, its AO both ray traced and sampled from the density."""
    settings = settings_from_options({**opts, "name": opts["name"] or "demo"})
    check_bake_outputs([], settings, outdir, more_names=[DEMO_NAME] if terrain else [])
    result = bake_folder([], outdir, settings, session().progress, mesh=demo_scene())
    report(result, settings.quiet)
    demo_bake = result.bake  # a TextureBake: demo takes no --per-vertex
    shot = os.path.join(outdir, f"{demo_bake.name}_preview.png")
    write_image(shot, [Row("", PreviewInputs(demo_bake.name, demo_bake.mesh, demo_bake.atlas, demo_bake.maps))])
    b_png = result.files.get("B_png") or result.files["Bt_png"]
    click.echo(f"pictures: {shot} (the scene shaded by F x a key light), {result.files['F_png']} (F), "
               f"{b_png} (B); open {result.files['glb']} in a glTF viewer that renders occlusion "
               "(docs/getting-started.md)")
    if terrain:
        t = demo_terrain(outdir)
        click.echo(f"terrain: {t['files']['preview']} (crevices darkening: RT row above the density row)")
