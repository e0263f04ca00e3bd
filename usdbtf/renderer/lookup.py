"""Interpolation weights inside the renderer's kernels: between texel centres (periodic) and between
directions of a BTF's direction set, the same rules as usdbtf.core.directions and BTF.eval (docs/FORMAT.md
section 3), as scalar numba functions so the marching and shading kernels can inline them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Angular distance floor of the inverse-distance weights of explicit direction sets (an exact hit
# takes all the weight), as in usdbtf.core.directions.
MIN_ANGLE = 1e-9
# Near the horizon the space between tall or floating geometry can be hidden from both grid views
# around a view direction (they look past it on either side) and yet be open: the grid directions up
# to this many degrees steeper at the same azimuths still see into it. The march carves with them
# (march._behind_every_view) and the lookups read them where no view neighbour sees the point
# (btf_eval._keep_seeing_views).
STEEPER_DEGREES = 22.5


@njit(inline="always", cache=True)
def steeper_rings(n_theta):
    """How many rings of an n_theta-ring grid STEEPER_DEGREES spans (at least one)."""
    return max(int(n_theta * STEEPER_DEGREES / 90.0 + 0.5), 1)


@njit(inline="always", cache=True)
def texel_weights(fu, fv, width, height, iu, iv, wt):
    """Bilinear weights of the 4 texels around tile fractions (fu, fv) (periodic), written to
    iu, iv (4,) int64 and wt (4,) float64. Texel centres sit at ((i + 1/2) / W, (j + 1/2) / H)."""
    x = (fu - math.floor(fu)) * width - 0.5
    y = (fv - math.floor(fv)) * height - 0.5
    x0 = math.floor(x)
    y0 = math.floor(y)
    ax = x - x0
    ay = y - y0
    i0 = int(x0) % width
    j0 = int(y0) % height
    i1 = (i0 + 1) % width
    j1 = (j0 + 1) % height
    iu[0] = i0
    iu[1] = i1
    iu[2] = i0
    iu[3] = i1
    iv[0] = j0
    iv[1] = j0
    iv[2] = j1
    iv[3] = j1
    wt[0] = (1 - ax) * (1 - ay)
    wt[1] = ax * (1 - ay)
    wt[2] = (1 - ax) * ay
    wt[3] = ax * ay


@njit(inline="always", cache=True)
def direction_weights(wx, wy, wz, n_theta, n_phi, vectors, idx, wts):
    """Indices idx (4,) and weights wts (4,) of the directions interpolating the unit vector w.

    On a grid (n_theta > 0): bilinear in (theta, phi), phi periodic, theta clamped to the last
    ring; inside the first ring, blended toward the pole, valued as the mean of the two phi
    neighbours and the two opposite them (continuous through the pole). Otherwise (vectors
    (D, 3)): the 3 nearest directions weighted by the inverse of their angular distance, the
    fourth entry of weight 0.
    """
    if n_theta > 0:
        theta = math.acos(min(1.0, max(-1.0, wz)))
        phi = math.atan2(wy, wx)
        if phi < 0:
            phi += 2 * math.pi
        ft = min(max(theta / (0.5 * math.pi / n_theta) - 0.5, 0.0), n_theta - 1.0)
        fp = phi / (2 * math.pi / n_phi)
        k0 = min(int(math.floor(ft)), max(n_theta - 2, 0))
        k1 = min(k0 + 1, n_theta - 1)
        at = ft - k0
        j0f = math.floor(fp)
        ap = fp - j0f
        j0 = int(j0f) % n_phi
        j1 = (j0 + 1) % n_phi
        idx[0] = k0 * n_phi + j0
        idx[1] = k0 * n_phi + j1
        idx[2] = k1 * n_phi + j0
        idx[3] = k1 * n_phi + j1
        wts[0] = (1 - at) * (1 - ap)
        wts[1] = (1 - at) * ap
        wts[2] = at * (1 - ap)
        wts[3] = at * ap
        cap = 0.25 * math.pi / n_theta  # the first ring's polar angle
        if theta < cap:  # toward the pole, as usdbtf.core.directions does
            a = theta / cap
            opposite = n_phi // 2
            idx[2] = (j0 + opposite) % n_phi
            idx[3] = (j1 + opposite) % n_phi
            wts[0] = (1 - ap) * 0.5 * (1 + a)
            wts[1] = ap * 0.5 * (1 + a)
            wts[2] = (1 - ap) * 0.5 * (1 - a)
            wts[3] = ap * 0.5 * (1 - a)
        return
    # Explicit set: keep the 3 largest cosines.
    best = np.full(3, -2.0)
    arg = np.zeros(3, np.int64)
    for d in range(vectors.shape[0]):
        c = wx * vectors[d, 0] + wy * vectors[d, 1] + wz * vectors[d, 2]
        if c > best[2]:
            k = 2
            while k > 0 and c > best[k - 1]:
                best[k] = best[k - 1]
                arg[k] = arg[k - 1]
                k -= 1
            best[k] = c
            arg[k] = d
    n = min(3, vectors.shape[0])
    total = 0.0
    for k in range(n):
        inv = 1.0 / max(math.acos(min(1.0, max(-1.0, best[k]))), MIN_ANGLE)
        wts[k] = inv
        idx[k] = arg[k]
        total += inv
    for k in range(n):
        wts[k] /= total
    for k in range(n, 4):
        wts[k] = 0.0
        idx[k] = 0


@njit(inline="always", cache=True)
def hash_uniform(seed, step):
    """A uniform number in [0, 1) from two integers (a splitmix64-style mix): the kernels' random
    numbers depend only on the ray's seed and the step, never on the thread that runs them."""
    z = (
        np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15)
        + np.uint64(step) * np.uint64(0xBF58476D1CE4E5B9)
        + np.uint64(0x94D049BB133111EB)
    )
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


def substream(seeds: np.ndarray, tag: int) -> np.ndarray:
    """(N,) uint64 seeds of an independent stream per ray and purpose: the rays' seeds mixed with
    `tag` (splitmix64's finaliser), so that two kernel calls never share random numbers."""
    with np.errstate(over="ignore"):  # the mix wraps around 2^64 on purpose
        z = np.array(seeds, np.uint64, ndmin=1) * np.uint64(0x9E3779B97F4A7C15)
        z += np.array([tag], np.uint64) * np.uint64(0xD1B54A32D192ED03)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))
