"""Hemisphere directions: point sets on the unit square, mappings, frames.  [pure]

Determinism by construction: the value of every sample is a function of
(seed, point key, sample index, dimension) only, so thread count, batch size and tiling can
never change a bake.
"""

from __future__ import annotations

import functools

import numpy as np

from .lattice import lattice_table

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def mix64(x: np.ndarray | np.uint64) -> np.ndarray:
    """splitmix64 finalizer: a bijective, well-mixed hash of uint64 values."""
    x = np.asarray(x, dtype=np.uint64)
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * _M1
        x = (x ^ (x >> np.uint64(27))) * _M2
    return np.asarray(x ^ (x >> np.uint64(31)))


def hash_bits(seed: int, *keys: np.ndarray | int) -> np.ndarray:
    """Uniform int32 in [0, 2^24) from a hash of seed and integer keys (broadcast together): the
    top 24 bits of a splitmix64 chain, exactly representable in float32."""
    with np.errstate(over="ignore"):
        h = mix64(np.uint64(seed) * _GOLDEN + _GOLDEN)
        for k in keys:
            h = mix64(h ^ (np.asarray(k, dtype=np.uint64) + _GOLDEN))
    return (h >> np.uint64(40)).astype(np.int32)


def hash_uniform(seed: int, *keys: np.ndarray | int) -> np.ndarray:
    """Uniform float32 in [0, 1) from a hash of seed and integer keys: hash_bits * 2^-24, strictly below 1."""
    return hash_bits(seed, *keys).astype(np.float32) * np.float32(2.0**-24)


def sobol_2d(n: int) -> np.ndarray:
    """(n, 2) float64: the first n points of the 2-D Sobol sequence (dimension 0 and 1)."""
    i = np.arange(n, dtype=np.uint64)
    x0 = np.zeros(n, dtype=np.uint64)
    x1 = np.zeros(n, dtype=np.uint64)
    v = np.uint64(1 << 31)
    for bit in range(32):
        on = ((i >> np.uint64(bit)) & np.uint64(1)).astype(bool)
        x0[on] ^= np.uint64(1 << (31 - bit))  # van der Corput: bit reversal
        x1[on] ^= v
        v ^= v >> np.uint64(1)  # primitive polynomial x + 1, m_1 = 1
    return np.column_stack([x0, x1]).astype(np.float64) / 2.0**32


@functools.lru_cache(maxsize=64)
def _sobol_table(n: int) -> tuple[np.ndarray, np.ndarray]:
    """sobol_2d(n) computed once per count (every trace chunk asks for the same one), as
    (u0 bits, u1): u0's top 24 bits as (n,) int32 (exact for n <= 2^24: the van der Corput
    value of i < 2^24 has no lower bits) and u1 (n,) float64; both read-only."""
    if n > 1 << 24:
        raise ValueError(f"at most 2^24 Sobol samples per point, not {n}")
    table = sobol_2d(n)
    bits = (table[:, 0] * 2.0**24).astype(np.int32)
    u1 = np.ascontiguousarray(table[:, 1])
    bits.flags.writeable = u1.flags.writeable = False
    return bits, u1


def _digital_shift(bits: np.ndarray, shift: np.ndarray, out: np.ndarray, scratch: np.ndarray) -> np.ndarray:
    """out (m, n) float32 = (bits (n,) XOR shift (m,)) * 2^-24: u0 of m points under their random
    digital shifts; scratch (m, n) int32 holds the XOR (it may be `out`'s own memory seen as int32)."""
    np.bitwise_xor(bits[None, :], shift[:, None], out=scratch)
    return np.multiply(scratch, np.float32(2.0**-24), out=out, dtype=np.float32)


def _rotated(bits: np.ndarray, shift: np.ndarray, out: np.ndarray, scratch: np.ndarray) -> np.ndarray:
    """out (m, n) float32 = ((bits (n,) + shift (m,)) mod 2^24) * 2^-24: u0 of m points under their
    random rotations modulo 1 (a lattice's Cranley-Patterson shift); scratch as _digital_shift's."""
    np.add(bits[None, :], shift[:, None], out=scratch)
    np.bitwise_and(scratch, np.int32((1 << 24) - 1), out=scratch)
    return np.multiply(scratch, np.float32(2.0**-24), out=out, dtype=np.float32)


