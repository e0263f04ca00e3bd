"""The meso-geometry tile as plain arrays (docs/DESIGN.md section 1), in metres and in the tile frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdbtf.core.materials import Material


@dataclass
class TileScene:
    """Triangulated meso-geometry of one periodic tile.

    corners : (T, 3, 3) float64, triangle corner positions in metres, tile frame (+Z up).
    normals : (T, 3, 3) float32, unit shading normals per corner (face normals if none authored).
    st : (T, 3, 2) float32, texture coordinates per corner (zeros where the mesh has none).
    color : (T, 3, 3) float32, displayColor per corner (0.18 grey where none is authored).
    material : (T,) int32, index into `materials`.
    origin, size : footprint [x0, x0+Sx) x [y0, y0+Sy) in metres.
    z_ref : height of the reference plane in metres (no geometry above it).
    """

    corners: np.ndarray
    normals: np.ndarray
    st: np.ndarray
    color: np.ndarray
    material: np.ndarray
    materials: list[Material]
    origin: tuple[float, float]
    size: tuple[float, float]
    z_ref: float
    meters_per_unit: float = 1.0
    source: str = ""
    tile_path: str = "/"
    time: float | None = None
    warnings: list[str] = field(default_factory=list)
    _face_normals: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _z_min: float | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def triangle_count(self) -> int:
        return len(self.corners)

    @property
    def z_min(self) -> float:
        """The lowest corner's height (computed once, like face_normals)."""
        if self._z_min is None:
            self._z_min = float(self.corners[..., 2].min())
        return self._z_min

    def face_normals(self) -> np.ndarray:
        """(T, 3) float64 unit geometric normals (right-handed corner order). Computed once: a scene's
        arrays are not changed after it is read. Read-only; index it to get a copy."""
        if self._face_normals is None:
            n = np.cross(self.corners[:, 1] - self.corners[:, 0], self.corners[:, 2] - self.corners[:, 0])
            self._face_normals = n / np.linalg.norm(n, axis=1, keepdims=True)
            self._face_normals.flags.writeable = False
        return self._face_normals
