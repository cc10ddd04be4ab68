"""Peak resident memory of a large bake (default: the shared bunny at 4096², 256 samples).

    .venv/bin/python -m scripts.bench.bench_memory [MESH] [--resolution 4096] [--samples 256]

The trace is chunked (aobake.trace.RAYS_PER_CHUNK rays at a time), so memory is the texel
set-up and the maps, not the rays: about 160 bytes per texel of the fine grid.
"""

from __future__ import annotations

import json
import os
import resource
import tempfile
import time

from aobake.batch import bake_folder
from aobake.config import BakeSettings, estimated_bytes
from scripts.bench import _bench

BUNNY = _bench.BUNNY


def main() -> None:
    ap = _bench.parser(__doc__)
    ap.add_argument("mesh", nargs="?", default=BUNNY)
    ap.add_argument("--resolution", type=int, default=4096)
    ap.add_argument("--samples", type=int, default=256)
    args = _bench.parse(ap, {"mesh": os.path.join(_bench.MESHES, "spot.obj"), "resolution": 128, "samples": 8})
    _bench.require(args.mesh)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        settings = BakeSettings(resolution=args.resolution, samples=args.samples, quiet=True)
        result = bake_folder([args.mesh], out, settings)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    rays = result.manifest["counts"]["rays"]
    print(json.dumps({"mesh": os.path.basename(args.mesh), "resolution": args.resolution, "samples": args.samples,
                      "rays": rays, "all_rays_would_need_gib": rays * 28 / 2**30,
                      "estimated_gib": estimated_bytes(args.resolution) / 2**30, "peak_rss_gib": peak,
                      "wall_seconds": time.perf_counter() - t0, "seconds": result.manifest["seconds"]}, indent=1))


if __name__ == "__main__":
    main()
