"""Texture sets against one set: trace time for the same rays, and peak memory.

    .venv/bin/python -m scripts.bench.bench_texture_sets [--smoke] [--triangles 100000]
        [--materials 6] [--resolution 2048] [--samples 8] [--out build/bench_texture_sets.json]

The asset: `materials` height-field patches side by side (about `triangles` in all), each its own
material filling TEXCOORD_0's [0, 1]^2, so `--texture-sets auto` bakes one set per material at
R². The baseline is the same geometry with each material's UVs moved into its own R-texel cell
of one (3 R)² atlas (cells on whole texels, so the covered texels, and rays, are the same) baked
as one set. Each bake runs in a forked child that reports its peak RSS. Reported: trace seconds
(sum over sets vs the one set), their ratio (the issue asks <= 1.2), whole-bake seconds, peak RSS
of each, and `uptime` (the machine is shared: compare ratios, not seconds).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import resource
import subprocess
import tempfile
import time

import numpy as np

from aobake.batch import bake_folder
from aobake.config import BakeSettings
from scripts.bench import _bench

GRID_COLUMNS = 3  # the baseline atlas: a 3 x 3 grid of cells, one per material (up to 9)


def patch(k: int, n: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A bumpy (n + 1)² height-field patch k (2n² triangles), x offset 2.2 k: (positions, faces, uv)."""
    s = np.linspace(0, 1, n + 1)
    x, z = np.meshgrid(s, s)
    bumps = sum(0.05 * np.sin(2 * np.pi * (a * x + b * z) + c) for a, b, c in rng.uniform(1, 6, (4, 3)))
    positions = np.column_stack([x.ravel() * 2 + 2.2 * k, bumps.ravel(), z.ravel() * 2])
    i = np.arange(n)
    r, c = np.meshgrid(i, i, indexing="ij")
    v0 = (r * (n + 1) + c).ravel()
    faces = np.concatenate([np.column_stack([v0, v0 + n + 1, v0 + 1]),
                            np.column_stack([v0 + 1, v0 + n + 1, v0 + n + 2])])
    return positions, faces, np.column_stack([x.ravel(), z.ravel()])


def write_asset(path: str, patches, cells: bool) -> None:
    """A GLB of the patches, one primitive and material each; `cells`: UVs in their grid cells."""
    import pygltflib

    blob = bytearray()
    doc = pygltflib.GLTF2(scene=0, scenes=[pygltflib.Scene(nodes=[0])], nodes=[pygltflib.Node(mesh=0)],
                          materials=[pygltflib.Material(name=f"mat{k}") for k in range(len(patches))])

    def accessor(array, target, kind):
        data = np.ascontiguousarray(array).tobytes()
        blob.extend(b"\0" * (-len(blob) % 4))
        doc.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data),
                                                    target=target))
        blob.extend(data)
        extra = {"min": array.min(0).tolist(), "max": array.max(0).tolist()} if kind == "VEC3" else {}
        doc.accessors.append(pygltflib.Accessor(bufferView=len(doc.bufferViews) - 1, componentType=5126 if
                                                array.dtype == np.float32 else 5125, count=len(array), type=kind,
                                                **extra))
        return len(doc.accessors) - 1

    prims = []
    for k, (p, f, uv) in enumerate(patches):
        if cells:
            uv = (uv + [k % GRID_COLUMNS, k // GRID_COLUMNS]) / GRID_COLUMNS
        gl_uv = np.column_stack([uv[:, 0], 1 - uv[:, 1]]).astype(np.float32)
        attrs = pygltflib.Attributes(POSITION=accessor(p.astype(np.float32), 34962, "VEC3"),
                                     TEXCOORD_0=accessor(gl_uv, 34962, "VEC2"))
        prims.append(pygltflib.Primitive(attributes=attrs, indices=accessor(f.reshape(-1).astype(np.uint32), 34963,
                                                                            "SCALAR"), material=k))
    doc.meshes = [pygltflib.Mesh(primitives=prims)]
    doc.buffers = [pygltflib.Buffer(byteLength=len(blob))]
    doc.set_binary_blob(bytes(blob))
    doc.save_binary(path)


def _child(send, path, out, settings) -> None:
    t0 = time.perf_counter()
    result = bake_folder([path], out, settings).bake
    parts = list(result.sets.values()) or [result]
    rays = sum(int(r.info.get("rays", 0)) for r in parts)
    send.send({"seconds": time.perf_counter() - t0, "trace_seconds": sum(r.seconds.get("trace", 0.0) for r in parts),
               "rays": rays, "sets": len(result.sets) or 1, "peak_rss_mib": resource.getrusage(
                   resource.RUSAGE_SELF).ru_maxrss / 1024})


def run(path: str, out: str, settings: BakeSettings) -> dict:
    """One bake in a forked child (its own peak RSS); its figures."""
    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(send, path, out, settings))
    child.start()
    send.close()  # the child's end only: a child that dies then ends recv() instead of hanging it
    try:
        figures = receive.recv()
    except EOFError:
        child.join()
        raise SystemExit(f"the bake of {path} died (exit code {child.exitcode})") from None
    child.join()
    return figures


def main(argv=None) -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("--triangles", type=int, default=100_000)
    ap.add_argument("--materials", type=int, default=6)
    ap.add_argument("--resolution", type=int, default=2048)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--out", default=_bench.out_path("bench_texture_sets.json"))
    args = _bench.parse(ap, {"triangles": 2000, "materials": 3, "resolution": 64, "samples": 4}, argv)
    assert 2 <= args.materials <= GRID_COLUMNS**2
    n = max(2, int(np.sqrt(args.triangles / args.materials / 2)))
    rng = np.random.default_rng(0)
    patches = [patch(k, n, rng) for k in range(args.materials)]
    common = dict(samples=args.samples, quiet=True, use_cache=False, padding=2)
    with tempfile.TemporaryDirectory() as tmp:
        sets_glb, one_glb = os.path.join(tmp, "sets.glb"), os.path.join(tmp, "one.glb")
        write_asset(sets_glb, patches, cells=False)
        write_asset(one_glb, patches, cells=True)
        one = run(one_glb, os.path.join(tmp, "one"), BakeSettings(resolution=GRID_COLUMNS * args.resolution,
                                                                 uv="keep", texture_sets="single", **common))
        sets = run(sets_glb, os.path.join(tmp, "sets"), BakeSettings(resolution=args.resolution,
                                                                    texture_sets="material", **common))
    report = {"triangles": int(args.materials * 2 * n * n), "materials": args.materials,
              "resolution": args.resolution, "samples": args.samples, "sets": sets, "one_set": one,
              "trace_ratio": sets["trace_seconds"] / max(one["trace_seconds"], 1e-9),
              "rays_ratio": sets["rays"] / max(one["rays"], 1),
              "uptime": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip(),
              "machine": _bench.machine()}
    print(f"{report['triangles']} triangles, {args.materials} materials, {args.resolution}² per set, "
          f"{args.samples} samples; load: {report['uptime']}")
    print("| bake | rays | trace s | bake s | peak RSS MiB |\n|---|---|---|---|---|")
    for label, f in ((f"{args.materials} sets", sets), (f"one set {GRID_COLUMNS * args.resolution}²", one)):
        print(f"| {label} | {f['rays']} | {f['trace_seconds']:.2f} | {f['seconds']:.2f} | {f['peak_rss_mib']:.0f} |")
    print(f"trace ratio (sets / one) {report['trace_ratio']:.3f}, rays ratio {report['rays_ratio']:.4f}")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
