"""What the precompute stage hands to shading: the texel grid with its jittered samples, and per
direction the primary hits, the variance shadow map and the VMF slice (paper 3.2.1), with the
network of points for interreflections."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from usdbtf.core.network import Network
from usdbtf.core.scene import TileScene


@dataclass(frozen=True)
class SampleGrid:
    """Texel grid on the reference plane and its jittered sub-samples."""

    width: int
    height: int
    spp: int
    origin: tuple[float, float]
    size: tuple[float, float]
    z_ref: float

    @property
    def samples_per_texel(self) -> int:
        return self.spp * self.spp

    @property
    def sample_count(self) -> int:
        return self.width * self.height * self.samples_per_texel

    @property
    def map_shape(self) -> tuple[int, int]:
        """(rows, cols) of the shadow map: one cell per sample."""
        return self.height * self.spp, self.width * self.spp

    @property
    def cell_size(self) -> tuple[float, float]:
        return self.size[0] / (self.width * self.spp), self.size[1] / (self.height * self.spp)

    @cached_property
    def cell_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of the shadow-map cell of every sample, in sample order (computed once)."""
        iv, iu, sv, su = np.meshgrid(
            np.arange(self.height), np.arange(self.width), np.arange(self.spp), np.arange(self.spp), indexing="ij"
        )
        row = (iv * self.spp + sv).ravel()
        col = (iu * self.spp + su).ravel()
        return row, col

    @cached_property
    def cell_centres(self) -> np.ndarray:
        """(N, 2) centre of each sample's shadow-map cell, in sample order (computed once)."""
        row, col = self.cell_index
        cx, cy = self.cell_size
        return np.stack([self.origin[0] + (col + 0.5) * cx, self.origin[1] + (row + 0.5) * cy], axis=1)

    def jittered_origins(self, rng: np.random.Generator) -> np.ndarray:
        """(N, 3) ray origins on the reference plane, one uniformly jittered point per cell."""
        row, col = self.cell_index
        cx, cy = self.cell_size
        jitter = rng.random((len(row), 2))
        x = self.origin[0] + (col + jitter[:, 0]) * cx
        y = self.origin[1] + (row + jitter[:, 1]) * cy
        return np.stack([x, y, np.full(len(x), self.z_ref)], axis=1)

    def texel_centres(self) -> np.ndarray:
        """(H*W, 3) texel centres on the reference plane, row-major [iv, iu]."""
        iv, iu = np.meshgrid(np.arange(self.height), np.arange(self.width), indexing="ij")
        x = self.origin[0] + (iu.ravel() + 0.5) * self.size[0] / self.width
        y = self.origin[1] + (iv.ravel() + 0.5) * self.size[1] / self.height
        return np.stack([x, y, np.full(x.size, self.z_ref)], axis=1)


def sample_grid(scene: TileScene, width: int, height: int, spp: int) -> SampleGrid:
    return SampleGrid(width, height, spp, tuple(scene.origin), tuple(scene.size), float(scene.z_ref))


@dataclass
class Precomputed:
    """Per-direction data shared by every (view, light) pair."""

    grid: SampleGrid
    hit_tri: np.ndarray  # (D, N) int32, memory-mapped scratch
    hit_b1: np.ndarray  # (D, N) float32
    hit_b2: np.ndarray  # (D, N) float32
    shadow_maps: np.ndarray  # (D, rows, cols) float32 depth per cell (variance shadow maps)
    vmf: np.ndarray  # (D, H, W) float32
    primary_rays: int  # rays cast: jittered samples plus texel-centre VMF rays, all directions
    trace_seconds: float  # time spent casting them (the rest of precompute builds shadow maps)
    network: Network | None = None  # interreflections' network of points (--gi network, --bounces > 0)
    network_seconds: float = 0.0
