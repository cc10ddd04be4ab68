"""Build a mesh's Embree scene and find its unoccludable faces while other stages run.  [edge]

At small sizes the fixed costs of a trace rival the rays: for the Stanford bunny (69k
triangles) embreex's TriangleMesh copy and the BVH commit take about 0.07 s and the convexity
test of aobake.skip (its vertex weld) 0.05 s, against 0.33 s of rays for 256² x 256 rays.
Neither depends on the atlas, so bake() starts them in a background thread as soon as the
mesh is loaded, and they overlap the unwrap and the rasterization (embreex releases the GIL
while it builds; numpy does in its large loops). trace() and trace_points() take the results
when they are for the same mesh object, and wait for them if they are not ready yet.

One slot: a new prefetch replaces the last, so nothing accumulates in a long batch.
"""

from __future__ import annotations

import math
import threading
import time
from concurrent.futures import Future

import numpy as np

_lock = threading.Lock()
_slot: dict = {}  # {"mesh", "max_distance", "scene": Future, "free": Future, "seconds"}


def start(mesh, max_distance: float = math.inf) -> None:
    """Begin building mesh's OcclusionScene (committed) and its unoccludable-face mask."""
    scene_f, free_f = Future(), Future()
    entry = {"mesh": mesh, "max_distance": max_distance, "scene": scene_f, "free": free_f, "seconds": None}

    def job():
        from .skip import unoccludable_faces
        from .trace import OcclusionScene

        t0 = time.perf_counter()
        for fut, make in ((scene_f, lambda: _committed(OcclusionScene(mesh))),
                          (free_f, lambda: unoccludable_faces(mesh, max_distance))):
            try:
                fut.set_result(make())
            except BaseException as exc:  # surfaced where the result is taken
                fut.set_exception(exc)
        entry["seconds"] = _last_seconds[0] = time.perf_counter() - t0

    with _lock:
        _slot.clear()
        _slot.update(entry)
    threading.Thread(target=job, name="aobake-prefetch", daemon=True).start()


def _committed(scene):
    """Embree commits the BVH on the first run(): do it here, off the critical path."""
    one = np.zeros((1, 3), dtype=np.float32)
    scene.unoccluded(one, np.array([[0.0, 0.0, 1.0]], dtype=np.float32), math.inf)
    return scene


def scene_for(mesh):
    """The prefetched OcclusionScene of this very mesh object, or None."""
    with _lock:
        fut = _slot.get("scene") if _slot.get("mesh") is mesh else None
    return fut.result() if fut is not None else None


def free_faces_for(mesh, max_distance: float):
    """The prefetched unoccludable-face mask of this mesh and max_distance, or None."""
    with _lock:
        same = _slot.get("mesh") is mesh and _slot.get("max_distance") == max_distance
        fut = _slot.get("free") if same else None
    return fut.result() if fut is not None else None


_last_seconds: list = [None]


def last_seconds():
    """Seconds the last finished prefetch took in its thread (None before any)."""
    return _last_seconds[0]


def release(mesh) -> None:
    """Forget the prefetch of this mesh (its scene memory goes with the last reference)."""
    with _lock:
        if _slot.get("mesh") is mesh:
            _slot.clear()
