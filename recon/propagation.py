"""Dense matching by seed propagation (Lhuillier & Quan) -- work in progress, see issue 3."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PropagationConfig:
    """Parameters of the propagation stereo method (filled in as the method lands)."""


def match_propagation(left: np.ndarray, right: np.ndarray, max_disparity: int,
                      cfg: PropagationConfig = PropagationConfig(), min_disparity: int = 0) -> np.ndarray:
    """Disparity (float32, NaN where unmatched, x_right = x_left - d) of a rectified grey uint8 pair."""
    raise NotImplementedError("propagation stereo is not written yet")
