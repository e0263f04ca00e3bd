"""Parallel-projection primary hits: W x H texels x spp^2 jittered samples per direction.

Samples are ordered texel-major (sample s = texel * spp^2 + k, texel = iv * W + iu), and the
same rays are the shadow-map rays of that direction: sample (iv, iu, sv, su) lands in shadow-map
cell (iv * spp + sv, iu * spp + su). Camera and light share one structure, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..scene import TileScene
from ..trace import PeriodicTracer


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
        iv, iu, sv, su = np.meshgrid(np.arange(self.height), np.arange(self.width),
                                     np.arange(self.spp), np.arange(self.spp), indexing="ij")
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


def direction_rng(seed: int, direction_index: int) -> np.random.Generator:
    """The jitter stream of one direction: depends only on (seed, direction), never on which
    process or in which order directions are traced."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED, int(direction_index)]))


@dataclass
class PrimaryHits:
    """Primary hits of one direction, in sample order (tri = -1 where the ray escaped)."""

    origins: np.ndarray  # (N, 3) float64 jittered origins on the reference plane
    tri: np.ndarray  # (N,) int32
    b1: np.ndarray  # (N,) float32
    b2: np.ndarray  # (N,) float32
    depth: np.ndarray  # (N,) float64 distance from the reference plane along -w (inf: escaped)


def trace_from_reference_plane(tracer: PeriodicTracer, points: np.ndarray, direction: np.ndarray) -> tuple:
    """Trace parallel rays along -w that cross the reference plane at `points` (N, 3).

    Rays start a little above the plane, so that geometry lying exactly on it (the top of a
    block) is hit rather than straddled; the returned depth is measured from the plane.
    """
    w = np.asarray(direction, np.float64)
    lift = 0.5 * (tracer.z_top - tracer.scene.z_ref) / w[2]
    hits = tracer.intersect(points + lift * w, np.broadcast_to(-w, points.shape))
    depth = np.maximum(hits.t - lift, 0.0)
    return hits, depth


def trace_direction(tracer: PeriodicTracer, grid: SampleGrid, direction: np.ndarray,
                    rng: np.random.Generator) -> tuple[PrimaryHits, np.ndarray]:
    """The parallel rays of one direction w, cast in one batch: the jittered samples (primary
    hits and shadow-map samples) and the texel centres (the VMF slice, DESIGN section 5: (H, W)
    metres from each texel centre along -w to the first hit, +inf where the ray escapes)."""
    origins = grid.jittered_origins(rng)
    centres = grid.texel_centres()
    hits, depth = trace_from_reference_plane(tracer, np.concatenate([origins, centres]), direction)
    n = len(origins)
    primary = PrimaryHits(origins, hits.tri[:n], hits.b1[:n], hits.b2[:n], depth[:n])
    vmf = depth[n:].reshape(grid.height, grid.width).astype(np.float32)
    return primary, vmf
