"""The surface denoiser's design: neighbours and equivalent kernels, built once per atlas.
[pure numeric core; scipy KD-tree]

Every local polynomial fit aobake.denoise uses is a linear smoother, estimate = sum_k l_k F_k,
and its weights l (the equivalent kernel) depend only on the texels' positions, normals and
parts: on the atlas, never on the bake. So they are built once (a KD-tree query, a design matrix
and a small LDL^T solve per texel and radius) and kept for the next bake of the same texels
(`design`): in memory (the last KEEP), and in the atlas cache when the pipeline has one. A bake
is then a few gathers, batched dot products and sparse pooling: on the bunny at 256², about
2 us of CPU per texel with the design in memory, 4 us read from the cache, against about 22 us
to build it.

Neighbours are the texels nearest in 3-D on the same connected part of the mesh that face the
same way (see aobake.denoise). The kernels, per texel, are the linear fit (1, u, v, the
normal's two tilts, height) and the quadratic one (also u^2, uv, v^2) at each of SCALES; and,
on a sample of NOISE_ROWS texels, the widest quadratic fit with the texel itself left out (the
noise factor's residuals).
"""

from __future__ import annotations

import hashlib
import os
import threading
from dataclasses import dataclass

import numpy as np

from .lpa import equivalent_kernels
from .rowblocks import RowBlocks, block_rows, executor, in_blocks

SCALES = (1.5, 3.3)  # kernel radii in texel spacings, smallest first (others: see aobake.denoise)
MAX_NEIGHBOURS = 40  # a little over pi * 3.3^2 texels: the largest kernel's support
NORMAL_COS = 0.7  # neighbours facing more than ~45 degrees away are another surface (or a crease)
CHUNK = 4000  # texels per block: bounds the (chunk, K, p) design arrays
NOISE_ROWS = 8000  # texels sampled for the noise factor: one global ratio, to about 2%
POOL = 40  # neighbours whose risk estimates are pooled (aobake.denoise's aggregation)
NEAR_POOL = 8  # ... of the candidates' bias on the pilot (aobake.denoise.pilot_risk)
RISK_POOL = 16  # ... into each texel's error estimate (40 would claim 3% under the real error on the bunny)
STORE_BYTES = 256 << 20  # designs kept in the atlas cache from their first build (the bunny at 512²: 150 MB)
SECOND_STORE_BYTES = 1 << 30  # ... up to this from their second (the bunny at 1024²: 0.7 GB); larger: memory only
STORE_FORMAT = 2  # bump when the stored arrays change
BYTES_PER_TEXEL = 2700  # a kept design, all its arrays and pools (K = 40, two radii; 2677 measured on the bunny)
MEMORY_SHARE = 0.3  # of this machine's memory, at most, for a kept design (the bunny at 2048², 6.8 GB, on 24 GiB)
KEEP = 2  # designs kept in memory (most recent first): a bake's atlas and one more


@dataclass(frozen=True)
class Design:
    """What every bake of the same texels shares. n texels, K = MAX_NEIGHBOURS, S = len(SCALES).

    nbr (n, K) int32 neighbours, nearest first, -1 = none (the texel itself is the first);
    jj (n, K) intp the same with 0 for none (safe to gather, and np.take converts no index);
    W (n, S, K) float32 the linear fits' Epanechnikov weights at SCALES (0 beyond each support);
    L (n, K, 2S) float32 equivalent kernels: the linear fits at SCALES, then the quadratic ones;
    l2 (n, 2S) sum of their squares; lself (n, 2S) each one's weight on the texel itself;
    loo_rows (m,) the noise sample, loo_L (m, K) float32 the left-out kernels, loo_l2 (m,),
    loo_good (m,) bool (enough neighbours); h the texel spacing in model units;
    pool: pool @ x (n, c) is each texel's mean of x over its first POOL neighbours, pool_near
    and pool_risk the same over NEAR_POOL and RISK_POOL;
    part (n,) the texels' part labels; Wsparse the same weights as W, one CSR per radius."""

    nbr: np.ndarray
    jj: np.ndarray
    W: np.ndarray
    L: np.ndarray
    l2: np.ndarray
    lself: np.ndarray
    loo_rows: np.ndarray
    loo_L: np.ndarray
    loo_l2: np.ndarray
    loo_good: np.ndarray
    h: float
    pool: RowBlocks  # (n, n) float64: the mean over each texel's first POOL neighbours
    part: np.ndarray
    Wsparse: tuple  # W as S scipy.sparse CSR (n, n) float32, for B's sums
    pool_near: RowBlocks  # as pool, over NEAR_POOL
    pool_risk: RowBlocks  # as pool, over RISK_POOL


