"""The same work as Dask tasks: batch assets on workers, and tiled bakes whose texels are traced
by many workers.  [edge: dask.distributed, the optional extra `aobake[distributed]`]

Imported only when a command is given --scheduler or --cluster; aobake.cluster connects the
client. dask itself is imported inside the functions that need it, so a missing install is a
BackendUnavailable naming the extra.

Two kinds of task, both plain functions of picklable arguments:

* `batch.process_asset`: one asset of a batch, run as is on a worker. The worker checks the
  build key against the manifest in the shared build folder (up-to-date assets are skipped
  there, without loading the mesh) and writes its outputs atomically (aobake.exchange.atomic).
* `trace_tile`: a contiguous range of one bake's traced points. The mesh is sent once (one
  task's result, fetched once by each worker that needs it), each tile's points once; each
  worker process builds the Embree scene once per mesh (cached by a content hash of the
  geometry) however many tiles it traces. A point's rays
  depend only on (seed, pixel, sample index) and its adaptive rounds on its own counts, so the
  merged sums, and so the maps, equal the single-machine bake's bit for bit.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
import uuid

import numpy as np

from .adaptive import windows
from .batch import Row, process_asset
from .cluster import dask_distributed, host_slots, stop_http
from .embreescene import mesh_key, shared_scene
from .errors import BackendUnavailable, ConfigError
from .maps import PointSums
from .pipeline import bake
from .progress import NULL_PROGRESS
from .trace import TraceStats, trace

log = logging.getLogger("aobake")

def dask_setup(server) -> None:
    """Dask's preload hook: `dask scheduler --preload aobake.distributed` (or `dask worker ...`)
    closes that server's HTTP listener as it starts. `--no-dashboard` alone leaves plain HTTP
    on 0.0.0.0:8787 without authentication (task keys in the logs, the workers, identity)."""
    stop_http(server)


# --- batch --------------------------------------------------------------------------------------

def run_batch(client, assets, build: str, force: bool = False, dry_run: bool = False, echo=print) -> list:
    """batch.run_batch with each asset a Dask task; rows in the order of `assets`.

    A task that raises (beyond the AobakeErrors process_asset turns into rows) or whose workers
    keep dying becomes a failed row too: one asset never stops the others.
    """
    build = os.path.abspath(build)  # workers may run in another folder; the build folder is shared
    token = uuid.uuid4().hex[:8]
    slots = host_slots(client)
    # largest inputs first: the long bakes start early instead of ending the batch on one worker
    futures = [client.submit(batch_asset, a, build, force, dry_run, slots, pure=False, priority=_input_kib(a),
                             key=f"aobake-asset-{a.name}-{token}") for a in assets]
    index = {f.key: i for i, f in enumerate(futures)}
    rows = [None] * len(assets)
    dd = dask_distributed()
    try:
        for future in dd.as_completed(futures):
            i = index[future.key]
            rows[i] = _row_of(future, assets[i], Row)
            echo(_describe(rows[i]))
    finally:
        client.cancel(futures)  # on Ctrl-C, drop the queued assets too
    return rows


def _input_kib(asset) -> int:
    """KiB of an asset's input files (0 for missing files and procedural scenes): a cheap guess
    of how long it bakes."""
    return sum(os.path.getsize(p) // 1024 for p in asset.inputs if os.path.isfile(p))


def batch_asset(asset, build: str, force: bool, dry_run: bool, slots: dict[str, int]):
    """batch.process_asset on a worker; an asset left to all cores (threads = 0) gets this
    task's share of them instead (threads are speed-only: the build key does not change)."""

    if asset.settings.threads == 0:
        asset = dataclasses.replace(asset, settings=asset.settings.replace(threads=task_threads(slots)))
    return process_asset(asset, build, force, dry_run, NULL_PROGRESS, _quiet)


def _row_of(future, asset, Row):
    """The task's row, or a failed row saying what went wrong with the task."""
    if future.status == "finished":
        return future.result()
    if future.status != "error":
        return Row(asset.name, "failed", 0.0, None, f"task {future.status}")
    exc = future.exception()
    return Row(asset.name, "failed", 0.0, None, f"on a worker: {type(exc).__name__}: {exc}")


def _describe(row) -> str:
    if row.status == "failed":
        return f"{row.asset}: failed: {row.reason}"
    why = f" ({row.reason})" if row.reason else ""
    return f"{row.asset}: {row.status}{why}, {row.seconds:.2f} s on a worker"


