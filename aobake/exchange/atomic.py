"""All-or-nothing writes: every file is written under a temporary name in its own folder, checked,
synced, and renamed into place only when every file of the set is complete (the manifest last).

Temporary names carry the writer's pid (NAME.tmp-<pid>-<8 hex>.ext, the extension kept so that
image writers pick the format), so the next run can remove the ones a killed process left
without touching those of a live one. A failure or an interrupt removes this run's temporaries
and any output folder the run created; the previous complete set stays as it was.
"""

from __future__ import annotations

import contextlib
import filecmp
import hashlib
import os
import re
import shutil
import signal
import threading
import uuid

from ..errors import OutputError

TMP_PATTERN = re.compile(r"\.tmp-(\d+)-[0-9a-f]{8}(?=\.|$)")


def temp_name(path: str) -> str:
    """A temporary name beside `path`: same folder, same extension, this process's pid."""
    root, ext = os.path.splitext(os.fspath(path))
    return f"{root}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}{ext}"


def _process_start(pid: int) -> float | None:
    """When process `pid` started (seconds since the epoch), from /proc; None where unknown."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/stat", encoding="ascii") as f:
            boot = next(int(line.split()[1]) for line in f if line.startswith("btime"))
        return boot + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _owner_alive(pid: int, mtime: float) -> bool:
    """Whether the process that wrote a temporary (pid, last modified at mtime) may still be writing."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    started = _process_start(pid)
    return started is None or started <= mtime + 1.0  # a process started after the file was written reuses the pid


def remove_stale(folder: str) -> list[str]:
    """Remove the temporary files and staging folders in `folder` that a dead process left;
    returns their paths."""
    removed: list[str] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = TMP_PATTERN.search(entry.name)
        if m is None:
            continue
        try:
            if _owner_alive(int(m.group(1)), entry.stat(follow_symlinks=False).st_mtime):
                continue
            if entry.is_dir(follow_symlinks=False):  # a staging folder
                shutil.rmtree(entry.path)
            elif entry.is_file(follow_symlinks=False):
                os.remove(entry.path)
            else:
                continue
            removed.append(entry.path)
        except OSError:
            continue
    return removed


@contextlib.contextmanager
def folder_locks(folders):
    """Exclusive locks (flock) on folders, taken in sorted order so that two holders never wait
    on each other in a circle; released when the block ends or the process dies. A folder that
    cannot be opened is not locked (its renames then fail or succeed on their own)."""
    import fcntl

    fds = []
    try:
        for folder in sorted(folders):
            try:
                fd = os.open(folder, os.O_RDONLY)
            except OSError:
                continue
            fds.append(fd)
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        for fd in fds:
            os.close(fd)  # closing releases the lock


@contextlib.contextmanager
def deferred_signals():
    """SIGINT and SIGTERM wait until the block is done (in the main thread): a set of renames
    is not cut in the middle. Elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    mask = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, mask)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def file_record(path: str) -> dict:
    """{'size', 'sha256'} of a file: what a manifest stores to prove its files are its own."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
            size += len(block)
    return {"size": size, "sha256": h.hexdigest()}