def _lattice_points(n: int, first: int) -> tuple[np.ndarray, np.ndarray]:
    """lattice_table(n), which holds every point there is: a lattice has no samples from `first` > 0."""
    if first:
        raise ValueError(f"a lattice has its n points only: no samples from {first} (adaptive rounds trace sobol)")
    return lattice_table(n)


def unit_square(sampler: str, keys: np.ndarray, n: int, seed: int, first: int = 0) -> np.ndarray:
    """(m, n, 2) float32 sample points in [0, 1)² for each of m point keys.

    sampler : 'lattice' (first 0: aobake.lattice) | 'sobol' | 'stratified' | 'random'
    keys : (m,) int64
        A stable identity per surface point (its fine-grid pixel index).
    first : int
        Index of the first sample (adaptive rounds continue a point's sequence).
    """
    keys = np.asarray(keys, dtype=np.int64)[:, None]
    idx = np.arange(first, first + n, dtype=np.int64)[None, :]
    if sampler == "sobol":  # u0 digitally shifted, u1 rotated (see _sobol_local)
        bits, base1 = (b[first:] for b in _sobol_table(first + n))
        u = np.empty((len(keys), n, 2), dtype=np.float32)
        u0 = np.empty((len(keys), n), dtype=np.float32)
        u[..., 0] = _digital_shift(bits, hash_bits(seed, keys[:, 0], 0), u0, np.empty(u0.shape, np.int32))
        u1 = base1.astype(np.float32)[None, :] + hash_uniform(seed, keys[:, 0], 1)[:, None]
        u[..., 1] = u1 - np.floor(u1)
        return u
    if sampler == "lattice":  # u0 rotated modulo 1, u1 rotated (see _lattice_local)
        bits, base1 = _lattice_points(n, first)
        u = np.empty((len(keys), n, 2), dtype=np.float32)
        u0 = np.empty((len(keys), n), dtype=np.float32)
        u[..., 0] = _rotated(bits, hash_bits(seed, keys[:, 0], 0), u0, np.empty(u0.shape, np.int32))
        u1 = base1[None, :] + hash_uniform(seed, keys[:, 0], 1).astype(np.float64)[:, None]
        u[..., 1] = u1 - np.floor(u1)
        return u
    if sampler == "random":
        return np.stack([hash_uniform(seed, keys, idx, d) for d in (0, 1)], axis=-1)
    if sampler == "stratified":
        return _stratified(keys, idx, first, n, seed)
    raise ValueError(f"unknown sampler {sampler!r}")


