"""Speed-up of Dask workers on one machine: a tiled bake of the shared bunny and a batch.

Every configuration bakes the same thing; the rows differ only in how the work is spread:

* `untiled -jT`: the single-machine bake, T trace threads (the baseline a farm must beat);
* `local:N -jT`: a LocalCluster of N worker processes, T trace threads per task.

`local:1 -j1` against `local:2 -j1` is the speed-up of 2 workers over 1 with one core each, the
situation of a farm of one-core machines; `-j0` rows let each task share its host's cores
(aobake's default), so on one machine they show the overhead of Dask over threads, not a gain.
The tiled rows also check that their maps equal the untiled bake's, bit for bit.

    .venv/bin/python -m scripts.bench.bench_distributed [--resolution 512] [--samples 128] [--tiles 8]

Prints a table and writes build/bench/distributed.json with the machine, versions, settings and
the load average around each run (other processes on the machine slow every row alike only
when the load is steady: rerun when it is not).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from functools import partial

import numpy as np

from aobake import cluster
from aobake import distributed as ad
from aobake.batch import bake_folder, run_batch
from aobake.config import BakeSettings
from aobake.exchange.bakedir import write_bake
from aobake.exchange.configfile import AssetConfig
from aobake.exchange.manifest import versions
from scripts.bench import _bench

MESHES = _bench.MESHES


def quiet(message: str) -> None:
    """Batch echo: the table says it all."""


def load1() -> float:
    return os.getloadavg()[0]


REPEAT = [2]  # runs per row (--repeat); the fastest counts: other work on the machine only slows runs down


def timed(fn):
    """(result of the fastest run, its seconds, load average before the first run, after the last)."""
    before = load1()
    best = None
    for _ in range(REPEAT[0]):
        t0 = time.perf_counter()
        out = fn()
        seconds = time.perf_counter() - t0
        if best is None or seconds < best[1]:
            best = (out, seconds)
    return best[0], best[1], before, load1()


def tiled_rows(args, out: str) -> list[dict]:

    rows, ref = [], None
    mesh = os.path.join(MESHES, args.mesh)
    base = BakeSettings(resolution=args.resolution, samples=args.samples, name="bunny", quiet=True, seed=1)
    bake_folder([mesh], os.path.join(out, "warm"), base.replace(samples=1))  # fills the atlas cache for all rows
    for threads in (1, 0):
        s = base.replace(threads=threads)
        result, seconds, l0, l1 = timed(partial(bake_folder, [mesh], os.path.join(out, f"untiled-j{threads}"), s))
        ref = ref or result
        rows.append(row("tiled bake", f"untiled -j{threads}", seconds, result.manifest, l0, l1, True))
    for workers in args.workers:
        with cluster.connect(cluster=f"local:{workers}") as client:
            warm_up(client, workers, out)
            for threads in (1, 0):
                s = base.replace(threads=threads)
                folder = os.path.join(out, f"local{workers}-j{threads}")
                job = partial(tiled_bake, client, folder, mesh, s, args.tiles)
                result, seconds, l0, l1 = timed(job)
                same = all(np.array_equal(getattr(ref.bake.maps, f), getattr(result.bake.maps, f))
                           for f in ("F", "B", "stderr", "coverage"))
                rows.append(row("tiled bake", f"local:{workers} -j{threads}", seconds, result.manifest, l0, l1,
                                same))
    return rows


def tiled_bake(client, folder: str, mesh: str, settings, tiles: int):
    return write_bake(folder, ad.bake_tiled(client, [mesh], settings, tiles))


def warm_up(client, workers: int, out: str) -> None:
    """Wait for the workers and let each import aobake and Embree (a one-off per process, not
    per bake) by a tiny tiled bake of another mesh, so the bunny's scene is still built in the
    timed run, once per worker, as in any bake."""
    from aobake.scenes import demo_scene

    client.wait_for_workers(workers)
    tiny = BakeSettings(resolution=32, samples=4, padding=1, quiet=True, name="warm")
    ad.bake_tiled(client, [], tiny, 4 * workers, mesh=demo_scene())


def row(job, config, seconds, manifest, l0, l1, same, assets=None) -> dict:
    trace = manifest["seconds"]["trace"] if manifest else None
    out = {"job": job, "config": config, "seconds": round(seconds, 3), "trace_seconds": trace,
           "load_before": round(l0, 2), "load_after": round(l1, 2), "maps_equal_untiled": same}
    if assets is not None:
        out["asset_seconds"] = assets
    return out


def asset_seconds(rows) -> dict:
    """Each asset's own bake time (batch rows); a failed asset would make the timing meaningless."""
    failed = [r.asset for r in rows if r.status != "baked"]
    if failed:
        sys.exit(f"batch: not baked: {', '.join(failed)}")
    return {r.asset: round(r.seconds, 3) for r in rows}


