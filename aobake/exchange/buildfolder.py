"""A batch's build folder: BUILD/NAME/ per asset (a bake folder), its manifest, and the lock
BUILD/.NAME.lock; what batch reads back there is read here, never through a link or from a
special file (a planted link would redirect the writes, a FIFO would block, /dev/zero never ends).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import stat

from ..errors import OutputError
from .configfile import AssetConfig


def asset_dir(build: str, asset: AssetConfig) -> str:
    return os.path.join(build, asset.name)


def manifest_path(build: str, asset: AssetConfig) -> str:
    return os.path.join(asset_dir(build, asset), f"{asset.name}_manifest.json")


def lock_path(build: str, asset: AssetConfig) -> str:
    return os.path.join(build, f".{asset.name}.lock")


def _kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    return ("a symbolic link" if stat.S_ISLNK(mode) else "a FIFO" if stat.S_ISFIFO(mode)
            else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode)
            else "not a regular file")


def _refuse(path: str, mode: int) -> OutputError:
    return OutputError(f"{path}: is {_kind(mode)}; a build folder holds only aobake's regular files and folders")


def check_build_entries(build: str, asset: AssetConfig) -> None:
    """Refuse links and special files where the asset's files live: BUILD/NAME itself, the lock
    BUILD/.NAME.lock and every entry of BUILD/NAME (not following links).

    A planted BUILD/NAME -> elsewhere would redirect every write out of BUILD, a dangling lock
    link would make O_CREAT create its target, and a FIFO or a link to /dev/zero among the files
    batch reads back (manifest, checksummed maps) would hang it or exhaust memory.
    """
    folder = asset_dir(build, asset)
    for path, folder_ok in ((folder, True), (lock_path(build, asset), False)):
        try:
            mode = os.lstat(path).st_mode
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise OutputError(f"{path}: cannot read ({exc.strerror or exc})") from None
        if not (stat.S_ISREG(mode) or (folder_ok and stat.S_ISDIR(mode))):
            raise _refuse(path, mode)
    if not os.path.isdir(folder):
        return
    try:
        with os.scandir(folder) as entries:
            for entry in entries:
                mode = entry.stat(follow_symlinks=False).st_mode
                if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
                    raise _refuse(entry.path, mode)
    except OSError as exc:
        raise OutputError(f"{folder}: cannot read ({exc.strerror or exc})") from None


def read_json_regular(path: str):
    """The JSON value in file `path`, opened without following a link and read only when it is a
    regular file (a FIFO would block, /dev/zero never ends). FileNotFoundError when missing;
    OutputError for a link or a special file; OSError or ValueError when unreadable."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _refuse(path, stat.S_IFLNK) from None
        raise
    with os.fdopen(fd, "rb") as f:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise _refuse(path, mode)
        return json.loads(f.read().decode("utf-8"))


@contextlib.contextmanager
def asset_lock(build: str, asset: AssetConfig, echo=print):
    """An exclusive lock per asset of a build folder (fcntl.flock on BUILD/.NAME.lock): released
    when the holder exits or dies. A second batch waits its turn (and says so)."""
    import fcntl

    path = lock_path(build, asset)
    try:
        os.makedirs(build, exist_ok=True)
        # O_NOFOLLOW: a planted link must not make O_CREAT create a file outside BUILD;
        # O_NONBLOCK: a planted FIFO must not block the open
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o666)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _refuse(path, stat.S_IFLNK) from None
        raise OutputError(f"{build}: cannot create the lock of {asset.name} ({exc.strerror or exc})") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise _refuse(path, mode)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            echo(f"{asset.name}: another batch is baking it; waiting")
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock
