"""`aobake compare`: two bakes' statistics, thresholds and heat map."""

from __future__ import annotations

import os
import sys

import click

from ..compare import (
    bake_identity,
    check_thresholds,
    comparable,
    compare_maps,
    format_table,
    side_labels,
    write_comparison,
)
from ..errors import InputError
from ..exchange.bakeread import read_ao_maps, split_ao_path
from ..exchange.manifest import read_manifest
from .errors import ImageCommand, UserError
from .outputs import check_outputs


def identity_of(ao_path: str) -> dict | None:
    """bake_identity of the NAME_manifest.json beside a NAME_ao.exr, or None where there is none
    (keyframe and interpolated maps)."""
    try:
        folder, name, _ = split_ao_path(ao_path)
    except InputError:
        return None
    path = os.path.join(folder, f"{name}_manifest.json")
    if not os.path.isfile(path):
        return None
    try:
        return bake_identity(read_manifest(path))
    except (OSError, ValueError, AttributeError, TypeError) as exc:
        raise InputError(f"{path}: cannot read manifest ({type(exc).__name__}: {exc})") from None


@click.command(cls=ImageCommand)
@click.argument("a", type=click.Path(dir_okay=False))
@click.argument("b", type=click.Path(dir_okay=False))
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Write the statistics as JSON.")
@click.option("--heatmap", type=click.Path(dir_okay=False), help="Write a heat-map PNG of |F_A - F_B|.")
@click.option("--max-f-mae", type=float, help="Fail (exit 1) when F's mean absolute difference exceeds this.")
@click.option("--max-f-p99", type=float, help="Fail (exit 1) when F's 99th-percentile difference exceeds this.")
@click.option("--max-b-angle-deg", type=float, help="Fail (exit 1) when B's median angle (degrees) exceeds this.")
@click.option("--force", is_flag=True, help="Compare even bakes of different meshes or atlases, or ones that "
                                            "share under half their covered texels.")
def compare(a, b, json_out, heatmap, max_f_mae, max_f_p99, max_b_angle_deg, force):
    """Compare two bakes (NAME_ao.exr files) over the texels both cover.

    A UDIM tile set is read whole: NAME_ao.<UDIM>.exr (or NAME_ao.exr where only its tiles
    NAME_ao.1001.exr, ... are) compares every tile.

    F: mean, RMS, 99th-percentile and max absolute difference; B: angle error (mean, median,
    95th percentile) where both F > 0.05.

    Each side is labelled by the shortest end of its path that tells the two apart; the mean
    difference is F(A) - F(B), positive where A is the more open.

    Exit status: 0 when every threshold given (--max-f-mae, --max-f-p99, --max-b-angle-deg) holds,
    1 when one does not, 2 on bad input, and 2 when the manifests beside the maps name different
    meshes or atlases, or fewer than half the covered texels are covered by both (unless --force).
    Without thresholds it only reports, and exits 0 however far apart the bakes are.

    The heat map (--heatmap) shows |F_A - F_B| per texel, dark violet (0) to yellow (0.1 and
    above; viridis),
    with a legend along its bottom edge; texels outside either bake's charts are dark grey.
    """
    check_outputs([a, b], files=[p for p in (json_out, heatmap) if p])
    labels = side_labels(a, b)
    identities = (identity_of(a), identity_of(b))
    (maps_a, _), (maps_b, _) = read_ao_maps(a), read_ao_maps(b)  # a UDIM tile set: one mosaic of its tiles
    report = compare_maps(maps_a, maps_b, labels)
    problem = None if force else comparable(report, identities, labels)
    if problem is not None:
        raise UserError(f"{problem}; pass --force to compare them anyway")
    failures = check_thresholds(report, max_f_mae=max_f_mae, max_f_p99=max_f_p99, max_b_angle_deg=max_b_angle_deg)
    report["failures"] = failures
    write_comparison(report, maps_a, maps_b, json_out, heatmap)
    click.echo(format_table(report, *labels))
    for failure in failures:
        click.echo(f"aobake: compare: {failure}", err=True)
    sys.exit(1 if failures else 0)
