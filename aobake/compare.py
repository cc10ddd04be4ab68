"""Compare two bakes: masked statistics of F and of B's angle, heat maps, thresholds.  [pure core]

Statistics are taken over the texels both bakes cover (gutter texels are dilated guesses, not
bake results). B is compared only where both F > B_MIN_F: where almost nothing is open the bent
normal is the mean of a handful of directions, or the shading normal when nothing is, and its
angle says nothing about either estimator.
"""

from __future__ import annotations

import json
import math

import numpy as np

from .errors import InputError
from .maps import Maps

AO_CHANNELS = ("R", "G", "B", "A", "coverage")
B_MIN_F = 0.05
HEATMAP_FULL_SCALE = 0.1  # |dF| at the top of the heat map's colour ramp
GUTTER_RGB = (0.06, 0.06, 0.06)
# viridis, sampled at 0, 1/4, 1/2, 3/4, 1: perceptually even, dark at 0 but not black like the gutter
RAMP = np.array([[0.267, 0.005, 0.329], [0.229, 0.322, 0.546], [0.128, 0.567, 0.551],
                 [0.369, 0.789, 0.383], [0.993, 0.906, 0.144]])


def read_ao_exr(path) -> Maps:
    """Read a NAME_ao.exr (R, G, B = bent normal, A = F, coverage) into Maps.

    The stderr of the returned Maps is zero (it lives in NAME_stderr.exr, not needed here).
    Raises InputError naming the file when it is missing, unreadable, not square, lacks a
    channel or holds non-finite values on covered texels.
    """
    from .images import read_image

    pixels, names = read_image(path)
    missing = [c for c in AO_CHANNELS if c not in names]
    if missing:
        raise InputError(f"{path}: not an aobake NAME_ao.exr: channels are ({', '.join(names)}), "
                         f"missing {', '.join(missing)} (expected {', '.join(AO_CHANNELS)})")
    h, w = pixels.shape[:2]
    if h != w:
        raise InputError(f"{path}: maps are square, this image is {w} x {h}")
    channel = {c: pixels[..., names.index(c)] for c in AO_CHANNELS}
    coverage = channel["coverage"] > 0.5
    F = channel["A"].astype(np.float32)
    B = np.stack([channel["R"], channel["G"], channel["B"]], axis=-1).astype(np.float32)
    bad = coverage & ~(np.isfinite(F) & np.isfinite(B).all(axis=-1))
    if bad.any():
        raise InputError(f"{path}: {int(bad.sum())} covered texels hold NaN or infinite values")
    return Maps(F, B, np.zeros_like(F), coverage)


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


