"""Rank-1 lattices: the fixed-count point set of the hemisphere samples.  [pure]

The n points (i / n, {i g / n}), i < n, of a rank-1 lattice with generator g cover the unit
square more evenly than the first n points of the Sobol sequence whenever n is not a power of
two, and as evenly or better when it is. Each texel shifts the first coordinate by a random
Cranley-Patterson rotation and rotates the second by a random angle (aobake.sampling), which
keeps the lattice a lattice and every point uniform, so F's estimate stays unbiased.

The generator is the g whose continued fraction g / n = [0; a1, a2, ...] has the smallest
largest partial quotient (Zaremba's figure of merit: a lattice with small partial quotients
has no long thin gaps at any scale; the golden ratio's are all 1, the Fibonacci lattices),
ties broken by the longest shortest vector on the torus, then by the smallest g. Measured on
F (cosine, 3 seeds, 8192-ray references, scripts/bench/bench_samplers.py): 9-27% lower RMSE
than Sobol at 32-512 rays on the bunny, the floor under a disk, the Cornell box, the teapot,
spot, fandisk and the demo scene. The largest shortest vector alone (the best packing) is
6-24% worse than this rule at 100-300 rays on the bunny, though 7-10% better on the disk at 72
and 110; a generator near n / phi without the check is erratic (72 and 512 rays: 1.5-1.9x
Sobol's error).

A lattice has exactly n points: it is not extended by later rounds, so adaptive sampling
(--target-error) traces Sobol's nested prefixes instead (config: sampler 'auto').
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["generator", "lattice_table"]


def generator(n: int) -> int:
    """The rank-1 lattice generator g (1 <= g < n, coprime with n) of n points: module docstring."""
    return _generator(int(n))


@functools.lru_cache(maxsize=256)
def _generator(n: int) -> int:
    if n <= 2:
        return 1
    g = np.arange(1, n, dtype=np.int64)
    g = g[np.gcd(g, n) == 1]
    largest = largest_partial_quotients(n, g)
    g = g[largest == largest.min()]
    return int(g[np.argmax(shortest_vectors(n, g))])  # argmax: the first, smallest g, of any tie


def largest_partial_quotients(n: int, g: np.ndarray) -> np.ndarray:
    """(len(g),) int64 the largest partial quotient of the continued fraction of each g / n (0 < g < n)."""
    a = np.full(len(g), n, dtype=np.int64)
    b = np.asarray(g, dtype=np.int64).copy()
    largest = np.zeros(len(g), dtype=np.int64)
    while (b > 0).any():  # Euclid's algorithm on every g at once: a few dozen steps at most
        live = b > 0
        q = np.where(live, a // np.maximum(b, 1), 0)
        largest = np.maximum(largest, q)
        a, b = np.where(live, b, a), np.where(live, a - q * b, 0)
    return largest


def shortest_vectors(n: int, g: np.ndarray) -> np.ndarray:
    """(len(g),) float64 squared length (in units of 1/n) of the shortest nonzero vector of each
    lattice {(i, i g) mod n}: Lagrange-Gauss reduction of the basis (1, g), (0, n), on every g at once."""
    g = np.asarray(g, dtype=np.float64)
    u = np.stack([np.ones_like(g), g], axis=1)
    v = np.stack([np.zeros_like(g), np.full_like(g, float(n))], axis=1)

    def dot(x, y):
        return x[:, 0] * y[:, 0] + x[:, 1] * y[:, 1]

    for _ in range(4 * max(1, int(n).bit_length())):  # each pass shortens v below u, or ends
        swap = dot(u, u) > dot(v, v)
        u, v = np.where(swap[:, None], v, u), np.where(swap[:, None], u, v)
        v = v - np.round(dot(u, v) / dot(u, u))[:, None] * u
        if not (dot(v, v) < dot(u, u)).any():
            break
    return np.minimum(dot(u, u), dot(v, v))


@functools.lru_cache(maxsize=64)
def lattice_table(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The n lattice points computed once per count (every trace chunk asks for the same one):
    the first coordinate's 24 bits, floor(i 2^24 / n) as (n,) int32 (a random rotation of them
    modulo 2^24 is each texel's Cranley-Patterson shift on the grid float32 holds exactly), and
    the second, {i g / n} as (n,) float64; both read-only."""
    if n > 1 << 24:
        raise ValueError(f"at most 2^24 lattice points per texel, not {n}")
    i = np.arange(n, dtype=np.int64)
    bits = ((i << 24) // n).astype(np.int32)
    u1 = ((i * generator(n)) % n) / float(n)
    bits.flags.writeable = u1.flags.writeable = False
    return bits, u1
