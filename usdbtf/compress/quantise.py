"""How the Tucker transform stores a core coefficient at a quantisation step (shared by the
compressor's passes and the visual target's search, so that both count the same integers)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(inline="always", cache=True)
def stored_value(x, step):
    """A core coefficient as stored (before its texel's gain): the integer round(x / step), rounded
    in float64; the value itself for a step of 0."""
    return np.float32(np.round(np.float64(x) / step)) if step > 0 else np.float32(x)
