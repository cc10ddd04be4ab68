"""Unwrap at scale: unwrap seconds against the trace of the same mesh, in one run.

    .venv/bin/python -m scripts.bench.bench_unwrap [--quick | --smoke] [--today] [--options] [--out build/bench_unwrap]

The mesh is the Stanford bunny (shared assets) subdivided twice (1.1 M faces; --quick: once,
278 k faces, at 1024² and 16 rays instead of 2048² and 64). One bake of it with --uv xatlas and
no cache gives the unwrap and trace seconds of the same run (the manifest's stage timings);
the ratio unwrap / trace is the figure (target: at most 0.5). --today also times the unwrap as
it was before the split path (one xatlas run, 4096-face pieces, one iteration) on the same mesh
in the same run. --options adds a table of the split path's xatlas options (piece size,
iterations, brute-force packing). Quality beside each unwrap: charts, xatlas's texel
utilization, the UV area used, texel density at the bake resolution relative to the default
(sqrt of UV area per surface area) and its spread over faces (area-weighted p95 / p5; 1 is
uniform), whether two faces' texel centres overlap, and faces left without UV area. The load
average is printed with every figure: the machine may be shared, so compare ratios within one run.
"""

from __future__ import annotations

import json
import os
import tempfile
import time

import numpy as np

from aobake.atlas import uv_double_areas
from aobake.batch import bake_folder
from aobake.config import BakeSettings
from aobake.mesh import from_arrays, load_meshes
from aobake.raster import center_coverage_count
from aobake.unwrap import UnwrapOptions, flat_faces, xatlas_atlas
from scripts.bench import _bench

BUNNY = _bench.BUNNY
TODAY = UnwrapOptions(split_faces=1 << 62)  # the single xatlas run, as before the split path
OPTION_ROWS = [("2048 faces, 0 iterations (default)", UnwrapOptions()),
               ("1024 faces, 0 iterations", UnwrapOptions(split_piece_faces=1024)),
               ("512 faces, 0 iterations", UnwrapOptions(split_piece_faces=512)),
               ("2048 faces, 1 iteration", UnwrapOptions(split_max_iterations=1)),
               ("2048 faces, 0 iterations, brute force", UnwrapOptions(brute_force=True))]


def load() -> str:
    return f"load {os.getloadavg()[0]:.2f}"


def subdivided_bunny(times: int):
    """The bunny subdivided `times` (each 4 faces per face), normals interpolated by trimesh."""
    import trimesh

    bunny = load_meshes([BUNNY])
    v, f = bunny.vertices, bunny.faces
    for _ in range(times):
        v, f = trimesh.remesh.subdivide(v, f)
    normals = trimesh.Trimesh(v, f, process=False).vertex_normals
    return from_arrays(v, f, normals=normals, name=f"bunny-subdivided-{times}")


def quality(mesh, atlas, resolution: int) -> dict:
    """Charts, utilization, density (texels per unit length at `resolution`) and its spread."""
    t = mesh.vertices[mesh.faces]
    area3 = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    uv2 = uv_double_areas(atlas.uv, atlas.faces)
    density = np.sqrt(uv2 / np.maximum(area3, 1e-300)) * resolution
    order = np.argsort(density)
    cdf = np.cumsum(area3[order]) / area3.sum()
    p5, p95 = density[order][np.searchsorted(cdf, [0.05, 0.95])]
    count = center_coverage_count(atlas.uv, atlas.faces, min(resolution, 2048))
    return {"charts": atlas.stats.get("charts"), "texel_utilization": atlas.stats.get("texel_utilization"),
            "uv_area": atlas.utilization(), "density": float(np.sqrt(uv2.sum() / area3.sum()) * resolution),
            "density_p95_p5": float(p95 / max(p5, 1e-300)), "overlapping_texels": int((count > 1).sum()),
            "faces_without_uv_area": int(len(flat_faces(atlas)))}