class Transaction:
    """A set of files written together: `path(final)` gives the temporary name to write; `commit()`
    renames them all into place (those marked `last` after the others); `abort()` removes them.

    Folders made by `folder()` are removed again on abort when they are still empty.
    """

    def __init__(self):
        self.pairs: list[tuple[str, str, bool]] = []  # (final, temporary, last)
        self.stages: list[tuple[str, str]] = []  # (folder, its staging folder)
        self.last_names: set[str] = set()  # staged file names moved after all others
        self.created: list[str] = []
        self._lock = threading.Lock()
        self.done = False

    def folder(self, path: str) -> str:
        """Make sure folder `path` exists (remembering what this makes) and clear its stale temporaries."""
        path = os.fspath(path)
        missing = []
        head = os.path.abspath(path)
        while head and not os.path.isdir(head):
            missing.append(head)
            parent = os.path.dirname(head)
            if parent == head:
                break
            head = parent
        for d in reversed(missing):
            try:
                os.mkdir(d)
            except FileExistsError:
                if not os.path.isdir(d):
                    raise OutputError(f"{path}: cannot create output folder ({d} is a file)") from None
                continue
            except OSError as exc:
                raise OutputError(f"{path}: cannot create output folder ({exc.strerror or exc})") from None
            with self._lock:
                self.created.append(d)
        if not os.access(path, os.W_OK):
            raise OutputError(f"{path}: output folder is not writable")
        remove_stale(path)
        return path

    def staging(self, folder: str) -> str:
        """A new hidden folder in `folder` (.aobake.tmp-<pid>-<hex>, made with `folder` when missing)
        into which a whole set is written under its final names; commit moves each file up into
        `folder`, those named by `last()` after the others."""
        self.folder(folder)
        stage = os.path.join(folder, f".aobake.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
        try:
            os.mkdir(stage)
        except OSError as exc:
            raise OutputError(f"{folder}: cannot write ({exc.strerror or exc})") from None
        with self._lock:
            self.stages.append((folder, stage))
        return stage

    def last(self, name: str) -> None:
        """Move the staged file `name` (a base name) after every other one: the manifest."""
        self.last_names.add(os.path.basename(name))

    def _staged(self) -> list[tuple[str, str, bool]]:
        """(final, staged, last) of every file written into the staging folders so far."""
        out = []
        for folder, stage in self.stages:
            for name in sorted(os.listdir(stage)):
                if TMP_PATTERN.search(name) is None:  # a writer's own temporary is not part of the set
                    out.append((os.path.join(folder, name), os.path.join(stage, name), name in self.last_names))
        return out

    def path(self, final: str, last: bool = False) -> str:
        """The temporary name under which to write `final`."""
        final = os.fspath(final)
        tmp = temp_name(final)
        with self._lock:
            self.pairs.append((final, tmp, last))
        return tmp

    def temporary(self, final: str) -> str:
        """The temporary name already given for `final`."""
        for f, tmp, _ in self.pairs:
            if f == final:
                return tmp
        raise KeyError(final)

    def records(self) -> dict[str, dict]:
        """{final path: file_record} of every written file not marked last."""
        return {f: file_record(tmp) for f, tmp, last in self.pairs + self._staged() if not last}

    def commit(self) -> None:
        """Check, sync and rename every file into place, the `last` ones after all others; a file
        whose bytes equal the existing one's is left untouched (make's timestamps keep meaning).
        The renames hold a lock on each target folder (folder_locks): two runs writing the same
        names into one folder leave one run's complete set, never a mix of both."""
        self.pairs += self._staged()
        for final, tmp, _ in self.pairs:
            _check_written(final, tmp)
        folders = {os.path.dirname(os.path.abspath(f)) for f, _, _ in self.pairs}
        with folder_locks(folders), deferred_signals():
            changed = [(f, t) for f, t, last in self.pairs if not last and not _same(t, f)]
            lasts = [(f, t) for f, t, last in self.pairs if last]
            if changed:  # no manifest may describe a half-replaced set, not even for an instant
                for f, _ in lasts:
                    with contextlib.suppress(FileNotFoundError):
                        os.remove(f)
            try:
                for f, t, last in self.pairs:
                    if not last and (f, t) not in changed:
                        _remove(t)
                for f, t in changed + [(f, t) for f, t in lasts if not _same(t, f)]:
                    os.replace(t, f)
                for _, t in lasts:
                    _remove(t)
                for _, stage in self.stages:
                    shutil.rmtree(stage, ignore_errors=True)
                for d in sorted(folders):
                    _sync_folder(d)
            except OSError as exc:
                self.abort()
                raise OutputError(f"{exc.filename or 'output'}: cannot rename into place ({exc.strerror or exc})") \
                    from None
            self.done = True

    def abort(self) -> None:
        """Remove every temporary and the folders this transaction made (when empty)."""
        for _, tmp, _ in self.pairs:
            _remove(tmp)
        for _, stage in self.stages:
            shutil.rmtree(stage, ignore_errors=True)
        for d in reversed(self.created):
            with contextlib.suppress(OSError):
                os.rmdir(d)
        self.done = True


@contextlib.contextmanager
def transaction():
    """A Transaction committed when the block ends normally, aborted on any exception or interrupt."""
    tx = Transaction()
    try:
        yield tx
    except OSError as exc:
        tx.abort()
        raise OutputError(f"{exc.filename or 'output'}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        tx.abort()
        raise
    try:
        tx.commit()
    except BaseException:
        tx.abort()
        raise


def _check_written(final: str, tmp: str) -> None:
    """A written temporary exists, is not empty, and is flushed to disk."""
    try:
        fd = os.open(tmp, os.O_RDONLY)
    except OSError as exc:
        raise OutputError(f"{final}: was not written ({exc.strerror or exc})") from None
    try:
        if os.fstat(fd).st_size == 0:
            raise OutputError(f"{final}: write failed (empty file)")
        os.fsync(fd)
    except OSError as exc:
        raise OutputError(f"{final}: cannot write ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def _same(tmp: str, final: str) -> bool:
    try:
        return os.path.isfile(final) and filecmp.cmp(tmp, final, shallow=False)
    except OSError:
        return False


def _sync_folder(folder: str) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str):
    """Yield a temporary path beside `path` (same extension); rename onto `path` on success.

    On any exception the temporary file is removed, so no half-written output is left. When
    the new bytes equal the existing file's, the file is left untouched, so its timestamp keeps
    meaning "last changed" for make.
    """
    with transaction() as tx:
        yield tx.path(path)


def write_bytes(path: str, data: bytes) -> None:
    """Write `data` to `path` (atomically: write-then-rename), every byte checked."""
    with atomic_path(path) as tmp:
        write_checked(tmp, data)


def write_checked(path: str, data: bytes) -> None:
    """Write `data` to a new file `path`; a short write (a full disk) is an OSError."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    try:
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            if n <= 0:
                raise OSError(28, "No space left on device", path)
            view = view[n:]
        os.fsync(fd)
    finally:
        os.close(fd)


def write_text(path: str, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def _remove(path: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.remove(path)
