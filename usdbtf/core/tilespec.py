"""A tile described as plain arrays, for generators and tests; written to USD by usd.tile_writer."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MaterialSpec:
    """A UsdPreviewSurface. `diffuse_texture` is an image path relative to the stage (read with the
    mesh's st primvar), or the name of one of the TileSpec's `textures`; values are linear."""

    name: str
    diffuse: tuple = (0.18, 0.18, 0.18)
    specular: tuple = (0.0, 0.0, 0.0)
    metallic: float = 0.0
    roughness: float = 0.5
    use_specular_workflow: bool = False
    opacity: float = 1.0
    opacity_threshold: float = 0.0
    diffuse_texture: str | None = None


@dataclass
class MeshSpec:
    """A polygon mesh in the tile frame (+Z up), in metres.

    points (P, 3); face_counts (F,); face_indices (sum counts,); optional per-vertex normals
    (P, 3), per-vertex st (P, 2), a constant display colour, and a material name.
    """

    name: str
    points: np.ndarray
    face_counts: np.ndarray
    face_indices: np.ndarray
    normals: np.ndarray | None = None
    st: np.ndarray | None = None
    display_color: tuple | None = None
    material: str | None = None


@dataclass
class TileSpec:
    """Meshes, materials and footprint of one tile.

    textures : image name (e.g. "color.exr") -> (h, w, c) float array of linear values, row 0 at
        the top of the image (as files store it; st = (0, 0) is the bottom-left corner). The stage
        writer saves each beside the stage as STEM_NAME and points every material whose
        `diffuse_texture` is NAME at that file.
    """

    meshes: list[MeshSpec]
    materials: list[MaterialSpec] = field(default_factory=list)
    tile_size: tuple[float, float] | None = None  # metres; None = XY bounding box
    tile_origin: tuple[float, float] | None = None
    reference_height: float | None = None  # metres; None = the highest point of the geometry
    name: str = "Tile"
    doc: str = ""
    textures: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def triangle_count(self) -> int:
        return int(sum(int(np.sum(np.asarray(m.face_counts) - 2)) for m in self.meshes))


def grid_mesh(name: str, nx: int, ny: int, origin=(0.0, 0.0), size=(1.0, 1.0), height=None, **kwargs) -> MeshSpec:
    """A regular nx x ny quad grid over [origin, origin+size]; `height(x, y)` gives z (default 0)."""
    xs = origin[0] + np.linspace(0.0, size[0], nx + 1)
    ys = origin[1] + np.linspace(0.0, size[1], ny + 1)
    x, y = np.meshgrid(xs, ys)
    z = np.zeros_like(x) if height is None else np.asarray(height(x, y), np.float64) * np.ones_like(x)
    points = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], axis=-1).reshape(-1)
    st = np.stack([(x - origin[0]) / size[0], (y - origin[1]) / size[1]], axis=-1).reshape(-1, 2)
    return MeshSpec(name, points, np.full(nx * ny, 4), quads, st=st, **kwargs)