def timed_unwrap(mesh, resolution: int, options: UnwrapOptions) -> tuple[float, float, object]:
    """(wall seconds, CPU seconds of this process and its children, atlas)."""
    c0, t0 = os.times(), time.perf_counter()
    atlas = xatlas_atlas(mesh, resolution, options=options)
    c1, wall = os.times(), time.perf_counter() - t0
    cpu = (c1.user + c1.system + c1.children_user + c1.children_system) - (c0.user + c0.system + c0.children_user
                                                                            + c0.children_system)
    return wall, cpu, atlas


def row(label: str, wall: float, cpu: float, q: dict, ref_density: float, trace: float) -> str:
    return (f"| {label} | {wall:.1f} | {cpu:.1f} | {wall / trace:.2f} | {q['charts']} | {q['texel_utilization']:.3f} | "
            f"{q['uv_area']:.3f} | {q['density'] / ref_density:.3f} | {q['density_p95_p5']:.2f} | "
            f"{q['overlapping_texels']} | {q['faces_without_uv_area']} | {load()} |")


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="bunny subdivided once, 1024², 16 rays")
    ap.add_argument("--today", action="store_true", help="also time the unwrap before the split path")
    ap.add_argument("--options", action="store_true", help="also the split path's option table")
    ap.add_argument("--no-bake", action="store_true", help="unwraps only (no trace, no ratio)")
    ap.add_argument("--subdivide", type=int, default=None, help="times the bunny is subdivided [2; --quick 1]")
    ap.add_argument("--resolution", type=int, default=None, help="[2048; --quick 1024]")
    ap.add_argument("--samples", type=int, default=None, help="[64; --quick 16]")
    ap.add_argument("--out", default=_bench.out_path("bench_unwrap"))
    args = _bench.parse(ap, {"subdivide": 0, "resolution": 256, "samples": 4})
    _bench.require(BUNNY)
    times, resolution, samples = (1, 1024, 16) if args.quick else (2, 2048, 64)
    times = times if args.subdivide is None else args.subdivide
    resolution = resolution if args.resolution is None else args.resolution
    samples = samples if args.samples is None else args.samples
    mesh = subdivided_bunny(times)
    print(f"{mesh.sources[0]}: {len(mesh.faces)} faces; {os.cpu_count()} cores; {load()}", flush=True)
    report: dict = {"mesh": mesh.sources[0], "faces": int(len(mesh.faces)), "resolution": resolution,
                    "samples": samples}
    trace = float("nan")
    if not args.no_bake:
        settings = BakeSettings(resolution=resolution, samples=samples, uv="xatlas", use_cache=False, quiet=True)
        with tempfile.TemporaryDirectory() as out:
            sec = bake_folder([], out, settings, mesh=mesh).manifest["seconds"]
        unwrap, trace = sec["unwrap"], sec["trace"]
        report["bake"] = {"unwrap": unwrap, "trace": trace, "ratio": unwrap / trace, "load": os.getloadavg()[0]}
        print(f"bake at {resolution}² x {samples}: unwrap {unwrap:.1f} s, trace {trace:.1f} s, unwrap / trace "
              f"{unwrap / trace:.2f}{'' if args.quick else ' (target <= 0.5)'}; {load()}", flush=True)
    print("\n| unwrap | wall s | CPU s | / trace | charts | xatlas util. | UV area | density vs default | "
          "density p95/p5 | overlapping texels | faces without UV area | load |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|", flush=True)
    wall, cpu, atlas = timed_unwrap(mesh, resolution, UnwrapOptions())
    q = quality(mesh, atlas, resolution)
    ref = q["density"]
    report["rows"] = [{"setting": "split (default)", "wall": wall, "cpu": cpu, **q}]
    print(row("split path (default)", wall, cpu, q, ref, trace), flush=True)
    labelled = ([("before the split path", TODAY)] if args.today else []) + (OPTION_ROWS[1:] if args.options else [])
    for label, options in labelled:
        wall, cpu, atlas = timed_unwrap(mesh, resolution, options)
        q = quality(mesh, atlas, resolution)
        report["rows"].append({"setting": label, "wall": wall, "cpu": cpu, **q})
        print(row(label, wall, cpu, q, ref, trace), flush=True)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "bench_unwrap.json"), "w") as f:
        json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
