"""Light visibility of a surface point from a direction's variance shadow map (paper Fig. 4)."""

from __future__ import annotations

import math

from numba import njit

# Chebyshev's bound leaks light into deep shadow where two depth layers share a filter footprint;
# values below this fraction are cut to 0 and the rest rescaled (light-bleeding reduction).
LIGHT_BLEED_REDUCTION = 0.2
# Depth bias, in shadow-map cells, against self-shadowing from float error on lit surfaces.
DEPTH_BIAS_CELLS = 0.05
# Variance floor, in squared cells, so that a perfectly flat occluder still has a soft edge.
MIN_VARIANCE_CELLS = 0.01


@njit(inline="always", cache=True)
def vsm_visibility(px, py, pz, wx, wy, wz, mean, variance, x0, y0, cell_x, cell_y, z_ref):
    """Fraction of light from direction w reaching point p, from one direction's map.

    The point is projected along w onto the reference plane (r in the paper), its depth there
    is compared with the bilinearly filtered moments of the map (periodic in both axes).
    """
    t = (z_ref - pz) / wz
    qx = px + t * wx
    qy = py + t * wy
    rows = mean.shape[0]
    cols = mean.shape[1]
    gx = (qx - x0) / cell_x - 0.5
    gy = (qy - y0) / cell_y - 0.5
    fx0 = math.floor(gx)
    fy0 = math.floor(gy)
    ax = gx - fx0
    ay = gy - fy0
    c0 = int(fx0) % cols
    r0 = int(fy0) % rows
    c1 = c0 + 1 if c0 + 1 < cols else 0
    r1 = r0 + 1 if r0 + 1 < rows else 0
    w00 = (1.0 - ax) * (1.0 - ay)
    w01 = ax * (1.0 - ay)
    w10 = (1.0 - ax) * ay
    w11 = ax * ay
    m00 = mean[r0, c0]
    m01 = mean[r0, c1]
    m10 = mean[r1, c0]
    m11 = mean[r1, c1]
    mu = w00 * m00 + w01 * m01 + w10 * m10 + w11 * m11
    cell = cell_x if cell_x > cell_y else cell_y
    d = t - DEPTH_BIAS_CELLS * cell
    if d <= mu:
        return 1.0
    # Variance of the filtered distribution: mean of the cell variances plus the spread of means.
    var = (w00 * (variance[r0, c0] + (m00 - mu) ** 2) + w01 * (variance[r0, c1] + (m01 - mu) ** 2)
           + w10 * (variance[r1, c0] + (m10 - mu) ** 2) + w11 * (variance[r1, c1] + (m11 - mu) ** 2))
    var = max(var, MIN_VARIANCE_CELLS * cell * cell)
    delta = d - mu
    p = var / (var + delta * delta)
    p = (p - LIGHT_BLEED_REDUCTION) / (1.0 - LIGHT_BLEED_REDUCTION)
    return min(max(p, 0.0), 1.0)