def batch_assets(args, threads: int) -> list[AssetConfig]:
    s = BakeSettings(resolution=args.batch_resolution, samples=args.batch_samples, quiet=True, threads=threads)
    return [AssetConfig(os.path.splitext(m)[0], (os.path.join(MESHES, m),), None,
                        s.replace(name=os.path.splitext(m)[0]), "bench") for m in args.batch_meshes.split(",")]


def batch_rows(args, out: str) -> list[dict]:

    run_batch(batch_assets(args, 0), os.path.join(out, "warm"), echo=quiet)  # fills the atlas cache for all rows
    tiny = BakeSettings(resolution=32, samples=4, padding=1, quiet=True)
    warm = [AssetConfig(f"warm{i}", (), "demo", tiny.replace(name=f"warm{i}"), "bench") for i in range(4)]
    rows = []
    for threads in (1, 0):
        done, seconds, l0, l1 = timed(partial(run_batch, batch_assets(args, threads), os.path.join(out, "b"),
                                              force=True, echo=quiet))
        rows.append(row("batch", f"sequential -j{threads}", seconds, None, l0, l1, None, asset_seconds(done)))
    for workers in args.workers:
        with cluster.connect(cluster=f"local:{workers}") as client:
            warm_up(client, workers, out)
            # the batch's own imports (trimesh, xatlas, OpenImageIO) are paid once per worker process
            ad.run_batch(client, warm, os.path.join(out, "warm-batch"), force=True, echo=quiet)
            for threads in (1, 0):
                done, seconds, l0, l1 = timed(partial(ad.run_batch, client, batch_assets(args, threads),
                                                      os.path.join(out, "b"), force=True, echo=quiet))
                rows.append(row("batch", f"local:{workers} -j{threads}", seconds, None, l0, l1, None,
                                asset_seconds(done)))
    return rows


def speedups(rows: list[dict]) -> dict:
    """2 workers over 1, one core each (-j1), and with the cores shared (-j0), per job."""
    out = {}
    for measure in ("seconds", "trace_seconds"):
        by = {(r["job"], r["config"]): r[measure] for r in rows}
        for job in ("tiled bake", "batch"):
            for t in (1, 0):
                one, two = by.get((job, f"local:1 -j{t}")), by.get((job, f"local:2 -j{t}"))
                if one and two:
                    out[f"{job} -j{t}, {'whole bake' if measure == 'seconds' else 'trace stage'}"] = round(one / two, 3)
    return out


def main() -> None:
    p = _bench.parser(__doc__)
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--samples", type=int, default=128)
    p.add_argument("--tiles", type=int, default=8)
    p.add_argument("--batch-resolution", type=int, default=512)
    p.add_argument("--batch-samples", type=int, default=64)
    p.add_argument("--repeat", type=int, default=2, help="runs per row; the fastest is reported")
    p.add_argument("--skip-batch", action="store_true")
    p.add_argument("--mesh", default="stanford-bunny.obj", help="the shared mesh of the tiled bake")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="LocalCluster sizes, one row set each")
    p.add_argument("--batch-meshes", default="spot.obj,fandisk.obj,teapot.obj,stanford-bunny.obj")
    p.add_argument("--json", default=_bench.out_path("bench", "distributed.json"))
    args = _bench.parse(p, {"resolution": 32, "samples": 4, "tiles": 2, "batch_resolution": 32, "batch_samples": 4,
                            "repeat": 1, "mesh": "spot.obj", "batch_meshes": "spot.obj",
                            "workers": [2]})
    REPEAT[0] = max(1, args.repeat)
    _bench.require(*(os.path.join(MESHES, m) for m in [args.mesh, *args.batch_meshes.split(",")]))
    out = tempfile.mkdtemp(prefix="aobake-bench-dist-")
    try:
        rows = tiled_rows(args, out) + ([] if args.skip_batch else batch_rows(args, out))
    finally:
        shutil.rmtree(out, ignore_errors=True)
    print(f"{'job':<11} {'config':<14} {'seconds':>8} {'trace s':>8} {'load':>11}  equal")
    for r in rows:
        trace = f"{r['trace_seconds']:.2f}" if r["trace_seconds"] is not None else "-"
        eq = {True: "yes", False: "NO", None: "-"}[r["maps_equal_untiled"]]
        print(f"{r['job']:<11} {r['config']:<14} {r['seconds']:8.2f} {trace:>8} "
              f"{r['load_before']:5.2f}>{r['load_after']:<5.2f}  {eq}")
    ups = speedups(rows)
    for k, v in ups.items():
        print(f"speed-up of local:2 over local:1, {k}: {v:.2f}x")
    report = {"machine": _bench.machine(),
              "versions": dict(versions(), dask=_version("dask"), distributed=_version("distributed")),
              "settings": vars(args), "rows": rows, "speedups": ups}
    os.makedirs(os.path.dirname(args.json), exist_ok=True)
    with open(args.json, "w", encoding="utf-8") as f:
        json.dump(report, f, indent=2)
    print(os.path.relpath(args.json))


def _version(name: str):
    from importlib.metadata import version

    return version(name)


if __name__ == "__main__":
    main()