_cache: list[tuple[str, Design]] = []
_lock = threading.Lock()


def design(position: np.ndarray, normal: np.ndarray, part, fixing: tuple = (), store=None) -> tuple[Design, str]:
    """(Design, where it came from: "memory", "cache" or "built") of texels at position (n, 3),
    unit normal (n, 3) and part (n,) labels, or a function returning them (called only to build;
    then the arrays `fixing`, which determine the labels, stand for them in the key).

    Kept in memory by a sha256 of exactly these arrays and the design's parameters, so another
    atlas, resolution or mesh never reuses one; store (an aobake.cache.Cache, or None) keeps it
    on disk too, under the same key (keep: up to STORE_BYTES at once, larger ones once the atlas's
    design is built a second time)."""
    arrays = (position, normal, *(fixing if callable(part) else (part,)))
    key = _disk_key(arrays)  # sha256: twice blake2b's speed here (SHA extensions)
    with _lock:
        for i, (k, d) in enumerate(_cache):
            if k == key:
                _cache.insert(0, _cache.pop(i))
                return d, "memory"
    found = _from_arrays(store.load("denoise", key), len(position)) if store is not None else None
    source = "built" if found is None else "cache"
    if found is None:
        found = build(position, normal, part() if callable(part) else np.asarray(part))
        if store is not None:
            keep(store, key, found)
    with _lock:
        _cache.insert(0, (key, found))
        del _cache[KEEP:]
    return found, source


def keep(store, key: str, d: Design) -> None:
    """Store the design d under key in the cache `store`: at once up to STORE_BYTES; a larger one,
    up to SECOND_STORE_BYTES, only when the same atlas's design has been built before, which a
    marker entry of a few bytes (kind "denoise-built") records. Writing 0.7 GB adds about 40% to
    the build of the bunny's 1024² design (8.8 s) and reading it back takes 1.2-1.4 s: worth it
    for an artist re-baking one asset (from the third bake on), pure cost for a batch whose
    assets are each baked once, which so writes no large design."""
    nbytes = _nbytes(d)
    if nbytes <= STORE_BYTES or (nbytes <= SECOND_STORE_BYTES and store.load("denoise-built", key) is not None):
        store.store("denoise", key, _to_arrays(d))
    elif nbytes <= SECOND_STORE_BYTES:
        store.store("denoise-built", key, {"texels": np.array(len(d.nbr))})


def _disk_key(arrays) -> str:
    """sha256 over the design's parameters and the arrays (dtype, shape, bytes): aobake.cache's
    content-key scheme, under the kind "denoise"."""
    h = hashlib.sha256(f"aobake-cache/denoise/{STORE_FORMAT}/{SCALES}/{MAX_NEIGHBOURS}/{NORMAL_COS}/"
                       f"{POOL}/{NOISE_ROWS}".encode())
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.view(np.uint8).ravel().data)
    return h.hexdigest()


STORED = ("nbr", "W", "L", "loo_rows", "loo_L", "loo_good", "h", "part")


def _to_arrays(d: Design) -> dict[str, np.ndarray]:
    """What a Design needs on disk (STORED): the rest is derived (_assemble)."""
    return {"nbr": d.nbr, "W": d.W, "L": d.L, "loo_rows": d.loo_rows, "loo_L": d.loo_L,
            "loo_good": d.loo_good, "h": np.array(d.h), "part": d.part}


def _nbytes(d: Design) -> int:
    return sum(a.nbytes for a in _to_arrays(d).values())


