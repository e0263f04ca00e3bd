"""Read a meso-geometry tile from a USD stage into a TileScene (docs/DESIGN.md section 1).

Its meshes (usdbtf.usd.geometry) and materials (usdbtf.usd.materials) are flattened into one
triangle list in the tile frame (+Z up) and in metres, over the tile's footprint and below its
reference height.
"""

from __future__ import annotations

import logging

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from usdbtf.core.scene import TileScene
from usdbtf.errors import InputError
from usdbtf.usd.diagnostics import usd_diagnostics
from usdbtf.usd.geometry import GeometryReader, MeshTriangles, unit_normals
from usdbtf.usd.materials import MaterialReader
from usdbtf.usd.stage import choose_time, open_stage, tile_frame_matrix

log = logging.getLogger("usdbtf")

# Faces whose area is below this fraction of the squared tile size are dropped with a warning.
ZERO_AREA_FRACTION = 1e-14
# The tracer, the shadow maps and the textures work in float32: a tile must keep its squared
# lengths normal (not denormal) and its coordinates' squares finite there, with room to spare.
MIN_TILE_SIZE_M = 1e-12
MAX_COORDINATE_M = 1e12


def read_tile(path: str, prim_path: str | None = None, time: float | None = None) -> TileScene:
    """Read the tile at `prim_path` (default: the stage's default prim, else the whole stage).

    USD's own warnings (a missing sublayer or reference, ...) are logged as usdbtf warnings and
    added to the scene's; they never reach stderr in USD's format.
    """
    with usd_diagnostics() as usd_warnings:
        stage = open_stage(path)
        if prim_path is None:
            tile = stage.GetDefaultPrim() or stage.GetPseudoRoot()
        else:
            tile = stage.GetPrimAtPath(prim_path) if Sdf.Path.IsValidPathString(prim_path) else Usd.Prim()
            if not tile:
                raise InputError(f"{path} has no prim {prim_path}")
        scene = tile_scene(stage, tile, time, path)
    for w in usd_warnings:
        log.warning(w)
    scene.warnings.extend(usd_warnings)
    return scene


def tile_scene(stage: Usd.Stage, tile: Usd.Prim, time: float | None, path: str) -> TileScene:
    """The tile under prim `tile` of an open stage (path: the stage's name in messages)."""
    warnings: list[str] = []
    at = choose_time(tile, time, warnings)
    materials = MaterialReader(at, warnings)
    geometry = GeometryReader(stage, tile, at, materials, warnings)
    parts = geometry.parts()
    if not parts:
        raise InputError(f"{path}: the tile {tile.GetPath()} contains no meshes")
    return _assemble(_TileAttributes(tile, at), stage, parts, materials, warnings, path)


