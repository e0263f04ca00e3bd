"""Image comparison for validating a BTF against its ground truth: RMSE, PSNR, FLIP and the alpha
coverage IoU, over the whole image and over the BTF-mapped pixels.

FLIP is NVIDIA's LDR FLIP (the `flip-evaluator` package) on the sRGB-encoded images clipped to
[0, 1], which is what an artist sees on a display; RMSE and PSNR are on the linear values (PSNR
with a peak of 1, the white diffuser). The coverage IoU is the soft intersection over union of the
two alpha channels, sum(min(a, b)) / sum(max(a, b)): 1 when silhouettes and holes agree, and it
counts a half-covered edge pixel as half.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdbtf.core.color import linear_to_srgb
from usdbtf.errors import InputError

# The pixels per degree FLIP assumes: its default, a 0.7 m viewing distance from a 4K 31.5" monitor.
FLIP_PPD = 67.0


@dataclass
class Figures:
    """The figures of one region of a comparison (None where the region is empty)."""

    pixels: int
    rmse: float | None
    psnr: float | None
    flip_mean: float | None
    flip_p95: float | None
    coverage_iou: float | None

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Comparison:
    whole: Figures
    mapped: Figures | None  # over the BTF-mapped pixels, None without a mask
    flip_map: np.ndarray  # (H, W) float32 FLIP error per pixel

    def as_dict(self) -> dict:
        return {"whole": self.whole.as_dict(), "btf_mapped": None if self.mapped is None else self.mapped.as_dict()}


def display_noise(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float:
    """The noise of two renders of one image (two seeds) as a display shows it: the RMSE of their
    linear colours clipped to [0, 1] over the pixels `where` (H, W) is true (unclipped, a few
    fireflies of glossy paths decide it)."""
    d = np.clip(a[where][:, :3], 0, 1).astype(np.float64) - np.clip(b[where][:, :3], 0, 1)
    return float(np.sqrt(np.mean(d * d)))


def flip_error(reference_rgb: np.ndarray, test_rgb: np.ndarray, magma: bool = False) -> np.ndarray:
    """The LDR FLIP error map of two linear RGB images (H, W, 3): (H, W) in [0, 1], or with magma
    its colour-mapped (H, W, 3) picture."""
    import flip_evaluator

    ref = np.ascontiguousarray(linear_to_srgb(reference_rgb), np.float32)
    test = np.ascontiguousarray(linear_to_srgb(test_rgb), np.float32)
    error, _, _ = flip_evaluator.evaluate(
        ref, test, "LDR", inputsRGB=True, applyMagma=magma, computeMeanError=False, parameters={"ppd": FLIP_PPD}
    )
    return np.asarray(error, np.float32) if magma else np.asarray(error, np.float32)[..., 0]


def _figures(a: np.ndarray, b: np.ndarray, flip_map: np.ndarray, where: np.ndarray) -> Figures:
    n = int(where.sum())
    if n == 0:
        return Figures(0, None, None, None, None, None)
    diff = a[where][:, :3].astype(np.float64) - b[where][:, :3]
    rmse = float(np.sqrt(np.mean(diff * diff)))
    psnr = float("inf") if rmse == 0 else float(20 * np.log10(1.0 / rmse))
    f = flip_map[where].astype(np.float64)
    alpha_a, alpha_b = a[where][:, 3].astype(np.float64), b[where][:, 3].astype(np.float64)
    union = np.maximum(alpha_a, alpha_b).sum()
    iou = float(np.minimum(alpha_a, alpha_b).sum() / union) if union > 0 else 1.0
    return Figures(n, rmse, psnr, float(f.mean()), float(np.percentile(f, 95)), iou)


def compare_images(
    reference: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None, flip_map: np.ndarray | None = None
) -> Comparison:
    """Compare two (H, W, 4) linear RGBA images; mask (H, W) bool selects the BTF-mapped pixels.
    flip_map: their flip_error, when already computed (comparing one pair over several masks)."""
    reference = np.asarray(reference, np.float32)
    test = np.asarray(test, np.float32)
    if reference.shape != test.shape or reference.ndim != 3 or reference.shape[2] != 4:
        raise InputError(f"the images differ in size: {_size(reference)} and {_size(test)}")
    for name, image in (("reference", reference), ("test", test)):
        if not np.all(np.isfinite(image)):
            raise InputError(f"the {name} image has non-finite pixels")
    if flip_map is None:
        flip_map = flip_error(reference[..., :3], test[..., :3])
    everywhere = np.ones(reference.shape[:2], bool)
    mapped = None if mask is None else _figures(reference, test, flip_map, np.asarray(mask, bool))
    return Comparison(whole=_figures(reference, test, flip_map, everywhere), mapped=mapped, flip_map=flip_map)


def _size(image: np.ndarray) -> str:
    return f"{image.shape[1]}x{image.shape[0]}" if image.ndim >= 2 else str(image.shape)


def heatmap(reference: np.ndarray, test: np.ndarray) -> np.ndarray:
    """(H, 3 W, 3) sRGB in [0, 1]: the reference, the test image and their FLIP map side by side."""
    magma = flip_error(reference[..., :3], test[..., :3], magma=True)
    return np.concatenate([linear_to_srgb(reference[..., :3]), linear_to_srgb(test[..., :3]), magma], axis=1)