def _from_arrays(a: dict[str, np.ndarray] | None, n: int) -> Design | None:
    """The Design stored as `a` (_to_arrays) for n texels, or None when absent or inconsistent
    (shapes, indices out of range): a cache entry is checked, never trusted."""
    if a is None or set(a) != set(STORED):
        return None
    nbr, W, L, rows = a["nbr"], a["W"], a["L"], a["loo_rows"]
    S = len(SCALES)
    ok = (nbr.ndim == 2 and len(nbr) == n and W.shape == (n, S, nbr.shape[1]) and L.shape == nbr.shape + (2 * S,)
          and a["part"].shape == (n,) and a["loo_L"].shape == (len(rows), nbr.shape[1])
          and a["loo_good"].shape == rows.shape and n > 0 and int(nbr.min()) >= -1 and int(nbr.max()) < n
          and (len(rows) == 0 or (int(rows.min()) >= 0 and int(rows.max()) < n))
          and W.dtype == L.dtype == a["loo_L"].dtype == np.float32)
    if not ok:
        return None
    return _assemble(nbr, W, L, rows, a["loo_L"], a["loo_good"].astype(bool), float(a["h"]), a["part"])


def _assemble(nbr, W, L, loo_rows, loo_L, loo_good, h: float, part) -> Design:
    """A Design from its stored arrays and what follows from them."""
    kept = L.shape[1] > 0  # else built for a consumer: nothing of the kernels kept
    # float32 sums of 40 squares (relative error 6e-7): 2.5x faster than float64 (0.13 s at 1024²)
    l2 = np.einsum("nkc,nkc->nc", L, L).astype(np.float64) if kept else np.zeros((len(nbr), 0))
    lself = L[:, 0, :].astype(np.float64) if kept else np.zeros((len(nbr), 0))
    # the five sparse matrices are built on the shared threads (1024²: 0.5 s on one)
    pools = [executor().submit(_pool, nbr, size) for size in (POOL, NEAR_POOL, RISK_POOL)]
    weights = [executor().submit(_sparse, nbr, W[:, si]) for si in range(W.shape[1] if kept else 0)]
    pool, near, risk = (f.result() for f in pools)
    jj = nbr.astype(np.intp)
    jj[jj < 0] = 0
    return Design(np.asarray(nbr, dtype=np.int32), jj, W, L, l2, lself,
                  loo_rows, loo_L, (loo_L.astype(np.float64) ** 2).sum(axis=1), loo_good, h, pool, part,
                  tuple(f.result() for f in weights), near, risk)


def tangent_frames(normal: np.ndarray):
    """Orthonormal (t, b) about unit normals (n, 3) (Duff et al. 2017)."""
    nx, ny, nz = normal[:, 0], normal[:, 1], normal[:, 2]
    sign = np.where(nz >= 0, 1.0, -1.0)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    t = np.stack([1.0 + sign * nx * nx * a, sign * b, -sign * nx], axis=-1)
    bt = np.stack([b, sign + ny * ny * a, -ny], axis=-1)
    return t, bt