def _quiet(message: str) -> None:
    """Workers' echo: their messages would go to worker logs; the client reports each row."""


# --- tiled bakes: the client side ---------------------------------------------------------------

def bake_tiled(client, inputs, settings, tiles: int, progress=NULL_PROGRESS, mesh=None):
    """pipeline.bake with the ray tracing split into `tiles` Dask tasks; returns its TextureBake.

    Everything else (load, unwrap, rasterize, the unoccludable-part skip, reduction, dilation,
    runs here, as in a single-machine bake. The result's `extra` (and so the manifest) gains a
    'distributed' entry: tiles, workers, scenes built and per-tile timings.
    """
    if settings.per_vertex:
        raise ConfigError("--tiles splits texel maps; per-vertex bakes are not tiled")
    if settings.method == "gl":
        raise ConfigError("--tiles splits the ray-traced bake; --method gl traces nothing")
    if settings.scene_controls:
        raise ConfigError("--tiles: the scene controls (--occluder, --ground-plane, --ignore-backfaces, "
                          "--self-occlusion, --falloff, --spread-angle) are not traced on Dask tiles yet; "
                          "bake without --tiles")
    tracer = TiledTracer(client, tiles)
    result = bake(inputs, settings, progress, mesh=mesh, trace_fn=tracer)
    result.extra["distributed"] = tracer.info
    return result


