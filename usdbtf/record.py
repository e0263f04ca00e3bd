"""What a bake recorded about itself: the plain-data twin of a BTF material's btf: attributes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .textures import TextureSet

# btf:formatVersion: the encoding docs/FORMAT.md describes. Version 5 adds btf:encoding "tucker-sqrt"
# (shared view and light bases, a core per texel: the view factors are the view basis's columns,
# unclamped). Version 4 adds btf:encoding
# "nmf-pca-sqrt" (the factors approximate the square root of the BTF). Version 3 packs the coefficient and
# exponent textures into atlases (a handful of files whatever the rank); version 2 added the
# integer coefficient textures with their exponent textures, one cell of 4 channels a file; version
# 1 (coefficients as EXR values only). A single-cell file is an atlas of one cell, so all read the same.
BAKE_FORMAT_VERSION = 5
READS_FORMAT_VERSIONS = (1, 2, 3, 4, 5)


@dataclass
class BakeRecord:
    """Everything a reader needs to interpret a bake's data (all lengths in metres).

    directions : (D, 3) float64 unit vectors in the tile frame, shared by views and lights.
    resolution : (W, H) texels.
    data_dir : the folder the texture and raw-store names below are relative to (absolute once
        read back from a layer; the bake's own folder name while writing).
    raw_store, vmf, albedo : names in data_dir ('' when absent).
    textures : the compressed BTF's textures, None for a bake without compression.
    compression : the compression report (usdbtf.compress.compress_store), {} when not compressed.
    """

    directions: np.ndarray
    direction_grid: tuple[int, int] | None
    resolution: tuple[int, int]
    tile_origin: tuple[float, float]
    tile_size: tuple[float, float]
    reference_height: float
    data_dir: str
    raw_store: str
    vmf: str
    vmf_columns: int
    albedo: str = ""
    textures: TextureSet | None = None
    settings: dict = field(default_factory=dict)
    source: str = ""
    source_prim: str = ""
    format_version: int = BAKE_FORMAT_VERSION
    prim_path: str = ""
    compression: dict = field(default_factory=dict)
    bake_hash: str = ""
    # Reference height minus the lowest point, metres (the renderer's shell thickness); None for a
    # bake written before btf:tileDepth existed.
    tile_depth: float | None = None
    # The bake's warning lines (ignored input, a degenerate result): `usdbtf info` shows them.
    warnings: list[str] = field(default_factory=list)
