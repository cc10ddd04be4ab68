"""The cache's size cap: least-recently-used eviction after a store, the entry just stored kept,
a cap of 0 for no disk cache, AOBAKE_CACHE_SIZE read once, and several processes sharing one
folder. Use is ordered by setting mtimes (os.utime), never by sleeping."""

import logging
import multiprocessing
import os

import numpy as np
import pytest

from aobake.cache import DEFAULT_MAX_BYTES, Cache, default_max_bytes, format_size, parse_size
from aobake.errors import ConfigError

BIG = 1 << 40


def arrays(i: int, n: int = 1000) -> dict[str, np.ndarray]:
    """An entry's arrays: n float64 values that differ per i (every entry the same file size)."""
    return {"values": np.full(n, float(i))}


def key(i: int) -> str:
    return f"{i:064x}"


def fill(root, ids, kind="atlas", used=None) -> Cache:
    """Entries `ids` stored without a cap, their mtimes set to `used` (seconds) where given."""
    cache = Cache(str(root), max_bytes=BIG)
    for j, i in enumerate(ids):
        cache.store(kind, key(i), arrays(i))
        if used is not None:
            os.utime(cache.path(kind, key(i)), (used[j], used[j]))
    return cache


def kept(root) -> set[int]:
    return {int(e.path.rsplit("/", 1)[1][:-4], 16) for e in Cache(str(root), max_bytes=BIG).entries()}


def entry_size(root) -> int:
    sizes = {e.size for e in Cache(str(root), max_bytes=BIG).entries()}
    assert len(sizes) == 1
    return sizes.pop()


