"""Output identity check for behaviour-neutral changes: sha256 of every output of a fixed set of runs.

    .venv/bin/python scripts/dev/identity.py record OUT.json [--work DIR]
    .venv/bin/python scripts/dev/identity.py check OUT.json [--work DIR]

Runs, through the command line only (so it survives any internal restructuring):
  - `aobake demo` as `make demo` runs it;
  - `aobake bake` of spot, fandisk and the Stanford bunny at 256² (64 rays);
  - `aobake bake-anim` of the Fox with `-k 3` at 128²;
  - `aobake shade --reference` and `aobake preview` of the spot bake.

Every file written is hashed. JSON files are hashed after dropping the fields that time the run
(any key containing "second", "per_light_ms", "rate", "cpu_" or "speedup", and the environment's
`versions`), so only what a bake decides is compared. `check` compares against a recorded file and
exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
ASSETS = os.path.join(ROOT, "..", "shared", "assets")
TIMING_KEYS = ("second", "per_light_ms", "rate", "cpu_", "speedup")


def runs(work: str) -> list[list[str]]:
    """The command lines whose outputs are compared (arguments after `aobake`)."""
    mesh = os.path.join(ASSETS, "meshes")
    common = ["-r", "256", "-s", "64", "--no-cache", "-q"]
    spot = os.path.join(work, "spot")
    return [
        ["demo", "-o", os.path.join(work, "demo"), "--resolution", "512", "--samples", "128", "--no-cache"],
        ["bake", os.path.join(mesh, "spot.obj"), "-o", spot, *common],
        ["bake", os.path.join(mesh, "fandisk.obj"), "-o", os.path.join(work, "fandisk"), *common],
        ["bake", os.path.join(mesh, "stanford-bunny.obj"), "-o", os.path.join(work, "bunny"), *common],
        ["bake-anim", os.path.join(ASSETS, "animated", "Fox.glb"), "-o", os.path.join(work, "fox"), "-k", "3",
         "-r", "128", "-s", "32", "--no-cache", "-q"],
        ["shade", os.path.join(spot, "spot_ao.exr"), "--env", os.path.join(ASSETS, "envmaps", "venice_sunset_1k.hdr"),
         "-o", os.path.join(work, "shade", "lit.exr"), "--png", os.path.join(work, "shade", "lit.png"),
         "--reference", "--reference-texels", "512", "--reference-samples", "256", "-q"],
        ["preview", spot, "-o", os.path.join(work, "preview", "sheet.png"),
         "--env", os.path.join(ASSETS, "envmaps", "studio_small_03_1k.hdr"), "-q"],
    ]


def strip_timing(value):
    """The JSON value without fields that measure the run rather than decide the bake."""
    if isinstance(value, dict):
        return {k: strip_timing(v) for k, v in value.items()
                if k != "versions" and not any(t in k for t in TIMING_KEYS)}
    if isinstance(value, list):
        return [strip_timing(v) for v in value]
    return value


def file_hash(path: str) -> str:
    with open(path, "rb") as f:
        data = f.read()
    if path.endswith(".json"):
        data = json.dumps(strip_timing(json.loads(data)), sort_keys=True).encode()
    return hashlib.sha256(data).hexdigest()


def run_all(work: str) -> dict:
    shutil.rmtree(work, ignore_errors=True)
    for sub in ("shade", "preview"):  # these commands write into an existing folder
        os.makedirs(os.path.join(work, sub))
    env = dict(os.environ, AOBAKE_PROGRESS="0")
    for args in runs(work):
        print("aobake", " ".join(os.path.relpath(a, ROOT) if os.path.isabs(a) else a for a in args), flush=True)
        subprocess.run([sys.executable, "-m", "aobake.cli", *args], check=True, env=env, cwd=ROOT,
                       stdout=subprocess.DEVNULL)
    hashes = {}
    for folder, _, files in os.walk(work):
        for f in files:
            path = os.path.join(folder, f)
            hashes[os.path.relpath(path, work)] = file_hash(path)
    return dict(sorted(hashes.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("record", "check"))
    ap.add_argument("json")
    ap.add_argument("--work", default=os.path.join(ROOT, "build", "identity"))
    args = ap.parse_args()
    if not os.path.isdir(ASSETS):
        sys.exit(f"{ASSETS}: shared assets missing")
    hashes = run_all(os.path.abspath(args.work))
    if args.mode == "record":
        with open(args.json, "w") as f:
            json.dump(hashes, f, indent=1)
        print(f"{len(hashes)} files recorded in {args.json}")
        return
    with open(args.json) as f:
        want = json.load(f)
    differ = sorted(k for k in set(want) | set(hashes) if want.get(k) != hashes.get(k))
    for k in differ:
        print(f"DIFFERS: {k} (recorded {want.get(k, 'absent')[:12]}, now {hashes.get(k, 'absent')[:12]})")
    print(f"{len(hashes)} files, {len(differ)} differ")
    sys.exit(1 if differ else 0)


if __name__ == "__main__":
    main()
