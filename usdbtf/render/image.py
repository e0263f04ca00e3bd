"""Rendered images on disk: .exr linear RGBA float, .png 8-bit sRGB with alpha. Written to a
temporary name beside the target and renamed, so a failed render leaves no partial image."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ..errors import InputError, UsageError

FORMATS = (".exr", ".png")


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


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def write_image(path, rgba: np.ndarray) -> None:
    """Write an (H, W, 4) linear RGBA image (a pixel's colour is its samples' mean, the dome's
    radiance where they miss) as .exr (float) or .png (sRGB colour, linear alpha, 8 bits)."""
    p = check_output(path)
    rgba = np.asarray(rgba, np.float32)
    tmp = p.with_name(f".{p.stem}.tmp{os.getpid()}{p.suffix}")
    if p.suffix.lower() == ".png":
        pixels = np.concatenate([linear_to_srgb(rgba[..., :3]), np.clip(rgba[..., 3:], 0, 1)], axis=-1)
        pixels = (pixels * 255 + 0.5).astype(np.uint8)
        spec = oiio.ImageSpec(rgba.shape[1], rgba.shape[0], 4, oiio.UINT8)
        # The colour is written as rendered: OpenImageIO would otherwise divide it by alpha (PNG
        # stores straight alpha), which blackens the dome where camera rays miss (A = 0).
        spec.attribute("oiio:UnassociatedAlpha", 1)
    else:
        pixels = rgba
        spec = oiio.ImageSpec(rgba.shape[1], rgba.shape[0], 4, oiio.FLOAT)
        spec.attribute("compression", "zip")
    spec.channelnames = ("R", "G", "B", "A")
    spec.alpha_channel = 3
    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        raise InputError(f"cannot write {p}: {oiio.geterror()}")
    try:
        ok = out.open(str(tmp), spec) and out.write_image(pixels)
        message = out.geterror()
    finally:
        out.close()
    if not ok:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write {p}: {message}")
    os.replace(tmp, p)