def test_eviction_removes_the_least_recently_used_and_a_load_counts_as_use(tmp_path):
    fill(tmp_path, [1, 2, 3], used=[100.0, 200.0, 300.0])
    s = entry_size(tmp_path)
    capped = Cache(str(tmp_path), max_bytes=2 * s + s // 2)  # room for two entries
    assert np.array_equal(capped.load("atlas", key(1))["values"], arrays(1)["values"])  # 1: now the newest
    capped.store("atlas", key(4), arrays(4))
    assert kept(tmp_path) == {1, 4}  # 2 (t=200) went, then 3 (t=300); 1 was used last


def test_the_entry_just_stored_survives_though_it_is_the_oldest(tmp_path):
    future = 4e9  # the others look more recently used than the new entry's "now"
    fill(tmp_path, [1, 2, 3], used=[future, future + 1, future + 2])
    s = entry_size(tmp_path)
    Cache(str(tmp_path), max_bytes=s + s // 2).store("atlas", key(4), arrays(4))
    assert kept(tmp_path) == {4}


def test_under_the_cap_nothing_is_evicted_and_sizes_add_up(tmp_path):
    cache = fill(tmp_path, [1, 2, 3])
    s = entry_size(tmp_path)
    Cache(str(tmp_path), max_bytes=4 * s).store("atlas", key(4), arrays(4))
    assert kept(tmp_path) == {1, 2, 3, 4}
    assert cache.usage().size == sum(p.stat().st_size for p in tmp_path.rglob("*.npz")) == 4 * s


def test_an_entry_larger_than_the_cap_is_not_kept_and_evicts_nothing(tmp_path, caplog):
    fill(tmp_path, [1, 2])
    s = entry_size(tmp_path)
    with caplog.at_level(logging.INFO, logger="aobake"):
        Cache(str(tmp_path), max_bytes=3 * s).store("atlas", key(9), arrays(9, n=4000))
    assert kept(tmp_path) == {1, 2}
    assert "not keeping" in caplog.text


def test_cap_zero_neither_writes_nor_reads(tmp_path):
    fill(tmp_path, [1])
    off = Cache(str(tmp_path), max_bytes=0)
    off.store("atlas", key(2), arrays(2))
    off.store("atlas", key(3), {})
    assert kept(tmp_path) == {1}  # nothing new, and nothing evicted
    assert off.load("atlas", key(1)) is None


def test_a_repeated_store_marks_the_entry_used(tmp_path):
    """An unchanged entry keeps its file (the atomic write leaves equal bytes alone), yet its
    store is a use: it must not be the next one evicted."""
    fill(tmp_path, [1, 2], used=[100.0, 200.0])
    s = entry_size(tmp_path)
    capped = Cache(str(tmp_path), max_bytes=2 * s + s // 2)
    capped.store("atlas", key(1), arrays(1))
    capped.store("atlas", key(3), arrays(3))
    assert kept(tmp_path) == {1, 3}


def test_an_entry_removed_by_another_process_is_a_miss_not_a_warning(tmp_path, caplog):
    cache = fill(tmp_path, [1])
    os.remove(cache.path("atlas", key(1)))
    with caplog.at_level(logging.WARNING, logger="aobake"):
        assert cache.load("atlas", key(1)) is None
        assert cache.load("denoise", key(5)) is None  # a kind never stored: no folder at all
    assert caplog.text == ""


class Stale(Cache):
    """A cache whose listing was taken before another process removed some of its entries."""

    def __init__(self, root, max_bytes, snapshot):
        super().__init__(root, max_bytes)
        self.snapshot = snapshot

    def entries(self, kind=None):
        return self.snapshot


def test_eviction_survives_entries_another_process_removed_after_the_listing(tmp_path):
    fill(tmp_path, [1, 2, 3], used=[100.0, 200.0, 300.0])
    s = entry_size(tmp_path)
    snapshot = Cache(str(tmp_path), max_bytes=BIG).entries()
    os.remove(Cache(str(tmp_path), max_bytes=BIG).path("atlas", key(1)))  # the oldest, gone meanwhile
    cache = Stale(str(tmp_path), s, snapshot)
    assert [e.path for e in cache.evict()] == [cache.path("atlas", key(2))]
    assert kept(tmp_path) == {3}  # 1 counted as gone, 2 removed; 3 fits


def _worker(root: str, cap: int, first: int, n: int, queue) -> None:
    """Store n entries and load the others' as they appear; report warnings and errors."""
    log = logging.getLogger("aobake")
    seen: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: seen.append(record.getMessage())  # type: ignore[method-assign]
    log.addHandler(handler)
    log.setLevel(logging.WARNING)
    try:
        cache = Cache(root, max_bytes=cap)
        for i in range(first, first + n):
            cache.store("atlas", key(i), arrays(i))
            cache.store("atlas", key(7), arrays(7))  # the same entry, written by every worker
            for j in (7, *(1000 * w + k for w in range(4) for k in range(i - first + 1))):  # many evicted
                got = cache.load("atlas", key(j))
                if got is not None and not np.array_equal(got["values"], arrays(j)["values"]):
                    seen.append(f"entry {j} holds other values")
    except Exception as exc:  # reported to the test, not swallowed
        seen.append(f"{type(exc).__name__}: {exc}")
    queue.put(seen)


def test_processes_sharing_a_small_cache_never_fail(tmp_path):
    """make -j bakes: four processes store and load at once in a folder that holds five entries,
    so each evicts the others' entries while they read them, and all write one entry alike."""
    fill(tmp_path / "probe", [0])
    s = entry_size(tmp_path / "probe")
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(str(tmp_path / "c"), 5 * s, 1000 * w, 15, queue)) for w in range(4)]
    for p in procs:
        p.start()
    reports = [queue.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    assert reports == [[], [], [], []]
    assert len(kept(tmp_path / "c")) <= 5


@pytest.mark.parametrize("text, n", [("0", 0), ("4096", 4096), ("500M", 500 << 20), ("2G", 2 << 30),
                                     ("2g", 2 << 30), ("1.5G", 3 << 29), ("64KiB", 64 << 10), ("1tb", 1 << 40),
                                     (" 10 M ", 10 << 20), ("100B", 100)])
def test_sizes_as_people_write_them(text, n):
    assert parse_size(text) == n


@pytest.mark.parametrize("text", ["2x", "-1", "G", "1e3", "2 GB extra", "½G"])
def test_a_bad_size_variable_names_itself(monkeypatch, text):
    monkeypatch.setenv("AOBAKE_CACHE_SIZE", text)
    with pytest.raises(ConfigError, match=r"^AOBAKE_CACHE_SIZE=.*: not a size"):
        Cache("unused")


def test_the_cap_comes_from_the_variable_else_the_default(monkeypatch):
    monkeypatch.delenv("AOBAKE_CACHE_SIZE", raising=False)
    assert default_max_bytes() == (DEFAULT_MAX_BYTES, "default") == (2 << 30, "default")
    monkeypatch.setenv("AOBAKE_CACHE_SIZE", "")
    assert default_max_bytes()[0] == DEFAULT_MAX_BYTES  # empty is unset, as for AOBAKE_CACHE
    monkeypatch.setenv("AOBAKE_CACHE_SIZE", "500M")
    assert Cache("unused").max_bytes == 500 << 20


@pytest.mark.parametrize("n, text", [(0, "0 B"), (1023, "1023 B"), (1536, "1.5 KiB"), (2 << 30, "2 GiB"),
                                     ((412 << 20) + (3 << 20) // 10, "412.3 MiB")])
def test_sizes_are_printed_in_the_units_they_are_read_in(n, text):
    assert format_size(n) == text
    assert abs(parse_size(text.replace(" ", "")) - n) <= n * 0.0005


def test_clear_removes_entries_of_a_kind_then_all_and_nothing_else(tmp_path):
    cache = fill(tmp_path, [1, 2])
    fill(tmp_path, [3], kind="denoise")
    s = entry_size(tmp_path)
    (tmp_path / "atlas" / "notes.txt").write_text("the user's own file")
    usage = cache.usage()
    assert usage.kinds == {"atlas": (2, 2 * s), "denoise": (1, s)} and (usage.entries, usage.size) == (3, 3 * s)
    assert cache.clear("atlas") == (2, 2 * s)
    assert cache.usage().kinds == {"denoise": (1, s)}
    assert cache.clear("atlas") == (0, 0)
    assert cache.clear() == (1, s)
    assert cache.usage().kinds == {} and (tmp_path / "atlas" / "notes.txt").exists()
    with pytest.raises(ConfigError, match="not a plain name"):
        cache.clear("../atlas")


def test_a_store_removes_what_a_killed_writer_left(tmp_path):
    """A writer killed mid-store (SIGKILL, the OOM killer) leaves KEY.tmp-PID-HEX.npz, which is no
    entry: nothing counted or removed it, so the folder grew past its cap. The next store's
    eviction removes it; a live writer's temporary (this process's) stays."""
    import subprocess
    import sys

    cache = fill(tmp_path, [1])
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = tmp_path / "atlas" / f"{key(7)}.tmp-{int(child.stdout)}-0123abcd.npz"  # that pid has exited
    live = tmp_path / "atlas" / f"{key(8)}.tmp-{os.getpid()}-0123abcd.npz"
    for p in (dead, live):
        p.write_bytes(b"half an entry")
    cache.store("atlas", key(2), arrays(2))
    assert not dead.exists() and live.exists() and kept(tmp_path) == {1, 2}