def tile_bounds(n: int, tiles: int, row: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Up to `tiles` contiguous, non-empty (start, stop) ranges covering 0..n, sizes within one.

    Contiguous ranges of the pixel-ordered points are bands of the atlas: neighbouring texels
    trace neighbouring rays, which keeps Embree's traversal coherent. With `row` (n,) (each
    point's band of fine-grid rows, ascending), cuts move to the nearest band start: the adaptive
    rule plans a band's points together (aobake.adaptive.windows), so a tile must hold whole bands.
    """
    edges = np.linspace(0, n, min(tiles, n) + 1).round().astype(np.int64)
    if row is not None and n:
        starts = np.r_[0, np.flatnonzero(np.diff(row)) + 1, n]
        nearest = np.clip(np.searchsorted(starts, edges), 1, len(starts) - 1)
        lower, upper = starts[nearest - 1], starts[nearest]
        edges = np.where(edges - lower <= upper - edges, lower, upper)
        edges[0], edges[-1] = 0, n
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


class TiledTracer:
    """A replacement for trace.trace (pipeline's `trace_fn`) that traces tiles on Dask workers.

    info : dict
        Filled by each call: tiles, workers, scenes built, per-tile records (for the manifest).
    """

    def __init__(self, client, tiles: int):
        if tiles < 1:
            raise ConfigError(f"--tiles must be at least 1, got {tiles}")
        self.client, self.tiles = client, tiles
        self.info: dict = {}

    def __call__(self, mesh, texels, settings, progress=NULL_PROGRESS):
        """(PointSums, TraceStats) of every point of `texels`, as trace.trace returns them."""
        n = len(texels)
        clear = np.zeros(n, dtype=np.int64)
        total = np.zeros(n, dtype=np.int64)
        direction = np.zeros((n, 3), dtype=np.float64)
        self.errors: list = [np.zeros(n), np.zeros(n)]  # the nested rule's per-point errors, or None
        t0 = time.perf_counter()
        records = self._run(mesh, texels, settings, progress, clear, total, direction) if n else []
        seconds = time.perf_counter() - t0
        threads = {r["worker"]: r["threads"] for r in records}
        self.info.clear()
        self.info.update({"tiles": len(records), "workers": len(threads),
                          "scenes_built": sum(r["scene_built"] for r in records),
                          "tile_records": records})
        stats = TraceStats(sum(r["rays"] for r in records), seconds, float(sum(r["embree_seconds"] for r in records)),
                           sum(threads.values()), sum(r.get("contact_points", 0) for r in records),
                           predicted_error=self.errors[0], estimated_error=self.errors[1])
        return PointSums(clear, total, direction, texels.normal), stats

    def _run(self, mesh, texels, settings, progress, clear, total, direction) -> list[dict]:
        """Submit the mesh once, each tile's points once, and one trace task per tile; write
        each tile's sums into the arrays.

        Inputs are results of `_hold` tasks, not client.scatter: Dask can recompute them from
        the graph when a worker dies (scattered data lives only on workers, and the active
        memory manager trims broadcast copies down to the workers still waiting on them). Each
        worker fetches the mesh once, however many tiles it traces. The points are holds of
        their own, spread over the workers, so that tiles go where their points are rather than
        all to the one worker that holds the mesh.
        """
        dd = dask_distributed()
        bounds = tile_bounds(len(texels), self.tiles, windows(texels.pixel, texels.resolution * texels.supersample)[1])
        key = mesh_key(mesh)
        slots = host_slots(self.client)
        token = uuid.uuid4().hex[:8]
        submit = self.client.submit
        mesh_f = submit(_hold, mesh, pure=False, key=f"aobake-mesh-{token}")
        points = [submit(_hold, texels.subset(slice(a, b)), pure=False, key=f"aobake-points-{token}-{i}")
                  for i, (a, b) in enumerate(bounds)]
        futures = [submit(trace_tile, key, mesh_f, p, settings, slots, pure=False, key=f"aobake-tile-{token}-{i}")
                   for i, p in enumerate(points)]
        index = {f.key: i for i, f in enumerate(futures)}
        records: list[dict] = [{} for _ in bounds]
        progress.start("trace", len(texels), unit="points")
        try:
            for future in dd.as_completed(futures):
                i = index[future.key]
                a, b = bounds[i]
                out = _tile_result(future, dd)
                clear[a:b], total[a:b], direction[a:b] = out.pop("clear"), out.pop("total"), out.pop("direction")
                for j, e in enumerate((out.pop("predicted_error"), out.pop("estimated_error"))):
                    if e is None or self.errors[j] is None:
                        self.errors[j] = None
                    else:
                        self.errors[j][a:b] = e
                records[i] = dict(out, key=future.key, start=a, stop=b)
                self.client.cancel([points[i]])  # traced: its points need not stay in a worker's memory
                progress.advance(b - a)
        finally:
            self.client.cancel(futures + points + [mesh_f])  # frees the workers' copies; on Ctrl-C, the queue
        progress.finish()
        return records


def _tile_result(future, dd) -> dict:
    """A tile's result; a tile that fails fails the bake (its maps would be wrong): an error of
    the cluster (workers that kept dying, a cancelled task) is a BackendUnavailable, an error of
    the tile's own code is raised as it is."""
    from concurrent.futures import CancelledError

    try:
        return future.result()
    except (dd.KilledWorker, CancelledError) as exc:
        raise BackendUnavailable(f"tile {future.key}: the cluster could not trace it ({type(exc).__name__}: "
                                 f"{exc})") from exc


def _hold(value):
    """A task whose result is its argument: data in the graph that Dask can recompute."""
    return value


# --- tiled bakes: the worker side ---------------------------------------------------------------

def task_threads(slots: dict[str, int]) -> int:
    """Trace threads for one task: this host's cores shared among the Dask threads on it, so
    that tasks running side by side do not oversubscribe the cores."""
    from distributed import get_worker
    from distributed.comm import get_address_host

    host = get_address_host(get_worker().address)
    return max(1, (os.cpu_count() or 1) // max(1, slots.get(host, 1)))


def trace_tile(key: str, mesh, texels, settings, slots: dict[str, int]) -> dict:
    """Trace the m points of one tile, `texels`, on this worker (scene by mesh `key`).

    Returns a dict: clear (m,) int64, total (m,) int64, direction (m, 3) float64 (the
    PointSums of the tile), predicted_error and estimated_error ((m,) float64 or None: the
    adaptive rule's, aobake.trace.TraceStats), and worker, threads, scene_built, seconds,
    embree_seconds, rays.
    """
    from distributed import get_worker


    t0 = time.perf_counter()
    scene, built = shared_scene(mesh, key=key)  # this process's, built on first use
    threads = settings.threads or task_threads(slots)  # threads never change the result
    sums, stats = trace(mesh, texels, settings.replace(threads=threads), scene=scene)
    return {"clear": sums.clear, "total": sums.total, "direction": sums.direction,
            "predicted_error": stats.predicted_error, "estimated_error": stats.estimated_error,
            "worker": get_worker().address, "threads": threads, "scene_built": built,
            "seconds": round(time.perf_counter() - t0, 4), "embree_seconds": round(stats.embree_seconds, 4),
            "rays": stats.rays, "contact_points": stats.contact_points}
