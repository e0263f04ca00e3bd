"""What a bake recorded about itself: the plain-data twin of a BTF material's btf: attributes, and
the names of its compressed textures (read and written by usdbtf.formats.textures)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

# btf:formatVersion: the encoding docs/FORMAT.md describes. Version 6 adds btf:lightImportance (what
# the renderer samples bounces off a BTF from; older bakes render with cosine bounces). Version 5
# adds btf:encoding "tucker-sqrt" (shared view and light bases, a core per texel: the view factors
# are the view basis's columns, unclamped). Version 4 adds btf:encoding "nmf-pca-sqrt" (the factors
# approximate the square root of the BTF). Version 3 packs the coefficient and exponent textures
# into atlases (a handful of files whatever the rank); version 2 added the integer coefficient
# textures with their exponent textures, one cell of 4 channels a file; version 1 (coefficients as
# EXR values only). A single-cell file is an atlas of one cell, so all read the same.
BAKE_FORMAT_VERSION = 6
READS_FORMAT_VERSIONS = (1, 2, 3, 4, 5, 6)


@dataclass
class TextureSet:
    """File names (relative to the bake's data folder) and the slot layout of a compressed BTF."""

    view_basis: str = ""
    light_basis: str = ""
    view_coeffs: list[str] = field(default_factory=list)
    light_coeffs: list[str] = field(default_factory=list)
    view_components: list[int] = field(default_factory=list)
    light_components: list[int] = field(default_factory=list)
    # Integer coefficient textures come with exponent textures (one channel per factor slot);
    # coefficient textures without them hold the values themselves (EXR).
    view_exponents: list[str] = field(default_factory=list)
    light_exponents: list[str] = field(default_factory=list)
    # How the factors are formed and their sum becomes a value (usdbtf.formats.compressed.ENCODINGS):
    # "linear" (it is the value), "sqrt" (its square is), "tucker-sqrt" (view factors are the view
    # basis's columns, no clamping, the square).
    encoding: str = "linear"

    def files(self) -> list[str]:
        return [
            f
            for f in [
                self.view_basis,
                self.light_basis,
                *self.view_coeffs,
                *self.light_coeffs,
                *self.view_exponents,
                *self.light_exponents,
            ]
            if f
        ]

    def renamed(self, rename) -> "TextureSet":
        """The same set with every file name passed through rename (names that are '' stay '')."""
        one = lambda n: rename(n) if n else n  # noqa: E731
        return dataclasses.replace(
            self,
            view_basis=one(self.view_basis),
            light_basis=one(self.light_basis),
            view_coeffs=[one(n) for n in self.view_coeffs],
            light_coeffs=[one(n) for n in self.light_coeffs],
            view_exponents=[one(n) for n in self.view_exponents],
            light_exponents=[one(n) for n in self.light_exponents],
        )


@dataclass
class BakeRecord:
    """Everything a reader needs to interpret a bake's data (all lengths in metres).

    directions : (D, 3) float64 unit vectors in the tile frame, shared by views and lights.
    resolution : (W, H) texels.
    data_dir : the folder the texture and raw-store names below are relative to (absolute once
        read back from a layer; the bake's own folder name while writing).
    raw_store, vmf, albedo, light_importance : names in data_dir ('' when absent; a light
        importance needs a direction grid, usdbtf.core.light_cells).
    fallback : the UsdPreviewSurface fallback's maps, {input name: name in data_dir}
        (usdbtf.formats.textures.FALLBACK_MAPS); {} for a bake that has only the albedo.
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
    light_importance: str = ""
    fallback: dict[str, str] = field(default_factory=dict)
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

    def renamed(self, rename) -> "BakeRecord":
        """The same record with every data file name passed through rename (names that are '' stay '')."""
        one = lambda n: rename(n) if n else n  # noqa: E731
        return dataclasses.replace(
            self,
            raw_store=one(self.raw_store),
            vmf=one(self.vmf),
            albedo=one(self.albedo),
            light_importance=one(self.light_importance),
            fallback={k: one(v) for k, v in self.fallback.items()},
            textures=self.textures.renamed(rename) if self.textures is not None else None,
        )
