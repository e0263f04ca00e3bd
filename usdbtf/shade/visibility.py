"""Light visibility of a surface point from a direction's variance shadow map (paper Fig. 4).

A point p is projected along the light direction w onto the reference plane (r in the paper);
its depth there, (z_ref - p_z) / w_z, is compared with the bilinearly filtered moments of the
map by Chebyshev's inequality. Kernels call `vsm_visibility` with the point already in map
units (cells) and per-light constants, so that a lookup needs no division.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

# Chebyshev's bound leaks light into deep shadow where two depth layers share a filter footprint;
# values below this fraction are cut to 0 and the rest rescaled (light-bleeding reduction).
LIGHT_BLEED_REDUCTION = 0.2
# Depth bias, in shadow-map cells, against self-shadowing from float error on lit surfaces.
DEPTH_BIAS_CELLS = 0.05
# Variance floor, in squared cells, so that a perfectly flat occluder still has a soft edge.
MIN_VARIANCE_CELLS = 0.01


@dataclass(frozen=True)
class MapFrame:
    """Where the shadow maps lie: rows x cols cells of size (cell_x, cell_y) from (x0, y0) on z = z_ref."""

    x0: float
    y0: float
    cell_x: float
    cell_y: float
    z_ref: float
    cols: int
    rows: int

    def point_coords(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N, 3) [x in cells, y in cells, height below the plane in metres].
        x, y are wrapped into the map, so that float32 keeps their precision."""
        p = np.asarray(points, np.float64)
        ux = np.mod((p[:, 0] - self.x0) / self.cell_x, self.cols)
        uy = np.mod((p[:, 1] - self.y0) / self.cell_y, self.rows)
        return np.stack([ux, uy, self.z_ref - p[:, 2]], axis=1)

    def light_constants(self, lights: np.ndarray) -> np.ndarray:
        """(D, 3) lights -> (D, 5) float32 [cells moved in x and y per metre of height, 1 / w_z,
        depth bias (m), variance floor (m^2)]."""
        w = np.asarray(lights, np.float64)
        cell = max(self.cell_x, self.cell_y)
        out = np.empty((len(w), 5), np.float32)
        out[:, 0] = w[:, 0] / (w[:, 2] * self.cell_x)
        out[:, 1] = w[:, 1] / (w[:, 2] * self.cell_y)
        out[:, 2] = 1.0 / w[:, 2]
        out[:, 3] = DEPTH_BIAS_CELLS * cell
        out[:, 4] = MIN_VARIANCE_CELLS * cell * cell
        return out


@njit(inline="always", cache=True, fastmath=True)
def vsm_visibility(ux, uy, h, kx, ky, inv_wz, bias, min_var, moments):
    """Fraction of light reaching a point (ux, uy cells; h metres below the plane) from one
    direction's map `moments` (rows, cols, 2) = (mean, variance) of depth, periodic.

    Arguments are float32, and so is the arithmetic: a lookup is on the bake's hottest path.
    """
    rows = moments.shape[0]
    cols = moments.shape[1]
    one = np.float32(1.0)
    gx = ux + h * kx - np.float32(0.5)  # between cell centres
    gy = uy + h * ky - np.float32(0.5)
    ix = int(math.floor(gx))
    iy = int(math.floor(gy))
    ax = gx - ix
    ay = gy - iy
    if ix < 0 or ix >= cols:  # the tile repeats: wrap (rarely needed, so behind a branch)
        ix %= cols
    if iy < 0 or iy >= rows:
        iy %= rows
    ix1 = ix + 1 if ix + 1 < cols else 0
    iy1 = iy + 1 if iy + 1 < rows else 0
    m00 = moments[iy, ix, 0]
    m01 = moments[iy, ix1, 0]
    m10 = moments[iy1, ix, 0]
    m11 = moments[iy1, ix1, 0]
    mu = (one - ay) * ((one - ax) * m00 + ax * m01) + ay * ((one - ax) * m10 + ax * m11)
    d = h * inv_wz - bias
    if d <= mu:
        return one
    # Variance of the filtered distribution: mean of the cell variances plus the spread of means.
    w00 = (one - ax) * (one - ay)
    w01 = ax * (one - ay)
    w10 = (one - ax) * ay
    w11 = ax * ay
    var = (w00 * (moments[iy, ix, 1] + (m00 - mu) ** 2) + w01 * (moments[iy, ix1, 1] + (m01 - mu) ** 2)
           + w10 * (moments[iy1, ix, 1] + (m10 - mu) ** 2) + w11 * (moments[iy1, ix1, 1] + (m11 - mu) ** 2))
    var = max(var, min_var)
    delta = d - mu
    p = var / (var + delta * delta)
    p = (p - np.float32(LIGHT_BLEED_REDUCTION)) * np.float32(1.0 / (1.0 - LIGHT_BLEED_REDUCTION))
    return min(max(p, np.float32(0.0)), one)
