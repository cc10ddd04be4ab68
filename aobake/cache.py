"""Content-addressed cache: a key is the sha256 of everything that decides the value.

Entries are .npz files named by their key (`ROOT/KIND/KEY.npz`: kind `atlas` for unwrapped
atlases, `denoise` for the denoiser's designs) and carry the key inside; a file that cannot be
read, holds another key, or fails its own consistency check is reported and rebuilt, never trusted.

The folder is capped (ccache's max_size): after each store, while the entries together exceed the
cap, the least recently used ones are removed, never the one just stored. Use is the entry file's
mtime, set on each store and each successful load (atime is not kept on noatime mounts). The cap
is $AOBAKE_CACHE_SIZE (500M, 2G; 0: no disk cache at all), else DEFAULT_MAX_BYTES. It is a
property of the folder, which every bake of a user shares (make -j bakes, farm nodes), not of one
bake, so it is read here and nowhere else rather than being a bake setting: one bake with a small
--cache-size would empty the folder of everyone else's entries, and `aobake cache info` could not
know the cap a bake used.

Several processes may share the folder: entries are written whole under a temporary name and
renamed into place (exchange.atomic), evictions take a lock on the folder so that two of them do
not both remove what one would have, and an entry removed by another process is a miss, never an
error.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import zipfile
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .exchange.atomic import atomic_path, folder_locks, remove_stale

log = logging.getLogger("aobake")

FORMAT = 1  # bump when the layout of an entry changes

# The default cap. The largest entries are the denoiser's designs: about 1.1 kB a covered texel
# on disk (the bunny at 512²: 150 MB), kept from their first build up to 256 MiB, and up to 1 GiB
# (the bunny at 1024²: 0.7 GB) only from the second build of one atlas (denoise_design.keep);
# atlases are a few MB for a million faces. 2 GiB holds the designs of a dozen 512² bakes, or two
# at 1024², besides thousands of atlases: a project's working set, at a small share of a disk
# (ccache's default is 5 GiB, for a compiler's objects).
DEFAULT_MAX_BYTES = 2 << 30
SIZE_VARIABLE = "AOBAKE_CACHE_SIZE"
UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}
_SIZE = re.compile(r"(\d+(?:\.\d*)?|\.\d+)\s*([kmgt]?)(?:i?b)?", re.I)
_ENTRY = re.compile(r"[0-9a-f]{64}\.npz")  # KEY.npz; a writer's temporary KEY.tmp-PID-HEX.npz is not one
_KIND = re.compile(r"[A-Za-z0-9_-]+")


def default_cache_dir() -> str:
    """$AOBAKE_CACHE, else $XDG_CACHE_HOME/aobake, else ~/.cache/aobake."""
    if os.environ.get("AOBAKE_CACHE"):
        return os.environ["AOBAKE_CACHE"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "aobake")


def parse_size(text: str) -> int:
    """Bytes of a size as people write it: '500M', '2G', '1.5g', '64KiB', '0', '4096' (bytes);
    K, M, G, T are powers of 1024. ValueError when `text` is not one."""
    m = _SIZE.fullmatch(text.strip())
    if m is None:
        raise ValueError(text)
    return int(float(m[1]) * UNITS[m[2].lower()])


def default_max_bytes() -> tuple[int, str]:
    """(the cap in bytes, where it comes from: 'AOBAKE_CACHE_SIZE=...' or 'default'). An empty
    variable is unset; a bad value is a ConfigError naming the variable."""
    text = os.environ.get(SIZE_VARIABLE, "").strip()
    if not text:
        return DEFAULT_MAX_BYTES, "default"
    try:
        return parse_size(text), f"{SIZE_VARIABLE}={text}"
    except ValueError:
        raise ConfigError(f"{SIZE_VARIABLE}={text!r}: not a size (bytes, or a number with K, M, G or T: "
                          f"500M, 2G; 0 turns the disk cache off)") from None


def format_size(n: int) -> str:
    """'0 B', '812 B', '1.5 KiB', '412.3 MiB', '2 GiB': binary units, as parse_size reads them."""
    for unit, scale in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f}".removesuffix(".0") + f" {unit}"
    return f"{n} B"


def content_key(kind: str, arrays: dict[str, np.ndarray], options: dict) -> str:
    """sha256 over a kind, named arrays (dtype, shape and bytes) and sorted options."""
    h = hashlib.sha256(f"aobake-cache/{FORMAT}/{kind}".encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"|{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(repr(sorted(options.items())).encode())
    return h.hexdigest()


@dataclass(frozen=True)
class Entry:
    """One entry file: its kind, path, size in bytes and last use (mtime, seconds since the epoch)."""

    kind: str
    path: str
    size: int
    used: float


@dataclass(frozen=True)
class Usage:
    """What `aobake cache info` reports: the folder, the cap (bytes; 0 = off) and where it comes
    from, and per kind (sorted by name) the number of entries and their bytes."""

    root: str
    max_bytes: int
    cap_from: str
    kinds: dict[str, tuple[int, int]]

    @property
    def entries(self) -> int:
        return sum(n for n, _ in self.kinds.values())

    @property
    def size(self) -> int:
        return sum(b for _, b in self.kinds.values())


class Cache:
    """A folder of `kind/key.npz` entries, at most `max_bytes` of them together (None: the cap
    of default_max_bytes(); 0: nothing is read or written)."""

    def __init__(self, root: str, max_bytes: int | None = None):
        self.root = root
        if max_bytes is None:
            self.max_bytes, self.cap_from = default_max_bytes()
        else:
            self.max_bytes, self.cap_from = max_bytes, "given"

    def path(self, kind: str, key: str) -> str:
        return os.path.join(self.root, kind, f"{key}.npz")

    def load(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        """The arrays stored under key, or None when absent (another process may just have evicted
        it) or unusable (the file is removed). A hit marks the entry used."""
        if self.max_bytes == 0:
            return None
        path = self.path(kind, key)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (FileNotFoundError, NotADirectoryError):
            return None
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            return self._reject(path, f"unreadable ({type(exc).__name__})")
        if str(arrays.pop("__key__", "")) != key:
            return self._reject(path, "holds another key")
        _touch(path)
        return arrays

    def store(self, kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
        """Write an entry atomically, then evict the least recently used others while the folder
        exceeds the cap. An entry larger than the whole cap is not kept; a cache that cannot be
        written only costs a warning."""
        if self.max_bytes == 0:
            return
        path = self.path(kind, key)
        size = sum(np.asarray(a).nbytes for a in arrays.values())
        if size > self.max_bytes:
            log.info("cache: not keeping a %s entry of %s, over the cap of %s (%s)", kind, format_size(size),
                     format_size(self.max_bytes), self.cap_from)
            return
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.savez(f, **{"__key__": np.array(key), **arrays})  # type: ignore[arg-type]
            _touch(path)  # an unchanged entry keeps its file (atomic_path), so mark its use here
            self.evict(keep=path)
        except Exception as exc:  # the bake itself has succeeded; the cache is an optimisation
            log.warning("cache %s: cannot write (%s)", path, exc)

    def entries(self, kind: str | None = None) -> list[Entry]:
        """Every entry of the folder (or of one kind), in no particular order; one that another
        process removes meanwhile is left out."""
        kinds = [kind] if kind is not None else self.kinds()
        out = []
        for k in kinds:
            try:
                with os.scandir(os.path.join(self.root, k)) as found:
                    for item in found:
                        if _ENTRY.fullmatch(item.name):
                            with contextlib.suppress(OSError):  # evicted or cleared by another process
                                st = item.stat()
                                out.append(Entry(k, item.path, st.st_size, st.st_mtime))
            except OSError:  # no such kind (yet), or not a folder
                continue
        return out

    def kinds(self) -> list[str]:
        """The kinds (sub-folders) the folder holds, sorted."""
        return [d for d in _names(self.root) if _KIND.fullmatch(d)]

    def evict(self, keep: str | None = None) -> list[Entry]:
        """Remove the least recently used entries, never `keep` (a path), until the folder holds
        at most max_bytes; returns those removed. One process evicts at a time (a lock on the
        folder, where the file system has locks), so each sees what the previous one left. The
        temporaries of writers that died mid-write (a killed bake's half 0.7 GB design) go first:
        they are no entries, so nothing else would count or remove them."""
        removed = []
        with contextlib.ExitStack() as held:
            with contextlib.suppress(OSError):  # no locks (an NFS mount without them): evict unlocked
                held.enter_context(folder_locks([self.root]))
            for k in self.kinds():
                remove_stale(os.path.join(self.root, k))
            entries = self.entries()
            total = sum(e.size for e in entries)
            for e in sorted(entries, key=lambda e: (e.used, e.path)):
                if total <= self.max_bytes:
                    break
                if e.path == keep:
                    continue
                if _remove(e.path):
                    removed.append(e)
                total -= e.size  # gone either way: a file removed by another process counts no more
        if removed:
            log.info("cache: removed %d least recently used entries (%s) to stay under %s (%s)", len(removed),
                     format_size(sum(e.size for e in removed)), format_size(self.max_bytes), self.cap_from)
        return removed

    def usage(self) -> Usage:
        """The folder, its cap and, per kind, the number of entries and their bytes."""
        kinds: dict[str, tuple[int, int]] = {}
        for e in self.entries():
            n, size = kinds.get(e.kind, (0, 0))
            kinds[e.kind] = (n + 1, size + e.size)
        return Usage(self.root, self.max_bytes, self.cap_from, dict(sorted(kinds.items())))

    def clear(self, kind: str | None = None) -> tuple[int, int]:
        """Remove every entry (or those of one kind) and the temporaries dead writers left;
        returns (entries removed, bytes freed). Only KEY.npz files are removed, so a folder that
        holds other files keeps them; a kind that is not a plain name (a path) is a ConfigError."""
        if kind is not None and not _KIND.fullmatch(kind):
            raise ConfigError(f"cache kind {kind!r}: not a plain name (letters, digits, '-' and '_'; "
                              f"this folder holds: {', '.join(self.usage().kinds) or 'nothing'})")
        count = freed = 0
        for e in self.entries(kind):
            if _remove(e.path):
                count, freed = count + 1, freed + e.size
        for k in [kind] if kind is not None else self.kinds():
            remove_stale(os.path.join(self.root, k))
        return count, freed

    def reject(self, kind: str, key: str, why: str) -> None:
        self._reject(self.path(kind, key), why)

    def _reject(self, path: str, why: str):
        log.warning("cache %s: %s; rebuilding", path, why)
        _remove(path)
        return None


def _names(folder: str) -> list[str]:
    """The names in `folder`; none when it is missing or not a folder."""
    try:
        return sorted(os.listdir(folder))
    except OSError:
        return []


def _touch(path: str) -> None:
    """Mark an entry used now; an entry another process removed, or a read-only shared cache, stays as it is."""
    with contextlib.suppress(OSError):
        os.utime(path)


def _remove(path: str) -> bool:
    """Remove a file; False when it was already gone (another process) or cannot be removed."""
    try:
        os.remove(path)
        return True
    except OSError:
        return False
