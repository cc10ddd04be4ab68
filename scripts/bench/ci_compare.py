"""CI check: RT and GL bakes must agree within thresholds derived from the two estimators.

    .venv/bin/python -m scripts.bench.ci_compare [--out build/compare] [--resolution 128]
        [--samples 256] [--lights 256] [--scenes demo spot fandisk]

For each scene (the procedural demo scene; the shared spot and fandisk when ../shared/assets is
there): `aobake.pipeline.bake` with method 'both' writes NAME_ao.exr and NAME_gl_ao.exr; a
second RT and a second GL bake of the same texels with another seed measure each estimator's
noise; `aobake.gl.bake.shadow_band` bounds the shadow map's own error; and
`aobake.compare.agreement_thresholds` (its docstring has the derivation) turns them into
--max-f-mae, --max-f-p99 and --max-b-angle-deg for `aobake compare`, run as a command on the
written files. Exit status 1 when any scene disagrees, 2 on bad input; JSON and heat maps land
in --out.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from aobake.config import BakeSettings
from aobake.crosscheck import agreement_thresholds
from scripts.bench import _bench

ROOT = _bench.ROOT

MESHES = _bench.MESHES
SCENES = ("demo", "spot", "fandisk")


def texel_map(texels, values: np.ndarray) -> np.ndarray:
    """(R, R) mean of per-point values over each output texel (0 in the gutter)."""
    size = texels.resolution * texels.resolution
    total = np.bincount(texels.texel, weights=values, minlength=size)
    count = np.bincount(texels.texel, minlength=size)
    return np.divide(total, count, out=np.zeros(size), where=count > 0).reshape(texels.resolution, -1)


def agreement(result, settings: BakeSettings, seed2: int = 1) -> dict:
    """Thresholds for result.maps (RT) against result.gl_maps (GL) of a method='both' bake."""
    from aobake.crosscheck import shadow_band
    from aobake.gl.bake import compute_gl_maps
    from aobake.pipeline import compute_rt_maps

    other = settings.replace(seed=settings.seed + seed2)
    rt2, _ = compute_rt_maps(result.mesh, result.texels, other)
    gl2, _ = compute_gl_maps(result.mesh, result.texels, other)
    band = texel_map(result.texels, shadow_band(result.mesh, result.texels, settings))
    # the pipeline's maps are dilated: compare covered texels only, which dilation leaves alone
    return agreement_thresholds(result.maps, rt2, result.gl_maps, gl2, band, settings.weighting)


def scene_inputs(name: str):
    """(inputs, mesh or None) for pipeline.bake; None when a shared asset is absent."""
    if name == "demo":
        from aobake.scenes import demo_scene

        return [], demo_scene()
    path = name if os.path.exists(name) else os.path.join(MESHES, f"{name}.obj")
    return ([path], None) if os.path.exists(path) else None


def run_scene(name: str, args) -> dict:
    from aobake.batch import bake_folder

    inputs = scene_inputs(name)
    if inputs is None:
        print(f"{name}: skipped, {name}.obj not in {MESHES}")
        return {"scene": name, "skipped": True}
    outdir = os.path.join(args.out, name)  # the comparison's files; the bake folder inside it is only the bake's
    settings = BakeSettings(resolution=args.resolution, samples=args.samples, lights=args.lights,
                            shadow_resolution=args.shadow_resolution, method="both", name=name, quiet=True)
    result = bake_folder(inputs[0], os.path.join(outdir, "bake"), settings, mesh=inputs[1])
    limits = agreement(result.bake, settings)
    cmd = [sys.executable, "-m", "aobake.cli", "compare", result.files["ao_exr"], result.files["gl_ao_exr"],
           "--json", os.path.join(outdir, f"{name}_compare.json"),
           "--heatmap", os.path.join(outdir, f"{name}_dF.png"),
           "--max-f-mae", f"{limits['max_f_mae']:.6g}", "--max-f-p99", f"{limits['max_f_p99']:.6g}",
           "--max-b-angle-deg", f"{limits['max_b_angle_deg']:.6g}"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    print(f"{name}: thresholds F MAE {limits['max_f_mae']:.4f}, F p99 {limits['max_f_p99']:.4f}, "
          f"B median {limits['max_b_angle_deg']:.2f} deg  (exit {done.returncode})")
    print(done.stdout.rstrip())
    if done.stderr.strip():
        print(done.stderr.rstrip())
    return {"scene": name, "exit": done.returncode, "thresholds": limits}


def main() -> int:
    ap = _bench.parser(__doc__)
    ap.add_argument("--out", default=_bench.out_path("compare"))
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--lights", type=int, default=256)
    ap.add_argument("--shadow-resolution", type=int, default=2048)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    args = _bench.parse(ap, {"resolution": 32, "samples": 32, "lights": 32, "shadow_resolution": 512,
                             "scenes": ["demo", "spot"]})
    _bench.require_gl()
    rows = [run_scene(s, args) for s in args.scenes]
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump({"settings": vars(args), "scenes": rows}, f, indent=2)
    codes = [r["exit"] for r in rows if not r.get("skipped")]
    return 2 if 2 in codes else (1 if any(codes) else 0)


if __name__ == "__main__":
    sys.exit(main())
