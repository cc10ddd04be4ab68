"""A terrain's density volume file: one 3-D array of real numbers saved by numpy.save (.npy)."""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..paths import check_regular


def read_volume(path: str) -> np.ndarray:
    """(X, Y, Z) the finite real samples of the .npy file `path`, at least 2 per axis; InputError
    names the file and the problem."""
    check_regular(path)  # a FIFO would block np.load, a link to /dev/zero would never end
    if not path.lower().endswith(".npy"):
        raise InputError(f"{path}: a density volume must be a .npy file (numpy.save)")
    try:
        values = np.load(path, allow_pickle=False)
    except Exception as exc:  # numpy raises ValueError, OSError, EOFError, ... on bad bytes
        raise InputError(f"{path}: cannot read as .npy ({type(exc).__name__}: {exc})") from None
    if not isinstance(values, np.ndarray):  # np.load reads an .npz archive whatever its name
        if hasattr(values, "close"):
            values.close()
        raise InputError(f"{path}: is an .npz archive of arrays, not one .npy array (save it with numpy.save)")
    if values.ndim != 3 or min(values.shape) < 2:
        raise InputError(f"{path}: expected a 3-D array with at least 2 samples per axis, got shape {values.shape}")
    if not np.issubdtype(values.dtype, np.number) or np.issubdtype(values.dtype, np.complexfloating):
        raise InputError(f"{path}: expected real numbers, got dtype {values.dtype}")
    if not np.isfinite(values).all():
        raise InputError(f"{path}: holds {int((~np.isfinite(values)).sum())} NaN or infinite samples")
    return values