def agreement_thresholds(rt: Maps, rt_seed2: Maps, gl: Maps, gl_seed2: Maps, band: np.ndarray,
                         weighting: str = "cosine") -> dict:
    """Thresholds for comparing an RT bake with a GL bake, derived from the two estimators.

    Per covered texel, F_RT - F_GL = e_R - e_G + beta:

    - e_R, the ray tracer's error: zero mean over seeds (every sample set is randomized by the
      seed); variance sigma_R^2, at most F (1 - F) / N for independent samples, less for Sobol.
    - e_G, the GL quadrature error: zero mean over seeds (a uniformly rotated light set puts
      every light uniformly on the sphere); variance sigma_G^2, at most F (1 - F) / n_eff,
      n_eff = (sum w)^2 / sum w^2 = 3L/8 (cosine) for independent lights, less for Fibonacci.
    - beta, the shadow map's discretization error: |beta| <= band, the weight of lights whose
      visibility changes within the depth test's sideways error (gl.bake.shadow_band, traced
      with Embree: an a priori bound, not a fit to the difference under test).

    e_R and e_G are independent (separate randomizations). Their size is measured, not taken
    from the closed forms, which overstate it ~3x on real meshes: two bakes with independent
    seeds differ by e(1) - e(2), so half the mean squared difference estimates sigma^2 without
    bias, and |difference| / sqrt(2) stands for |e| (exactly so for Gaussian errors). Then, over
    the texels both cover:

    - F MAE: E|x| <= sqrt(E x^2) (Jensen), cross terms vanish, |beta| <= band:
      MAE <= sqrt(sigma_R^2 + sigma_G^2) + mean(band).
    - F p99, by the union bound over texels: the fraction with |dF| > a + b + c is at most
      frac(|e_R| > a) + frac(|e_G| > b) + frac(band > c); a, b, c at their 99.67th percentiles
      make it <= 1%, so p99(|dF|) <= a + b + c. Contacts and crevices closer than a few shadow
      texels have large bands: there the shadow map truly cannot tell, and this bound says so.
    - B median angle, the same way with three 1/6 shares (so half the texels): the angle
      errors of B_R and B_G (from the seeds' angles / sqrt(2)) and the band's largest turn of
      B, band / (F |m|) radians (moving weight band * sum w turns the sum F |m| sum w), with
      |m| = 2/3 (cosine) or 1/2 (uniform), the mean open direction's length over a hemisphere.

    rt, rt_seed2, gl, gl_seed2 : Maps of the same texels (the first of each pair is compared).
    band : (R, R) float64 per-texel band (0 in the gutter).
    Returns max_f_mae, max_f_p99, max_b_angle_deg and the terms they are made of.
    """
    both = rt.coverage & gl.coverage & rt_seed2.coverage & gl_seed2.coverage
    d_rr = np.abs(rt.F[both].astype(np.float64) - rt_seed2.F[both]) / math.sqrt(2)
    d_gg = np.abs(gl.F[both].astype(np.float64) - gl_seed2.F[both]) / math.sqrt(2)
    b = band[both]
    open_both = both & (rt.F > B_MIN_F) & (gl.F > B_MIN_F)
    m0 = 2.0 / 3.0 if weighting == "cosine" else 0.5
    turn = np.degrees(np.minimum(band[open_both] / (m0 * np.minimum(rt.F[open_both], gl.F[open_both])), np.pi))
    a_rr = angle_deg(rt.B[open_both], rt_seed2.B[open_both]) / math.sqrt(2)
    a_gg = angle_deg(gl.B[open_both], gl_seed2.B[open_both]) / math.sqrt(2)
    q_f, q_b = 100 - 1 / 3, 100 - 100 / 6

    def pct(x, q):
        return float(np.percentile(x, q)) if x.size else 0.0

    terms = {
        "sigma_rt": float(np.sqrt(np.mean(d_rr**2))), "sigma_gl": float(np.sqrt(np.mean(d_gg**2))),
        "band_mean": float(b.mean()),
        "f_q_rt": pct(d_rr, q_f), "f_q_gl": pct(d_gg, q_f), "f_q_band": pct(b, q_f),
        "b_q_rt_deg": pct(a_rr, q_b), "b_q_gl_deg": pct(a_gg, q_b), "b_q_band_deg": pct(turn, q_b),
    }
    return {
        "max_f_mae": math.hypot(terms["sigma_rt"], terms["sigma_gl"]) + terms["band_mean"],
        "max_f_p99": terms["f_q_rt"] + terms["f_q_gl"] + terms["f_q_band"],
        "max_b_angle_deg": terms["b_q_rt_deg"] + terms["b_q_gl_deg"] + terms["b_q_band_deg"],
        "terms": terms,
    }


def write_report(path, report: dict) -> None:
    """Write the report as JSON (atomically: a CI reader never sees half a file)."""
    from .atomic import write_text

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


def write_heatmap(path, a: Maps, b: Maps, full_scale: float = HEATMAP_FULL_SCALE) -> None:
    """Write the |dF| heat map (see heatmap_rgb) as an 8-bit PNG, image row 0 = map row 0."""
    from .images import write_png8

    write_png8(path, heatmap_rgb(a, b, full_scale))


def format_table(report: dict, name_a: str, name_b: str) -> str:
    """A few lines for people: coverage counts, F differences, B angles."""
    t, f, b = report["texels"], report["F"], report["B"]
    lines = [f"{name_a} vs {name_b}: {t['both']} texels covered in both "
             f"({t['only_a']} only in {name_a}, {t['only_b']} only in {name_b})",
             f"  F  |diff|  MAE {f['mae']:.4f}  RMSE {f['rmse']:.4f}  p99 {f['p99']:.4f}  max {f['max']:.4f}"
             f"  (mean {name_a} - {name_b}: {f['bias']:+.4f})"]
    if b is None:
        lines.append(f"  B  not compared: no texel has F > {B_MIN_F} in both")
    else:
        lines.append(f"  B  angle   mean {b['mean_deg']:.2f} deg  median {b['median_deg']:.2f} deg  "
                     f"p95 {b['p95_deg']:.2f} deg  ({t['b_compared']} texels with F > {B_MIN_F} in both)")
    return "\n".join(lines)

