"""Names and paths that come from data files or flags, checked before any file is opened or written.

A bake NAME, a keyframe manifest's `name` and its file entries, a config's asset names: each
becomes part of a path, so each is a plain file-name piece (no separator, no NUL, no `..`, not
too long for the file system once the longest suffix and a temporary tag are added), and a
file named by a manifest stays inside the manifest's folder. Inputs must be regular files: a
FIFO would block the reader forever, a link to /dev/zero would read until memory runs out.
(That outputs never replace an input nor land in another bake's folder is
aobake.exchange.claims: it reads the folders' manifests.)
"""

from __future__ import annotations

import os
import stat

from .errors import InputError

# NAME_k999_gl_stderr.exr plus a temporary tag (.tmp-<pid>-<8 hex>) must fit in 255 bytes
MAX_NAME_BYTES = 200


def name_problem(name) -> str | None:
    """Why `name` cannot be a file-name prefix, or None when it can."""
    if not isinstance(name, str) or not name:
        return f"must be a non-empty string, got {name!r}"
    if "\x00" in name:
        return f"holds a NUL character ({name!r})"
    if "/" in name or "\\" in name or os.sep in name or (os.altsep and os.altsep in name):
        return f"must be a plain file-name prefix without path separators, got {name!r}"
    if name.startswith("."):
        return f"must not start with '.', got {name!r}"
    if any(ord(c) < 32 for c in name):
        return f"holds a control character ({name!r})"
    try:
        size = len(name.encode("utf-8"))
    except UnicodeEncodeError:
        return f"is not valid text ({name!r})"
    if size > MAX_NAME_BYTES:
        return f"is {size} bytes long; at most {MAX_NAME_BYTES} (file names end at 255 bytes)"
    return None


def check_name(name, what: str, error=InputError) -> str:
    """`name` if it is a plain file-name prefix, else `error` saying `what` it is and why not."""
    problem = name_problem(name)
    if problem is not None:
        raise error(f"{what} {problem}")
    return name


def inside(folder: str, name, what: str) -> str:
    """The path of file `name` (from a data file) inside `folder`; refuses names that would
    leave it (absolute paths, '..', separators, NUL)."""
    problem = None
    if not isinstance(name, str) or not name:
        problem = f"must be a file name, got {name!r}"
    elif "\x00" in name:
        problem = f"holds a NUL character ({name!r})"
    elif os.path.isabs(name) or "/" in name or "\\" in name or name in (".", ".."):
        problem = f"must be a file name inside {folder or '.'}, got {name!r}"
    if problem is not None:
        raise InputError(f"{what} {problem}")
    return os.path.join(folder, name)


def check_regular(path, what: str = "", error=InputError) -> str:
    """`path` if it names a regular file (after links); a missing file, a folder, a FIFO, a
    device or a socket raise `error` naming it, before anything opens it."""
    path = os.fspath(path)
    if "\x00" in path:
        raise error(f"{path!r}: holds a NUL character")
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise error(f"{path}: no such file{what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc}){what}") from None
    if stat.S_ISDIR(mode):
        raise error(f"{path}: is a folder, not a file{what}")
    if not stat.S_ISREG(mode):
        kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        raise error(f"{path}: is {kind}, not a regular file{what}")
    return path
