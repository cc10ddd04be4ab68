"""What a terrain bake can resolve: densities, warps and bounds of any finite size are brought
into range or refused here with one line, before numpy overflows (float32 marching cubes, int64
noise lattices, the float32 mesh) and fails somewhere deep with a warning or an IndexError."""

from __future__ import annotations

import math

import numpy as np

from ._deps import ConfigError

UNSCALED_DENSITY = 2.0**64  # volumes whose largest |sample| lies in [1 / this, this] are read as given
MAX_WARP = 1e6  # the presets are a few units across; beyond this the noise lattice loses its integers
MAX_BOUND = 1e9  # |coordinate| of --bounds: noise coordinates x 2^16 octaves stay exact integers
MIN_SIDE_REL = 1e-9  # a side of the bounds, at least this x its largest |coordinate| (float64 cells)
MIN_SIDE = 1e-12  # and at least this many units


def unit_magnitude(values: np.ndarray) -> np.ndarray:
    """`values` times the power of two that brings the largest |sample| to [0.5, 1), when it lies
    outside [1 / UNSCALED_DENSITY, UNSCALED_DENSITY]; else `values` itself.

    Only a density's signs and ratios decide its surface (marching cubes interpolates ratios),
    and a power of two scales exactly; but marching cubes works in float32, where samples around
    1e300 overflowed to inf (numpy warnings, then an IndexError) and samples around 1e-300 were 0.
    """
    largest = float(np.abs(values).max()) if values.size else 0.0
    if largest == 0.0 or 1.0 / UNSCALED_DENSITY <= largest <= UNSCALED_DENSITY:
        return values
    return values * 2.0 ** -math.frexp(largest)[1]


def check_warp(warp) -> float:
    """`warp` if it is a finite number within +-MAX_WARP, else ConfigError: --warp 1e300 padded
    the bounds by 1e300 and cast the noise coordinates past int64."""
    if isinstance(warp, bool) or not isinstance(warp, (int, float)) or not math.isfinite(warp) \
            or abs(warp) > MAX_WARP:
        raise ConfigError(f"--warp must be a number in [-{MAX_WARP:g}, {MAX_WARP:g}], got {warp!r}")
    return float(warp)


def bounds_problem(bounds: np.ndarray) -> str | None:
    """Why the (2, 3) box `bounds` cannot be polygonised, or None: coordinates beyond MAX_BOUND
    (+-1e300 overflowed the lattice's spacing into inf) or a side too thin for float64 cells."""
    largest = float(np.abs(bounds).max())
    if largest > MAX_BOUND:
        return f"coordinates reach {largest:.3g}; at most {MAX_BOUND:.0e} (scale the density instead)"
    side = float((bounds[1] - bounds[0]).min())
    if side < max(MIN_SIDE, MIN_SIDE_REL * largest):
        return f"a side is {side:.3g} units; at least {max(MIN_SIDE, MIN_SIDE_REL * largest):.3g} here"
    return None
