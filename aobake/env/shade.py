"""`aobake shade`: a bake lit by an environment map (LIT.exr/.png), with the Monte Carlo reference
and the approximation's error report when asked. Reads everything before it writes anything."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError, InputError, OutputError
from ..exchange.atomic import write_text
from ..exchange.bakeread import read_bake
from ..exchange.folder import OutputFiles, output_files
from ..exchange.images import write_exr, write_png8
from ..progress import NULL_PROGRESS
from .chain import error_report, prefilter, shade
from .envfile import load_env, write_chain
from .latlong import srgb
from .reference import REFERENCE_SAMPLES, Reference, view_reference

DEFAULT_MAX_TEXELS = 16384  # reference texels by default: ~16M rays, tens of seconds on two cores


@dataclass(frozen=True)
class Shaded:
    """A bake lit by an environment map, as `shade_bake` computed it.

    lit : (R, R, 3) linear RGB radiance per texel
    chain : the prefiltered mip chain (env.chain.prefilter)
    reference : the Monte Carlo reference (env.reference.Reference), or None
    report : the approximation's error report (plain JSON), or None
    """

    lit: np.ndarray
    chain: Any
    reference: Reference | None
    report: dict | None


def shade_bake(ao_path: str, env_path: str, reference: bool = False, samples: int = REFERENCE_SAMPLES,
               max_texels: int | None = DEFAULT_MAX_TEXELS, threads: int = 0, progress=NULL_PROGRESS) -> Shaded:
    """The bake of `ao_path` (NAME_ao.exr) lit by `env_path`, and with `reference` the Monte Carlo
    reference and the error report: reads the bake and the map, writes nothing."""
    view = read_bake(ao_path, geometry=reference)
    env = load_env(env_path)
    chain = prefilter(env, progress=progress)
    lit = shade(view.maps, chain, view.weighting)
    if not reference:
        return Shaded(lit, chain, None, None)
    ref = view_reference(view, env, samples, max_texels or None, threads, progress)
    mask = ref.mask & view.maps.coverage
    report = {"ao": os.path.basename(ao_path), "env": os.path.basename(env_path), "weighting": view.weighting,
              "reference_samples": ref.samples, "reference_texels": int(mask.sum()),
              "covered_texels": int(view.maps.coverage.sum()),
              "luminance": error_report(lit, ref.radiance, mask, ref.stderr)}
    return Shaded(lit, chain, ref, report)


def write_shade(ao_path: str, env_path: str, out_exr: str, png: str | None = None, exposure: float = 0.0,
                reference: bool = False, samples: int = REFERENCE_SAMPLES, max_texels: int | None = DEFAULT_MAX_TEXELS,
                report_path: str | None = None, threads: int = 0, chain_path: str | None = None,
                progress=NULL_PROGRESS) -> dict:
    """`aobake shade`: LIT.exr (linear RGB radiance per texel), optionally LIT.png (sRGB, 2^exposure),
    with `reference` LIT_reference.exr (R, G, B, stderr, mask) and the error report JSON, and with
    `chain_path` the prefiltered chain as a MIP-mapped EXR (env.envfile.write_chain).

    The output paths are checked, and everything read and computed (shade_bake), before the
    first file is written, so bad input leaves no output. Returns {'files': {...}, 'report': dict or None}.
    """
    check_exposure(exposure)
    _check_suffix(out_exr, ".exr")
    if png:
        _check_suffix(png, ".png")
    if report_path:
        _check_suffix(report_path, ".json")
    if chain_path:
        _check_suffix(chain_path, ".exr")
    stem = os.path.splitext(out_exr)[0]
    files = {"lit_exr": out_exr}
    if png:
        files["lit_png"] = png
    shaded = shade_bake(ao_path, env_path, reference, samples, max_texels, threads, progress)
    if reference:
        files["reference_exr"] = f"{stem}_reference.exr"
        files["report_json"] = report_path or f"{stem}_error.json"
    with output_files() as out:  # every output or none
        _write_shade_outputs(files, shaded.lit, shaded.reference, shaded.report, exposure, out)
        if chain_path:
            write_chain(out.path(chain_path), shaded.chain)
            files["env_mips"] = chain_path
    return {"files": files, "report": shaded.report}


MAX_EXPOSURE = 64.0  # EV: 2^64 scales any radiance past what an 8-bit PNG can tell apart


def check_exposure(exposure: float) -> None:
    """--exposure is a finite EV within +-MAX_EXPOSURE (2^2000 overflows a float)."""
    if not (isinstance(exposure, (int, float)) and math.isfinite(exposure) and abs(exposure) <= MAX_EXPOSURE):
        raise ConfigError(f"--exposure must be a finite EV in [-{MAX_EXPOSURE:g}, {MAX_EXPOSURE:g}], got {exposure}")


def _check_suffix(path: str, suffix: str) -> None:
    """An output path must end in `suffix` and sit in an existing, writable folder (checked
    before any work, so a typo costs nothing and leaves nothing)."""
    if not path.lower().endswith(suffix):
        raise InputError(f"{path}: must end in {suffix}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise OutputError(f"{path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise OutputError(f"{path}: folder {folder} is not writable")


def _write_shade_outputs(files: dict, lit: np.ndarray, ref: Reference | None, report: dict | None,
                         exposure: float, out: OutputFiles) -> None:
    import json

    write_exr(out.path(files["lit_exr"]), lit, ("R", "G", "B"))
    if "lit_png" in files:
        write_png8(out.path(files["lit_png"]), srgb(lit * 2.0**exposure))
    if ref is not None:
        pixels = np.concatenate([ref.radiance, ref.stderr[..., None], ref.mask[..., None].astype(np.float32)], axis=-1)
        write_exr(out.path(files["reference_exr"]), pixels, ("R", "G", "B", "stderr", "texel"))
        # strict JSON: a non-finite statistic is null, never NaN or Infinity (which JSON has not)
        write_text(out.path(files["report_json"]), json.dumps(_finite(report), indent=2, allow_nan=False) + "\n")


def _finite(value):
    """`value` (a report: dicts, lists, numbers) with each non-finite float replaced by None."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
