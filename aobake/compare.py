"""Compare two bakes: masked statistics of F and of B's angle, heat maps, thresholds.  [pure core]

Statistics are taken over the texels both bakes cover (gutter texels are dilated guesses, not
bake results). B is compared only where both F > B_MIN_F: where almost nothing is open the bent
normal is the mean of a handful of directions, or the shading normal when nothing is, and its
angle says nothing about either estimator.
"""

from __future__ import annotations

import json

import numpy as np

from .errors import InputError
from .exchange.atomic import write_text
from .exchange.folder import output_files
from .exchange.images import write_png8
from .maps import Maps

B_MIN_F = 0.05


HEATMAP_FULL_SCALE = 0.1  # |dF| at the top of the heat map's colour ramp


GUTTER_RGB = (0.06, 0.06, 0.06)


# viridis, sampled at 0, 1/4, 1/2, 3/4, 1: perceptually even, dark at 0 but not black like the gutter
RAMP = np.array([[0.267, 0.005, 0.329], [0.229, 0.322, 0.546], [0.128, 0.567, 0.551],
                 [0.369, 0.789, 0.383], [0.993, 0.906, 0.144]])


def compare_maps(a: Maps, b: Maps, names: tuple[str, str] = ("first", "second")) -> dict:
    """Statistics of a against b over the texels both cover.

    Returns a plain-JSON dict:
    resolution; texels {both, only_a, only_b, b_compared};
    F {mae, rmse, p99, max, bias} of |F_a - F_b| (bias: mean of F_a - F_b);
    B {mean_deg, median_deg, p95_deg} of the angle between B_a and B_b where both F > 0.05,
    or None when no texel qualifies.
    Raises InputError when the resolutions differ or no texel is covered in both.
    """
    if a.F.shape != b.F.shape:
        raise InputError(f"cannot compare maps of different resolutions: {names[0]} is "
                         f"{a.F.shape[1]} x {a.F.shape[0]}, {names[1]} is {b.F.shape[1]} x {b.F.shape[0]}")
    both = a.coverage & b.coverage
    if not both.any():
        raise InputError(f"{names[0]} and {names[1]} share no covered texel (different atlases?)")
    diff = a.F[both].astype(np.float64) - b.F[both].astype(np.float64)
    absdiff = np.abs(diff)
    open_both = both & (a.F > B_MIN_F) & (b.F > B_MIN_F)
    angles = angle_deg(a.B[open_both], b.B[open_both])
    return {
        "resolution": int(a.F.shape[0]),
        "texels": {"both": int(both.sum()), "only_a": int((a.coverage & ~b.coverage).sum()),
                   "only_b": int((b.coverage & ~a.coverage).sum()), "b_compared": int(open_both.sum())},
        "F": {"mae": float(absdiff.mean()), "rmse": float(np.sqrt((diff * diff).mean())),
              "p99": float(np.percentile(absdiff, 99)), "max": float(absdiff.max()),
              "bias": float(diff.mean())},
        "B": None if angles.size == 0 else {
            "mean_deg": float(angles.mean()), "median_deg": float(np.median(angles)),
            "p95_deg": float(np.percentile(angles, 95))},
    }


def angle_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n,) float64 angles in degrees between rows of u and v (n, 3), any lengths.

    atan2(|u x v|, u . v) keeps its accuracy at small angles, where arccos of a dot product
    loses half its digits.
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    cross = np.linalg.norm(np.cross(u, v), axis=-1)
    return np.degrees(np.arctan2(cross, np.einsum("nd,nd->n", u, v)))


def check_thresholds(report: dict, max_f_mae: float | None = None, max_f_p99: float | None = None,
                     max_b_angle_deg: float | None = None) -> list[str]:
    """One line per threshold the report exceeds (empty: within every threshold given).

    A B threshold with no texel to compare B on (nothing open in both) is not exceeded.
    """
    failures = []
    checks = [("F MAE", report["F"]["mae"], max_f_mae, ""),
              ("F p99 |dF|", report["F"]["p99"], max_f_p99, ""),
              ("B median angle", report["B"]["median_deg"] if report["B"] else None, max_b_angle_deg, " deg")]
    for label, value, limit, unit in checks:
        if limit is None or value is None:
            continue
        if not value <= limit:  # also catches NaN
            failures.append(f"{label} {value:.4g}{unit} exceeds the threshold {limit:.4g}{unit}")
    return failures


