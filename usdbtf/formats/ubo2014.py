"""Bonn University's DFMF `.btf` files: the format of the UBO2014 measured BTFs.

A DFMF file stores, per colour channel k, a factorisation of the channel's BTF as a matrix whose
rows are (view, light) pairs and whose columns are texels: value_k(pair, texel) =
sum_j U_k[pair, j] SxV_k[texel, j] (the singular values are folded into SxV and stored beside it
only for information). Everything is little-endian and unpadded:

    "!DFMF08FCR"                                signature (R: rotations follow the texture size)
    meta block                                  uint32 size (of the whole block), uint32 version (4),
                                                80-byte measurement setup, image sensor and light
                                                source strings (NUL-padded), float32 pixels per mm,
                                                3 float32 RGB scale factors (unused), uint32 cosine
                                                flag (v > 1: the values include cos theta_light),
                                                uint32 length + XML (v > 2), uint32 channel count
                                                and per channel uint32 length + name (v > 3)
    uint32 views, then per view                 float32 theta, phi (radians), uint32 lights, and
                                                per light float32 theta, phi (the same list each time)
    uint32 width, uint32 height
    uint32 rotations, 9 float32 each            (written as 0)
    uint32 components (the largest channel's), int32 colour model, 3 float32 colour mean,
    9 float32 colour transform                  (model 0: RGB; 11: log luminance, U/Y, V/Y)
    per channel: uint8 element size (2: half, 4: float, 8: double), uint32 components n_k,
                 uint32 rows (views x lights), uint32 columns (width x height), n_k singular
                 values, U_k (rows x n_k, row-major), SxV_k (columns x n_k, row-major)

Row r = view * lights + light; column t = y * width + x with y = 0 the image's top row (our
[iv, iu] arrays have iv = 0 at the bottom: y = H - 1 - iv). theta is measured from +Z, phi from +X
toward +Y, the tile frame. Readers built on the Bonn reference reader refuse a file whose size is
not exactly what its header says; so does this one.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdbtf.errors import InputError

SIGNATURE = b"!DFMF08FCR"
SIGNATURE_NO_ROTATIONS = b"!DFMF08FC"
META_VERSION = 4
STRING_BYTES = 80
ELEMENT_TYPES = {2: np.dtype("<f2"), 4: np.dtype("<f4"), 8: np.dtype("<f8")}
RGB_MODEL = 0
LOG_YUV_MODEL = 11  # UBO2014's: c0 = log(Y + eps), c1 = U / (Y + eps), c2 = V / (Y + eps)
LOG_EPSILON = 1e-5


@dataclass
class Dfmf:
    """A DFMF file's contents. U[k] (rows, n_k) and SxV[k] (W * H, n_k) per channel, memory-mapped
    when read from a file."""

    views: np.ndarray  # (V, 2) theta, phi in radians
    lights: np.ndarray  # (L, 2)
    width: int
    height: int
    u: list[np.ndarray]
    sxv: list[np.ndarray]
    color_model: int = RGB_MODEL
    pixels_per_mm: float = 1.0
    cosine_flag: int = 1
    measurement_setup: str = ""
    image_sensor: str = ""
    light_source: str = ""
    xml: str = ""
    channel_names: list[str] = field(default_factory=lambda: ["R", "G", "B"])
    color_mean: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    color_transform: np.ndarray = field(default_factory=lambda: np.eye(3, dtype=np.float32))

    @property
    def view_directions(self) -> np.ndarray:
        return unit_vectors(self.views)

    @property
    def light_directions(self) -> np.ndarray:
        return unit_vectors(self.lights)

    def channels(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), H, W, C) the stored (decorrelated) channels at rows (view * L + light), in
        our [iv, iu] texel order."""
        h, w = self.height, self.width
        out = np.stack(
            [np.asarray(u[rows], np.float32) @ np.asarray(s, np.float32).T for u, s in zip(self.u, self.sxv)], axis=-1
        )
        return out.reshape(len(rows), h, w, -1)[:, ::-1]

    def values(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), H, W, 3) linear RGB at rows, [iv, iu] order, the colour model undone."""
        c = self.channels(np.asarray(rows))
        if self.color_model == RGB_MODEL:
            return c
        if self.color_model == LOG_YUV_MODEL:
            y = np.exp(c[..., 0]) - LOG_EPSILON
            u, v = c[..., 1] * (y + LOG_EPSILON), c[..., 2] * (y + LOG_EPSILON)
            return np.stack([y + 1.13983 * v, y - 0.39465 * u - 0.58060 * v, y + 2.03211 * u], axis=-1)
        raise InputError(f"DFMF colour model {self.color_model} is not one usdbtf decodes (0: RGB, 11: log YUV)")


def unit_vectors(angles: np.ndarray) -> np.ndarray:
    theta, phi = np.asarray(angles, np.float64).T
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)


def angles_of(directions: np.ndarray) -> np.ndarray:
    """(N, 2) theta, phi in radians of unit vectors (N, 3)."""
    d = np.asarray(directions, np.float64)
    return np.stack([np.arccos(np.clip(d[:, 2], -1.0, 1.0)), np.arctan2(d[:, 1], d[:, 0])], axis=1)


def _string(text: str) -> bytes:
    raw = text.encode("utf-8")[:STRING_BYTES]
    return raw + b"\0" * (STRING_BYTES - len(raw))


def _meta_block(d: Dfmf) -> bytes:
    body = struct.pack("<I", META_VERSION)
    body += _string(d.measurement_setup) + _string(d.image_sensor) + _string(d.light_source)
    body += struct.pack("<f3f", d.pixels_per_mm, 1.0, 1.0, 1.0)
    body += struct.pack("<I", d.cosine_flag)
    xml = d.xml.encode("utf-8")
    body += struct.pack("<I", len(xml)) + xml
    body += struct.pack("<I", len(d.channel_names))
    for name in d.channel_names:
        raw = name.encode("utf-8")
        body += struct.pack("<I", len(raw)) + raw
    return struct.pack("<I", len(body) + 4) + body


def write_dfmf(path: str | Path, d: Dfmf) -> None:
    """Write `d` as a DFMF file (half-float matrices), through a temporary file beside path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    rows, cols = len(d.views) * len(d.lights), d.width * d.height
    try:
        with open(tmp, "wb") as f:
            f.write(SIGNATURE)
            f.write(_meta_block(d))
            light_list = struct.pack("<I", len(d.lights)) + np.asarray(d.lights, "<f4").tobytes()
            f.write(struct.pack("<I", len(d.views)))
            for theta, phi in d.views:
                f.write(struct.pack("<2f", theta, phi) + light_list)
            f.write(struct.pack("<II", d.width, d.height))
            f.write(struct.pack("<I", 0))  # no rotations
            f.write(struct.pack("<Ii", max(u.shape[1] for u in d.u), d.color_model))
            f.write(np.asarray(d.color_mean, "<f4").tobytes() + np.asarray(d.color_transform, "<f4").tobytes())
            for u, s in zip(d.u, d.sxv):
                n = u.shape[1]
                if u.shape != (rows, n) or s.shape != (cols, n):
                    raise ValueError(f"channel factors {u.shape} and {s.shape} do not fit {rows} rows, {cols} texels")
                f.write(struct.pack("<BIII", 2, n, rows, cols))
                f.write(np.ones(n, "<f2").tobytes())  # the singular values are folded into SxV
                f.write(np.ascontiguousarray(u, "<f2").tobytes())
                f.write(np.ascontiguousarray(s, "<f2").tobytes())
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class _Reader:
    def __init__(self, path: Path, data: np.ndarray):
        self.path, self.data, self.pos = path, data, 0

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise InputError(f"{self.path}: truncated DFMF file ({len(self.data)} bytes, more expected)")
        out = self.data[self.pos : self.pos + n].tobytes()
        self.pos += n
        return out

    def unpack(self, fmt: str):
        values = struct.unpack(fmt, self.take(struct.calcsize(fmt)))
        return values if len(values) > 1 else values[0]

    def array(self, dtype: np.dtype, shape: tuple[int, ...]) -> np.ndarray:
        n = int(np.prod(shape)) * dtype.itemsize
        if self.pos + n > len(self.data):
            raise InputError(f"{self.path}: truncated DFMF file ({len(self.data)} bytes, more expected)")
        out = self.data[self.pos : self.pos + n].view(dtype).reshape(shape)
        self.pos += n
        return out


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def read_dfmf(path: str | Path) -> Dfmf:
    """Read a DFMF file (its matrices memory-mapped). Anything else, or a file whose size is not
    what its header says, is an InputError of one line."""
    path = Path(path)
    try:
        data = np.memmap(path, np.uint8, mode="r")
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    r = _Reader(path, data)
    head = bytes(data[: len(SIGNATURE)])
    if head == SIGNATURE:
        r.pos, rotations = len(SIGNATURE), True
    elif head[: len(SIGNATURE_NO_ROTATIONS)] == SIGNATURE_NO_ROTATIONS:
        r.pos, rotations = len(SIGNATURE_NO_ROTATIONS), False
    else:
        raise InputError(f"{path}: not a DFMF .btf file (signature {head!r}, expected {SIGNATURE!r})")
    start = r.pos
    size, version = r.unpack("<II")
    setup, sensor, source = (_text(r.take(STRING_BYTES)) for _ in range(3))
    ppmm, *_ = r.unpack("<f3f")
    cosine = r.unpack("<I") if version > 1 else 0
    xml = r.take(r.unpack("<I")).decode("utf-8", "replace") if version > 2 else ""
    names = ["R", "G", "B"]
    if version > 3:
        names = [r.take(r.unpack("<I")).decode("utf-8", "replace") for _ in range(r.unpack("<I"))]
    if r.pos - start != size:
        raise InputError(f"{path}: the DFMF meta block says {size} bytes but holds {r.pos - start}")
    n_views = r.unpack("<I")
    views, lights = np.zeros((n_views, 2)), None
    for v in range(n_views):
        views[v] = r.unpack("<2f")
        n_lights = r.unpack("<I")
        these = r.array(np.dtype("<f4"), (n_lights, 2)).astype(np.float64)
        if lights is None:
            lights = these
        elif len(these) != len(lights):
            raise InputError(f"{path}: view {v} has {len(these)} lights, view 0 has {len(lights)}")
    width, height = r.unpack("<II")
    if rotations:
        r.array(np.dtype("<f4"), (r.unpack("<I"), 9))
    _, model = r.unpack("<Ii")
    mean = r.array(np.dtype("<f4"), (3,)).copy()
    transform = r.array(np.dtype("<f4"), (3, 3)).copy()
    rows_expected, cols_expected = n_views * len(lights if lights is not None else []), width * height
    u, sxv = [], []
    for k in range(len(names)):
        element, n, rows, cols = r.unpack("<BIII")
        if element not in ELEMENT_TYPES:
            raise InputError(f"{path}: channel {k} has elements of {element} bytes (2, 4 or 8 expected)")
        if (rows, cols) != (rows_expected, cols_expected):
            raise InputError(
                f"{path}: channel {k} is {rows} x {cols}, expected {rows_expected} (pairs) x {cols_expected} (texels)"
            )
        dtype = ELEMENT_TYPES[element]
        r.array(dtype, (n,))  # the singular values: already folded into SxV
        u.append(r.array(dtype, (rows, n)))
        sxv.append(r.array(dtype, (cols, n)))
    if r.pos != len(data):
        raise InputError(f"{path}: {len(data) - r.pos} bytes after the DFMF data (a damaged or foreign file)")
    return Dfmf(
        views=views,
        lights=lights if lights is not None else np.zeros((0, 2)),
        width=width,
        height=height,
        u=u,
        sxv=sxv,
        color_model=model,
        pixels_per_mm=ppmm,
        cosine_flag=cosine,
        measurement_setup=setup,
        image_sensor=sensor,
        light_source=source,
        xml=xml,
        channel_names=names,
        color_mean=mean,
        color_transform=transform,
    )
