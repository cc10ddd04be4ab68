"""`aobake terrain`: an isosurface of a density, polygonised in blocks, with per-vertex AO."""

from __future__ import annotations

import os

import click

from ..batch import bake_folder
from ..cluster import TlsFiles, connect
from ..config import BakeSettings, TerrainOptions
from ..exchange.folder import prepare_outdir
from ..terrain import bake_terrain, terrain_job, write_terrain_folder
from ..terrain.bake import format_comparison
from .errors import Command
from .options import check_cluster_options, cluster_options, setting_options, settings_from_options
from .outputs import Claim, check_outputs


@click.command(cls=Command)
@click.option("--output", "-o", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created if missing).")
@setting_options(TerrainOptions, "terrain")
@cluster_options(command="terrain")
@click.option("--quiet", "-q", is_flag=True, help="No info messages.")
def terrain(outdir, scheduler, cluster, tls_ca, tls_cert, tls_key, quiet, **opts):
    """Terrain from a density (rock where d > 0): marching cubes in blocks, AO per vertex.

    Give --volume FILE.npy --bounds ..., or --preset. Writes, for the default --ao rt, NAME.ply
    (ao, bent_x/y/z) and NAME.glb (COLOR_0 = F, _BENT_NORMAL = B) ray traced; for --ao density,
    NAME_density.ply/.glb instead; for --ao both, both sets, and the comparison is printed and
    kept in the manifest. A file's name says its estimator, whatever --ao is. Also
    NAME_preview.png (F x key light from three views, a labelled row per estimator; not with
    --no-preview) and NAME_manifest.json.
    """
    options = settings_from_options(opts, TerrainOptions)
    job = terrain_job(options)
    own = Claim.bake(outdir, job.name)
    check_outputs([options.volume] if options.volume else [],
                  claims=[Claim(own.folder, own.prefixes, (*own.own, f"{job.name}_tex_manifest.json"), own.exact)])
    prepare_outdir(outdir)
    if check_cluster_options(scheduler, cluster, tls=(tls_ca, tls_cert, tls_key)):
        with connect(scheduler, cluster, TlsFiles(tls_ca, tls_cert, tls_key)) as client:
            result = bake_terrain(job.density, job.settings, bounds=job.bounds, client=client)
    else:
        result = bake_terrain(job.density, job.settings, bounds=job.bounds)
    files = write_terrain_folder(outdir, job.name, result, preview=options.preview)
    if not quiet:
        c = result.counts
        means = ", ".join(f"{m} F mean {a.F.mean():.4f} in {a.seconds:.2f}s" for m, a in result.ao.items())
        click.echo(f"terrain: {c['vertices']} vertices, {c['faces']} faces from {c['blocks_with_surface']} of "
                   f"{c['blocks']} blocks; {means}", err=True)
    if result.comparison is not None:
        click.echo(format_comparison(result.comparison))
    if options.texture:  # the atlas pipeline on the polygonised mesh, written as NAME_tex_*
        tex = BakeSettings(name=f"{job.name}_tex", samples=options.samples, resolution=options.texture_resolution,
                           seed=options.seed, threads=options.threads, quiet=True)
        files.update({f"tex_{k}": v for k, v in bake_folder([], outdir, tex, mesh=result.mesh).files.items()})
    for path in files.values():
        click.echo(os.path.relpath(path))
