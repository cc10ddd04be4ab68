"""Large meshes: charted and packed by xatlas in spatial groups on worker processes, one atlas.

xatlas charts separate meshes on its own threads but packs on one, and holds the GIL throughout.
Here the mesh is cut into `split_groups` groups of equal surface area (recursive area-weighted
median cuts); each group is charted (in pieces of `split_piece_faces` faces) and packed by its
own xatlas run in a forked worker, all at one texel density (texels per xatlas unit, fixed
before any group runs); the packed groups, each a rectangle of texels, are then laid out in
rows (the arrangement with the smallest square, tried over the groups' orders) with the padding
between them that xatlas keeps between charts. A group's result depends only on the mesh, the
group and the options, never on which worker ran it or when: the atlas is deterministic.
"""

from __future__ import annotations

import itertools
import math
import os

import numpy as np

from ..atlas import Atlas
from ..errors import InputError
from ..mesh import Mesh
from .charts import face_centroids, join_pieces, piece_inputs, unwrap_frame, weighted_pieces, xatlas_run
from .child import run_in_children
from .options import UnwrapOptions

XATLAS_FILL = 0.75  # the utilization xatlas assumes when it fits texels per unit to a resolution
MAX_ORDERS = 6  # groups up to this many are laid out in every order (6! = 720 layouts), more in theirs


def split_atlas(mesh: Mesh, resolution: int, progress, options: UnwrapOptions,
                weights: np.ndarray | None = None) -> Atlas:
    """The atlas of `mesh` for a `resolution`² texture by the split path (see the module); `weights`
    (F,) in (0, 1] or None as xatlas_atlas's: the areas that group and fit are the weighted ones."""
    center, scale = unwrap_frame(mesh)
    centroids = face_centroids(mesh)
    areas = face_areas(mesh) * scale**2
    if weights is not None:
        areas = areas * weights**2
    groups = area_groups(centroids, areas, options.split_groups)
    if options.texels_per_unit > 0:
        density = options.texels_per_unit / scale  # texels per mesh unit -> per xatlas unit
    else:
        density = fitted_density(float(areas.sum()), resolution, options.padding)
    workers = min(len(groups), available_cores())
    progress.note(f"unwrapping {len(mesh.faces)} triangles with xatlas: {len(groups)} groups on {workers} workers")
    tasks = [(mesh, g, centroids, center, scale, density, options, weights) for g in groups]
    with progress.stage("unwrap", None, "triangles"):  # xatlas reports no progress: elapsed time only
        results = run_in_children(chart_group, tasks, workers, what=f"{', '.join(mesh.sources)}: xatlas")
    return lay_out(len(mesh.faces), groups, results, options.padding)


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def face_areas(mesh: Mesh) -> np.ndarray:
    """(F,) float64 surface area of each face."""
    t = mesh.vertices[mesh.faces]
    return np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) / 2


def fitted_density(area: float, resolution: int, padding: int) -> float:
    """Texels per unit length that fill a `resolution`² atlas (plus xatlas's outer padding) with
    charts of total `area` at xatlas's assumed utilization: xatlas's own estimate, so that the
    split path packs at today's density."""
    side = resolution + 2 * padding
    return math.sqrt(side * side * XATLAS_FILL / max(area, 1e-300))


def area_groups(centroids: np.ndarray, areas: np.ndarray, count: int) -> list[np.ndarray]:
    """The faces cut into `count` groups (k,) int64 of about equal area by recursive cuts along the
    longest axis of the centroids (F, 3) at the area-weighted median; a group cut in two becomes
    its lower then upper half, so the order depends only on the geometry."""
    groups = [np.arange(len(centroids))]
    while len(groups) < count:
        widest = max(range(len(groups)), key=lambda i: (float(areas[groups[i]].sum()), -i))
        g = groups[widest]
        if len(g) < 2:
            break
        axis = int(np.argmax(np.ptp(centroids[g], axis=0)))
        order = g[np.argsort(centroids[g, axis], kind="stable")]
        cumulative = np.cumsum(areas[order])
        cut = int(np.clip(np.searchsorted(cumulative, cumulative[-1] / 2), 1, len(g) - 1))
        groups[widest:widest + 1] = [np.sort(order[:cut]), np.sort(order[cut:])]
    return groups


