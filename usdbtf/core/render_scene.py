"""A scene to render as plain arrays: triangles, materials (UsdPreviewSurface or BTF), cameras, lights.

Everything is in the stage's world space and units; only a BTF's tile is in metres, and the
mapping between the two (`SurfaceMaterial.repeat`, `SurfaceMaterial.tile_scale`) lives here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdbtf.core.materials import Material
from usdbtf.core.record import BakeRecord
from usdbtf.core.scene import TileScene
from usdbtf.errors import InputError


@dataclass
class SurfaceMaterial:
    """A material as the renderer sees it.

    preview : the UsdPreviewSurface (for a BTF material, its `outputs:surface` fallback).
    btf : the bake behind `outputs:usdbtf:surface`, None for a plain material.
    repeat : (2,) scene units (st units) one tile repeat spans along s and t (BTF materials only).
    meters_per_unit : the scene's, to convert the tile's metres.
    tile : the meso-geometry the BTF was baked from (read for the ground truth only).
    """

    name: str
    preview: Material
    btf: BakeRecord | None = None
    repeat: tuple[float, float] = (1.0, 1.0)
    meters_per_unit: float = 1.0
    tile: TileScene | None = None

    @property
    def tile_scale(self) -> tuple[float, float, float]:
        """Scene units per tile metre along the tile's x, y and z. Heights scale by the geometric
        mean of the footprint's two factors (equal to both for a repeat of the tile's aspect)."""
        sx = self.repeat[0] / self.btf.tile_size[0]
        sy = self.repeat[1] / self.btf.tile_size[1]
        return sx, sy, float(np.sqrt(sx * sy))


@dataclass
class Camera:
    """A UsdGeom.Camera: apertures, offsets and focal length in USD's camera units (tenths of a
    scene unit; only their ratios matter for a perspective camera), to_world a (4, 4) row-vector
    matrix (points transform as p @ to_world), looking down its local -Z with +Y up."""

    name: str
    projection: str  # "perspective" or "orthographic"
    focal_length: float
    horizontal_aperture: float
    vertical_aperture: float
    horizontal_offset: float
    vertical_offset: float
    clipping: tuple[float, float]
    to_world: np.ndarray

    @property
    def aspect(self) -> float:
        return self.horizontal_aperture / self.vertical_aperture


@dataclass
class MeshPart:
    """One mesh (or one instance of it) as triangles in world space.

    corners : (T, 3, 3) float64; normals : (T, 3, 3) float32 unit shading normals per corner;
    st : (T, 3, 2) float64 texture coordinates per corner (xatlas charts for a BTF-mapped mesh
    without `st`), None where a mesh has none;
    color : (T, 3, 3) float32 displayColor; material : (T,) int32 index into RenderScene.materials.
    """

    name: str
    corners: np.ndarray
    normals: np.ndarray
    st: np.ndarray | None
    color: np.ndarray
    material: np.ndarray


@dataclass
class RenderScene:
    meshes: list[MeshPart]
    materials: list[SurfaceMaterial]
    cameras: list[Camera]
    lights: object  # usdbtf.core.lights.LightSet
    meters_per_unit: float = 1.0
    up_axis: str = "Z"
    source: str = ""
    warnings: list[str] = field(default_factory=list)
    charted: list[str] = field(default_factory=list)  # meshes given xatlas st in memory

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (3,) of every mesh's corners."""
        pts = np.concatenate([m.corners.reshape(-1, 3) for m in self.meshes])
        return pts.min(axis=0), pts.max(axis=0)

    @property
    def btf_materials(self) -> list[int]:
        return [k for k, m in enumerate(self.materials) if m.btf is not None]

    def find_camera(self, path: str | None) -> Camera | None:
        """The camera at prim `path`, or the scene's first camera (None when it has none)."""
        if path is None:
            return self.cameras[0] if self.cameras else None
        for cam in self.cameras:
            if cam.name == path:
                return cam
        names = ", ".join(c.name for c in self.cameras) or "none"
        raise InputError(f"{self.source} has no camera {path} (cameras: {names})")