def neighbours(position: np.ndarray, normal: np.ndarray, part: np.ndarray, k: int = MAX_NEIGHBOURS):
    """(n, k) neighbour indices (-1 = none), nearest first, and the texel spacing h.

    Neighbours lie within SCALES[-1] * h in 3-D, on the same part, facing alike (normals within
    about 45 degrees). The texel itself is its own first neighbour. h is the median distance to
    the four nearest texels (an atlas has one texel density), over a sample of NOISE_ROWS.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(position)
    every = position[:: max(1, len(position) // NOISE_ROWS)]  # a sample fixes one median spacing
    d4, _ = _query(tree, every, k=min(5, len(position)))
    h = float(np.median(d4[:, 1:])) if len(position) > 1 else 1.0
    h = h if h > 0 else 1.0
    k = min(k, len(position))
    d, j = _query(tree, position, k=k, distance_upper_bound=SCALES[-1] * h)
    j = np.where(np.isfinite(d), j, -1).reshape(len(position), k)
    jj = np.where(j >= 0, j, 0)
    ok = (j >= 0) & (np.take(part, jj) == part[:, None])  # np.take: several times faster than [jj]
    unit = normal.astype(np.float32)  # the facing test needs no more, and gathers half the bytes
    ok &= np.einsum("nd,nkd->nk", unit, np.take(unit, jj, axis=0)) > NORMAL_COS
    return np.where(ok, j, -1), h


def _query(tree, points: np.ndarray, **kw) -> tuple[np.ndarray, np.ndarray]:
    """tree.query(points, **kw) by blocks on our threads (scipy releases the GIL): scipy's own
    workers=-1 threads ran on after a Ctrl-C interrupted its join, writing into freed arrays
    (rc -11); ours are joined before the interrupt goes on."""
    parts = each_block(np.arange(len(points)), lambda rows: tree.query(points[rows], **kw))
    if not parts:
        return tree.query(points, **kw)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def each_block(rows: np.ndarray, work) -> list:
    """work(block rows) for blocks of CHUNK of `rows`, on up to threads() threads (numpy's kernels
    release the GIL; blocks write disjoint rows). Returns the results in order."""
    return in_blocks([rows[s:s + CHUNK] for s in range(0, len(rows), CHUNK)], work)


def support(radius: float, k: int) -> int:
    """Neighbours a kernel of this radius looks at: twice its disk's texels, at most k."""
    return min(k, int(2.0 * np.pi * radius * radius) + 4)


class _Block:
    """Regressors of one block of texels against their neighbours (float32: memory bound)."""

    def __init__(self, sl, position, normal, t, b, nbr):
        """position (n, 3) float32 in texel spacings (from any common origin), unit normal, t, b
        (n, 3) float32 of the texels; nbr (n, K) their neighbours (-1 = none); sl the block's rows."""
        j = nbr[sl]
        self.ok = j >= 0
        self.jj = np.where(self.ok, j, 0)
        rel = np.take(position, self.jj, axis=0) - position[sl, None, :]  # np.take: faster than [jj]
        frame = np.stack([t[sl], b[sl], normal[sl]], axis=2)  # (m, 3, 3): columns t, b, n
        local = np.matmul(rel, frame)  # (m, k, 3): u, v, height
        self.r2 = np.einsum("mkd,mkd->mk", local, local)
        tilt = np.matmul(np.take(normal, self.jj, axis=0) - normal[sl, None, :], frame[:, :, :2])  # (m, k, 2)
        c = np.float32(1.0 / SCALES[-1])  # regressors in units of the widest radius: A stays well scaled
        phi = np.empty(local.shape[:2] + (9,), dtype=np.float32)  # (m, k, 9): linear fits use the first 6
        phi[..., 0] = 1.0
        np.multiply(local[..., :2], c, out=phi[..., 1:3])
        phi[..., 3:5] = tilt
        np.multiply(local[..., 2], c, out=phi[..., 5])
        np.multiply(phi[..., 1], phi[..., 1], out=phi[..., 6])
        np.multiply(phi[..., 1], phi[..., 2], out=phi[..., 7])
        np.multiply(phi[..., 2], phi[..., 2], out=phi[..., 8])
        self.phi = phi

    def weights(self, radius: float, ks: int) -> np.ndarray:
        """(m, ks) Epanechnikov weights of the first ks neighbours at this radius."""
        return epanechnikov(self.r2[:, :ks], self.ok[:, :ks], radius)


def epanechnikov(r2: np.ndarray, ok: np.ndarray, radius) -> np.ndarray:
    """Kernel weights max(0, 1 - r^2 / radius^2) (float32) where ok, else 0; radius a scalar or
    a column (m, 1)."""
    w = 1.0 - r2 * (np.float32(1.0) / np.square(np.asarray(radius, dtype=np.float32)))
    return np.where(ok, np.maximum(w, 0.0), 0.0).astype(np.float32)


