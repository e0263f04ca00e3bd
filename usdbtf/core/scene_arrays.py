"""Small array helpers shared by the scene and material code."""

import numpy as np


def interpolate_corners(values: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-corner values (N, 3, K) -> (N, K)."""
    b1 = b1[:, None].astype(np.float64)
    b2 = b2[:, None].astype(np.float64)
    return values[:, 0] * (1.0 - b1 - b2) + values[:, 1] * b1 + values[:, 2] * b2
