"""How a compressed BTF looks against its raw values: LDR FLIP of the sRGB-encoded BTF images
(slices) of a fixed sample of (view, light) pairs, beside the RMSE relative to the BTF's own level.

RMSE in reflectance units means different things on a white and on a dark tile; FLIP judges the
difference the way a viewer does (0: identical, about 0.05: where differences start to be seen).
The sample is the same for every compression of a BTF of the same shape, so figures compare.

Slices are judged at an exposure that brings the BTF's bright end (the 99th percentile of the
sample's raw values) to display white, and never darker than as baked: a dark tile is seen as a
scene's exposure will show it, where it is all there is to see, so that it is held to what a
bright one is (the level-normalised RMSE target holds them alike too).
"""

from __future__ import annotations

import numpy as np

# (view, light) pairs in the sample (all of them when the BTF has fewer).
SLICE_SAMPLE = 32
SLICE_SEED = 0
# The raw values' percentile that exposure() brings to display white (1.0).
BRIGHT_PERCENTILE = 99


def exposure(raw_images) -> float:
    """The gain slices are judged at: 1 / the BRIGHT_PERCENTILE of the raw images' values where that
    is under 1 (a dark BTF lifted to display white), else 1."""
    bright = float(np.percentile(np.concatenate([np.ravel(im) for im in raw_images]), BRIGHT_PERCENTILE))
    return 1.0 / bright if 0.0 < bright < 1.0 else 1.0


def slice_pairs(views: int, lights: int, count: int = SLICE_SAMPLE) -> np.ndarray:
    """(k, 2) int64 (view, light) pairs, drawn without repeats with a fixed seed, sorted."""
    chosen = np.random.default_rng(SLICE_SEED).choice(views * lights, min(count, views * lights), replace=False)
    return np.stack(np.divmod(np.sort(chosen), lights), axis=1)


def slice_flip(raw, decoded, count: int = SLICE_SAMPLE) -> dict:
    """FLIP of the decoded slices against the raw ones, over `count` sampled pairs: the mean and
    95th percentile over all their texels, and the mean of the worst slice. raw (a RawStore) and
    decoded (a CompressedBTF, images(pairs)) give image(o, i) -> (H, W, 3) linear RGB; both are
    judged at the raw slices' exposure()."""
    from usdbtf.core.compare import flip_error

    _, _, views, lights, _ = decoded.shape
    pairs = slice_pairs(views, lights, count)
    raws = [raw.image(o, i) for o, i in pairs]
    gain = np.float32(exposure(raws))
    maps = [flip_error(r * gain, image * gain) for r, image in zip(raws, decoded.images(pairs))]
    texels = np.concatenate([m.ravel() for m in maps])
    return {
        "pairs": len(maps),
        "exposure": float(gain),
        "mean": float(texels.mean()),
        "p95": float(np.percentile(texels, 95)),
        "worst_slice_mean": float(max(m.mean() for m in maps)),
    }
