"""Row-parallel sparse products and the denoiser's shared threads.  [pure numeric core; scipy]

aobake.denoise's pools are sparse (n, n) matrices applied to (n, c) arrays several times a bake;
scipy's sparse kernels and numpy's gathers release the GIL, so the rows are split into one block
per core and the blocks' products run on a process-wide executor.
"""

from __future__ import annotations

import os
import threading

import numpy as np

MAX_THREADS = 4  # threads over blocks at most (numpy's kernels release the GIL)
SPLIT_ROWS = 8000  # rows per thread at least: below it, one block (a thread's hand-off costs ~50 us)
_executor = None
_lock = threading.Lock()


def threads() -> int:
    """Threads of the shared executor: this machine's cores, at most MAX_THREADS."""
    return max(1, min(MAX_THREADS, os.cpu_count() or 1))


def block_rows(n: int) -> int:
    """Rows per block of an n-row matrix: one block per thread, each at least SPLIT_ROWS rows."""
    blocks = max(1, min(threads(), -(-n // SPLIT_ROWS)))
    return max(1, -(-n // blocks))


def in_blocks(items, work, at_most: int | None = None) -> list:
    """[work(item) for item in items], in order, on up to threads() threads (or at_most) of a pool
    of their own, joined before this returns, on an error or a Ctrl-C too (so no block still
    writes when the caller goes on); inline for one item or one thread."""
    items = list(items)
    count = min(threads() if at_most is None else min(at_most, threads()), len(items))
    if count <= 1:
        return [work(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(count) as pool:
        return list(pool.map(work, items))


def executor():
    """The process's threads for the denoiser's row-parallel work (created on first use). Its
    tasks are short (milliseconds) and hold references to every array they touch, so an
    interrupted bake never leaves one writing into freed memory."""
    global _executor
    with _lock:
        if _executor is None:
            from concurrent.futures import ThreadPoolExecutor

            _executor = ThreadPoolExecutor(threads(), thread_name_prefix="aobake-denoise")
        return _executor


class RowBlocks:
    """A sparse (n, n) matrix as CSR blocks of consecutive rows, whose products with dense
    x (n,) or (n, c) run on the shared threads: on the bunny at 256², a pooling of five columns
    takes 4.5 ms on two threads against 7.8 on one."""

    def __init__(self, blocks: tuple):
        self.blocks = blocks

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        if len(self.blocks) == 1:
            return np.asarray(self.blocks[0] @ x)
        return np.concatenate(list(executor().map(lambda b: np.asarray(b @ x), self.blocks)))
