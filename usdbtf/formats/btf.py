"""A published bake as images, VMF slices and values (what the renderer and users evaluate).

usdbtf.open_btf (usdbtf.usd.bake_layer) reads the bake's layer and hands its record to BTF."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from usdbtf.core.directions import DirectionSet
from usdbtf.core.light_cells import LightImportance, cell_count
from usdbtf.core.record import BakeRecord
from usdbtf.errors import InputError, UsageError
from usdbtf.formats.store import RawStore

if TYPE_CHECKING:
    from usdbtf.formats.compressed import CompressedBTF


class BTF:
    """A baked BTF and its VMF (docs/DESIGN.md section 6).

    directions : (D, 3) float64; resolution : (W, H); values are reflectance factors, linear RGB.
    """

    def __init__(self, layer_path: Path, record: BakeRecord):
        self.path = Path(layer_path)
        self.record = record
        self.direction_set = DirectionSet(record.directions, record.direction_grid)
        self._raw: RawStore | None = None
        self._compressed: CompressedBTF | None = None
        self._vmf: np.ndarray | None = None

    @property
    def directions(self) -> np.ndarray:
        return self.record.directions

    @property
    def resolution(self) -> tuple[int, int]:
        return self.record.resolution

    def _resolve(self, name: str) -> Path:
        """A file of the bake: names read back from a layer are absolute already."""
        return (self.path.parent / self.record.data_dir / name).resolve()

    @property
    def raw(self) -> RawStore:
        if self._raw is None:
            if not self.record.raw_store:
                raise InputError(f"{self.path}: this bake kept no raw BTF (bake with --keep-raw)")
            self._raw = RawStore(self._resolve(self.record.raw_store))
        return self._raw

    @property
    def compressed(self) -> CompressedBTF | None:
        """The decoder of the compressed form (usdbtf.formats.compressed), read from the bake's
        textures; None for a bake without one."""
        tex = self.record.textures
        if self._compressed is None and tex is not None:
            from usdbtf.formats.compressed import CompressedBTF
            from usdbtf.formats.textures import read_compressed

            w, h = self.resolution
            d = len(self.directions)
            arrays = read_compressed(self._resolve(""), tex, (h, w), d)
            meta = {
                "height": h,
                "width": w,
                "views": d,
                "lights": d,
                "view_components": tex.view_components,
                "light_components": tex.light_components,
                "encoding": tex.encoding,
            }
            self._compressed = CompressedBTF(meta, arrays, f"{self.path}: {self.record.prim_path}")
        return self._compressed

    def forget_compressed(self) -> None:
        """Drop the compressed form read from the textures (gigabytes at the paper's size); the
        next use of `compressed` reads it again."""
        self._compressed = None

    def texture_paths(self) -> list[Path]:
        """The compressed BTF's texture files."""
        return [self._resolve(n) for n in (self.record.textures.files() if self.record.textures else [])]

    def _check_direction(self, d: int) -> int:
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)):
            raise UsageError(f"a direction index must be an integer, got {d!r}")
        d = int(d)
        if not 0 <= d < len(self.directions):
            raise UsageError(f"direction index {d} out of range 0..{len(self.directions) - 1}")
        return d

    def raw_image(self, o: int, i: int) -> np.ndarray:
        """(H, W, 3) float32 uncompressed BTF image for view index o and light index i."""
        return self.raw.image(self._check_direction(o), self._check_direction(i))

    def image(self, o: int, i: int) -> np.ndarray:
        """(H, W, 3) float32 BTF image, decoded from the compressed form (from the raw store for a
        bake made without compression)."""
        if self.compressed is None:
            return self.raw_image(o, i)
        return self.compressed.image(self._check_direction(o), self._check_direction(i))

    def vmf_volume(self) -> np.ndarray:
        """(D, H, W) float32 VMF of every direction (read once; do not modify)."""
        if self._vmf is None:
            from usdbtf.formats.textures import read_vmf

            w, h = self.resolution
            self._vmf = read_vmf(self._resolve(self.record.vmf), len(self.directions), (h, w), self.record.vmf_columns)
        return self._vmf

    def light_importance(self) -> LightImportance | None:
        """What bounces off the BTF are sampled from (usdbtf.core.light_cells): per texel and view
        cell, the albedo through each light cell; None for a bake without one (written before
        format version 6, or on directions that are not a grid)."""
        grid = self.record.direction_grid
        if not self.record.light_importance or grid is None:
            return None
        from usdbtf.formats.textures import read_light_importance

        w, h = self.resolution
        table = read_light_importance(self._resolve(self.record.light_importance), (h, w), cell_count(grid))
        return LightImportance(table, grid)

    def vmf(self, d: int) -> np.ndarray:
        """(H, W) float32 VMF slice of direction d: metres to the first hit, +inf if none."""
        return np.array(self.vmf_volume()[self._check_direction(d)])

    def eval(
        self,
        u: ArrayLike,
        v: ArrayLike,
        wo: ArrayLike,
        wi: ArrayLike,
        *,
        raw: bool = False,
        lights: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """BTF values at tile fractions (u, v) (N,) for unit directions wo, wi (N, 3) -> (N, 3).

        Bilinear between texel centres (periodic), and between directions with the direction
        set's interpolation weights (bilinear in theta, phi on the grid). raw=True reads the
        uncompressed BTF kept by --keep-raw instead of the compressed one. lights: (indices,
        weights), both (N, 4), the light directions to blend instead of wi's neighbours (the
        renderer's shadow-keeping choice of them).
        """
        u, v = _finite("u", u).ravel(), _finite("v", v).ravel()
        wo, wi = _finite("wo", wo), _finite("wi", wi)
        if wo.shape[-1:] != (3,) or wi.shape[-1:] != (3,):
            raise UsageError(f"wo and wi must be (N, 3) unit vectors, got shapes {wo.shape} and {wi.shape}")
        wo, wi = wo.reshape(-1, 3), wi.reshape(-1, 3)
        n = len(u)
        if not (len(v) == len(wo) == len(wi) == n):
            raise UsageError(f"u, v, wo and wi must have the same length, got {len(u)}, {len(v)}, {len(wo)}, {len(wi)}")
        w, h = self.resolution
        fx = np.mod(u, 1.0) * w - 0.5
        fy = np.mod(v, 1.0) * h - 0.5
        x0 = np.floor(fx)
        y0 = np.floor(fy)
        ax = fx - x0
        ay = fy - y0
        x0 = x0.astype(np.int64)
        y0 = y0.astype(np.int64)
        iu = np.stack([x0, x0 + 1, x0, x0 + 1], axis=1) % w
        iv = np.stack([y0, y0, y0 + 1, y0 + 1], axis=1) % h
        wt = np.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay], axis=1)
        oi, ow = self.direction_set.interpolation(wo)
        ii, iw = self.direction_set.interpolation(wi) if lights is None else lights
        if not raw and self.compressed is not None:
            return self.compressed.interpolate(iv, iu, wt, oi, ow, ii, iw)
        # All 4 texels x 4 view x 4 light neighbours, as one gather.
        shape = (n, 4, 4, 4)
        IV = np.broadcast_to(iv[:, :, None, None], shape)
        IU = np.broadcast_to(iu[:, :, None, None], shape)
        O = np.broadcast_to(oi[:, None, :, None], shape)
        I = np.broadcast_to(ii[:, None, None, :], shape)  # noqa: E741
        weight = wt[:, :, None, None] * ow[:, None, :, None] * iw[:, None, None, :]
        values = self.raw.gather(IV, IU, O, I).reshape(n, 64, 3)
        return np.einsum("nk,nkc->nc", weight.reshape(n, 64), values.astype(np.float64))


def _finite(name: str, values: ArrayLike) -> np.ndarray:
    """values as a float64 array, refused (UsageError) unless numeric and finite."""
    try:
        array = np.asarray(values, np.float64)
    except (TypeError, ValueError):
        raise UsageError(f"{name} must be numbers, got {str(values)[:40]!r}") from None
    if not np.all(np.isfinite(array)):
        raise UsageError(f"{name} must be finite")
    return array
