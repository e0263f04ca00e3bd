"""Light visibility of a surface point from a direction's variance shadow map (paper Fig. 4).

A point p is projected along the light direction w onto the reference plane (r in the paper);
its depth there, (z_ref - p_z) / w_z, is compared with the bilinearly filtered moments of the
map by Chebyshev's inequality. Kernels call `vsm_visibility` with the point already in map
units (cells) and per-light constants, so that a lookup needs no division.
"""

from __future__ import annotations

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


@njit(inline="always", cache=True, error_model="numpy")
def vsm_visibility(ux, uy, h, kx, ky, inv_wz, bias, min_var, depths, rows, cols):
    """Fraction of light reaching a point (ux, uy cells; h metres below the plane) from one
    direction's shadow map, `depths` = its (rows, cols) cells flattened.

    float32 and branch-free (selects, no early exit) so that a loop over points vectorises with
    gathers: this is the bake's hottest path.
    """
    one = np.float32(1.0)
    zero = np.float32(0.0)
    gx = ux + h * kx
    gy = uy + h * ky
    # The tile repeats: wrap into the map, then sample between cell centres.
    gx = gx - np.float32(cols) * np.floor(gx * np.float32(1.0 / cols)) - np.float32(0.5)
    gy = gy - np.float32(rows) * np.floor(gy * np.float32(1.0 / rows)) - np.float32(0.5)
    fx = np.floor(gx)
    fy = np.floor(gy)
    ax = gx - fx
    ay = gy - fy
    ix = np.int32(fx)
    iy = np.int32(fy)
    ix = ix + np.int32(cols) * (ix < 0)
    iy = iy + np.int32(rows) * (iy < 0)
    ix1 = ix + np.int32(1)
    iy1 = iy + np.int32(1)
    ix1 = ix1 * (ix1 < cols)
    iy1 = iy1 * (iy1 < rows)
    row0 = iy * np.int32(cols)
    row1 = iy1 * np.int32(cols)
    # Unsigned indices (all are in the map): numba adds no negative-index wrap-around to them.
    d00 = depths[np.uint32(row0 + ix)]
    d01 = depths[np.uint32(row0 + ix1)]
    d10 = depths[np.uint32(row1 + ix)]
    d11 = depths[np.uint32(row1 + ix1)]
    w00 = (one - ax) * (one - ay)
    w01 = ax * (one - ay)
    w10 = (one - ax) * ay
    w11 = ax * ay
    # First two moments of the depth over the bilinear footprint (each cell holds one sample, so
    # its own variance is 0); the variance is formed from differences, where float32 does not cancel.
    mu = w00 * d00 + w01 * d01 + w10 * d10 + w11 * d11
    var = w00 * (d00 - mu) ** 2 + w01 * (d01 - mu) ** 2 + w10 * (d10 - mu) ** 2 + w11 * (d11 - mu) ** 2
    var = max(var, min_var)
    # Chebyshev's bound; a point no deeper than the mean (delta = 0) gets exactly 1.
    delta = max(h * inv_wz - bias - mu, zero)
    p = var / (var + delta * delta)
    p = (p - np.float32(LIGHT_BLEED_REDUCTION)) * np.float32(1.0 / (1.0 - LIGHT_BLEED_REDUCTION))
    return min(max(p, zero), one)
