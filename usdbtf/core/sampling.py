"""Direction sampling shared by the baker and the renderer.

Compiled: a GI bake draws a few directions per hit point of every view (about 20 M at 16x32
directions and 16x16 texels), and the numpy version's temporaries made sampling a tenth of the
interreflections' time.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(inline="always")
def _frame(nx, ny, nz):
    """Two unit tangents of a unit normal, a branch-free orthonormal basis (Duff et al. 2017)."""
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return 1.0 + sign * nx * nx * a, sign * b, -sign * nx, b, sign + ny * ny * a, -ny


@njit(parallel=True, cache=True, nogil=True)
def _tangent_frames(normal, t, s):
    for r in prange(normal.shape[0]):
        t[r, 0], t[r, 1], t[r, 2], s[r, 0], s[r, 1], s[r, 2] = _frame(normal[r, 0], normal[r, 1], normal[r, 2])


@njit(parallel=True, cache=True, nogil=True)
def _cosine_directions(normal, u1, u2, out):
    for r in prange(normal.shape[0]):
        nx, ny, nz = normal[r, 0], normal[r, 1], normal[r, 2]
        t0, t1, t2, s0, s1, s2 = _frame(nx, ny, nz)
        radius = np.sqrt(u1[r])
        phi = 2.0 * np.pi * u2[r]
        x, y = radius * np.cos(phi), radius * np.sin(phi)
        z = np.sqrt(max(1.0 - u1[r], 0.0))
        out[r, 0] = x * t0 + y * s0 + z * nx
        out[r, 1] = x * t1 + y * s1 + z * ny
        out[r, 2] = x * t2 + y * s2 + z * nz


def _rows(a: np.ndarray, shape) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float64), shape))


def tangent_frames(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents per unit normal (N, 3) float64, so that (t, s, normal) is orthonormal."""
    normal = _rows(normal, np.shape(normal))
    t, s = np.empty_like(normal), np.empty_like(normal)
    _tangent_frames(normal, t, s)
    return t, s


def cosine_directions(normal: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Cosine-distributed unit directions about `normal` (N, 3) from uniform numbers u1, u2 (N,)."""
    normal = _rows(normal, np.shape(normal))
    n = len(normal)
    out = np.empty((n, 3))
    _cosine_directions(normal, _rows(u1, (n,)), _rows(u2, (n,)), out)
    return out


def power_heuristic(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^2 / (a^2 + b^2), the weight of the strategy of density a against one of density b (Veach
    1997); 1 where b is 0 and a is not, 0 where a is 0; an infinite density (a delta) wins."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        ratio = np.where(np.isinf(a), 0.0, (b / np.where(a > 0, a, 1.0)) ** 2)
        weight = 1.0 / (1.0 + ratio)
    weight = np.where(np.isinf(b) & ~np.isinf(a), 0.0, weight)
    return np.where(a > 0, weight, 0.0)


def _sobol_2d(index: int) -> tuple[int, int]:
    """The index-th point of the first two dimensions of the Sobol sequence, as 32-bit integers
    (x = index's bits reversed; y from the direction numbers of x + 1, v_k = v_(k-1) ^ v_(k-1) >> 1)."""
    x = int(f"{index:032b}"[::-1], 2)
    y, v = 0, 1 << 31
    while index:
        if index & 1:
            y ^= v
        index >>= 1
        v ^= v >> 1
    return x, y


def pixel_offsets(sample: int, shifts: np.ndarray) -> np.ndarray:
    """(N, 2) positions in [0, 1)^2 inside N pixels for their sample number `sample`: the 2-D Sobol
    sequence, XOR-shifted by each pixel's own random shifts (N, 2) uint32. Every pixel's first 2^k
    samples then fall one in each of its 2^k cells of any shape 2^-a x 2^-b with a + b = k (a
    (0, k, 2)-net: stratified in both axes at once, whatever k), each pixel's set independent of its
    neighbours' and uniform: an unbiased pixel integral with less of the image's own variance than
    independent jitter."""
    x, y = _sobol_2d(sample)
    point = np.array([x, y], np.uint32) ^ np.asarray(shifts, np.uint32)
    return point.astype(np.float64) * (1.0 / 4294967296.0)
