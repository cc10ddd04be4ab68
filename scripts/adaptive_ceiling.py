"""How much any per-texel adaptive rule could save over fixed Sobol, at best.

    .venv/bin/python scripts/adaptive_ceiling.py [MESH] [--resolution 256]

Adaptive rounds continue each texel's Sobol sequence, so a texel stopped at n rays holds exactly
the fixed n-ray bake's value. From fixed bakes at 32 ... 512 rays and an 8192-ray reference,
each texel's error constant c_i is fitted as the mean of e_i(n)^2 n^(2a) (a = 0.8, Sobol's
measured rate); with the c_i known exactly, the allocation n_i ~ c_i^(1/(2a+1)) minimises the
rays for a given RMSE, and saves mean(c)^(1/2a) / mean(c^(1/(2a+1)))^((2a+1)/2a) over a fixed
count. (Fitting c_i from one noisy error per count overstates their spread, so this errs high.)
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from aobake.config import BakeSettings  # noqa: E402
from aobake.mesh import load_meshes  # noqa: E402
from aobake.pipeline import atlas_cache, trace_points, unwrap_options  # noqa: E402
from aobake.progress import NULL_PROGRESS  # noqa: E402
from aobake.raster import rasterize  # noqa: E402
from aobake.unwrap import make_atlas  # noqa: E402

MESH = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "assets", "meshes", "stanford-bunny.obj")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mesh", nargs="?", default=MESH)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--rate", type=float, default=0.8)
    args = ap.parse_args()
    mesh = load_meshes([args.mesh])
    settings = BakeSettings(resolution=args.resolution, quiet=True)
    atlas = make_atlas(mesh, "auto", args.resolution, NULL_PROGRESS, unwrap_options(settings), atlas_cache(settings))
    texels = rasterize(mesh, atlas, args.resolution)
    ref, _, _ = trace_points(mesh, texels, settings.replace(samples=8192, seed=987654321))
    F_ref = ref.clear / ref.total
    a = args.rate
    c = 0.0
    counts = (32, 64, 128, 256, 512)
    for n in counts:
        sums, _, _ = trace_points(mesh, texels, settings.replace(samples=n))
        e2 = (sums.clear / sums.total - F_ref) ** 2
        print(f"fixed Sobol {n:4d} rays: RMSE {np.sqrt(e2.mean()):.4f}")
        c = c + e2 * n ** (2 * a) / len(counts)
    gain = np.mean(c) ** (1 / (2 * a)) / np.mean(c ** (1 / (2 * a + 1))) ** ((2 * a + 1) / (2 * a))
    print(f"best possible per-texel allocation: {gain:.2f}x fewer rays than a fixed count at equal RMSE")


if __name__ == "__main__":
    main()
