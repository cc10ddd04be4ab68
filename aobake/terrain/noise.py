"""Gradient (Perlin) noise for the noise preset: permutation tables per seed, 3-D noise with one or
several channels, and a random rotation per octave.  [pure]"""

from __future__ import annotations

import numpy as np

# 12 cube-edge gradients of improved Perlin noise, padded to 16 so a 4-bit hash indexes them
_GRADIENTS = np.array([[1, 1, 0], [-1, 1, 0], [1, -1, 0], [-1, -1, 0], [1, 0, 1], [-1, 0, 1], [1, 0, -1],
                       [-1, 0, -1], [0, 1, 1], [0, -1, 1], [0, 1, -1], [0, -1, -1], [1, 1, 0], [-1, 1, 0],
                       [0, -1, 1], [0, -1, -1]], dtype=np.float64)

_GX, _GY, _GZ = (np.ascontiguousarray(_GRADIENTS[:, a], dtype=np.float32) for a in range(3))

def perlin_table(seed: int) -> np.ndarray:
    """(512,) int64: a seeded permutation of 0..255, repeated (improved Perlin noise's hash)."""
    perm = np.random.default_rng(seed).permutation(256).astype(np.int64)
    return np.concatenate([perm, perm])


def perlin(p: np.ndarray, perm: np.ndarray, channels: int = 1) -> np.ndarray:
    """Improved Perlin gradient noise (Perlin 2002) at (n, 3) points: (n,) values in about
    [-1, 1] (zero at lattice points, period 256), or (n, channels) for up to 3 channels that
    share the lattice hash but not the gradients (a cheap vector noise for warping).

    float32 inside a cell (the fraction and the gradients; |error| < 2e-6), as the lecture's
    noise textures are; the lattice index is taken in float64, so far coordinates stay exact.
    """
    p = np.asarray(p, dtype=np.float64)
    cell = np.floor(p)
    f = (p - cell).astype(np.float32)
    i = cell.astype(np.int64) & 255
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    fx1, fy1, fz1 = fx - 1, fy - 1, fz - 1
    u, v, w = (c * c * c * (c * (c * 6 - 15) + 10) for c in (fx, fy, fz))
    a0, a1 = perm[i[:, 0]] + i[:, 1], perm[i[:, 0] + 1] + i[:, 1]
    b00, b01, b10, b11 = perm[a0] + i[:, 2], perm[a0 + 1] + i[:, 2], perm[a1] + i[:, 2], perm[a1 + 1] + i[:, 2]
    corners = ((b00, fx, fy, fz), (b10, fx1, fy, fz), (b01, fx, fy1, fz), (b11, fx1, fy1, fz),
               (b00 + 1, fx, fy, fz1), (b10 + 1, fx1, fy, fz1), (b01 + 1, fx, fy1, fz1), (b11 + 1, fx1, fy1, fz1))
    hashes = [perm[b] for b, _, _, _ in corners]
    out = []
    for channel in range(channels):
        n = []
        for h, (_, x, y, z) in zip(hashes, corners):
            g = (h >> (4 * channel)) & 15 if channel < 2 else perm[(h + 101) & 255] & 15
            n.append(_GX[g] * x + _GY[g] * y + _GZ[g] * z)
        x00, x10 = n[0] + u * (n[1] - n[0]), n[2] + u * (n[3] - n[2])
        x01, x11 = n[4] + u * (n[5] - n[4]), n[6] + u * (n[7] - n[6])
        y0, y1 = x00 + v * (x10 - x00), x01 + v * (x11 - x01)
        out.append((y0 + w * (y1 - y0)).astype(np.float64))
    return out[0] if channels == 1 else np.stack(out, axis=1)


def octave_rotation(seed: int, k: int) -> np.ndarray:
    """A fixed random rotation per octave: octave lattices never line up (no grid-aligned
    artefacts when octaves add)."""
    q = np.random.default_rng([seed, k, 7]).normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