def chart_group(mesh: Mesh, group: np.ndarray, centroids: np.ndarray, center: np.ndarray, scale: float,
                density: float, options: UnwrapOptions, weights: np.ndarray | None = None):
    """One group charted and packed by xatlas at `density` texels per xatlas unit (in a worker);
    `weights` (F,) or None as split_atlas's.

    Returns (vmapping (W,) int64 mesh vertices, faces (k, 3) int64 into the group's W atlas
    vertices in the order of `group`, uv (W, 2) float64 in texels, (width, height), stats)."""
    pieces = weighted_pieces(centroids, group, options.split_piece_faces, weights)
    inputs, piece_vertices = piece_inputs(mesh, pieces, center, scale, weights)
    count, stats, meshes = xatlas_run(inputs, 0, options.padding, options.brute_force, options.split_max_iterations,
                                      density)
    if count > 1:  # no resolution: xatlas grows one page as far as the charts need
        raise InputError(f"{', '.join(mesh.sources)}: xatlas split a group of the atlas into {count} pages")
    size = np.array([stats["width"], stats["height"]], np.float64)
    vmapping, faces, uv = join_pieces(len(mesh.faces), pieces, piece_vertices, meshes,
                                      uv_of=lambda uv: uv.astype(np.float64) * size)
    return vmapping, faces[group], uv, (int(size[0]), int(size[1])), stats


def lay_out(n_faces: int, groups: list[np.ndarray], results: list, padding: int) -> Atlas:
    """One atlas of the packed groups: each group's texel rectangle placed by layout(), all scaled
    by one factor into [0, 1]² (square texels: one density in u and v)."""
    sizes = [r[3] for r in results]
    offsets, side = layout(sizes, 2 * padding + 1)
    vmapping, uvs = [], []
    faces = np.zeros((n_faces, 3), np.int64)
    base = 0
    for (vm, local, uv, _, _), g, offset in zip(results, groups, offsets):
        vmapping.append(vm)
        uvs.append(np.clip((uv + np.asarray(offset, np.float64)) / side, 0.0, 1.0))
        faces[g] = local + base
        base += len(vm)
    used = sum(r[4]["texel_utilization"] * w * h for r, (w, h) in zip(results, sizes))
    stats = {"charts": sum(r[4]["charts"] for r in results), "width": side, "height": side,
             "texel_utilization": used / (side * side), "groups": len(groups)}
    return Atlas(np.concatenate(vmapping), faces, np.concatenate(uvs), "xatlas", stats)


def layout(sizes: list[tuple[int, int]], gap: int) -> tuple[list[tuple[int, int]], int]:
    """Offsets (x, y) of rectangles `sizes` [(w, h)] laid out in rows of ceil(sqrt(n)), `gap`
    apart, and the side of the smallest square holding them; of all orders of the rectangles
    (up to MAX_ORDERS of them) the first with the smallest side."""
    n = len(sizes)
    per_row = max(1, math.ceil(math.sqrt(n)))
    orders = itertools.permutations(range(n)) if n <= MAX_ORDERS else [tuple(range(n))]
    best = None
    for order in orders:
        offsets: list = [None] * n
        y = width = 0
        for start in range(0, n, per_row):
            row = order[start:start + per_row]
            x = 0
            for i in row:
                offsets[i] = (x, y)
                x += sizes[i][0] + gap
            width = max(width, x - gap)
            y += max(sizes[i][1] for i in row) + gap
        side = max(width, y - gap, 1)
        if best is None or side < best[1]:
            best = (offsets, side)
    assert best is not None
    return best
