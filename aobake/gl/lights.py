"""Light directions for the many-lights bake and their weights.  [pure numpy]

The L directional lights are a spherical Fibonacci set (Swinbank and Purser 2006; Keinert et al.
2015): z_i = 1 - (2 i + 1) / L, phi_i = 2 pi i / golden ratio. Its points are spread evenly
(every point owns a patch of area about 4 pi / L) and it exists for every L, unlike geodesic
grids. The set is rotated by a uniform random rotation drawn from the seed: a rotated set is an
unbiased estimator of any integral over the sphere (each point is uniform on its own), and
different seeds give independent estimates, so `--seed` plays the same role as for ray tracing.
"""

from __future__ import annotations

import numpy as np

from ..sampling import quaternion_matrix

GOLDEN = (1.0 + 5.0**0.5) / 2.0
WEIGHT_CHUNK = 1 << 22  # (points x lights) products per chunk: bounds memory of weight sums


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) float64 unit vectors of the spherical Fibonacci set, unrotated."""
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = (2.0 * np.pi / GOLDEN) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def seed_rotation(seed: int) -> np.ndarray:
    """(3, 3) float64 rotation matrix, uniform on SO(3), a function of `seed` only.

    A unit quaternion from four standard normals is uniform on the 3-sphere, hence its rotation
    uniform on SO(3) (Shoemake 1992).
    """
    q = np.random.default_rng(np.random.SeedSequence([seed, 0x4C494748])).normal(size=4)  # 'LIGH', as (w, x, y, z)
    return quaternion_matrix(np.roll(q / np.linalg.norm(q), -1))


def light_directions(n: int, seed: int) -> np.ndarray:
    """(n, 3) float64 unit directions towards the lights: the Fibonacci set rotated by `seed`."""
    return fibonacci_sphere(n) @ seed_rotation(seed).T


def light_frames(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (t, b) with t x b = l for each light direction l: the shadow map's axes.

    directions : (n, 3) float64 unit vectors. Returns t, b : (n, 3) float64.
    """
    l = np.asarray(directions, dtype=np.float64)
    # cross with the world axis least aligned with l: never near-parallel, so t is well conditioned
    axis = np.eye(3)[np.argmin(np.abs(l), axis=1)]
    t = np.cross(axis, l)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(l, t)
    return t, b


def light_weights(normals: np.ndarray, directions: np.ndarray, weighting: str) -> np.ndarray:
    """(n, L) float64 weight of each light at each point: max(0, n.l) or [n.l > 0].

    normals : (n, 3) unit shading normals. directions : (L, 3) unit light directions.
    """
    cos = np.asarray(normals, dtype=np.float64) @ np.asarray(directions, dtype=np.float64).T
    if weighting == "cosine":
        return np.maximum(cos, 0.0)
    return (cos > 0.0).astype(np.float64)


def weight_sums(normals: np.ndarray, directions: np.ndarray, weighting: str) -> tuple[np.ndarray, np.ndarray]:
    """Sum of weights and of squared weights over the lights at each point, in float64.

    The denominator of F does not depend on visibility, so it is computed here exactly rather
    than accumulated on the GPU in the target's precision.

    Returns total, total_sq : (n,) float64.
    """
    normals = np.asarray(normals, dtype=np.float64)
    total = np.zeros(len(normals))
    total_sq = np.zeros(len(normals))
    step = max(1, WEIGHT_CHUNK // max(1, len(directions)))
    for s in range(0, len(normals), step):
        w = light_weights(normals[s:s + step], directions, weighting)
        total[s:s + step] = w.sum(axis=1)
        total_sq[s:s + step] = (w * w).sum(axis=1)
    return total, total_sq
