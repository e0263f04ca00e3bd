"""The baked BTF as EXR textures (OpenImageIO): what the bake publishes and every reader decodes.

Each array of the compressed form (usdbtf.compress.format) and the VMF becomes tiled, zip-compressed,
MIP-mapped EXR files of at most 4 channels; docs/FORMAT.md specifies the layout. Readers use MIP
level 0, which holds the data exactly as the compressor left it.

Tile-space textures (coefficients, albedo, VMF) follow UsdUVTexture's orientation, t = 0 at the
bottom row of the image, so texel (iu, iv) is at st = ((iu + 1/2) / W, (iv + 1/2) / H) and any
renderer can sample them with the surface's st: arrays indexed [iv, iu] are flipped upside down
into the file. Pixel formats:

- coefficient maps: half (the compressor already rounded them to float16, so nothing is lost), or
  float when the compressor kept float32. The compressor also quantised them, so that most values
  have few significant bits; the MIP levels of half maps (box averages, with full precision) are
  rounded to the finest power-of-two grid that their channel uses at level 0, so that they
  compress better, with an error no larger than level 0's own quantisation;
- bases: half when the compressor rounded them to float16 (whenever it had an error budget: the
  rounding is measured with the rest of its error), float when it kept float32 (a lossless bake);
- VMF: float, because it holds +inf where rays escape and maketx's half conversion clamps infinity
  to 65504;
- albedo (the preview fallback's diffuse texture): half where its range allows (it always has on
  the sample tiles), float otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from .errors import InputError, UsdbtfError
from .images import open_image, read_pixels

TILE = 64
MAX_CHANNELS = 4
CHANNEL_NAMES = {1: ("Y",), 2: ("R", "G"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}
VIEW_BASIS = "view_basis.exr"
LIGHT_BASIS = "light_basis.exr"
ALBEDO = "albedo.exr"
VMF = "vmf.exr"


@dataclass
class TextureSet:
    """File names (relative to the bake's data folder) and the slot layout of a compressed BTF."""

    view_basis: str = ""
    light_basis: str = ""
    view_coeffs: list[str] = field(default_factory=list)
    light_coeffs: list[str] = field(default_factory=list)
    view_components: list[int] = field(default_factory=list)
    light_components: list[int] = field(default_factory=list)

    def files(self) -> list[str]:
        return [f for f in [self.view_basis, self.light_basis, *self.view_coeffs, *self.light_coeffs] if f]


def write_exr(path: Path, pixels: np.ndarray, *, half: bool, periodic: bool, grid_mips: bool = False) -> None:
    """Write (h, w, c <= 4) pixels as a tiled, zip-compressed, MIP-mapped EXR (box-filtered levels,
    the linear average of each 2 x 2 block; with grid_mips rounded to level 0's grid, see
    round_mip_levels). A NaN is a bug upstream: it fails the bake."""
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
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(), pixels)
    config = oiio.ImageSpec()
    config.format = oiio.TypeDesc(fmt)
    config.tile_width = config.tile_height = TILE
    config.attribute("compression", "zip")
    config.attribute("maketx:filtername", "box")
    config.attribute("wrapmodes", "periodic,periodic" if periodic else "clamp,clamp")
    config.attribute("oiio:ColorSpace", "Raw")
    if not oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, buf, str(path), config):
        raise UsdbtfError(f"cannot write {path}: {oiio.geterror()}")
    if grid_mips:
        round_mip_levels(Path(path))


def finest_grid(pixels: np.ndarray) -> np.ndarray:
    """(c,) per channel of (..., c) float32 values: the largest power of two that every value is a
    multiple of (inf for a channel of zeros)."""
    v = np.asarray(pixels, np.float32).reshape(-1, pixels.shape[-1])
    mantissa, exponent = np.frexp(v)  # v = m 2^e, 0.5 <= |m| < 1: m 2^24 is an integer
    m = np.abs(mantissa * 2.0 ** 24).astype(np.int64)
    lowest_bit = (m & -m).astype(np.float64) * np.exp2(exponent.astype(np.float64) - 24)
    return np.where(v != 0, lowest_bit, np.inf).min(axis=0, initial=np.inf)


def read_mip_levels(path: Path) -> list[tuple[oiio.ImageSpec, np.ndarray]]:
    """Every MIP level of a texture's first subimage: (its spec, (h, w, c) float32 pixels)."""
    inp = open_image(path, "texture")
    levels = []
    while inp.seek_subimage(0, len(levels)):
        levels.append((oiio.ImageSpec(inp.spec()), np.asarray(inp.read_image("float"), np.float32)))
    inp.close()
    return levels


def round_mip_levels(path: Path) -> None:
    """Round the MIP levels past 0 of a texture to the finest power-of-two grid of each channel at
    level 0, in place (level 0 and the metadata stay as they are).

    Rounding moves a value by at most g / 2, and g is the channel's finest grid, so no level gets
    more error from it than the quantisation already left in any texel of level 0."""
    levels = read_mip_levels(path)
    grid = finest_grid(levels[0][1])
    grid = np.where(np.isfinite(grid), grid, 0.0)
    safe = np.where(grid > 0, grid, 1.0)
    tmp = path.with_name(path.name + ".tmp.exr")
    out = oiio.ImageOutput.create(str(tmp))
    for level, (spec, pixels) in enumerate(levels):
        if level:
            pixels = np.where(grid > 0, np.round(pixels / safe) * safe, pixels).astype(np.float32)
        if not (out.open(str(tmp), spec, "AppendMIPLevel" if level else "Create") and out.write_image(pixels)):
            raise UsdbtfError(f"cannot write {path}: {out.geterror()}")
    out.close()
    del out  # OpenEXR finishes the file when its writer is destroyed (measured: close() left it short)
    tmp.replace(path)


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


