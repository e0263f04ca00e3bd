"""Light interpolation that keeps shadows: which of a light direction's four grid neighbours to
blend at a point, so that a shadow moves with the light instead of cross-fading.

The BTF holds each grid light direction's shadows. Blending the four neighbours of a light
direction between them blends four shadows, each in its own place: a floating sphere's shadow
becomes four faint copies. Here the VMF, the tile's depth map in every grid direction, decides
whether the point seen is shadowed for the actual light direction, and only the neighbours whose
baked shadow agrees are blended (their weights renormalised); where none agrees, all four are.

- The point's shadow in grid direction l_k (what the bake saw) is a shadow-map test: the point
  is lit when the VMF of l_k, at the texel where l_k's ray through the point enters the reference
  plane, reaches the point (within a tolerance).
- Its shadow for the actual light l is found by marching from the point toward l up to the
  reference plane: the light is blocked when some step lies behind the first surface in *every*
  neighbour's VMF. A step inside an occluder is behind its surface from every direction; a step
  merely in one direction's shadow volume is not in all of them. For a convex occluder and l
  inside its neighbours' cone this is exact (from any point, the directions that meet a convex
  body form a convex cone), and at a grid direction it is that direction's own shadow test.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from usdbtf.renderer.lookup import direction_weights

# A point counts as lit in a direction when that direction's VMF reaches to within this fraction
# of the tile's depth of it (the point seen is itself interpolated from the VMF).
SHADOW_TOLERANCE = 0.1
# The march toward the light takes at most this many steps, each at most one texel across and a
# sixteenth of the tile's depth down.
MAX_STEPS = 96
DEPTH_STEPS = 16
# Neighbours of less weight than this (rounding at a grid direction) take no part.
MIN_WEIGHT = 1e-9


@njit(inline="always", cache=True)
def _behind(vmf, d, dirs, px, py, pz, sx, sy, tol):
    """Whether point (px, py, pz) (tile metres, z <= 0) lies behind the first surface that
    direction d's VMF sees, by more than tol: hidden from d, or inside the geometry."""
    lz = dirs[d, 2]
    if lz <= 0.0:
        return False
    up = max(-pz, 0.0) / lz  # from the point up to the reference plane along d
    height, width = vmf.shape[1], vmf.shape[2]
    fu = (px + dirs[d, 0] * up) / sx
    fv = (py + dirs[d, 1] * up) / sy
    iu = int(math.floor((fu - math.floor(fu)) * width)) % width
    iv = int(math.floor((fv - math.floor(fv)) * height)) % height
    return vmf[d, iv, iu] < up - tol


@njit(parallel=True, cache=True)
def shadowed_light_weights(hit, wi, vmf, dirs, n_theta, n_phi, sx, sy, depth, out_idx, out_w):
    """out_idx, out_w (N, 4): the light neighbours of wi (N, 3) (tile-frame unit vectors) at the
    points seen hit (N, 3) (tile metres), weighted as the module docstring says. vmf (D, H, W)
    float32; sx, sy the tile's size and depth its depth, in metres."""
    tol = SHADOW_TOLERANCE * depth
    texel = min(sx / vmf.shape[2], sy / vmf.shape[1])
    for n in prange(hit.shape[0]):
        idx = np.empty(4, np.int64)
        wts = np.empty(4)
        direction_weights(wi[n, 0], wi[n, 1], wi[n, 2], n_theta, n_phi, dirs, idx, wts)
        for k in range(4):
            out_idx[n, k] = idx[k]
            out_w[n, k] = wts[k]
        lz = wi[n, 2]
        if lz <= 0.0:
            continue
        px, py, pz = hit[n, 0], hit[n, 1], min(hit[n, 2], 0.0)
        # What the bake saw in each neighbour.
        lit = np.empty(4, np.bool_)
        for k in range(4):
            lit[k] = wts[k] < MIN_WEIGHT or not _behind(vmf, idx[k], dirs, px, py, pz, sx, sy, tol)
        # The actual light direction: march up to the reference plane, from the point itself (so
        # that at a grid direction this is that direction's own test).
        length = -pz / lz
        across = math.sqrt(wi[n, 0] ** 2 + wi[n, 1] ** 2)
        step = min(texel / max(across, 1e-12), depth / DEPTH_STEPS / lz)
        steps = min(int(math.ceil(length / max(step, 1e-12))), MAX_STEPS)
        blocked = False
        for s in range(steps + 1):
            t = length * s / (steps + 1)
            qx = px + wi[n, 0] * t
            qy = py + wi[n, 1] * t
            qz = pz + lz * t
            hidden_from_all = True
            for k in range(4):
                if wts[k] >= MIN_WEIGHT and not _behind(vmf, idx[k], dirs, qx, qy, qz, sx, sy, tol):
                    hidden_from_all = False
                    break
            if hidden_from_all:
                blocked = True
                break
        agree = 0.0
        for k in range(4):
            if wts[k] >= MIN_WEIGHT and lit[k] != blocked:
                agree += wts[k]
        if agree <= 0.0:
            continue  # no neighbour saw this shadow: blend them all
        for k in range(4):
            out_w[n, k] = wts[k] / agree if wts[k] >= MIN_WEIGHT and lit[k] != blocked else 0.0
