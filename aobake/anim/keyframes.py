"""Keyframes on one atlas: pose layout, time, interpolation of F and B, error statistics.  [pure]

The atlas is unwrapped once, on the rest pose, and texels are rasterized once in UV space: the
(face, barycentrics) of a texel do not depend on the pose, so each pose only re-evaluates the
texels' positions and normals (`texels_at_pose`) before it is traced. A texel is the same
surface point at every keyframe, so keyframe maps blend texel by texel: F linearly, B along
the great circle (`slerp_unit`). The bake itself, sources of poses and files are in
`aobake.anim.bake`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, InputError
from ..maps import Maps, unit
from ..mesh import Mesh, from_arrays
from ..surface import Texels
from ..topology import kept_faces
from .rig import Pose, RawMesh

# Poses closer than this (x the rest pose's bounding radius) are one pose. float32 animation data
# resolves about 6e-8 x radius, so two evaluations of one pose differ by a few ulps (below 1e-6),
# and 1e-6 is ten times below the tracer's ray lift (trace.OFFSET_REL = 1e-5): poses that close
# cannot bake differently beyond the offset's own effect.
POSE_TOLERANCE_REL = 1e-6
NORMAL_TOLERANCE = 1e-5  # and shading normals within this (unit vectors, max component)
# Keyframe bent normals further apart than this are "nearly opposite": near 180 degrees a great
# circle through them is decided by noise (Monte Carlo B carries a few degrees of it; 2.5 degrees
# of noise turns the circle's plane by about 2.5 / sin(5 deg) = 29 degrees at 175), so no
# in-between direction is trustworthy and the nearer keyframe's B is kept instead.
OPPOSITE_DEG = 175.0
B_MIN_F = 0.05  # B angle errors count only where both F exceed this (B of a closed texel is its normal)
ERROR_METRICS = ("F_mae", "F_p99")


# --- one layout for every pose -------------------------------------------------------------------


@dataclass(frozen=True)
class RestLayout:
    """The rest pose as the pipeline bakes it, and how each pose maps onto it.

    mesh : Mesh
        `aobake.mesh.from_arrays` of the rest pose (degenerate and duplicate faces dropped,
        vertices split at creases when the file has no normals): what is unwrapped and rasterized.
    source : (V,) int64
        Raw (file) vertex each mesh vertex was copied from: pose positions `p` become `p[source]`.
    normal_group : (V,) int64 or None
        Without file normals: mesh vertices that share one computed normal (one position within
        one smooth patch); a pose's normals are recomputed over the same groups.
    """

    mesh: Mesh
    source: np.ndarray
    normal_group: np.ndarray | None


def rest_layout(raw: RawMesh) -> RestLayout:
    """Validate the rest pose exactly as `from_arrays` does and keep the vertex mapping.

    from_arrays keeps face order (it drops degenerate and duplicate faces, topology.kept_faces, and
    renumbers vertices, and a crease split copies vertices), so corner k of kept face i is raw
    corner k of that face.
    """
    mesh = from_arrays(raw.vertices, raw.faces, raw.normals, raw.uv, name=raw.source)
    keep = kept_faces(np.asarray(raw.vertices, np.float64), np.asarray(raw.faces, np.int64))
    kept = np.asarray(raw.faces, np.int64)[keep]
    if kept.shape != mesh.faces.shape:  # from_arrays changed its rules: fail, never misalign poses
        raise RuntimeError("rest_layout: from_arrays no longer keeps the faces topology.kept_faces keeps")
    source = np.zeros(len(mesh.vertices), dtype=np.int64)
    source[mesh.faces.reshape(-1)] = kept.reshape(-1)
    if not np.array_equal(mesh.vertices, np.asarray(raw.vertices, np.float64)[source]):
        raise RuntimeError("rest_layout: mesh vertices are not copies of the file's")
    group = None
    file_normals = raw.normals is not None and np.allclose(mesh.normals, unit(np.asarray(raw.normals)[source]))
    if not file_normals:
        _, group = np.unique(np.column_stack([mesh.vertices, mesh.normals]), axis=0, return_inverse=True)
        group = group.reshape(-1)
    return RestLayout(mesh, source, group)


def posed_mesh(layout: RestLayout, pose: Pose) -> Mesh:
    """The rest mesh with a pose's positions and normals: same vertices, faces and UVs."""
    positions = np.asarray(pose.positions, np.float64)[layout.source]
    if not np.isfinite(positions).all():
        raise InputError(f"{layout.mesh.sources[0]}: the pose has non-finite vertex positions")
    if layout.normal_group is not None:
        normals = group_normals(positions, layout.mesh.faces, layout.normal_group)
    elif pose.normals is not None:
        normals = unit(np.asarray(pose.normals, np.float64)[layout.source])
    else:
        raise InputError(f"{layout.mesh.sources[0]}: the pose has no normals, and the rest pose had its own")
    return Mesh(positions, layout.mesh.faces, normals, layout.mesh.uv, layout.mesh.sources)