def _write_channels(folder: Path, stem: str, maps: np.ndarray) -> list[str]:
    """(H, W, N) maps -> files stem_0.exr, stem_1.exr ... of at most 4 channels each."""
    names = []
    half = maps.dtype == np.float16
    for k, start in enumerate(range(0, maps.shape[2], MAX_CHANNELS)):
        name = f"{stem}_{k}.exr"
        write_exr(folder / name, flip_rows(maps[:, :, start:start + MAX_CHANNELS]), half=half, periodic=True,
                  grid_mips=half)
        names.append(name)
    return names


def _read_channels(folder: Path, names: list[str], shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    parts = [flip_rows(read_exr(folder / n)) for n in names]
    for n, p in zip(names, parts):
        if p.shape[:2] != (h, w):
            raise InputError(f"{folder / n} is {p.shape[1]}x{p.shape[0]}, expected the BTF's {w}x{h} texels")
    return np.concatenate(parts, axis=2) if parts else np.zeros((h, w, 0), np.float32)


def write_compressed(folder: Path, arrays: dict[str, np.ndarray], view_components, light_components) -> TextureSet:
    """Publish the compressed form's arrays (usdbtf.compress.format.FILES keys) as EXR textures."""
    out = TextureSet(view_components=[int(x) for x in view_components],
                     light_components=[int(x) for x in light_components])
    vb, lb = arrays["view_basis"], arrays["light_basis"]  # (D, Pv), (D, Pl, 3)
    if vb.shape[1]:
        write_exr(folder / VIEW_BASIS, vb.T[:, :, None], half=vb.dtype == np.float16, periodic=False)
        out.view_basis = VIEW_BASIS
    if lb.shape[1]:
        write_exr(folder / LIGHT_BASIS, lb.transpose(1, 0, 2), half=lb.dtype == np.float16, periodic=False)
        out.light_basis = LIGHT_BASIS
    out.view_coeffs = _write_channels(folder, "view_coeffs", arrays["view_coeffs"])
    out.light_coeffs = _write_channels(folder, "light_coeffs", arrays["light_coeffs"])
    return out


def read_compressed(folder: Path, textures: TextureSet, shape: tuple[int, int], directions: int) -> dict[str, np.ndarray]:
    """The compressed form's arrays back from the textures (the inverse of write_compressed)."""
    pv, pl = max(textures.view_components, default=0), max(textures.light_components, default=0)
    vb = read_exr(folder / textures.view_basis)[:, :, 0].T if textures.view_basis else np.zeros((directions, 0), np.float32)
    lb = read_exr(folder / textures.light_basis).transpose(1, 0, 2) if textures.light_basis \
        else np.zeros((directions, 0, 3), np.float32)
    for name, got, want in ((textures.view_basis, vb.shape, (directions, pv)),
                            (textures.light_basis, lb.shape, (directions, pl, 3))):
        if got != want:
            raise InputError(f"{folder / name}: basis of shape {got}, expected {want} from the material's "
                             f"directions and components")
    return {"view_basis": vb, "light_basis": lb,
            "view_coeffs": _read_channels(folder, textures.view_coeffs, shape),
            "light_coeffs": _read_channels(folder, textures.light_coeffs, shape)}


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
    d, h, w = vmf.shape
    atlas = np.full(vmf_atlas_shape(d, (h, w), columns), np.inf, np.float32)
    for k in range(d):
        r, c = divmod(k, columns)
        atlas[r * h:(r + 1) * h, c * w:(c + 1) * w] = vmf[k]
    write_exr(path, flip_rows(atlas), half=False, periodic=False)


def read_vmf(path: Path, directions: int, shape: tuple[int, int], columns: int) -> np.ndarray:
    """The (D, H, W) VMF from its atlas."""
    h, w = shape
    atlas = flip_rows(read_exr(path)[:, :, 0])
    want = vmf_atlas_shape(directions, shape, columns)
    if atlas.shape != want:
        raise InputError(f"{path}: VMF atlas is {atlas.shape[1]}x{atlas.shape[0]}, expected "
                         f"{want[1]}x{want[0]} for {directions} directions of {w}x{h} texels")
    return np.stack([atlas[(k // columns) * h:(k // columns + 1) * h, (k % columns) * w:(k % columns + 1) * w]
                     for k in range(directions)])


HALF_MAX = 65504.0


def write_albedo(path: Path, albedo: np.ndarray) -> None:
    """(H, W, 3) [iv, iu] mean albedo, for UsdUVTexture: half, unless a value is beyond its range."""
    fits = bool(np.all(np.abs(albedo[np.isfinite(albedo)]) <= HALF_MAX))
    write_exr(path, flip_rows(albedo), half=fits, periodic=True)
