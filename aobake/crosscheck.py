"""The RT-vs-GL cross-check's theory: the shadow map's own error bound (the shadow band, traced
with Embree) and agreement thresholds derived from the two estimators."""

from __future__ import annotations

import math

import numpy as np

from .compare import B_MIN_F, angle_deg
from .config import BakeSettings
from .embreescene import shared_scene
from .gl.bake import BAND_OFFSETS, BAND_RAYS_PER_CHUNK, bias_settings, point_frame
from .gl.lights import light_directions, light_frames, light_weights
from .maps import Maps
from .mesh import Mesh
from .surface import Texels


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


def shadow_band(mesh: Mesh, texels: Texels, settings: BakeSettings) -> np.ndarray:
    """(n,) float64 bound on |F_GL - F_L| per point, traced with Embree.

    F_L is F with these lights and exact visibility. The depth test of light l at a point p is
    the visibility of a ray towards l from q + s: q = p lifted by the normal offset, s a sideways
    step (perpendicular to l) to the tap's texel centre, |s| <= (pcf + 1/2) sqrt(2) shadow
    texels. Only lights whose visibility changes between the exact ray from p and such rays can
    be decided differently. They are found by tracing, per light, the exact ray, the ray from q
    and BAND_OFFSETS rays from q + s with |s| at its bound, evenly round the circle: a light is
    in the band when they disagree. Returns the weight of band lights over the total weight,
    the shadow map's own error at each point: an a priori bound, independent of any other
    estimator it is compared with.
    """
    scene = shared_scene(mesh)[0]
    frame = point_frame(mesh, texels)
    directions = light_directions(settings.lights, settings.seed)
    t, b = light_frames(directions)
    bias = bias_settings(settings.shadow_resolution, max(mesh.radius, 1e-300), settings.pcf)
    step_len = bias["offset_texels"] * bias["texel_world"]  # the farthest tap, and the lift per sin(theta)
    phi = 2 * np.pi * np.arange(BAND_OFFSETS) / BAND_OFFSETS
    circle = np.concatenate([np.zeros((len(directions), 1, 3)), step_len * (
        np.cos(phi)[None, :, None] * t[:, None, :] + np.sin(phi)[None, :, None] * b[:, None, :])], axis=1)  # (L, 9, 3)
    rays = BAND_OFFSETS + 2
    chunk = max(1, BAND_RAYS_PER_CHUNK // (rays * len(directions)))
    out = np.zeros(len(texels))
    for s in range(0, len(texels), chunk):
        p = frame.position[s:s + chunk].astype(np.float64)  # (m, 3)
        g = frame.geo[s:s + chunk].astype(np.float64)
        w = light_weights(frame.normal[s:s + chunk], directions, settings.weighting)  # (m, L)
        sin_g = np.sqrt(np.maximum(0.0, 1.0 - (g @ directions.T) ** 2))  # (m, L)
        q = p[:, None, :] + (step_len * sin_g)[..., None] * g[:, None, :]  # (m, L, 3)
        starts = np.concatenate([p[:, None, None, :].repeat(len(directions), axis=1),
                                 q[:, :, None, :] + circle[None]], axis=2)  # (m, L, rays, 3)
        active = w > 0
        # the GPU's frame is recentred only; the Embree scene's is also scaled (trace.frame_scale)
        o = np.ascontiguousarray(starts[active].reshape(-1, 3) * scene.scale, dtype=np.float32)
        d = np.ascontiguousarray(np.broadcast_to(directions[None, :, None, :], starts.shape)[active].reshape(-1, 3),
                                 dtype=np.float32)
        clear = scene.unoccluded(o, d, math.inf).reshape(-1, rays)
        flips = np.zeros(w.shape, dtype=bool)
        flips[active] = clear.any(axis=1) & ~clear.all(axis=1)
        out[s:s + chunk] = (w * flips).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300)
    out[frame.contact] = 0.0  # in contact (aobake.occlusion.clearance): both bakes set F = 0 there
    return out
