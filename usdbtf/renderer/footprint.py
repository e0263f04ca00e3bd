"""Filtering BTF lookups over a pixel's footprint (docs/RENDERING.md, "The pixel footprint").

Where a pixel covers several texels, the renderer's one random texel per lookup makes each pixel's
samples disagree: the tile's pattern is Monte Carlo noise until enough samples have covered it.
Averaging the texels first takes that noise away: the decoded values get box-filtered levels (each
texel of a level the mean of 2 x 2 of the one below, periodic like the tile), and a lookup reads
the level whose texels are as wide as its footprint, picking one of the two levels around it with
the probability that interpolates between them (the same random number that picks its texel, so
the lookups at one point agree on their level as they agree on their texel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Bytes of float32 work per block of rows while a level is averaged.
LEVEL_BLOCK_BYTES = 64 << 20


@dataclass
class Levels:
    """The levels above a base table (H, W, ...) uint16 of half-precision bits, in one flat buffer:
    level k (1 <= k < count) is (H >> k, W >> k, ...) C-ordered at flat[offsets[k]:]; offsets[0]
    is unused (level 0 is the base itself). The kernels read a point's level from both."""

    flat: np.ndarray  # (M,) uint16
    offsets: np.ndarray  # (count,) int64

    @property
    def count(self) -> int:
        return len(self.offsets)

    @property
    def nbytes(self) -> int:
        return self.flat.nbytes


def level_count(height: int, width: int) -> int:
    """Levels of a (height, width) texel grid: each halves both, while both stay even."""
    levels = 1
    while height % 2 == 0 and width % 2 == 0 and min(height, width) > 1:
        height, width = height // 2, width // 2
        levels += 1
    return levels


def pyramid_bytes(base_bytes: int, height: int, width: int) -> int:
    """Bytes the levels above a base of base_bytes take (a quarter of the one below each)."""
    total, level = 0, base_bytes
    for _ in range(level_count(height, width) - 1):
        level //= 4
        total += level
    return total


def half_pyramid(base: np.ndarray) -> Levels:
    """The levels above base (H, W, ...) uint16, the bits of half-precision values per texel:
    level k + 1's texel (i, j) the mean of level k's 2 x 2 texels from (2 i, 2 j), in float32 and
    rounded to half once. Texel centres then stay where the lookups' bilinear weights put them."""
    h, w = base.shape[:2]
    count = level_count(h, w)
    offsets = np.zeros(count, np.int64)
    size = base[0, 0].size  # values per texel
    total = 0
    for k in range(1, count):
        offsets[k] = total
        total += (h >> k) * (w >> k) * size
    levels = Levels(np.empty(total, np.uint16), offsets)
    below = base.view(np.float16)
    for k in range(1, count):
        hb, wb = below.shape[:2]
        above = level_view(base, levels, k).view(np.float16)
        rows = max(1, LEVEL_BLOCK_BYTES // (4 * below[0:2].size))
        for r0 in range(0, hb // 2, rows):
            r1 = min(hb // 2, r0 + rows)
            block = below[2 * r0 : 2 * r1].astype(np.float32)
            above[r0:r1] = block.reshape((r1 - r0, 2, wb // 2, 2) + base.shape[2:]).mean(axis=(1, 3))
        below = above
    return levels


def level_view(base: np.ndarray, levels: Levels, k: int) -> np.ndarray:
    """Level k as an array shaped like base's levels ((H >> k, W >> k, ...) uint16); k = 0: base."""
    if k == 0:
        return base
    h, w = base.shape[0] >> k, base.shape[1] >> k
    return levels.flat[levels.offsets[k] : levels.offsets[k] + h * w * base[0, 0].size].reshape((h, w) + base.shape[2:])


def pick_levels(texels: np.ndarray, xi: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(level (N,) int64, xi (N,) uniform again): the level a lookup whose footprint is `texels`
    level-0 texels wide reads, one of the two around log2(texels) with the probability that
    interpolates between them (within 0 .. count - 1), drawn with xi (N,) uniform numbers; the xi
    returned is the part of each number the draw left, uniform and independent of the level."""
    lod = np.clip(np.log2(np.maximum(texels, 1.0)), 0.0, count - 1.0)
    lower = np.floor(lod)
    frac = lod - lower
    up = xi < frac
    rest = np.where(up, xi / np.where(up, frac, 1.0), (xi - frac) / np.where(up, 1.0, 1.0 - frac))
    level = (lower + up).astype(np.int64)
    return np.minimum(level, count - 1), np.clip(rest, 0.0, math.nextafter(1.0, 0.0))
