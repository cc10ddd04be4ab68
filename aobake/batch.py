"""Batch builds: many assets from TOML configs, content-addressed so only what changed is baked."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
from dataclasses import dataclass

from ._version import __version__
from .config import BakeSettings
from .embreescene import forget_scenes
from .errors import AobakeError, InputError
from .exchange.bakedir import WrittenBake, write_bake
from .exchange.bakeread import verify_checksums
from .exchange.buildfolder import asset_dir, asset_lock, check_build_entries, manifest_path, read_json_regular
from .exchange.configfile import AssetConfig
from .exchange.manifest import sha256_file
from .exchange.meshfile import forget_reads
from .exchange.objasset import forget_parses
from .highlow import source_paths
from .mesh import Mesh
from .paths import check_regular
from .pipeline import bake
from .progress import NULL_PROGRESS
from .scenes import demo_scene


@dataclass
class Row:
    """One line of the batch summary."""

    asset: str
    status: str  # 'baked', 'up to date', 'would bake', 'failed'
    seconds: float = 0.0
    f_mean: float | None = None
    reason: str = ""


# {file identity: sha256} of this process: a file that many assets name is read once per batch
_HASHES: dict = {}
_HASHES_MAX = 1 << 16  # entries; a long-lived worker forgets them all past this


def input_hashes(asset: AssetConfig, cache: dict | None = _HASHES) -> list[dict]:
    """sha256 of every input's bytes (the mesh is not parsed). Missing files raise InputError.

    cache : {file identity: sha256} (see file_sha256), by default this process's; None reads
        every file again.
    """
    out = []
    # a high-to-low asset's sources and cage decide the bake as much as its inputs
    extra = [*source_paths(asset.inputs, asset.settings), *([asset.settings.cage] if asset.settings.cage else [])]
    extra += list(asset.settings.occluders)  # an occluder's bytes decide the bake too
    for path in (*asset.inputs, *extra):
        check_regular(path)
        out.append({"path": path, "sha256": file_sha256(path, cache)})
    return out


def file_sha256(path: str, cache: dict | None = None) -> str:
    """sha256 of the file `path`, remembered in `cache` under the file's identity (device, inode,
    size, mtime in ns, ctime in ns): another spelling of the same file is not read again, a file
    replaced or rewritten since (a new inode or a new ctime) is."""
    if cache is None:
        return sha256_file(path)
    st = os.stat(path)
    identity = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    if identity not in cache:
        if len(cache) >= _HASHES_MAX:
            cache.clear()
        cache[identity] = sha256_file(path)
    return cache[identity]


def build_key(asset: AssetConfig, hashes: list[dict]) -> str:
    """sha256 of the inputs' bytes, the result-deciding settings, the scene and aobake's version."""
    material = {"aobake": __version__, "inputs": [h["sha256"] for h in hashes], "scene": asset.scene,
                "settings": asset.settings.result_dict()}
    return hashlib.sha256(json.dumps(material, sort_keys=True, default=str).encode()).hexdigest()


def why_rebuild(asset: AssetConfig, build: str, key: str, hashes: list[dict]) -> str | None:
    """Why the asset must be baked, or None when its outputs are up to date."""
    try:
        old = read_json_regular(manifest_path(build, asset))
    except FileNotFoundError:
        return "never baked"
    except (OSError, ValueError, RecursionError):
        return "previous manifest unreadable"
    if not isinstance(old, dict):
        return "previous manifest unreadable"
    if old.get("build_key") == key:
        # trusted only when every file the manifest lists is the one it wrote (size and sha256):
        # a failed or killed rebake must not pass for the old, complete set
        return verify_checksums(asset_dir(build, asset), old)
    if old.get("aobake_version") != __version__:
        return f"aobake version {old.get('aobake_version')} -> {__version__}"
    old_inputs = {i["path"]: i["sha256"] for i in old.get("inputs", [])}
    old_inputs.update({i["path"]: i["sha256"] for i in (old.get("projection") or {}).get("sources", [])})
    cage = (old.get("projection") or {}).get("cage_file")
    if cage:
        old_inputs[cage["path"]] = cage["sha256"]
    scene = (old.get("trace") or {}).get("scene") or old.get("scene") or {}
    old_inputs.update({i["path"]: i["sha256"] for i in scene.get("occluders", [])})  # occluder files
    same_file = {os.path.realpath(p): sha for p, sha in old_inputs.items()}
    for h in hashes:  # the same bytes under another spelling of the path are the same input
        if h["sha256"] not in (old_inputs.get(h["path"]), same_file.get(os.path.realpath(h["path"]))):
            return f"input changed: {os.path.relpath(h['path'])}"
    new_settings = asset.settings.result_dict()
    for k, v in new_settings.items():
        if old.get("settings", {}).get(k) != v:
            return f"setting changed: {k} {old.get('settings', {}).get(k)!r} -> {v!r}"
    return "inputs or settings changed"


def run_batch(assets: list[AssetConfig], build: str, force: bool = False, dry_run: bool = False,
              progress=NULL_PROGRESS, echo=print) -> list[Row]:
    """Bake every asset that is not up to date; one failure never stops the others. While
    baking, `progress` shows an overall line (assets done, ETA) above each asset's stages."""
    if dry_run:
        return [process_asset(asset, build, force, True, progress, echo) for asset in assets]
    progress.overall("assets", len(assets), "assets")
    rows = []
    try:
        for asset in assets:
            rows.append(process_asset(asset, build, force, False, progress, echo))
            progress.overall_advance()
    finally:
        progress.overall_finish()
    return rows


