"""Content-addressed cache: a key is the sha256 of everything that decides the value.

Entries are .npz files named by their key and carry the key inside; a file that cannot be read,
holds another key, or fails its own consistency check is reported and rebuilt, never trusted.
"""

from __future__ import annotations

import hashlib
import logging
import os
import zipfile

import numpy as np

from .exchange.atomic import atomic_path

log = logging.getLogger("aobake")

FORMAT = 1  # bump when the layout of an entry changes


def default_cache_dir() -> str:
    """$AOBAKE_CACHE, else $XDG_CACHE_HOME/aobake, else ~/.cache/aobake."""
    if os.environ.get("AOBAKE_CACHE"):
        return os.environ["AOBAKE_CACHE"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "aobake")


def content_key(kind: str, arrays: dict[str, np.ndarray], options: dict) -> str:
    """sha256 over a kind, named arrays (dtype, shape and bytes) and sorted options."""
    h = hashlib.sha256(f"aobake-cache/{FORMAT}/{kind}".encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"|{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(repr(sorted(options.items())).encode())
    return h.hexdigest()


class Cache:
    """A folder of `kind/key.npz` entries."""

    def __init__(self, root: str):
        self.root = root

    def path(self, kind: str, key: str) -> str:
        return os.path.join(self.root, kind, f"{key}.npz")

    def load(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        """The arrays stored under key, or None when absent or unusable (the file is removed)."""
        path = self.path(kind, key)
        if not os.path.exists(path):
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            return self._reject(path, f"unreadable ({type(exc).__name__})")
        if str(arrays.pop("__key__", "")) != key:
            return self._reject(path, "holds another key")
        return arrays

    def store(self, kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
        """Write an entry atomically; a cache that cannot be written only costs a warning."""
        path = self.path(kind, key)
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.savez(f, **{"__key__": np.array(key), **arrays})  # type: ignore[arg-type]
        except Exception as exc:  # the bake itself has succeeded; the cache is an optimisation
            log.warning("cache %s: cannot write (%s)", path, exc)

    def reject(self, kind: str, key: str, why: str) -> None:
        self._reject(self.path(kind, key), why)

    def _reject(self, path: str, why: str):
        log.warning("cache %s: %s; rebuilding", path, why)
        try:
            os.remove(path)
        except OSError:
            pass
        return None
