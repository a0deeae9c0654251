"""NumPy array files (.npy, .npz) read without ever unpickling: an object array in a file from outside (a map,
a calibration, a ground truth) could run code when loaded with pickles allowed. Errors name the file."""
from __future__ import annotations

import os
import zipfile
from tokenize import TokenError

import numpy as np

from stereo_rig.core.errors import VisnavError


class ArrayFileError(VisnavError):
    """A .npy or .npz file that cannot be read as plain arrays; the message names it."""


def load_array(path: str | os.PathLike, error: type[VisnavError] = ArrayFileError) -> np.ndarray:
    """The array in the .npy file at `path` (allow_pickle=False); `error` when it is not one."""
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, SyntaxError, TokenError) as exc:     # the last two: a damaged header
        raise error(f"{path}: not a readable .npy array ({type(exc).__name__}: {exc})") from None


def load_arrays(path: str | os.PathLike, error: type[VisnavError] = ArrayFileError) -> dict[str, np.ndarray]:
    """Every array in the .npz file at `path`, by name (allow_pickle=False); `error` when it is not one."""
    try:
        with np.load(path, allow_pickle=False) as f:
            return {name: f[name] for name in f.files}
    except (ValueError, OSError, EOFError, SyntaxError, TokenError, zipfile.BadZipFile) as exc:
        raise error(f"{path}: not a readable .npz array file ({type(exc).__name__}: {exc})") from None
