"""How a compressed BTF looks against its raw values: LDR FLIP of the sRGB-encoded BTF images
(slices) of a fixed sample of (view, light) pairs, beside the RMSE relative to the BTF's own level.

RMSE in reflectance units means different things on a white and on a dark tile; FLIP judges the
difference the way a viewer does (0: identical, about 0.05: where differences start to be seen).
The sample is the same for every compression of a BTF of the same shape, so figures compare.
"""

from __future__ import annotations

import numpy as np

# (view, light) pairs in the sample (all of them when the BTF has fewer).
SLICE_SAMPLE = 32
SLICE_SEED = 0


def slice_pairs(views: int, lights: int, count: int = SLICE_SAMPLE) -> np.ndarray:
    """(k, 2) int64 (view, light) pairs, drawn without repeats with a fixed seed, sorted."""
    chosen = np.random.default_rng(SLICE_SEED).choice(views * lights, min(count, views * lights), replace=False)
    return np.stack(np.divmod(np.sort(chosen), lights), axis=1)


def slice_flip(raw, decoded, count: int = SLICE_SAMPLE) -> dict:
    """FLIP of the decoded slices against the raw ones, over `count` sampled pairs: the mean and
    95th percentile over all their texels, and the mean of the worst slice. raw (a RawStore) and
    decoded (a CompressedBTF, images(pairs)) give image(o, i) -> (H, W, 3) linear RGB."""
    from usdbtf.core.compare import flip_error

    _, _, views, lights, _ = decoded.shape
    pairs = slice_pairs(views, lights, count)
    images = decoded.images(pairs)
    maps = [flip_error(raw.image(o, i), image) for (o, i), image in zip(pairs, images)]
    texels = np.concatenate([m.ravel() for m in maps])
    return {
        "pairs": len(maps),
        "mean": float(texels.mean()),
        "p95": float(np.percentile(texels, 95)),
        "worst_slice_mean": float(max(m.mean() for m in maps)),
    }
