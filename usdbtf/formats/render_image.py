"""Rendered images on disk: .exr linear RGBA float (and the BTF coverage as a fifth channel,
`btf.coverage`), .png 8-bit sRGB with alpha. Written to a temporary name beside the target and
renamed, so a failed render leaves no partial image."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from usdbtf.core.color import linear_to_srgb, srgb_to_linear
from usdbtf.errors import InputError, UsageError
from usdbtf.formats.images import oiio_error, read_pixels_and_spec

FORMATS = (".exr", ".png")
COVERAGE_CHANNEL = "btf.coverage"


def check_output(path) -> Path:
    """The output path, refused in one line before any rendering if it cannot be written."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise UsageError(f"output must be a .exr or .png image, got {p}")
    if not p.parent.is_dir():
        raise InputError(f"output folder {p.parent} does not exist")
    if not os.access(p.parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise InputError(f"cannot write {p}: permission denied")
    return p


def write_image(path, rgba: np.ndarray, coverage: np.ndarray | None = None) -> None:
    """Write an (H, W, 4) linear RGBA image (a pixel's colour is its samples' mean, the dome's
    radiance where they miss) as .exr (float) or .png (sRGB colour, linear alpha, 8 bits).
    coverage (H, W): the BTF coverage, a fifth channel of an .exr (a .png has no room for it)."""
    p = check_output(path)
    rgba = np.asarray(rgba, np.float32)
    channels = ("R", "G", "B", "A")
    if p.suffix.lower() == ".png":
        pixels = np.concatenate([linear_to_srgb(rgba[..., :3]), np.clip(rgba[..., 3:], 0, 1)], axis=-1)
        _write(p, pixels, channels, alpha=True)
        return
    if coverage is not None:
        rgba = np.concatenate([rgba, np.asarray(coverage, np.float32)[..., None]], axis=-1)
        channels += (COVERAGE_CHANNEL,)
    _write(p, rgba, channels, alpha=True)


def write_srgb_png(path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) image already in sRGB [0, 1] (a figure, a heat map) as an 8-bit .png."""
    p = check_output(path)
    if p.suffix.lower() != ".png":
        raise UsageError(f"this picture is written as .png, got {p}")
    _write(p, np.clip(rgb, 0.0, 1.0), ("R", "G", "B"), alpha=False)


def _write(p: Path, pixels: np.ndarray, channels: tuple[str, ...], alpha: bool) -> None:
    tmp = p.with_name(f".{p.stem}.tmp{os.getpid()}{p.suffix}")
    height, width, n = pixels.shape
    if p.suffix.lower() == ".png":
        pixels = (pixels * 255 + 0.5).astype(np.uint8)
        spec = oiio.ImageSpec(width, height, n, oiio.UINT8)
        # The colour is written as rendered: OpenImageIO would otherwise divide it by alpha (PNG
        # stores straight alpha), which blackens the dome where camera rays miss (A = 0).
        spec.attribute("oiio:UnassociatedAlpha", 1)
    else:
        pixels = np.asarray(pixels, np.float32)
        spec = oiio.ImageSpec(width, height, n, oiio.FLOAT)
        spec.attribute("compression", "zip")
    spec.channelnames = channels
    if alpha:
        spec.alpha_channel = 3
    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        raise InputError(f"cannot write {p}: {oiio_error()}")
    try:
        ok = out.open(str(tmp), spec) and out.write_image(pixels)
        message = oiio_error(out, default="")
    finally:
        out.close()
    if not ok:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write {p}: {message}")
    os.replace(tmp, p)


def read_image(path) -> tuple[np.ndarray, np.ndarray | None]:
    """(rgba (H, W, 4) float32 linear, coverage (H, W) or None) of an image usdbtf render wrote
    (or any RGB(A) .exr / .png: no alpha reads as 1, a .png is decoded from sRGB)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"image {p} is a folder, not an image file")
    if not p.is_file():
        raise InputError(f"image {p} not found")
    pixels, spec = read_pixels_and_spec(p)
    if spec.nchannels < 3:
        raise InputError(f"cannot read {p}: it needs at least three colour channels")
    names = list(spec.channelnames)
    rgb = pixels[..., :3]
    if p.suffix.lower() != ".exr":
        rgb = srgb_to_linear(rgb).astype(np.float32)
    alpha = pixels[..., names.index("A")] if "A" in names else np.ones(rgb.shape[:2], np.float32)
    coverage = pixels[..., names.index(COVERAGE_CHANNEL)] if COVERAGE_CHANNEL in names else None
    return np.concatenate([rgb, alpha[..., None]], axis=-1), coverage
