"""`aobake compare`: two bakes' statistics, thresholds and heat map."""

from __future__ import annotations

import os
import sys

import click

from ..compare import check_thresholds, compare_maps, format_table, write_comparison
from ..exchange.bakedir import read_ao_exr
from .errors import ImageCommand
from .outputs import check_outputs


@click.command(cls=ImageCommand)
@click.argument("a", type=click.Path(dir_okay=False))
@click.argument("b", type=click.Path(dir_okay=False))
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Write the statistics as JSON.")
@click.option("--heatmap", type=click.Path(dir_okay=False), help="Write a heat-map PNG of |F_A - F_B|.")
@click.option("--max-f-mae", type=float, help="Fail (exit 1) when F's mean absolute difference exceeds this.")
@click.option("--max-f-p99", type=float, help="Fail (exit 1) when F's 99th-percentile difference exceeds this.")
@click.option("--max-b-angle-deg", type=float, help="Fail (exit 1) when B's median angle (degrees) exceeds this.")
def compare(a, b, json_out, heatmap, max_f_mae, max_f_p99, max_b_angle_deg):
    """Compare two bakes (NAME_ao.exr files) over the texels both cover.

    F: mean, RMS, 99th-percentile and max absolute difference; B: angle error (mean, median,
    95th percentile) where both F > 0.05.

    Exit status: 0 when every threshold given (--max-f-mae, --max-f-p99, --max-b-angle-deg) holds,
    1 when one does not, 2 on bad input. Without thresholds it only reports, and exits 0 however
    far apart the bakes are.

    The heat map (--heatmap) shows |F_A - F_B| per texel, dark violet (0) to yellow (0.1 and
    above; viridis),
    with a legend along its bottom edge; texels outside either bake's charts are dark grey.
    """
    check_outputs([a, b], files=[p for p in (json_out, heatmap) if p])
    maps_a, maps_b = read_ao_exr(a), read_ao_exr(b)
    report = compare_maps(maps_a, maps_b)
    failures = check_thresholds(report, max_f_mae=max_f_mae, max_f_p99=max_f_p99, max_b_angle_deg=max_b_angle_deg)
    report["failures"] = failures
    write_comparison(report, maps_a, maps_b, json_out, heatmap)
    click.echo(format_table(report, os.path.basename(a), os.path.basename(b)))
    for failure in failures:
        click.echo(f"aobake: compare: {failure}", err=True)
    sys.exit(1 if failures else 0)
