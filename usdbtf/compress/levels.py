"""The level-normalised BTF of a relative error target (docs/COMPRESSION.md, "The error target"):
power-of-two gains per texel, view and light that bring each to the BTF's RMS, so that dark texels
and grazing directions are held to the same relative error as bright ones."""

from __future__ import annotations

from typing import Callable

import numpy as np

from usdbtf.compress.blocks import PIECE
from usdbtf.formats.compressed import encode_values, texel_matrices
from usdbtf.formats.store import LevelSums, RawLayout, RawStore

# Texels, views and lights darker than this fraction of the BTF's RMS are held to the error of
# that level, not their own (a black hole or a light below the horizon would otherwise take every bit).
LEVEL_FLOOR = 1 / 16


def level_gain(mean_square: np.ndarray, mean: float) -> np.ndarray:
    """Per texel, view or light of mean square `mean_square`: the power of two nearest the gain that
    brings its RMS to the BTF's, sqrt(mean / mean_square), at most 1 / LEVEL_FLOOR (a black texel
    or direction is held to the error of one LEVEL_FLOOR of the BTF's level). 1 for a black BTF."""
    if not mean > 0:
        return np.ones(np.shape(mean_square))
    ms = np.maximum(mean_square, LEVEL_FLOOR**2 * mean)
    return np.exp2(np.round(0.5 * np.log2(mean / ms)))


class Levels:
    """The level-normalised BTF of a relative error target: A'[t, o, c*L + i] = A[t, o, c*L + i] *
    texel[t] * view[o] * light[i], every gain a power of two (so scaling is exact in float16 and
    float32, and undoing it on the stored bases and light coefficients too). The compressor works
    on A' throughout; its squared errors are the BTF's, weighted by the squared gains."""

    def __init__(self, texel: np.ndarray, view: np.ndarray, light: np.ndarray, raw_sq: float = 0.0):
        self.raw_sq = raw_sq  # the raw BTF's sum of squares, as measured
        self.texel = texel.astype(np.float32)  # (H, W)
        self.view = view.astype(np.float32)  # (n,)
        self.light = light.astype(np.float32)  # (L,)
        self.cols = np.tile(self.light, 3)  # (3L,): columns c*L + i

    @classmethod
    def unit(cls, height: int, width: int, views: int, lights: int) -> "Levels":
        """No scaling: an absolute target, or a lossless one."""
        return cls(np.ones((height, width)), np.ones(views), np.ones(lights))

    def texels(self, rect) -> np.ndarray:
        iv0, iv1, iu0, iu1 = rect
        return self.texel[iv0:iv1, iu0:iu1].ravel()

    def unweight(self, r: np.ndarray, texels: np.ndarray) -> np.ndarray:
        """(m, n, 3L) differences of normalised values -> the same in the BTF's units, in place.
        The gains are powers of two: multiplying by their inverses is dividing by them, exactly."""
        r *= (1 / texels)[:, None, None]
        r *= (1 / self.view)[None, :, None]
        r *= (1 / self.cols)[None, None, :]
        return r


def squares(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(m, n, 3L) -> sums of squares per texel (m,), per view (n,) and per column (3L,), float64."""
    sq = np.square(a, dtype=np.float64)
    return sq.sum(axis=(1, 2)), sq.sum(axis=(0, 2)), sq.sum(axis=(0, 1))


def levels_from_sums(kept: LevelSums, layout: RawLayout) -> Levels:
    """The Levels of a square-root encoding from the sums the bake kept beside the raw store's view
    groups (the square of a value's square root is the value): no pass over the store."""
    return _levels(kept.texel, kept.view, kept.channel_light.ravel(), kept.squares, layout.views, layout.lights)


def measure_levels(store: RawStore, blocks, pool, texels_done: Callable[[int], None], encoding: str) -> Levels:
    """One pass over the raw store: the mean squares of every texel, view and light of the values
    compressed (the BTF in `encoding`), and from them the gains of the level-normalised BTF; the
    raw BTF's own sum of squares. texels_done(m) after each block of m texels."""
    lay = store.layout
    n, l = lay.views, lay.lights
    texel_sq = np.zeros((lay.height, lay.width))
    view_sq, col_sq = np.zeros(n), np.zeros(3 * l)
    raw_sq = 0.0
    for rect in blocks:
        iv0, iv1, iu0, iu1 = rect
        block = store.texel_block(iv0, iv1, iu0, iu1)
        flat = block.ravel()
        raw_sq += float(np.einsum("i,i->", flat, flat, dtype=np.float64))
        a = texel_matrices(encode_values(block, encoding))
        block = flat = None
        parts = list(pool.map(squares, [a[s : s + PIECE] for s in range(0, len(a), PIECE)]))
        a = None  # free the block before the next is read
        texel_sq[iv0:iv1, iu0:iu1] = np.concatenate([p[0] for p in parts]).reshape(iv1 - iv0, iu1 - iu0)
        view_sq += sum(p[1] for p in parts)
        col_sq += sum(p[2] for p in parts)
        texels_done((iv1 - iv0) * (iu1 - iu0))
    return _levels(texel_sq, view_sq, col_sq, raw_sq, n, l)


def _levels(texel_sq: np.ndarray, view_sq: np.ndarray, col_sq: np.ndarray, raw_sq: float, n: int, l: int) -> Levels:
    """Levels from the sums of squares of the values compressed per texel (H, W), view (n,) and
    column (3L,), and the raw BTF's sum of squares."""
    texels = texel_sq.size
    mean = float(texel_sq.sum()) / max(texels * n * 3 * l, 1)
    return Levels(
        level_gain(texel_sq / (n * 3 * l), mean),
        level_gain(view_sq / (texels * 3 * l), mean),
        level_gain(col_sq.reshape(3, l).sum(axis=0) / (texels * 3 * n), mean),
        raw_sq,
    )
