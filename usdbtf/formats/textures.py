"""The baked BTF as textures (OpenImageIO): what the bake publishes and every reader decodes.

Each array of the compressed form (usdbtf.formats.compressed) and the VMF becomes image files of at
most 4 channels; docs/FORMAT.md specifies the layout. Coefficient and exponent maps have as many
channels as the BTF's rank needs (thousands): they are packed 4 channels a cell into atlases
(atlas_pages), one file per side and kind unless the BTF is very large, so that asset managers,
packages and file systems see a handful of files, not one per 4 channels (format version 2).
Tile-space textures (coefficients, albedo, VMF) follow UsdUVTexture's orientation, t = 0 at the
bottom row of the image, so texel (iu, iv) is at st = ((iu + 1/2) / W, (iv + 1/2) / H) and any
renderer can sample them with the surface's st: arrays indexed [iv, iu] are flipped upside down
into the file. Formats:

- coefficient maps, quantised (whenever the compressor had an error budget): every value is an
  integer times a power of two that its texel and factor slot share. Integer textures, lossless
  JPEG XL with 4 uint16 channels (code = integer + 32768), and per side exponent textures of the
  same kind, one channel per slot. JPEG XL's context-modelling entropy coder stores these in about
  half the bytes of zip-compressed EXR (docs/COMPRESSION.md). No MIP levels: the BTF is a sum of
  products of coefficients, so averaged coefficients are not an averaged BTF; a renderer filters
  what it decodes;
- coefficient maps off any coarse grid (a lossless compression): EXR values, half or float as
  the compressor stored them;
- bases: EXR, half when the compressor rounded them to float16 (whenever it had an error budget:
  the rounding is measured with the rest of its error), float when it kept float32;
- VMF: EXR float, because it holds +inf where rays escape and maketx's half conversion clamps
  infinity to 65504;
- albedo (the preview fallback's diffuse texture): EXR, half where its range allows (it always has
  on the sample tiles), float otherwise;
- the fallback's maps (FALLBACK_MAPS: diffuse and specular colour, roughness, normal, height, occlusion, opacity):
  EXR half. The normal is stored as 0.5 + 0.5 n, the convention a UsdUVTexture's scale 2 and bias
  -1 undo (what texturing tools write and DCC importers expect).

EXR files are tiled, zip-compressed and MIP-mapped (box-filtered levels); readers use level 0.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np
import OpenImageIO as oiio
from numba import njit, prange

from usdbtf.core.record import TextureSet
from usdbtf.errors import InputError, UsdbtfError
from usdbtf.formats.compressed import basis_widths, offsets
from usdbtf.formats.images import oiio_error, open_image, read_pixels
from usdbtf.formats.store import release_pages

TILE = 64
MAX_CHANNELS = 4
CHANNEL_NAMES = {1: ("Y",), 2: ("R", "G"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}
VIEW_BASIS = "view_basis.exr"
LIGHT_BASIS = "light_basis.exr"
ALBEDO = "albedo.exr"
VMF = "vmf.exr"
# The UsdPreviewSurface fallback's maps (usdbtf.shade.relief), by the input each drives.
FALLBACK_MAPS = {
    "diffuseColor": "fallback_diffuse.exr",
    "specularColor": "fallback_specular.exr",
    "roughness": "fallback_roughness.exr",
    "normal": "fallback_normal.exr",
    "displacement": "fallback_height.exr",
    "occlusion": "fallback_occlusion.exr",
    "opacity": "fallback_opacity.exr",
}
# Integer coefficient textures (quantised maps): uint16 code = integer + INTEGER_OFFSET.
INTEGER_OFFSET = 32768
# Pixels of one coefficient atlas page at most (16 M: 128 MB of 4 uint16 channels while written).
ATLAS_MAX_PIXELS = 2**24
INTEGER_LIMIT = 32767
INTEGER_NONE = 2**30  # the lowest set bit of a zero: larger than any float's
# libjxl's encoder effort (1-9, its default 7): lossless at every effort, so it trades only bytes
# for time. Measured on the Tucker codes of the braid and of the spheres at 64x64 texels and 16x32
# directions (docs/COMPRESSION.md): effort 3 writes 5 to 7 % more bytes than effort 5 in under a
# third of its time, which keeps a 64x64-texel bake's publishing to a few minutes on 2 cores.
JPEGXL_EFFORT = 3
# Bytes of coefficient maps scanned at once while publishing (the rest of a memory map released).
PUBLISH_CHUNK_BYTES = 2**28
INTEGER_DESCRIPTION = (
    "usdbtf BTF coefficients: value = (code - 32768) * 2^(exponent code - 32768), "
    "one exponent per texel and factor slot (docs/FORMAT.md)"
)


def write_exr(path: Path, pixels: np.ndarray, *, half: bool, periodic: bool, mip: bool = True) -> None:
    """Write (h, w, c <= 4) pixels as a tiled, zip-compressed, MIP-mapped EXR (box-filtered levels,
    the linear average of each 2 x 2 block; mip=False: level 0 alone, for data no renderer
    filters). A NaN is a bug upstream: it fails the bake."""
    pixels = np.ascontiguousarray(pixels, np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    h, w, c = pixels.shape
    if not 1 <= c <= MAX_CHANNELS or h < 1 or w < 1:
        raise ValueError(f"cannot write a {pixels.shape} texture")
    if np.isnan(pixels).any():
        raise UsdbtfError(f"the bake produced NaN values for {Path(path).name}; nothing was written")
    fmt = "half" if half else "float"
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.channelnames = CHANNEL_NAMES[c]
    # No channel is alpha. A 4-channel spec defaults to alpha in channel 3, which maketx clamps to
    # [0, 1] (measured: PCA coefficients in A came back clipped).
    spec.alpha_channel = -1
    if not mip:
        _write_tiled(path, spec, pixels)
        return
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(), pixels)
    config = oiio.ImageSpec()
    config.format = oiio.TypeDesc(fmt)
    config.tile_width = config.tile_height = TILE
    config.attribute("compression", "zip")
    config.attribute("maketx:filtername", "box")
    config.attribute("wrapmodes", "periodic,periodic" if periodic else "clamp,clamp")
    config.attribute("oiio:ColorSpace", "Raw")
    config.attribute("DateTime", "")  # no creation time: the same bake gives the same bytes
    if not oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, buf, str(path), config):
        raise UsdbtfError(f"cannot write {path}: {oiio_error()}")


def _write_tiled(path: Path, spec: oiio.ImageSpec, pixels: np.ndarray) -> None:
    """pixels as a tiled, zip-compressed EXR of one level, without a creation time: the same pixels
    give the same bytes."""
    spec.tile_width = spec.tile_height = TILE
    spec.attribute("compression", "zip")
    spec.attribute("oiio:ColorSpace", "Raw")
    spec.attribute("DateTime", "")  # else OpenEXR's writer stamps the time
    out = oiio.ImageOutput.create(str(path))
    ok = out is not None and out.open(str(path), spec) and out.write_image(pixels)
    error = oiio_error(out, default="")
    if out is not None:
        out.close()
    if not ok:
        raise UsdbtfError(f"cannot write {path}: {error}")


def slot_exponents(maps: np.ndarray, counts) -> np.ndarray | None:
    """(H, W, N) coefficient maps whose slots hold counts channels, one after another -> (H, W, K)
    int32 exponents, per texel and slot the largest e with every coefficient of the slot a
    multiple of 2^e (0 for a slot of zeros); None when some integer coefficient / 2^e would exceed
    INTEGER_LIMIT (the values are not on a coarse grid: an unquantised compression). A few rows
    of texels at a time, whose pages of a memory-mapped maps are then released."""
    h, w, n = maps.shape
    if n != sum(counts):
        return None
    exponents = np.zeros((h, w, len(counts)), np.int32)
    off = offsets(counts)
    rows = _chunk_rows(maps)
    for r0 in range(0, h, rows):
        if not _slot_exponents(_kernel_values(maps[r0 : r0 + rows]), off, exponents[r0 : r0 + rows]):
            return None
        release_pages(maps)
    return exponents


def _chunk_rows(maps: np.ndarray) -> int:
    """Rows of texels of (H, W, N) maps in PUBLISH_CHUNK_BYTES (at least one)."""
    return max(1, PUBLISH_CHUNK_BYTES // max(1, maps.shape[1] * maps.shape[2] * maps.itemsize))


def _kernel_values(values: np.ndarray) -> np.ndarray:
    """A plain array of the values for a compiled kernel: float16 (which numba lacks) as float32,
    exactly."""
    return values.astype(np.float32) if values.dtype == np.float16 else np.asarray(values)


@njit(parallel=True, cache=True, nogil=True)
def _slot_exponents(maps, off, out):
    """slot_exponents of a block of rows into out; False where a value is not finite or an integer
    would exceed INTEGER_LIMIT. Per value, the lowest set bit of its significand: v = m 2^(e - 53)
    with the integer m = |v| / 2^(e - 53) (frexp), whose lowest bit is m & -m."""
    h, w, _ = maps.shape
    bad = np.zeros(h, np.bool_)
    for i in prange(h):
        for j in range(w):
            for s in range(len(off) - 1):
                low, peak = INTEGER_NONE, 0.0
                for c in range(off[s], off[s + 1]):
                    v = np.float64(maps[i, j, c])
                    if not np.isfinite(v):
                        bad[i] = True
                    elif v != 0.0:
                        mantissa, e = math.frexp(v)
                        m = np.int64(abs(mantissa) * 2.0**53)
                        low = min(low, e - 53 + math.frexp(np.float64(m & -m))[1] - 1)
                        peak = max(peak, abs(v))
                if low == INTEGER_NONE:
                    low = 0  # every coefficient of the slot is 0 at that texel
                if math.ldexp(peak, -low) > INTEGER_LIMIT:
                    bad[i] = True
                out[i, j, s] = low
    return not bad.any()


def integer_codes(maps: np.ndarray, exponents: np.ndarray, counts, c0: int, c1: int) -> np.ndarray:
    """The integer codes (H, W, c1 - c0) int32 of channels c0 .. c1 - 1 of the maps: each value
    over 2^(its texel and slot's exponent), exactly. A few rows of texels at a time, the pages of a
    memory-mapped maps released after each: reading a slice of every texel at once made the whole
    file resident (the kernel's read-ahead; measured 2.4 GB for one page of a 2 GB map)."""
    h, w, n = maps.shape
    slot = np.repeat(np.arange(len(counts)), counts)[c0:c1].astype(np.int64)
    codes = np.empty((h, w, c1 - c0), np.int32)
    rows = _chunk_rows(maps)
    for r0 in range(0, h, rows):
        _integer_codes(
            _kernel_values(maps[r0 : r0 + rows, :, c0:c1]), exponents[r0 : r0 + rows], slot, codes[r0 : r0 + rows]
        )
        release_pages(maps)
    return codes


@njit(inline="always", cache=True)
def _code(value, exponent):
    """A coefficient's integer code: the value over 2^exponent, exactly."""
    return np.int32(math.ldexp(np.float64(value), -exponent))


@njit(parallel=True, cache=True, nogil=True)
def _integer_codes(maps, exponents, slot, out):
    """integer_codes into out: channel c of texel (i, j) over 2^exponents[i, j, slot[c]]."""
    h, w, n = maps.shape
    for i in prange(h):
        for j in range(w):
            for c in range(n):
                out[i, j, c] = _code(maps[i, j, c], exponents[i, j, slot[c]])


def integer_atlas(maps: np.ndarray, exponents: np.ndarray, counts, c0: int, c1: int, columns: int) -> np.ndarray:
    """The JPEG XL pixels of the atlas page of channels c0 .. c1 - 1 (their integer codes in 4-channel
    cells, `columns` cells a row, as to_atlas places them, rows from the top): uint16 code +
    INTEGER_OFFSET, the padding 0 codes. One compiled pass from the maps to the pixels, a few rows of
    texels at a time (the pages of a memory-mapped maps released after each); numpy's cells,
    atlas and flip of the codes were a third of a paper-size bake's publishing."""
    h, w, _ = maps.shape
    cells = -(-(c1 - c0) // MAX_CHANNELS)
    pixels = np.full((-(-cells // columns) * h, columns * w, MAX_CHANNELS), INTEGER_OFFSET, np.uint16)
    slot = np.repeat(np.arange(len(counts)), counts)[c0:c1].astype(np.int64)
    rows = _chunk_rows(maps)
    for r0 in range(0, h, rows):
        _integer_atlas(
            _kernel_values(maps[r0 : r0 + rows, :, c0:c1]), exponents[r0 : r0 + rows], slot, r0, h, columns, pixels
        )
        release_pages(maps)
    return pixels


@njit(parallel=True, cache=True, nogil=True)
def _integer_atlas(maps, exponents, slot, r0, h, columns, out):
    """integer_atlas for the texel rows r0 .. r0 + len(maps) - 1 of an (h, w) map."""
    rows, w, n = maps.shape
    top = out.shape[0] - 1
    for t in prange(rows * w):
        i, j = t // w, t % w
        for c in range(n):
            k = c // MAX_CHANNELS
            y = top - ((k // columns) * h + r0 + i)
            out[y, (k % columns) * w + j, c % MAX_CHANNELS] = np.uint16(
                _code(maps[i, j, c], exponents[i, j, slot[c]]) + INTEGER_OFFSET
            )


def integer_split(maps: np.ndarray, counts) -> tuple[np.ndarray, np.ndarray] | None:
    """(H, W, N) coefficient maps -> (codes (H, W, N), exponents (H, W, K)) int32 with maps = codes *
    2^exponents[slot] exactly (slot_exponents, integer_codes); None off any coarse grid."""
    exponents = slot_exponents(maps, counts)
    if exponents is None:
        return None
    return integer_codes(maps, exponents, counts, 0, maps.shape[2]), exponents


def write_integer_image(path: Path, codes: np.ndarray) -> None:
    """(h, w, c <= 4) integers within +-INTEGER_LIMIT -> a lossless JPEG XL image of 4 uint16
    channels (code + INTEGER_OFFSET; missing channels are 0 codes)."""
    h, w, c = codes.shape
    pixels = np.full((h, w, MAX_CHANNELS), INTEGER_OFFSET, np.uint16)
    pixels[:, :, :c] = codes + INTEGER_OFFSET
    write_code_pixels(path, pixels)


def write_code_pixels(path: Path, pixels: np.ndarray) -> None:
    """(h, w, 4) uint16 pixels (code + INTEGER_OFFSET) -> a lossless JPEG XL image."""
    h, w, _ = pixels.shape
    spec = oiio.ImageSpec(w, h, MAX_CHANNELS, "uint16")
    spec.alpha_channel = -1
    spec.attribute("jpegxl:distance", 0.0)  # lossless (the default too; 2.0 measured lossy)
    spec.attribute("jpegxl:effort", JPEGXL_EFFORT)
    # The description says how to decode the file. It also keeps the smallest files (a constant
    # map) past the size that OpenImageIO's JPEG XL reader needs to recognise one (measured with
    # 3.2: files under about 128 bytes fail to open; 2 channels write an empty file, hence 4).
    spec.attribute("ImageDescription", INTEGER_DESCRIPTION)
    out = oiio.ImageOutput.create(str(path))
    ok = out is not None and out.open(str(path), spec) and out.write_image(pixels)
    error = oiio_error(out, default="")
    if out is not None:
        out.close()
    del out  # the writer finishes the file when it is destroyed
    if not ok:
        raise UsdbtfError(f"cannot write {path}: {error or 'no JPEG XL support in OpenImageIO'}")


def read_integer_image(path: Path) -> np.ndarray:
    """(h, w, 4) int32 codes of an image written by write_integer_image."""
    inp = open_image(path, "texture")
    try:
        spec = inp.spec()
        if spec.nchannels != MAX_CHANNELS or spec.format != oiio.TypeDesc("uint16"):
            raise InputError(
                f"{path} is not an integer coefficient texture (4 uint16 channels expected, "
                f"found {spec.nchannels} {spec.format})"
            )
        pixels = inp.read_image(0, 0, 0, MAX_CHANNELS, "uint16")
    finally:
        inp.close()
    if pixels is None:
        raise InputError(f"cannot read texture {path}: {oiio_error(inp)}")
    return np.asarray(pixels, np.int32).reshape(spec.height, spec.width, MAX_CHANNELS) - INTEGER_OFFSET


def read_exr(path: Path) -> np.ndarray:
    """(h, w, c) float32 pixels of MIP level 0."""
    return read_pixels(path, "texture")[0]


def image_shape(path: Path) -> tuple[int, int, int]:
    """(h, w, channels) of an image file, without reading its pixels."""
    inp = open_image(path, "texture")
    spec = inp.spec()
    inp.close()
    return spec.height, spec.width, spec.nchannels


def flip_rows(a: np.ndarray) -> np.ndarray:
    """[iv, ...] arrays <-> image rows counted from the top (the flip is its own inverse)."""
    return a[::-1]


def atlas_pages(channels: int, shape: tuple[int, int]) -> list[tuple[int, int, int]]:
    """How `channels` coefficient channels of (H, W) maps are packed (format version 3): groups of 4
    channels are cells of an atlas, pages of at most ATLAS_MAX_PIXELS pixels (one page unless the
    BTF is very large). Per page: (cells, rows, columns), columns = ceil(sqrt(cells)), so that a
    page is about square; cell k of a page sits in cell row k // columns counted from the bottom
    (like t), column k % columns, and unused cells are zero."""
    h, w = shape
    cells = -(-channels // MAX_CHANNELS)
    per_page = max(1, ATLAS_MAX_PIXELS // (h * w))
    pages = []
    for start in range(0, cells, per_page):
        n = min(per_page, cells - start)
        columns = int(np.ceil(np.sqrt(n)))
        pages.append((n, -(-n // columns), columns))
    return pages


def to_atlas(cells: np.ndarray, columns: int, fill: float = 0.0) -> np.ndarray:
    """(N, H, W, ...) cells -> (rows * H, columns * W, ...) atlas, rows counted from the bottom as
    arrays [iv] are: cell k in cell row k // columns, column k % columns; unused cells `fill`."""
    n, h, w = cells.shape[:3]
    atlas = np.full((-(-n // columns) * h, columns * w) + cells.shape[3:], fill, cells.dtype)
    for k in range(n):
        r, c = divmod(k, columns)
        atlas[r * h : (r + 1) * h, c * w : (c + 1) * w] = cells[k]
    return atlas


def from_atlas(atlas: np.ndarray, shape: tuple[int, int], count: int, columns: int) -> np.ndarray:
    """The first `count` (H, W, ...) cells of an atlas (the inverse of to_atlas)."""
    h, w = shape
    return np.stack(
        [
            atlas[(k // columns) * h : (k // columns + 1) * h, (k % columns) * w : (k % columns + 1) * w]
            for k in range(count)
        ]
    )


def _channel_cells(maps: np.ndarray) -> np.ndarray:
    """(H, W, N) maps -> (ceil(N / 4), H, W, 4) cells of 4 channels, the last zero-padded."""
    h, w, n = maps.shape
    padded = np.zeros((h, w, MAX_CHANNELS * -(-n // MAX_CHANNELS)), maps.dtype)
    padded[:, :, :n] = maps
    return padded.reshape(h, w, -1, MAX_CHANNELS).transpose(2, 0, 1, 3)


def _write_atlases(
    folder: Path,
    stem: str,
    channels: int,
    shape: tuple[int, int],
    suffix: str,
    write,
    maps_of: Callable[[int, int], np.ndarray],
) -> list[str]:
    """`channels` channels of (H, W) maps -> atlas files stem_0.suffix ... (atlas_pages), each written
    by write(path, pixels). maps_of(c0, c1) gives channels c0 .. c1 - 1 as (H, W, c1 - c0): one
    page's channels are made at a time, so a BTF of many pages is never all in memory."""
    return _write_pages(
        folder,
        stem,
        channels,
        shape,
        suffix,
        lambda path, c0, c1, columns: write(path, flip_rows(to_atlas(_channel_cells(maps_of(c0, c1)), columns))),
    )


def _page_plan(stem: str, channels: int, shape: tuple[int, int], suffix: str) -> list[tuple[str, int, int, int]]:
    """The atlas files stem_0.suffix ... of `channels` channels of (H, W) maps (atlas_pages): for
    each, (name, c0, c1, columns), page k holding channels c0 .. c1 - 1, `columns` cells a row."""
    plan, start = [], 0
    for k, (count, _, columns) in enumerate(atlas_pages(channels, shape)):
        plan.append(
            (f"{stem}_{k}.{suffix}", MAX_CHANNELS * start, min(MAX_CHANNELS * (start + count), channels), columns)
        )
        start += count
    return plan


def _write_pages(
    folder: Path,
    stem: str,
    channels: int,
    shape: tuple[int, int],
    suffix: str,
    write_page: Callable[[Path, int, int, int], None],
) -> list[str]:
    """The atlas files of _page_plan, page k written by write_page(path, c0, c1, columns)."""
    plan = _page_plan(stem, channels, shape, suffix)
    for name, c0, c1, columns in plan:
        write_page(folder / name, c0, c1, columns)
    return [name for name, *_ in plan]


def coefficient_page(
    path: Path, maps: np.ndarray, exponents: np.ndarray, counts, c0: int, c1: int, columns: int
) -> None:
    """One JPEG XL page of integer coefficient maps (integer_atlas): each page a task of its own,
    which write_compressed's page runner may hand to another process."""
    write_code_pixels(path, integer_atlas(maps, exponents, counts, c0, c1, columns))


def write_pages_here(page: Callable, pages: list[tuple]) -> None:
    """The page runner of write_compressed in this process: page(*args) for each page, in order."""
    for args in pages:
        page(*args)


def _write_channels(folder: Path, stem: str, maps: np.ndarray) -> list[str]:
    """(H, W, N) maps -> EXR atlases stem_0.exr ... of 4-channel cells."""
    half = maps.dtype == np.float16
    h, w, n = maps.shape
    return _write_atlases(
        folder,
        stem,
        n,
        (h, w),
        "exr",
        lambda path, px: write_exr(path, px, half=half, periodic=False),
        lambda c0, c1: _read_released(maps, c0, c1),
    )


def _read_released(maps: np.ndarray, c0: int, c1: int) -> np.ndarray:
    """Channels c0 .. c1 - 1 of maps, a copy; the pages of a memory-mapped maps released."""
    out = np.array(maps[:, :, c0:c1])
    release_pages(maps)
    return out


def _write_integer_channels(folder: Path, stem: str, codes: np.ndarray) -> list[str]:
    """(H, W, N) integers -> JPEG XL atlases stem_0.jxl ... of 4-channel cells."""
    h, w, n = codes.shape
    return _write_atlases(folder, stem, n, (h, w), "jxl", write_integer_image, lambda c0, c1: codes[:, :, c0:c1])


def _check_cells(path: Path, got: tuple, shape: tuple[int, int]) -> tuple[int, int]:
    """(cells, columns) of a coefficient texture of pixel shape got: an atlas of (H, W) cells (a
    single cell before format version 3)."""
    h, w = shape
    if got[0] % h or got[1] % w or got[0] == 0 or got[1] == 0:
        raise InputError(f"{path} is {got[1]}x{got[0]}, not an atlas of the BTF's {w}x{h} texels")
    return (got[0] // h) * (got[1] // w), got[1] // w


def _file_channels(path: Path, pixels: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """One coefficient texture's pixels (rows top first) -> (H, W, cells * channels): its cells'
    channels, cell after cell."""
    cells, columns = _check_cells(path, pixels.shape, shape)
    parts = from_atlas(flip_rows(pixels), shape, cells, columns)  # (cells, H, W, c)
    return np.concatenate(list(parts), axis=2)


def _read_channels(folder: Path, names: list[str], shape: tuple[int, int], channels: int) -> np.ndarray:
    """The first `channels` value channels of EXR files `names`, (H, W, channels) float32."""
    parts = (_file_channels(folder / n, read_exr(folder / n), shape) for n in names)
    return _first_channels(folder, names, parts, shape, channels, np.float32)


def _read_integer_channels(
    folder: Path, names: list[str], shape: tuple[int, int], channels: int, dtype=np.int32
) -> np.ndarray:
    """The first `channels` integer channels of files `names`, (H, W, channels) of dtype (the
    codes are at most 16 bits: exact in float32 too)."""
    parts = (_file_channels(folder / n, read_integer_image(folder / n), shape) for n in names)
    return _first_channels(folder, names, parts, shape, channels, dtype)


def _first_channels(folder: Path, names: list[str], parts, shape: tuple[int, int], channels: int, dtype) -> np.ndarray:
    """The first `channels` of the files' channels (parts, read one file at a time), one file after
    another, into one array: at the paper's size the maps are gigabytes, and a file at a time holds
    them once. The rest is padding."""
    out = np.empty((*shape, channels), dtype)
    filled = 0
    for part in parts:
        take = min(part.shape[2], channels - filled)
        out[:, :, filled : filled + take] = part[:, :, :take]
        filled += take
        if filled == channels:
            break
    if filled < channels:
        raise InputError(
            f"{folder}: {len(names)} coefficient textures hold {filled} channels, the BTF needs {channels}"
        )
    return out


def _write_side(
    folder: Path, side: str, maps: np.ndarray, counts, pages: Callable = write_pages_here
) -> tuple[list[str], list[str]]:
    """One side's coefficient maps as textures: (coefficient files, exponent files). Quantised maps
    become integer JPEG XL textures with exponent textures (about half the bytes of EXR, measured on
    braid's 32x32 bake: docs/COMPRESSION.md); maps off any coarse grid stay EXR values. A side
    without coefficients (the view side of "tucker-sqrt") has no files."""
    h, w, n = maps.shape
    if n == 0:
        return [], []
    jpegxl = "jpegxl" in oiio.get_string_attribute("format_list").split(",")
    exponents = slot_exponents(maps, counts) if jpegxl else None
    if exponents is None:  # off any grid, or an OpenImageIO built without JPEG XL: the same values as EXR
        return _write_channels(folder, f"{side}_coeffs", maps), []
    plan = _page_plan(f"{side}_coeffs", n, (h, w), "jxl")
    pages(
        coefficient_page, [(folder / name, maps, exponents, counts, c0, c1, columns) for name, c0, c1, columns in plan]
    )
    return [name for name, *_ in plan], _write_integer_channels(folder, f"{side}_exponents", exponents)


def _read_side(folder: Path, coeffs: list[str], exponents: list[str], counts, shape: tuple[int, int]) -> np.ndarray:
    """The inverse of _write_side: (H, W, N) float32 coefficient maps."""
    if not exponents:
        return _read_channels(folder, coeffs, shape, int(sum(counts)))
    off = offsets(counts)
    scale = np.exp2(_read_integer_channels(folder, exponents, shape, len(counts)).astype(np.float32))
    out = _read_integer_channels(folder, coeffs, shape, int(off[-1]), np.float32)
    for j in range(len(counts)):  # slot by slot: no (H, W, N) array of scales
        out[:, :, off[j] : off[j + 1]] *= scale[:, :, j : j + 1]
    return out


def to_value_textures(
    folder: Path, coeffs: list[str], exponents: list[str], counts, shape: tuple[int, int], stem: str
) -> list[str]:
    """One side's integer coefficient textures (names relative to folder) rewritten in their EXR
    value form, as files stem_0.exr ... beside the first of them; returns their names (relative to
    folder, like coeffs). Half where every value is exact in half, float otherwise."""
    maps = _read_side(folder, coeffs, exponents, counts, shape)
    half = maps.astype(np.float16)
    exact = np.array_equal(half.astype(np.float32), maps)
    where = Path(coeffs[0]).parent
    names = _write_channels(folder / where, stem, half if exact else maps)
    return [str(where / n) for n in names]


def write_compressed(
    folder: Path,
    arrays: dict[str, np.ndarray],
    view_components,
    light_components,
    encoding: str = "linear",
    pages: Callable = write_pages_here,
) -> TextureSet:
    """Publish the compressed form's arrays (usdbtf.formats.compressed.FILES keys) as textures. The
    integer coefficient pages (most of the time: the JPEG XL encoder) are written by
    pages(coefficient_page, [args of each page]): write_pages_here, or a cluster's runner."""
    out = TextureSet(
        view_components=[int(x) for x in view_components],
        light_components=[int(x) for x in light_components],
        encoding=encoding,
    )
    vb, lb = arrays["view_basis"], arrays["light_basis"]  # (D, Pv), (D, Pl, 3)
    if vb.shape[1]:
        write_exr(folder / VIEW_BASIS, vb.T[:, :, None], half=vb.dtype == np.float16, periodic=False)
        out.view_basis = VIEW_BASIS
    if lb.shape[1]:
        write_exr(folder / LIGHT_BASIS, lb.transpose(1, 0, 2), half=lb.dtype == np.float16, periodic=False)
        out.light_basis = LIGHT_BASIS
    out.view_coeffs, out.view_exponents = _write_side(folder, "view", arrays["view_coeffs"], out.view_components, pages)
    out.light_coeffs, out.light_exponents = _write_side(
        folder, "light", arrays["light_coeffs"], out.light_components, pages
    )
    return out


def read_compressed(
    folder: Path, textures: TextureSet, shape: tuple[int, int], directions: int
) -> dict[str, np.ndarray]:
    """The compressed form's arrays back from the textures (the inverse of write_compressed)."""
    pv, pl = basis_widths(textures.view_components, textures.light_components, textures.encoding)
    vb = (
        read_exr(folder / textures.view_basis)[:, :, 0].T
        if textures.view_basis
        else np.zeros((directions, 0), np.float32)
    )
    lb = (
        read_exr(folder / textures.light_basis).transpose(1, 0, 2)
        if textures.light_basis
        else np.zeros((directions, 0, 3), np.float32)
    )
    for name, got, want in (
        (textures.view_basis, vb.shape, (directions, pv)),
        (textures.light_basis, lb.shape, (directions, pl, 3)),
    ):
        if got != want:
            raise InputError(
                f"{folder / name}: basis of shape {got}, expected {want} from the material's directions and components"
            )
    return {
        "view_basis": vb,
        "light_basis": lb,
        "view_coeffs": _read_side(
            folder, textures.view_coeffs, textures.view_exponents, textures.view_components, shape
        ),
        "light_coeffs": _read_side(
            folder, textures.light_coeffs, textures.light_exponents, textures.light_components, shape
        ),
    }


def vmf_columns(directions: int, grid: tuple[int, int] | None) -> int:
    """Cells per row of the VMF atlas: one row per theta ring on a grid, else about square."""
    return grid[1] if grid else int(np.ceil(np.sqrt(directions)))


def vmf_atlas_shape(directions: int, shape: tuple[int, int], columns: int) -> tuple[int, int]:
    """(rows, columns) of pixels of the VMF atlas of `directions` cells of shape (H, W)."""
    h, w = shape
    return -(-directions // columns) * h, columns * w


def write_vmf(path: Path, vmf: np.ndarray, columns: int) -> None:
    """(D, H, W) VMF -> one atlas image: direction d in cell row d // columns (counted from the
    bottom, like t), column d % columns; unused cells are +inf."""
    write_exr(path, flip_rows(to_atlas(vmf.astype(np.float32), columns, np.inf)), half=False, periodic=False)


def read_vmf(path: Path, directions: int, shape: tuple[int, int], columns: int) -> np.ndarray:
    """The (D, H, W) VMF from its atlas."""
    h, w = shape
    atlas = flip_rows(read_exr(path)[:, :, 0])
    want = vmf_atlas_shape(directions, shape, columns)
    if atlas.shape != want:
        raise InputError(
            f"{path}: VMF atlas is {atlas.shape[1]}x{atlas.shape[0]}, expected "
            f"{want[1]}x{want[0]} for {directions} directions of {w}x{h} texels"
        )
    return from_atlas(atlas, shape, directions, columns)


HALF_MAX = 65504.0


IMPORTANCE_BITS = 6


def write_light_importance(path: Path, table: np.ndarray) -> None:
    """(H, W, C, C) light importance (usdbtf.core.light_cells) -> one half EXR of H*C x W*C pixels:
    texel (iv, iu) a block of C x C, view cell v in its row v and light cell c in its column c,
    rows counted from the bottom like t (FORMAT.md section 5)."""
    h, w, c, _ = table.shape
    # A sampling density needs no more than IMPORTANCE_BITS significant bits (1.6 % steps), and no
    # MIP levels: on Figure 13's 32x32-texel bake the file is 1.20 MB, 2.44 MB MIP-mapped at full
    # half precision (the zeroed low bits zip away).
    mantissa, exponent = np.frexp(np.minimum(table, HALF_MAX).astype(np.float64))
    rounded = np.ldexp(np.round(mantissa * 2**IMPORTANCE_BITS) / 2**IMPORTANCE_BITS, exponent)
    pixels = rounded.transpose(0, 2, 1, 3).reshape(h * c, w * c)
    write_exr(path, flip_rows(pixels), half=True, periodic=False, mip=False)


def read_light_importance(path: Path, shape: tuple[int, int], cells: int) -> np.ndarray:
    """The (H, W, C, C) light importance from its texture (the inverse of write_light_importance)."""
    h, w = shape
    pixels = flip_rows(read_exr(path)[:, :, 0])
    if pixels.shape != (h * cells, w * cells):
        raise InputError(
            f"{path}: light importance is {pixels.shape[1]}x{pixels.shape[0]}, expected "
            f"{w * cells}x{h * cells} for {cells} direction cells of {w}x{h} texels"
        )
    return np.ascontiguousarray(pixels.reshape(h, cells, w, cells).transpose(0, 2, 1, 3))


def write_albedo(path: Path, albedo: np.ndarray) -> None:
    """(H, W, 3) [iv, iu] mean albedo, for UsdUVTexture: half, unless a value is beyond its range."""
    fits = bool(np.all(np.abs(albedo[np.isfinite(albedo)]) <= HALF_MAX))
    write_exr(path, flip_rows(albedo), half=fits, periodic=True)


def encode_normal_map(normal: np.ndarray) -> np.ndarray:
    """Unit tangent-space normals (..., 3) -> the stored 0.5 + 0.5 n (a UsdUVTexture's scale 2 and
    bias -1 decode it)."""
    return 0.5 + 0.5 * np.asarray(normal, np.float32)


def write_fallback_maps(folder: Path, maps: dict[str, np.ndarray]) -> dict[str, str]:
    """Write the fallback's [iv, iu] maps ({input: (H, W) or (H, W, 3)}, keys of FALLBACK_MAPS, the
    normal as unit vectors) into folder as half EXR. Returns {input: file name}."""
    names = {}
    for key, pixels in maps.items():
        name = FALLBACK_MAPS[key]
        write_exr(
            folder / name, flip_rows(encode_normal_map(pixels) if key == "normal" else pixels), half=True, periodic=True
        )
        names[key] = name
    return names


def read_fallback_map(path: str | Path) -> np.ndarray:
    """One fallback map as written ([iv, iu], the normal still encoded): (H, W, C) float32."""
    return flip_rows(read_pixels(path, "fallback map")[0])