def _stratified(keys, idx, first: int, n: int, seed: int) -> np.ndarray:
    """Jittered grid of sx * sy cells over the n samples from `first` (each adaptive round is a
    complete stratified set of its own, so the union stays unbiased); samples past the grid
    (n not a product) are uniform."""
    sx = max(1, int(np.sqrt(n)))
    sy = n // sx
    local = idx - first
    jitter = np.stack([hash_uniform(seed, keys, idx, d) for d in (0, 1)], axis=-1)
    in_grid = (local < sx * sy)[..., None]
    cell = np.stack([local % sx, local // sx], axis=-1).astype(np.float32)
    grid = (cell + jitter) / np.array([sx, sy], dtype=np.float32)
    return np.where(in_grid, grid, jitter).astype(np.float32)


def cosine_hemisphere(u: np.ndarray) -> np.ndarray:
    """(..., 3) float32 directions, pdf cos(theta)/pi: r = sqrt(u0), phi = 2 pi u1 (area-preserving)."""
    return _polar(u[..., 0], 2.0 * np.pi * u[..., 1], "cosine")


def uniform_hemisphere(u: np.ndarray) -> np.ndarray:
    """(..., 3) float32 directions, pdf 1/(2 pi): z = u0, phi = 2 pi u1."""
    return _polar(u[..., 0], 2.0 * np.pi * u[..., 1], "uniform")


def cone_directions(u: np.ndarray, weighting: str, spread: float) -> np.ndarray:
    """(..., 3) float32 directions in the cone of full opening `spread` degrees about +z, with
    pdf cone_pdf: the hemisphere's warps restricted to the cone and renormalised to it."""
    return _polar(u[..., 0], 2.0 * np.pi * u[..., 1], weighting, spread)


def mean_cosine(weighting: str, spread: float = 180.0) -> float:
    """E[cos theta] of cone_directions' density (spread 180: the hemisphere warps'): the mean
    direction of the samples is this times the normal. Cosine, 2 (1 + c + c^2) / (3 (1 + c));
    uniform, (1 + c) / 2; c = cos(spread / 2), so 2/3 and 1/2 over the hemisphere."""
    c = float(np.cos(np.radians(spread) / 2.0)) if spread != 180.0 else 0.0
    if weighting == "cosine":
        return 2.0 * (1.0 + c + c * c) / (3.0 * (1.0 + c))
    return (1.0 + c) / 2.0


def cone_pdf(cos_theta: np.ndarray, weighting: str, spread: float = 180.0) -> np.ndarray:
    """Density (per steradian) of cone_directions (spread 180: of the hemisphere warps) at
    directions cos_theta from the axis: cosine, cos / (pi sin^2 a); uniform, 1 / (2 pi (1 - cos a)),
    with a = spread / 2; 0 outside the cone."""
    cos_theta = np.asarray(cos_theta, dtype=np.float64)
    half = np.radians(spread) / 2.0
    inside = cos_theta >= np.cos(half) - 1e-12
    if weighting == "cosine":
        pdf = np.maximum(cos_theta, 0.0) / (np.pi * np.sin(half) ** 2)
    else:
        pdf = np.full(cos_theta.shape, 1.0 / (4.0 * np.pi * np.sin(half / 2.0) ** 2))  # 1 - cos a = 2 sin^2(a/2)
    return np.where(inside, pdf, 0.0)


def _radial_height(a: np.ndarray, weighting: str, spread: float = 180.0):
    """Disk radius and height of the hemisphere point for the first coordinate a in [0, 1);
    with spread < 180 degrees, of the point in the cone of half-angle spread / 2 (the same
    warps restricted: cosine, r = sin(half) sqrt(a); uniform, 1 - z = a (1 - cos(half)))."""
    if spread != 180.0:
        half = np.radians(spread) / 2.0
        if weighting == "cosine":
            r = np.float32(np.sin(half)) * np.sqrt(a)
            return r, np.sqrt(np.maximum(0.0, 1.0 - r * r))
        z = 1.0 - a * np.float32(2.0 * np.sin(half / 2.0) ** 2)  # 1 - cos(half), without cancellation
        return np.sqrt(np.maximum(0.0, 1.0 - z * z)), z
    if weighting == "cosine":
        return np.sqrt(a), np.sqrt(np.maximum(0.0, 1.0 - a))
    return np.sqrt(np.maximum(0.0, 1.0 - a * a)), a


def _polar(a: np.ndarray, phi: np.ndarray, weighting: str, spread: float = 180.0) -> np.ndarray:
    r, z = _radial_height(a.astype(np.float32), weighting, spread)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1).astype(np.float32)


def frames(n: np.ndarray):
    """Orthonormal tangent frames (t, b) about unit normals n (m, 3): Duff et al. 2017."""
    n = np.asarray(n, dtype=np.float32)
    nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    sign = np.where(nz >= 0, np.float32(1), np.float32(-1))
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    t = np.stack([1.0 + sign * nx * nx * a, sign * b, -sign * nx], axis=-1)
    bt = np.stack([b, sign + ny * ny * a, -ny], axis=-1)
    return t.astype(np.float32), bt.astype(np.float32)


def hemisphere_directions(normals: np.ndarray, keys: np.ndarray, n: int, sampler: str,
                          weighting: str, seed: int, first: int = 0, spread: float = 180.0) -> np.ndarray:
    """(m, n, 3) float32 world directions about each unit normal (m, 3).

    sampler : 'lattice' (aobake.lattice: n points, first must be 0), 'sobol', 'stratified' or
        'random' (unit_square).
    Samples (u0, u1) map by the polar map (cosine_hemisphere / uniform_hemisphere; with
    spread < 180 degrees, cone_directions: the cone of that full opening about the normal). For Sobol,
    the per-point random shift of u1 is a rotation of phi, so it is folded into the point's
    tangent frame and cos/sin of the base points are computed once for all points: about 8x
    cheaper than mapping every shifted sample, which matters next to embree's speed. u0 is
    digitally shifted (_sobol_local); a lattice's, rotated modulo 1 (_lattice_local).
    """
    t, b = frames(normals)
    nf = np.asarray(normals, dtype=np.float32)
    if sampler in ("sobol", "lattice"):
        keys = np.asarray(keys, dtype=np.int64)
        theta = (2.0 * np.pi) * hash_uniform(seed, keys, 1)[:, None]
        c, s = np.cos(theta), np.sin(theta)
        t, b = c * t + s * b, c * b - s * t
        local = _local(sampler, keys, n, weighting, seed, first, spread).transpose(1, 2, 0)
    else:
        u = unit_square(sampler, keys, n, seed, first)
        if spread != 180.0:
            local = cone_directions(u, weighting, spread)
        else:
            local = cosine_hemisphere(u) if weighting == "cosine" else uniform_hemisphere(u)
    frame = np.stack([t, b, nf], axis=1).astype(np.float32)  # (m, 3, 3): rows t, b, n
    # one small sgemm per point (a fused multiply-add chain per component); a planar `local` goes
    # in as BLAS's transposed operand, so the products are the same bits as from (m, n, 3) rows
    return np.matmul(local, frame)


def _local(sampler: str, keys: np.ndarray, n: int, weighting: str, seed: int, first: int,
           spread: float) -> np.ndarray:
    """(3, m, n) float32 tangent-frame directions of the Sobol or lattice samples (their u1 unrotated)."""
    if sampler == "lattice":
        return _lattice_local(keys, n, weighting, seed, first, spread)
    return _sobol_local(keys, n, weighting, seed, first, spread)


def _sobol_local(keys: np.ndarray, n: int, weighting: str, seed: int, first: int, spread: float) -> np.ndarray:
    """(3, m, n) float32 tangent-frame directions (x, y, z planes) of Sobol samples first..first + n
    of m points. Planar and written in place: each pass is one contiguous stream, without the
    (m, n) temporaries of each step.

    Each point randomises the shared points its own way: u1 (the angle) by a rotation, which is
    the frame's (hemisphere_directions), and u0 (the radius) by a random digital shift, an XOR
    of its 24 bits. The XOR keeps every prefix of 2^k samples a (0, k, 2)-net in (u0, phi) (a
    rotation moves the angle's intervals around the circle, where they have no end), which an
    additive shift of u0 breaks by wrapping large radii to small: F's RMSE at 256 rays is 8-10%
    lower (the floor under a disk, the bunny; Cornell box 5%), the error of about 1.12x the rays.
    Each sample stays uniform on the 2^-24 grid, as with the additive shift."""
    bits, base1 = (b[first:] for b in _sobol_table(first + n))
    local = np.empty((3, len(keys), n), dtype=np.float32)
    a = _digital_shift(bits, hash_bits(seed, keys, 0), local[0], local[1].view(np.int32))
    return _warped(local, a, base1, weighting, spread)


def _lattice_local(keys: np.ndarray, n: int, weighting: str, seed: int, first: int, spread: float) -> np.ndarray:
    """(3, m, n) float32 tangent-frame directions of the n points of the rank-1 lattice (aobake.lattice)
    of m points: u1 is rotated by the frame (hemisphere_directions), u0 by a random rotation
    modulo 1 of its 24 bits (a lattice shifted on the torus is the same lattice, each point uniform)."""
    bits, base1 = _lattice_points(n, first)
    local = np.empty((3, len(keys), n), dtype=np.float32)
    a = _rotated(bits, hash_bits(seed, keys, 0), local[0], local[1].view(np.int32))
    return _warped(local, a, base1, weighting, spread)


def _warped(local: np.ndarray, a: np.ndarray, base1: np.ndarray, weighting: str, spread: float) -> np.ndarray:
    """local (3, m, n) filled with the directions of the points (a = u0 (m, n) float32, which is
    local[0]; base1 = u1 (n,)) under the weighting's warp (_radial_height)."""
    if weighting == "cosine" and spread == 180.0:  # _radial_height's cosine warp, in place
        np.subtract(np.float32(1.0), a, out=local[2])  # exact and >= 2^-24: a is on the 2^-24 grid below 1
        np.sqrt(local[2], out=local[2])
        np.sqrt(a, out=a)
    else:
        r, z = _radial_height(a, weighting, spread)
        local[2] = z  # before r: the uniform warp's z is `a` itself
        local[0] = r
    phi = (2.0 * np.pi) * base1
    np.multiply(local[0], np.sin(phi).astype(np.float32), out=local[1])
    local[0] *= np.cos(phi).astype(np.float32)
    return local


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) float64 rotation of the unit quaternion q = (x, y, z, w) (glTF's order)."""
    x, y, z, w = np.asarray(q, np.float64)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
