"""Image files through OpenImageIO (texture inputs now; EXR outputs with the write-back)."""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

import numpy as np
import OpenImageIO as oiio

from usdbtf.core.color import srgb_to_linear
from usdbtf.errors import InputError

# An OpenImageIO message longer than this is cut: the user gets one line.
MAX_MESSAGE = 300


def oiio_error(source=None, default: str = "unknown format") -> str:
    """OpenImageIO's pending error (of `source`, an ImageInput or ImageOutput, else the global one)
    as one line: its libraries can report the same failure over several lines."""
    text = (source.geterror() if source is not None else "") or oiio.geterror()
    lines = list(dict.fromkeys(line.strip() for line in text.splitlines() if line.strip()))
    message = "; ".join(lines) or default
    return message if len(message) <= MAX_MESSAGE else message[: MAX_MESSAGE - 3] + "..."


def open_image(path, what: str = "image") -> oiio.ImageInput:
    """An open ImageInput; an unreadable file is an InputError naming `what` and the path."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"cannot read {what} {path}: {oiio_error()}")
    return inp


def read_pixels(path, what: str = "image") -> tuple[np.ndarray, oiio.TypeDesc]:
    """(h, w, c) float32 pixels of an image file's first subimage at MIP level 0, and the pixel
    format the file stores."""
    pixels, spec = read_pixels_and_spec(path, what)
    return pixels, spec.format


def read_pixels_and_spec(path, what: str = "image") -> tuple[np.ndarray, oiio.ImageSpec]:
    """read_pixels with the file's whole ImageSpec (its channel names, for instance)."""
    inp = open_image(path, what)
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
    finally:
        inp.close()
    if pixels is None:
        raise InputError(f"cannot read {what} {path}: {oiio_error(inp)}")
    return np.asarray(pixels, np.float32).reshape(spec.height, spec.width, spec.nchannels), spec


@contextmanager
def _quiet_c_stderr():
    """Discard what C libraries write to stderr meanwhile (libpng prints its own "libpng error:"
    line beside the error OpenImageIO returns): the user gets usdbtf's one line. For the reader's
    texture loads only, which run on the main thread: fd 2 is process-wide."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    try:
        with open(os.devnull, "wb") as sink:
            os.dup2(sink.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def read_texture(path: str, *, color_space: str = "auto", is_color: bool = True) -> np.ndarray:
    """(h, w, c) float32 image with linear values. 'auto' treats 8-bit colour images as sRGB."""
    with _quiet_c_stderr():
        img, stored = read_pixels(path, "texture")
    if not np.all(np.isfinite(img)):
        raise InputError(f"texture {path} contains NaN or infinite values")
    srgb = color_space == "sRGB" or (color_space == "auto" and is_color and stored == oiio.UINT8)
    if srgb:
        img[..., :3] = srgb_to_linear(img[..., :3])
    return img


def write_png(path: str, rgb: np.ndarray) -> None:
    """Write an (h, w, 3) linear image as an sRGB 8-bit PNG (values clipped to [0, 1])."""
    c = np.clip(np.asarray(rgb, np.float64), 0.0, 1.0)
    srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise InputError(f"cannot write {path}: {oiio_error()}")
    spec = oiio.ImageSpec(c.shape[1], c.shape[0], 3, oiio.UINT8)
    try:
        if not out.open(path, spec) or not out.write_image((srgb * 255 + 0.5).astype(np.uint8)):
            raise InputError(f"cannot write {path}: {oiio_error(out)}")
    finally:
        out.close()


def write_texture(path: str, image: np.ndarray) -> None:
    """Write an (h, w, c) linear image unchanged (row 0 at the top): half floats for .exr, 8 bits
    per channel (values clipped to [0, 1], no sRGB curve) for other formats."""
    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or not np.all(np.isfinite(img)):
        raise InputError(f"cannot write {path}: expected a finite (h, w, c) image")
    exr = str(path).lower().endswith(".exr")
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise InputError(f"cannot write {path}: {oiio_error()}")
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.HALF if exr else oiio.UINT8)
    if exr:
        spec.attribute("compression", "zip")
        pixels = img
    else:
        pixels = (np.clip(img, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)
    try:
        if not out.open(str(path), spec) or not out.write_image(pixels):
            raise InputError(f"cannot write {path}: {oiio_error(out)}")
    finally:
        out.close()
