"""What a bake recorded about itself: the plain-data twin of the bake layer's attributes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BAKE_FORMAT_VERSION = 1


@dataclass
class BakeRecord:
    """Everything a reader needs to interpret a bake's data (all lengths in metres).

    directions : (D, 3) float64 unit vectors in the tile frame, shared by views and lights.
    resolution : (W, H) texels.
    raw_store, vmf, compressed : paths relative to the layer's folder ('' when absent).
    compression : the compression report (usdbtf.compress.compress_store), {} when not compressed.
    """

    directions: np.ndarray
    direction_grid: tuple[int, int] | None
    resolution: tuple[int, int]
    tile_origin: tuple[float, float]
    tile_size: tuple[float, float]
    reference_height: float
    raw_store: str
    vmf: str
    settings: dict = field(default_factory=dict)
    source: str = ""
    source_prim: str = ""
    format_version: int = BAKE_FORMAT_VERSION
    prim_path: str = ""
    compressed: str = ""
    compression: dict = field(default_factory=dict)