def _assemble(
    attrs: _TileAttributes,
    stage: Usd.Stage,
    parts: list[MeshTriangles],
    materials: MaterialReader,
    warnings: list[str],
    path: str,
) -> TileScene:
    """The parts in the tile frame and metres, over the footprint, checked (float32 range,
    degenerate faces, nothing above the reference height)."""
    to_tile = tile_frame_matrix(stage)
    corners = np.concatenate([p.corners for p in parts]) @ to_tile
    normals = np.concatenate([p.normals for p in parts]) @ (to_tile / np.abs(np.linalg.det(to_tile)) ** (1 / 3))
    st = np.concatenate([p.st for p in parts]).astype(np.float32)
    color = np.concatenate([p.color for p in parts]).astype(np.float32)
    material = np.concatenate([p.material for p in parts])
    if not np.all(np.isfinite(corners)):
        raise InputError(f"{path}: transformed points are not finite")
    reach = float(np.abs(corners).max()) if corners.size else 0.0
    if reach > MAX_COORDINATE_M:
        raise InputError(
            f"{path}: the geometry reaches {reach:.3g} m from the origin, beyond the "
            f"{MAX_COORDINATE_M:g} m the tracer's float32 arithmetic handles (check metersPerUnit "
            "and the transforms)"
        )

    origin, size = attrs.footprint(corners, to_tile)
    if min(size) < MIN_TILE_SIZE_M:
        raise InputError(
            f"{path}: the tile footprint {size[0]:.3g} x {size[1]:.3g} m is too small for the "
            f"tracer's float32 arithmetic (at least {MIN_TILE_SIZE_M:g} m; check metersPerUnit)"
        )
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    degenerate = area <= ZERO_AREA_FRACTION * size[0] * size[1]
    if degenerate.any():
        warnings.append(f"{degenerate.sum()} zero-area faces skipped")
        keep = ~degenerate
        corners, normals, st, color, material = corners[keep], normals[keep], st[keep], color[keep], material[keep]
    if len(corners) == 0:
        raise InputError(f"{path}: the tile has no faces with non-zero area")

    normals = unit_normals(corners, normals)
    z_ref = attrs.reference_height(corners, to_tile)
    if corners[..., 2].max() > z_ref + 1e-9 * max(size):
        raise InputError(f"{path}: geometry rises above the reference height {z_ref}")
    for w in warnings:
        log.warning(w)
    return TileScene(
        corners=corners,
        normals=normals.astype(np.float32),
        st=st,
        color=color,
        material=material.astype(np.int32),
        materials=materials.materials,
        origin=origin,
        size=size,
        z_ref=z_ref,
        meters_per_unit=UsdGeom.GetStageMetersPerUnit(stage),
        source=path,
        tile_path=str(attrs.tile.GetPath()),
        time=None if attrs.time.IsDefault() else float(attrs.time.GetValue()),
        warnings=list(warnings),
    )


class _TileAttributes:
    """The tile prim's usdbtf: attributes (footprint, reference height), checked."""

    def __init__(self, tile: Usd.Prim, time: Usd.TimeCode):
        self.tile = tile
        self.time = time

    def _attr(self, name):
        attr = self.tile.GetAttribute(name) if self.tile.GetPath() != Sdf.Path.absoluteRootPath else None
        if not attr or not attr.HasValue():
            return None
        value = attr.Get(self.time)
        if value is None:
            return None
        try:
            value = np.asarray(value, np.float64).ravel()
        except (TypeError, ValueError):
            raise InputError(
                f"{self.tile.GetPath()}.{name} must be a number or numbers, got a "
                f"{attr.GetTypeName()} ({str(value)[:40]!r})"
            ) from None
        if not np.all(np.isfinite(value)):
            raise InputError(f"{self.tile.GetPath()}.{name} is not finite")
        return value

    def _attr_values(self, name, count: int):
        """_attr(name) with at least `count` values, or None when unset."""
        value = self._attr(name)
        if value is not None and len(value) < count:
            raise InputError(
                f"{self.tile.GetPath()}.{name} needs {count} value{'s' if count > 1 else ''}, got {len(value)}"
            )
        return value

    def footprint(self, corners, to_tile):
        scale = float(np.abs(np.linalg.det(to_tile)) ** (1 / 3))  # metersPerUnit
        size = self._attr_values("usdbtf:tileSize", 2)
        origin = self._attr_values("usdbtf:tileOrigin", 2)
        lo = corners[..., :2].reshape(-1, 2).min(axis=0)
        hi = corners[..., :2].reshape(-1, 2).max(axis=0)
        size = hi - lo if size is None else size[:2] * scale
        origin = lo if origin is None else origin[:2] * scale
        if np.any(size <= 0):
            raise InputError(
                f"tile footprint must have a positive size, got {size[0]:g} x {size[1]:g} m "
                "(author usdbtf:tileSize for a tile that is flat in X or Y)"
            )
        return (float(origin[0]), float(origin[1])), (float(size[0]), float(size[1]))

    def reference_height(self, corners, to_tile):
        scale = float(np.abs(np.linalg.det(to_tile)) ** (1 / 3))
        h = self._attr_values("usdbtf:referenceHeight", 1)
        return float(corners[..., 2].max()) if h is None else float(h[0]) * scale