def write_report(path, report: dict) -> None:
    """Write the report as JSON (atomically: a CI reader never sees half a file)."""
    write_text(path, json.dumps(report, indent=2, sort_keys=True, allow_nan=False) + "\n")


def heatmap_rgb(a: Maps, b: Maps, full_scale: float = HEATMAP_FULL_SCALE) -> np.ndarray:
    """(R, R, 3) float64 colours of |F_a - F_b|: viridis from 0 to full_scale, gutter dark grey."""
    if a.F.shape != b.F.shape:
        raise InputError(f"cannot map differences of different resolutions: {a.F.shape} vs {b.F.shape}")
    both = a.coverage & b.coverage
    t = np.clip(np.abs(a.F.astype(np.float64) - b.F) / full_scale, 0.0, 1.0) * (len(RAMP) - 1)
    i = np.minimum(t.astype(np.int64), len(RAMP) - 2)
    f = (t - i)[..., None]
    rgb = (1.0 - f) * RAMP[i] + f * RAMP[i + 1]
    rgb[~both] = GUTTER_RGB
    return rgb


LEGEND_HEIGHT = 44  # pixels under the map: the colour ramp with its scale
LEGEND_MIN_WIDTH = 320
LEGEND_BACKGROUND = 0.1


def heatmap_legend(width: int, full_scale: float = HEATMAP_FULL_SCALE) -> np.ndarray:
    """(LEGEND_HEIGHT, width, 3) strip: the ramp from |dF| = 0 (left) to full_scale and above
    (right), ticks at 0, 1/4, 1/2, 3/4 and 1 of the scale, and their values."""
    import OpenImageIO as oiio

    strip = np.full((LEGEND_HEIGHT, width, 3), LEGEND_BACKGROUND)
    x0, x1 = 8, width - 8
    t = np.linspace(0.0, 1.0, x1 - x0) * (len(RAMP) - 1)
    i = np.minimum(t.astype(np.int64), len(RAMP) - 2)
    f = (t - i)[:, None]
    strip[4:16, x0:x1] = ((1.0 - f) * RAMP[i] + f * RAMP[i + 1])[None]
    ticks = [x0 + round(q * (x1 - x0 - 1)) for q in (0.0, 0.25, 0.5, 0.75, 1.0)]
    for x in ticks:
        strip[16:20, x] = 0.9
    buf = oiio.ImageBuf(oiio.ImageSpec(width, LEGEND_HEIGHT, 3, "float"))
    buf.set_pixels(oiio.ROI(), np.ascontiguousarray(strip, dtype=np.float32))
    labels = [(ticks[0], "0"), (ticks[2] - 12, f"{full_scale / 2:g}"), (ticks[4] - 40, f">= {full_scale:g}")]
    for x, text in labels:
        oiio.ImageBufAlgo.render_text(buf, int(x), 33, text, 12, textcolor=(0.9, 0.9, 0.9))
    oiio.ImageBufAlgo.render_text(buf, ticks[0] + 24, 33, "|F_A - F_B|", 12, textcolor=(0.9, 0.9, 0.9))
    pixels = buf.get_pixels(oiio.FLOAT)
    strip = np.asarray(pixels, dtype=np.float64).reshape(LEGEND_HEIGHT, width, 3) if pixels is not None else strip
    return strip


def heatmap_image(a: Maps, b: Maps, full_scale: float = HEATMAP_FULL_SCALE) -> np.ndarray:
    """The heat map with its legend under it: (R + LEGEND_HEIGHT, max(R, 320), 3); the map sits at
    the top left (image row r, column c = map texel (r, c)), padded on the right where narrower."""
    rgb = heatmap_rgb(a, b, full_scale)
    res = rgb.shape[0]
    width = max(res, LEGEND_MIN_WIDTH)
    top = np.full((res, width, 3), LEGEND_BACKGROUND)
    top[:, :res] = rgb
    return np.concatenate([top, heatmap_legend(width, full_scale)], axis=0)


def write_heatmap(path, a: Maps, b: Maps, full_scale: float = HEATMAP_FULL_SCALE) -> None:
    """Write the |dF| heat map with its legend (heatmap_image) as an 8-bit PNG."""
    write_png8(path, heatmap_image(a, b, full_scale))


