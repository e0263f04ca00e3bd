"""A truncated SVD of each colour channel's BTF as a (view, light) pairs x texels matrix, streamed
over blocks of texels: the factorisation the DFMF interchange format stores (formats.ubo2014).

The matrix of a paper-size BTF (262,144 pairs x 4,096 texels x 3 channels) is 12 GB in float32, so
it is never formed. A randomised range finder (Halko, Martinsson and Tropp 2011) needs only
products with blocks of its columns: Y = A Omega (one pass over the texel blocks), `power` passes
of Y = A (A^T Y) (each block's A_b (A_b^T Y) summed, one pass each), Q = orth(Y), then B = Q^T A
(one pass) and the small SVD of B. Memory: Y and Q (pairs x m per channel in float64, m = components
+ OVERSAMPLE: 0.9 GB for 3 channels at 16 x 32 directions and m = 144) and one block of texels (a
row at least, about BLOCK_BYTES).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

OVERSAMPLE = 16
POWER_ITERATIONS = 1
# A block's decoded values (and the decoder's intermediates, about as large again) stay near this:
# at 16 x 32 directions, 262,144 pairs x 3 channels, one 64-texel row is 200 MB in float32.
BLOCK_BYTES = 2**28


@dataclass
class PairFactors:
    """Per channel c: value(pair, texel) ~ u[c][pair] . sxv[c][texel] (pair = view * L + light,
    texel = y * W + x with y = H - 1 - iv, the image's rows from the top)."""

    u: list[np.ndarray]  # (views * lights, n_c) float32
    sxv: list[np.ndarray]  # (W * H, n_c) float32
    relative_rmse: list[float]  # per channel, of the truncation: ||A - U SxV^T|| / ||A||


def factor_pairs(
    read_block: Callable[[int, int, int, int], np.ndarray],
    shape: tuple[int, int, int, int],
    max_components: int,
    max_relative_rmse: float,
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
) -> PairFactors:
    """Factor the BTF that read_block(iv0, iv1, iu0, iu1) -> (bh, bw, V, L, 3) returns, shape
    (H, W, V, L). Each channel keeps the fewest components (at most max_components) whose
    truncation error is within max_relative_rmse of its norm (0: all max_components). progress
    (stage, done, total) hears of every block read, over all passes."""
    h, w, views, lights = shape
    rows, texels = views * lights, h * w
    m = min(max_components + OVERSAMPLE, rows, texels)
    rng = np.random.default_rng(seed)
    rows_per_block = max(1, BLOCK_BYTES // (rows * 3 * 4 * w))
    blocks = [(iv0, min(iv0 + rows_per_block, h)) for iv0 in range(0, h, rows_per_block)]

    passes = 2 + POWER_ITERATIONS
    read = [0]

    def columns(iv0: int, iv1: int) -> tuple[np.ndarray, np.ndarray]:
        """The block's matrix columns (3, rows, texels in block) and their texel indices."""
        if progress is not None:
            progress("export", read[0], passes * len(blocks))
        read[0] += 1
        block = np.asarray(read_block(iv0, iv1, 0, w), np.float32)  # (bh, w, V, L, 3)
        a = block.reshape(iv1 - iv0, w, rows, 3).transpose(3, 2, 0, 1)  # (3, rows, bh, w)
        y_rows = h - 1 - np.arange(iv0, iv1)
        t = (y_rows[:, None] * w + np.arange(w)[None, :]).ravel()
        return a.reshape(3, rows, -1), t

    omega = rng.standard_normal((texels, m))
    y = np.zeros((3, rows, m))
    norm2 = np.zeros(3)
    for iv0, iv1 in blocks:
        a, t = columns(iv0, iv1)
        y += a @ omega[t]
        # A float32 accumulator over millions of values loses per cents: accumulate in float64.
        norm2 += np.sum(np.square(a), axis=(1, 2), dtype=np.float64)
    for _ in range(POWER_ITERATIONS):
        q = np.stack([np.linalg.qr(y[c])[0] for c in range(3)])
        y = np.zeros_like(q)
        for iv0, iv1 in blocks:
            a, _ = columns(iv0, iv1)
            y += a @ (a.transpose(0, 2, 1) @ q)
    q = np.stack([np.linalg.qr(y[c])[0] for c in range(3)])
    b = np.zeros((3, q.shape[2], texels))
    for iv0, iv1 in blocks:
        a, t = columns(iv0, iv1)
        b[:, :, t] = q.transpose(0, 2, 1) @ a
    u_list, sxv_list, errors = [], [], []
    for c in range(3):
        ub, s, vt = np.linalg.svd(b[c], full_matrices=False)
        captured = np.cumsum(s**2)
        # Energy the truncation drops: what the range missed plus the discarded singular values.
        dropped = np.maximum(norm2[c] - captured, 0.0)
        allowed = (max_relative_rmse**2) * norm2[c]
        n = min(max_components, len(s))
        if max_relative_rmse > 0:
            fits = np.nonzero(dropped[:n] <= allowed)[0]
            n = int(fits[0]) + 1 if len(fits) else n
        # Orthonormal columns of many rows have tiny entries; scaled by sqrt(rows) both factors sit
        # well inside float16's range (the DFMF's element type), and their product is the same.
        scale = np.sqrt(rows)
        u_list.append((q[c] @ ub[:, :n] * scale).astype(np.float32))
        sxv_list.append((vt[:n].T * (s[:n] / scale)).astype(np.float32))
        errors.append(float(np.sqrt(dropped[n - 1] / norm2[c])) if norm2[c] > 0 else 0.0)
    return PairFactors(u_list, sxv_list, errors)
