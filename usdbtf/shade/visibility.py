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
    """Where the shadow maps lie: cells of size (cell_x, cell_y) from (x0, y0) on z = z_ref."""

    x0: float
    y0: float
    cell_x: float
    cell_y: float
    z_ref: float

    def point_coords(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N, 3) [x in cells, y in cells, height below the plane in metres]."""
        p = np.asarray(points, np.float64)
        return np.stack([(p[:, 0] - self.x0) / self.cell_x, (p[:, 1] - self.y0) / self.cell_y,
                         self.z_ref - p[:, 2]], axis=1)

    def light_constants(self, lights: np.ndarray) -> np.ndarray:
        """(D, 3) lights -> (D, 5) [cells moved in x and y per metre of height, 1 / w_z,
        depth bias (m), variance floor (m^2)]."""
        w = np.asarray(lights, np.float64)
        cell = max(self.cell_x, self.cell_y)
        out = np.empty((len(w), 5))
        out[:, 0] = w[:, 0] / (w[:, 2] * self.cell_x)
        out[:, 1] = w[:, 1] / (w[:, 2] * self.cell_y)
        out[:, 2] = 1.0 / w[:, 2]
        out[:, 3] = DEPTH_BIAS_CELLS * cell
        out[:, 4] = MIN_VARIANCE_CELLS * cell * cell
        return out


@njit(inline="always", cache=True)
def vsm_visibility(ux, uy, h, kx, ky, inv_wz, bias, min_var, moments):
    """Fraction of light reaching a point (ux, uy cells; h metres below the plane) from one
    direction's map `moments` (rows, cols, 2) = (mean, variance) of depth, periodic."""
    rows = moments.shape[0]
    cols = moments.shape[1]
    gx = ux + h * kx
    gy = uy + h * ky
    gx -= cols * math.floor(gx * (1.0 / cols))
    gy -= rows * math.floor(gy * (1.0 / rows))
    gx -= 0.5  # sample between cell centres
    gy -= 0.5
    fx0 = math.floor(gx)
    fy0 = math.floor(gy)
    ax = gx - fx0
    ay = gy - fy0
    c0 = int(fx0)
    r0 = int(fy0)
    if c0 < 0:
        c0 += cols
    elif c0 >= cols:
        c0 -= cols
    if r0 < 0:
        r0 += rows
    elif r0 >= rows:
        r0 -= rows
    c1 = c0 + 1 if c0 + 1 < cols else 0
    r1 = r0 + 1 if r0 + 1 < rows else 0
    w00 = (1.0 - ax) * (1.0 - ay)
    w01 = ax * (1.0 - ay)
    w10 = (1.0 - ax) * ay
    w11 = ax * ay
    m00 = moments[r0, c0, 0]
    m01 = moments[r0, c1, 0]
    m10 = moments[r1, c0, 0]
    m11 = moments[r1, c1, 0]
    mu = w00 * m00 + w01 * m01 + w10 * m10 + w11 * m11
    d = h * inv_wz - bias
    if d <= mu:
        return 1.0
    # Variance of the filtered distribution: mean of the cell variances plus the spread of means.
    var = (w00 * (moments[r0, c0, 1] + (m00 - mu) ** 2) + w01 * (moments[r0, c1, 1] + (m01 - mu) ** 2)
           + w10 * (moments[r1, c0, 1] + (m10 - mu) ** 2) + w11 * (moments[r1, c1, 1] + (m11 - mu) ** 2))
    var = max(var, min_var)
    delta = d - mu
    p = var / (var + delta * delta)
    p = (p - LIGHT_BLEED_REDUCTION) / (1.0 - LIGHT_BLEED_REDUCTION)
    return min(max(p, 0.0), 1.0)