def write_comparison(report: dict, a: Maps, b: Maps, json_path=None, heatmap_path=None) -> None:
    """The report as JSON (`json_path`) and the heat map of a against b (`heatmap_path`), each
    where given: both files or neither."""
    with output_files() as out:
        if json_path:
            write_report(out.path(json_path), report)
        if heatmap_path:
            write_heatmap(out.path(heatmap_path), a, b)


def side_labels(path_a: str, path_b: str) -> tuple[str, str]:
    """The shortest trailing parts of two paths that tell them apart: ('a/spot_ao.exr',
    'b/spot_ao.exr') for out/a/spot_ao.exr and out/b/spot_ao.exr; the same file twice is
    ('A: NAME', 'B: NAME')."""
    import os

    parts = [os.path.normpath(os.path.abspath(p)).split(os.sep) for p in (path_a, path_b)]
    for k in range(1, max(len(parts[0]), len(parts[1])) + 1):
        a, b = "/".join(parts[0][-k:]), "/".join(parts[1][-k:])
        if a != b:
            return a, b
    name = os.path.basename(path_a)
    return f"A: {name}", f"B: {name}"


def bake_identity(manifest: dict) -> dict:
    """What two bakes must share to be compared texel by texel: the meshes (their inputs' hashes
    and triangle count) and the atlas (its source, vertex count and utilization)."""
    return {"mesh": (sorted(i.get("sha256", "") for i in manifest.get("inputs", [])),
                     manifest.get("counts", {}).get("triangles"), manifest.get("settings", {}).get("scene")),
            "atlas": manifest.get("atlas")}


MIN_SHARED = 0.5  # of the texels either bake covers, at least this share must be covered by both


def comparable(report: dict, identities: tuple[dict | None, dict | None], labels: tuple[str, str]) -> str | None:
    """Why two bakes are not the same surface on the same atlas, or None: their manifests name
    different meshes or atlases (where both have a manifest), or fewer than MIN_SHARED of the
    covered texels are covered by both."""
    a, b = identities
    if a is not None and b is not None:
        if a["mesh"] != b["mesh"]:
            return f"{labels[0]} and {labels[1]} are bakes of different meshes (their manifests' inputs differ)"
        if a["atlas"] != b["atlas"]:
            return f"{labels[0]} and {labels[1]} are bakes on different atlases ({a['atlas']} vs {b['atlas']})"
    t = report["texels"]
    union = t["both"] + t["only_a"] + t["only_b"]
    if t["both"] < MIN_SHARED * union:
        return (f"only {t['both']} of the {union} texels {labels[0]} or {labels[1]} covers are covered by both "
                f"(under {MIN_SHARED:.0%}): not bakes of one atlas")
    return None


def sign_note(bias: float, name_a: str, name_b: str) -> str:
    """Which bake is the more open on average (F = 1 is fully open)."""
    if bias == 0:
        return "equal on average"
    more, less = (name_a, name_b) if bias > 0 else (name_b, name_a)
    return f"{more} is more open (lighter) than {less}"


def format_table(report: dict, name_a: str, name_b: str) -> str:
    """A few lines for people: coverage counts, F differences (with the sign of the mean
    difference said in words), B angles."""
    t, f, b = report["texels"], report["F"], report["B"]
    lines = [f"{name_a} vs {name_b}: {t['both']} texels covered in both "
             f"({t['only_a']} only in {name_a}, {t['only_b']} only in {name_b})",
             f"  F  |diff|  MAE {f['mae']:.4f}  RMSE {f['rmse']:.4f}  p99 {f['p99']:.4f}  max {f['max']:.4f}"
             f"  (mean F({name_a}) - F({name_b}) = {f['bias']:+.4f}: {sign_note(f['bias'], name_a, name_b)})"]
    if b is None:
        lines.append(f"  B  not compared: no texel has F > {B_MIN_F} in both")
    else:
        lines.append(f"  B  angle   mean {b['mean_deg']:.2f} deg  median {b['median_deg']:.2f} deg  "
                     f"p95 {b['p95_deg']:.2f} deg  ({t['b_compared']} texels with F > {B_MIN_F} in both)")
    return "\n".join(lines)
