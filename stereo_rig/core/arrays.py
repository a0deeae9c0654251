"""NumPy array files (.npy, .npz) read without ever unpickling: an object array in a file from outside (a map,
a calibration, a ground truth) could run code when loaded with pickles allowed. Errors name the file."""
from __future__ import annotations

import os

import numpy as np

from stereo_rig.core.errors import VisnavError, decoding


class ArrayFileError(VisnavError):
    """A .npy or .npz file that cannot be read as plain arrays; the message names it."""


def load_array(path: str | os.PathLike, error: type[VisnavError] = ArrayFileError) -> np.ndarray:
    """The array in the .npy file at `path` (allow_pickle=False); `error` when it is not one."""
    with decoding(error, path, ".npy array"):
        return np.load(path, allow_pickle=False)


def load_arrays(path: str | os.PathLike, error: type[VisnavError] = ArrayFileError) -> dict[str, np.ndarray]:
    """Every array in the .npz file at `path`, by name (allow_pickle=False); `error` when it is not one."""
    with decoding(error, path, ".npz array file"), np.load(path, allow_pickle=False) as f:
        return {name: f[name] for name in f.files}