def group_normals(vertices: np.ndarray, faces: np.ndarray, group: np.ndarray) -> np.ndarray:
    """(V, 3) unit normals: area-weighted face normals summed over each vertex group, as
    `aobake.topology.crease_split_normals` computes them on the rest pose.

    vertices (V, 3), faces (F, 3), group (V,) int64."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length 2 x area: area weights
    sums = np.zeros((group.max() + 1, 3))
    np.add.at(sums, group[faces.reshape(-1)], np.repeat(cross, 3, axis=0))
    return unit(sums[group])


def texels_at_pose(texels: Texels, mesh: Mesh) -> Texels:
    """The same texels (pixel, face, barycentrics) on a posed mesh of the same layout: positions,
    shading and geometric normals re-evaluated, as `aobake.raster.rasterize` evaluates them."""
    corners = mesh.faces[texels.face]
    position = np.einsum("nk,nkd->nd", texels.bary, mesh.vertices[corners])
    normal = np.einsum("nk,nkd->nd", texels.bary, mesh.normals[corners])
    geo = mesh.face_normals()[texels.face]
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(length > 1e-8, normal / np.maximum(length, 1e-300), geo)  # raster's fallback
    return Texels(texels.pixel, texels.face, texels.bary, position, normal, geo, texels.resolution,
                  texels.supersample)


def same_pose(a: Mesh, b: Mesh, tolerance: float) -> bool:
    """Positions within `tolerance` (scene units) and normals within NORMAL_TOLERANCE."""
    return bool(np.abs(a.vertices - b.vertices).max() <= tolerance
                and np.abs(a.normals - b.normals).max() <= NORMAL_TOLERANCE)


# --- time ----------------------------------------------------------------------------------------


def keyframe_times(start: float, end: float, count: int, loop: bool = False) -> np.ndarray:
    """(count,) evenly spaced times over [start, end]; looping: over [start, end), as `end` is
    `start` again."""
    if count < 1:
        raise ConfigError(f"keyframes must be at least 1, got {count}")
    if count == 1 or end <= start:
        return np.array([float(start)])
    if loop:
        return start + (end - start) * np.arange(count) / count
    return np.linspace(start, end, count)


def segment(times: np.ndarray, t: float, loop: bool = False, period: tuple | None = None):
    """(i, j, a): time t lies a of the way from keyframe i to keyframe j (a in [0, 1)).

    Outside the keys' range t clamps to the first or last keyframe (i = j, a = 0). Looping over
    `period` = (start, end), t wraps into [start, end) first and the stretch after the last key
    blends into the first key of the next cycle. At a keyframe's time a = 0 and i = j.
    """
    times = np.asarray(times, np.float64)
    k = len(times)
    if loop:
        if period is None:
            raise ValueError("segment: a looping animation needs its period")
        start, end = period
        length = end - start
        if length > 0:
            t = start + (t - start) % length
    if k == 1 or (not loop and t <= times[0]):
        return 0, 0, 0.0
    if not loop and t >= times[-1]:
        return k - 1, k - 1, 0.0
    if loop and period is not None and (t < times[0] or t > times[-1]):
        gap = times[0] + (period[1] - period[0]) - times[-1]
        after = t - times[-1] if t > times[-1] else t + (period[1] - period[0]) - times[-1]
        a = after / gap if gap > 0 else 0.0
        return (k - 1, 0, a) if a > 0 else (k - 1, k - 1, 0.0)
    i = int(np.searchsorted(times, t, side="right")) - 1
    if times[i] == t or i == k - 1:
        return i, i, 0.0
    return i, i + 1, float((t - times[i]) / (times[i + 1] - times[i]))


def frame_times(start: float, end: float, fps: float, loop: bool = False) -> np.ndarray:
    """Frame times start + n / fps up to end (looping: end excluded, it is the next cycle's start)."""
    if not fps > 0:
        raise ConfigError(f"fps must be positive, got {fps}")
    n = int(np.floor((end - start) * fps + 1e-9)) + 1
    times = start + np.arange(max(n, 1)) / fps
    if loop and len(times) > 1 and times[-1] >= end - 1e-9:
        times = times[:-1]
    return times

def segment_pairs(times, loop: bool, period: tuple) -> list[tuple[int, int, float]]:
    """(i, j, mid-point time) of each stretch between neighbouring keyframes (and, looping, from
    the last back round to the first when there is a gap)."""
    pairs = [(i, i + 1, 0.5 * (times[i] + times[i + 1])) for i in range(len(times) - 1)]
    if loop and len(times) > 1:
        length = period[1] - period[0]
        gap = times[0] + length - times[-1]
        if gap > 1e-12 * max(1.0, abs(length)):
            mid = times[-1] + 0.5 * gap
            pairs.append((len(times) - 1, 0, mid - length if mid >= period[1] else mid))
    return pairs

# --- interpolation -------------------------------------------------------------------------------


def slerp_unit(b0: np.ndarray, b1: np.ndarray, a: float) -> np.ndarray:
    """(..., 3) unit vectors a of the way along the great circle from b0 to b1.

    Nearly equal inputs blend linearly (then renormalize); inputs more than OPPOSITE_DEG apart
    have no trustworthy great circle and give the nearer one (b0 for a < 0.5, else b1); a zero
    input (gutter beyond the padding) gives the other, and two zeros give zero.
    """
    b0 = np.asarray(b0, np.float64)
    b1 = np.asarray(b1, np.float64)
    n0, n1 = np.linalg.norm(b0, axis=-1), np.linalg.norm(b1, axis=-1)
    u0, u1 = unit(b0), unit(b1)
    c = np.clip(np.einsum("...d,...d->...", u0, u1), -1.0, 1.0)
    theta = np.arccos(c)
    s = np.sin(theta)
    safe = s > 1e-6
    w0 = np.where(safe, np.sin((1 - a) * theta) / np.where(safe, s, 1.0), 1 - a)
    w1 = np.where(safe, np.sin(a * theta) / np.where(safe, s, 1.0), a)
    out = unit(w0[..., None] * u0 + w1[..., None] * u1)
    opposite = c < np.cos(np.radians(OPPOSITE_DEG))
    out = np.where(opposite[..., None], u0 if a < 0.5 else u1, out)
    out = np.where((n0 == 0)[..., None], u1, out)
    return np.where((n1 == 0)[..., None] & (n0 > 0)[..., None], u0, out)


def interpolate_maps(m0: Maps, m1: Maps, a: float) -> Maps:
    """Maps a of the way from m0 to m1: F and stderr linearly, B by `slerp_unit`.

    a = 0 and a = 1 return m0 and m1 themselves (a keyframe's time gives its maps bit for bit).
    stderr blends linearly: keyframes share their sample directions (same seed, same texel),
    so their errors correlate positively and the linear blend bounds the blend's error.
    """
    if m0.coverage.shape != m1.coverage.shape or not np.array_equal(m0.coverage, m1.coverage):
        raise InputError("keyframe maps cover different texels: they are not bakes of one atlas")
    if a == 0:
        return m0
    if a == 1:
        return m1
    F = ((1 - a) * m0.F.astype(np.float64) + a * m1.F).astype(np.float32)
    stderr = ((1 - a) * m0.stderr.astype(np.float64) + a * m1.stderr).astype(np.float32)
    B = slerp_unit(m0.B, m1.B, a).astype(np.float32)
    return Maps(F, B, stderr, m0.coverage)


def interpolation_error(predicted: Maps, reference: Maps) -> dict:
    """F absolute error (mean, 99th percentile, max) over covered texels and B angle error in
    degrees (median, 95th percentile) where both F > B_MIN_F; `noise` is the reference's mean
    standard error of F, the floor under F_mae for uncorrelated samples."""
    covered = reference.coverage & predicted.coverage
    d = np.abs(predicted.F[covered].astype(np.float64) - reference.F[covered])
    both = covered & (predicted.F > B_MIN_F) & (reference.F > B_MIN_F)
    cos = np.clip(np.einsum("nd,nd->n", unit(predicted.B[both].astype(np.float64)),
                            unit(reference.B[both].astype(np.float64))), -1.0, 1.0)
    angle = np.degrees(np.arccos(cos))
    out = {"texels": int(covered.sum()),
           "F_mae": float(d.mean()) if d.size else 0.0,
           "F_p99": float(np.percentile(d, 99)) if d.size else 0.0,
           "F_max": float(d.max()) if d.size else 0.0,
           "B_median_deg": float(np.median(angle)) if angle.size else 0.0,
           "B_p95_deg": float(np.percentile(angle, 95)) if angle.size else 0.0,
           "noise": float(reference.stderr[covered].mean()) if d.size else 0.0}
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in out.items()}


def format_segments(segments: list) -> str:
    """A table of mid-point interpolation errors, one row per segment."""
    rows = [f"{'segment (s)':>21}  {'F MAE':>8}  {'F p99':>8}  {'B median':>9}  {'noise':>8}"]
    for s in segments:
        rows.append(f"{s['from']:9.4g} -> {s['to']:<9.4g}  {s['F_mae']:8.5f}  {s['F_p99']:8.5f}  "
                    f"{s['B_median_deg']:8.3f}°  {s['noise']:8.5f}")
    return "\n".join(rows)


def map_stats(maps: Maps) -> dict:
    F = maps.F[maps.coverage]
    if not F.size:
        return {"texels": 0}
    return {"texels": int(F.size), "F_mean": round(float(F.mean()), 6), "F_min": round(float(F.min()), 6),
            "F_max": round(float(F.max()), 6), "stderr_mean": round(float(maps.stderr[maps.coverage].mean()), 6)}