def build(position: np.ndarray, normal: np.ndarray, part: np.ndarray, consume=None) -> Design:
    """The Design (see its fields) of texels at position (n, 3), unit normal (n, 3), part (n,).

    consume(rows, L, W, jj): the kernels of blocks of rows are handed to it and not kept (the
    Design's L and W are then empty, shape (n, 0, 0)): over MEMORY_SHARE of this machine's
    memory a kept design would not fit beside the bake (about 2.7 kB a texel)."""
    position = np.asarray(position, dtype=np.float64)
    normal = np.asarray(normal, dtype=np.float64)
    nbr, h = neighbours(position, normal, part)
    n, k = nbr.shape
    t, b = tangent_frames(normal)
    frames = (((position - position.mean(axis=0)) / h).astype(np.float32), normal.astype(np.float32),
              t.astype(np.float32), b.astype(np.float32))  # the regressors' inputs, in texel spacings
    S = len(SCALES)
    L = np.zeros((n, k, 2 * S) if consume is None else (n, 0, 0), dtype=np.float32)
    W = np.zeros((n, S, k) if consume is None else (n, 0, 0), dtype=np.float32)
    step = max(1, n // NOISE_ROWS)

    def block(rows: np.ndarray):
        blk = _Block(rows, *frames, nbr)
        Lb, Wb = np.zeros((len(rows), k, 2 * S), dtype=np.float32), np.zeros((len(rows), S, k), dtype=np.float32)
        for si, radius in enumerate(SCALES):
            ks = support(radius, k)
            Wb[:, si, :ks] = w = blk.weights(radius, ks)
            Lb[:, :ks, si], Lb[:, :ks, S + si] = equivalent_kernels(blk.phi[:, :ks], w, radius, SCALES[-1], (6, 9))
        if consume is None:
            L[rows], W[rows] = Lb, Wb
        else:
            consume(rows, Lb, Wb, blk.jj)
        sample = np.flatnonzero(rows % step == 0)  # the noise factor's left-out fits
        ks = support(SCALES[-1], k)
        w = blk.weights(SCALES[-1], ks)[sample]
        w[:, 0] = 0.0
        lk = np.zeros((len(sample), k), dtype=np.float32)
        lk[:, :ks] = equivalent_kernels(blk.phi[sample, :ks], w, SCALES[-1], SCALES[-1], (9,))[0]
        return rows[sample], lk, w[:, 1:].sum(axis=1) > 3.0

    parts = each_block(np.arange(n), block)
    loo_rows = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, dtype=np.int64)
    loo_L = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, k), dtype=np.float32)
    loo_good = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0, dtype=bool)
    return _assemble(nbr, W, L, loo_rows, loo_L, loo_good, h, part)


def too_large(n: int) -> bool:
    """Whether a design of n texels would take over MEMORY_SHARE of this machine's memory."""
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return False
    return n * BYTES_PER_TEXEL > MEMORY_SHARE * have


def _sparse(nbr: np.ndarray, w: np.ndarray):
    """CSR (n, n) float32 of the weights w (n, K) on the neighbours nbr (n, K), zeros left out."""
    from scipy.sparse import csr_matrix

    keep = (nbr >= 0) & (w != 0)
    indptr = np.r_[0, np.cumsum(keep.sum(axis=1))]
    return csr_matrix((w[keep], nbr[keep], indptr), shape=(len(nbr),) * 2)


def _pool(nbr: np.ndarray, size: int) -> RowBlocks:
    """(n, n) float64 RowBlocks: row i averages its first `size` neighbours (itself included).
    Built from its row pointers: a product needs no sorted columns, and sorting cost as much as
    the rest. float64, as what it pools is: float32 was converted at every product."""
    from scipy.sparse import csr_matrix

    blocks = []
    step = block_rows(len(nbr))
    for s in range(0, len(nbr), step):
        near = nbr[s:s + step, :size]
        ok = near >= 0
        count = ok.sum(axis=1)
        indptr = np.r_[0, np.cumsum(count)]
        blocks.append(csr_matrix((np.repeat(1.0 / np.maximum(count, 1), count), near[ok], indptr),
                                 shape=(len(near), len(nbr))))
    return RowBlocks(tuple(blocks))


def forget() -> None:
    """Drop every kept design (a benchmark's cold start; memory)."""
    with _lock:
        _cache.clear()
