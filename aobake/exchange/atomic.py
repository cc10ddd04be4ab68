"""Atomic file writes: write to a temporary name in the same folder, then rename."""

from __future__ import annotations

import contextlib
import filecmp
import os
import uuid

from ..errors import OutputError


@contextlib.contextmanager
def atomic_path(path: str):
    """Yield a temporary path beside `path` (same extension); rename onto `path` on success.

    On any exception the temporary file is removed, so no half-written output is left. When
    the new bytes equal the existing file's, the file is left untouched, so its timestamp keeps
    meaning "last changed" for make.
    """
    path = os.fspath(path)
    root, ext = os.path.splitext(path)
    tmp = f"{root}.tmp-{uuid.uuid4().hex[:8]}{ext}"
    try:
        yield tmp
        if os.path.isfile(path) and filecmp.cmp(tmp, path, shallow=False):
            _remove(tmp)
        else:
            os.replace(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        _remove(tmp)
        raise


def write_bytes(path: str, data: bytes) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_text(path: str, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def _remove(path: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.remove(path)
