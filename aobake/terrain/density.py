"""Density functions of terrain: rock where the density is positive, air where it is negative,
the surface where it is zero.  [pure numpy]

Sign convention (each fact once: here): **d > 0 is rock**, as in the lecture and GPU Gems 3,
ch. 1 (Geiss). Flat land is d = -y (rock below y = 0; +y is up everywhere in aobake), a planet
d = R - |p - c|. The outward normal, towards air, is -grad d / |grad d|.

Every density is a plain, picklable object (Dask ships it to workers) with

* ``__call__(p, detail=0.0)``: (n, 3) float64 world points -> (n,) float64 densities. ``detail``
  is the smallest wavelength the caller can resolve (its sample spacing): noise octaves finer
  than that are left out, as they would only alias (the lecture's long-range samples read a
  cheaper density). Densities without octaves ignore it.
* ``distance(p, detail=0.0)``: an estimate of the signed distance to the surface (world units,
  positive in rock), which the density AO's soft decision reads: d / ``gradient_scale`` for
  functions (exact for flat land, the planet and the pit, close for noise); a volume is
  redistanced when it is loaded (terrain.grid.signed_distance), so any density scale or shape
  (a signed distance, the same times 100, a binary rock mask) gives the same occlusion.
* ``gradient_scale``: a typical |grad d| at the surface, in density units per world unit.
* ``default_bounds``: (2, 3) the box the preset is polygonised in when no bounds are given.
* ``describe()``: a JSON-able dict for the manifest.

The analytic densities live here; `terrain.grid.Grid` is a density given as samples (a .npy
file): trilinear inside its box and extended beyond it by its border values (clamp to edge), so
that flat ground stays flat and open sky stays open where the volume ends.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .limits import check_warp
from .noise import octave_rotation, perlin, perlin_table

PRESETS = ("flat", "planet", "noise", "pit")


NOISE_CHUNK = 16384  # points per noise evaluation


class _Function:
    """Densities given as functions: their distance estimate is d / gradient_scale."""

    @property
    def gradient_scale(self) -> float:
        """A bound on |grad d| (1 for signed distances)."""
        raise NotImplementedError

    def __call__(self, p: np.ndarray, detail: float = 0.0) -> np.ndarray:
        """(...) density at points p (..., 3): positive in rock."""
        raise NotImplementedError

    @property
    def default_bounds(self) -> np.ndarray:
        """(2, 3) the box a preset is polygonised in unless bounds are given."""
        raise NotImplementedError

    def describe(self) -> dict:
        raise NotImplementedError

    def distance(self, p: np.ndarray, detail: float = 0.0) -> np.ndarray:
        """(n,) estimated signed distance to the surface, world units, positive in rock."""
        return self(p, detail) / self.gradient_scale


@dataclass(frozen=True)
class Flat(_Function):
    """Flat land at y = height: d = height - y."""

    height: float = 0.0
    gradient_scale: float = 1.0

    def __call__(self, p: np.ndarray, detail: float = 0.0) -> np.ndarray:
        return self.height - np.asarray(p, dtype=np.float64)[..., 1]

    @property
    def default_bounds(self) -> np.ndarray:
        return np.array([[-1.0, self.height - 0.5, -1.0], [1.0, self.height + 0.5, 1.0]])

    def describe(self) -> dict:
        return {"kind": "flat", "height": self.height}


@dataclass(frozen=True)
class Planet(_Function):
    """A ball of radius R about c: d = R - |p - c| (convex: F = 1 everywhere)."""

    radius: float = 1.0
    center: tuple = (0.0, 0.0, 0.0)
    gradient_scale: float = 1.0

    def __call__(self, p: np.ndarray, detail: float = 0.0) -> np.ndarray:
        q = np.asarray(p, dtype=np.float64) - np.asarray(self.center, dtype=np.float64)
        return self.radius - np.sqrt(np.einsum("...d,...d->...", q, q))

    @property
    def default_bounds(self) -> np.ndarray:
        c = np.asarray(self.center, dtype=np.float64)
        return np.stack([c - 1.25 * self.radius, c + 1.25 * self.radius])

    def describe(self) -> dict:
        return {"kind": "planet", "radius": self.radius, "center": list(self.center)}


@dataclass(frozen=True)
class Pit(_Function):
    """Flat ground at y = 0 with a hemispherical pit of radius r centred at c = (cx, 0, cz):
    rock is below the ground and outside the ball, d = min(-y, |p - c| - r).

    At the pit's bottom the opening is a 45-degree cone about the normal, so the cosine-weighted
    F there is sin^2(45 deg) = 1/2 exactly; the ground around it has F = 1.
    """

    radius: float = 0.5
    center: tuple = (0.0, 0.0)  # (x, z) of the pit's axis
    gradient_scale: float = 1.0

    def __call__(self, p: np.ndarray, detail: float = 0.0) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        dx, dz = p[..., 0] - self.center[0], p[..., 2] - self.center[1]
        ball = np.sqrt(dx * dx + p[..., 1] ** 2 + dz * dz) - self.radius
        return np.minimum(-p[..., 1], ball)

    @property
    def bottom(self) -> np.ndarray:
        return np.array([self.center[0], -self.radius, self.center[1]])

    @property
    def default_bounds(self) -> np.ndarray:
        r, (cx, cz) = self.radius, self.center
        return np.array([[cx - 2.5 * r, -1.5 * r, cz - 2.5 * r], [cx + 2.5 * r, 0.5 * r, cz + 2.5 * r]])

    def describe(self) -> dict:
        return {"kind": "pit", "radius": self.radius, "center_xz": list(self.center)}


@dataclass(frozen=True)
class Noisy(_Function):
    """A base shape plus noise octaves, on warped coordinates (the lecture's recipe):

        q = p + warp * (n_x(p / warp_wavelength), n_y(...), n_z(...))       (organic shapes)
        d(p) = base(q) + sum_k amplitude * gain^k * noise(frequency * lacunarity^k * R_k q + o_k)

    Octave 0 makes hills (wavelength 1 / frequency), the eighth crevices 2^-7 as wide; each
    octave has its own rotation R_k and offset o_k. Amplitude halves as frequency doubles, so
    each octave is about as steep as the next. Octaves whose wavelength is below `detail` are
    skipped (the lecture: long-range samples read a cheaper density).
    """

    base: _Function = field(default_factory=Flat)
    octaves: int = 8
    seed: int = 0
    warp: float = 0.0
    amplitude: float = 0.25
    frequency: float = 1.0
    lacunarity: float = 2.03  # not 2: octave lattices do not coincide
    gain: float = 0.5
    warp_wavelength: float = 2.0

    @property
    def gradient_scale(self) -> float:
        return float(self.base.gradient_scale)

    @property
    def default_bounds(self) -> np.ndarray:
        if isinstance(self.base, Flat):
            return np.array([[-2.0, -1.0, -2.0], [2.0, 1.0, 2.0]])
        b = np.asarray(self.base.default_bounds, dtype=np.float64)
        pad = 1.5 * self.amplitude / (1.0 - self.gain) + abs(self.warp)
        return np.stack([b[0] - pad, b[1] + pad])

    def wavelength(self, k: int) -> float:
        return 1.0 / (self.frequency * self.lacunarity**k)

    def warped(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        if self.warp == 0.0:
            return p
        return p + self.warp * perlin(p / self.warp_wavelength + 17.0, perlin_table(self.seed + 7919), channels=3)

    def __call__(self, p: np.ndarray, detail: float = 0.0) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        if len(p) > NOISE_CHUNK:  # bounded temporaries (8 corners per point and octave), cache-friendly
            return np.concatenate([self(p[s:s + NOISE_CHUNK], detail)
                                   for s in range(0, len(p), NOISE_CHUNK)]).reshape(shape)
        q = self.warped(p)
        d = np.asarray(self.base(q), dtype=np.float64)
        perm = perlin_table(self.seed)
        for k in range(self.octaves):
            if self.wavelength(k) < detail:
                break
            f = self.frequency * self.lacunarity**k
            offset = np.random.default_rng([self.seed, k, 11]).uniform(0, 256, 3)
            d = d + self.amplitude * self.gain**k * perlin(f * (q @ octave_rotation(self.seed, k).T) + offset, perm)
        return d.reshape(shape)

    def describe(self) -> dict:
        return {"kind": "noise", "base": self.base.describe(), "octaves": self.octaves, "seed": self.seed,
                "warp": self.warp, "amplitude": self.amplitude, "frequency": self.frequency,
                "lacunarity": self.lacunarity, "gain": self.gain, "warp_wavelength": self.warp_wavelength}


def preset(name: str, octaves: int | None = None, seed: int = 0, warp: float = 0.0):
    """A preset density: 'flat' (d = -y), 'planet' (d = 1 - |p|), 'noise' (flat plus octaves,
    8 by default) or 'pit' (flat ground with a hemispherical pit of radius 0.5). Octaves (and
    warp) can be added to any of them."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; use one of {', '.join(PRESETS)}")
    check_warp(warp)
    base = {"flat": Flat(), "planet": Planet(), "noise": Flat(), "pit": Pit()}[name]
    if octaves is None:
        octaves = 8 if name == "noise" else 0
    if octaves == 0 and warp == 0.0:
        return base
    return Noisy(base=base, octaves=octaves, seed=seed, warp=warp)