def process_asset(asset: AssetConfig, build: str, force: bool = False, dry_run: bool = False,
                  progress=NULL_PROGRESS, echo=print) -> Row:
    """One asset of a batch: check its build key, bake it when needed; any failure is a row.

    Holds the asset's lock (BUILD/.NAME.lock) from the check to the last rename, so two batches
    baking one asset with different settings take turns instead of mixing their files.
    A plain function of picklable arguments, so aobake.distributed runs it on Dask workers.
    """
    t0 = time.perf_counter()
    try:
        check_build_entries(build, asset)
        with asset_lock(build, asset, echo) if not dry_run else contextlib.nullcontext():
            check_build_entries(build, asset)  # again: another process may have changed it while we waited
            hashes = input_hashes(asset)
            key = build_key(asset, hashes)
            reason = "forced" if force else why_rebuild(asset, build, key, hashes)
            if reason is None:
                return Row(asset.name, "up to date", time.perf_counter() - t0, _old_f_mean(build, asset))
            if dry_run:
                echo(f"{asset.name}: would bake ({reason})")
                return Row(asset.name, "would bake", 0.0, None, reason)
            echo(f"{asset.name}: baking ({reason})")
            result = bake_asset(asset, build, key, progress, hashes)
        f = result.manifest.get("F") or {}
        return Row(asset.name, "baked", time.perf_counter() - t0, f.get("mean"), reason)
    except AobakeError as exc:
        message = str(exc)
    except (KeyboardInterrupt, SystemExit, GeneratorExit):
        raise
    except BaseException as exc:  # a bug or an exhausted resource in one asset must not stop the batch
        message = f"unexpected {type(exc).__name__}: {exc}"
    finally:  # the next asset is another mesh: what this one kept for its own re-reads only holds memory
        forget_scenes()
        forget_parses()
        forget_reads()
    message = " ".join(message.split())
    echo(f"{asset.name}: failed: {message}")
    return Row(asset.name, "failed", time.perf_counter() - t0, None, message)


def bake_asset(asset: AssetConfig, build: str, key: str, progress=NULL_PROGRESS, hashes: list[dict] | None = None):
    """Bake the asset and write BUILD/NAME; `hashes` (input_hashes, taken before the bake) are
    checked against the files' bytes after the bake, before anything is written, and are what
    the manifest records: a file swapped while it was read fails the asset instead of leaving
    maps of one file beside the sha256 of another."""
    mesh = demo_scene() if asset.scene == "demo" else None
    extra: dict = {"build_key": key, "config": asset.source}
    if hashes is None:
        return bake_folder(list(asset.inputs), asset_dir(build, asset), asset.settings, progress, mesh=mesh,
                           manifest_extra=extra)
    result = bake(list(asset.inputs), asset.settings, progress, mesh=mesh)
    check_unchanged(hashes)
    extra["inputs"] = [{"path": str(h["path"]), "sha256": h["sha256"]} for h in hashes[:len(asset.inputs)]]
    return write_bake(asset_dir(build, asset), result, extra)


def check_unchanged(hashes: list[dict]) -> None:
    """InputError naming the first file whose bytes are no longer those hashed in `hashes`."""
    for h in hashes:
        try:
            now = sha256_file(check_regular(h["path"]))
        except (OSError, InputError):
            now = None
        if now != h["sha256"]:
            raise InputError(f"{h['path']}: changed while it was baked; nothing written (bake it again)")


def bake_folder(inputs, outdir: str, settings: BakeSettings, progress=NULL_PROGRESS, mesh: Mesh | None = None,
                manifest_extra: dict | None = None, trace_fn=None) -> WrittenBake:
    """Bake `inputs` (or `mesh`) and write the bake folder `outdir`; returns the written result."""
    result = bake(inputs, settings, progress, mesh=mesh, trace_fn=trace_fn)
    return write_bake(outdir, result, manifest_extra)


def _old_f_mean(build: str, asset: AssetConfig):
    try:
        return (read_json_regular(manifest_path(build, asset)).get("F") or {}).get("mean")
    except (OSError, ValueError, AttributeError, AobakeError):
        return None


def format_summary(rows: list[Row]) -> str:
    """A table for people: asset, status, seconds, F mean (and the error of failed assets)."""
    width = max([5] + [len(r.asset) for r in rows])
    lines = [f"{'asset':<{width}}  {'status':<10}  {'seconds':>8}  {'F mean':>7}"]
    for r in rows:
        f = f"{r.f_mean:.4f}" if r.f_mean is not None else "-"
        line = f"{r.asset:<{width}}  {r.status:<10}  {r.seconds:8.2f}  {f:>7}"
        if r.status in ("failed", "would bake"):
            line += f"  {r.reason}"
        lines.append(line)
    counts = {s: sum(r.status == s for r in rows) for s in ("baked", "up to date", "would bake", "failed")}
    lines.append(", ".join(f"{n} {s}" for s, n in counts.items() if n))
    return "\n".join(lines)
