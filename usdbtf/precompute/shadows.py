"""Variance shadow maps (Donnelly and Lauritzen 2006) built from the primary hits of a direction.

Each shadow-map cell holds the depth of its sample along -w, moved to the cell centre along the
hit's tangent plane (so jitter adds no noise on planar facets); the first two moments are
formed by the bilinear lookup (usdbtf.shade.visibility).
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.precomputed import SampleGrid
from usdbtf.core.scene import TileScene
from usdbtf.precompute.hits import PrimaryHits

# The tangent-plane correction is skipped on facets seen this close to edge-on (n.w below it),
# where a tiny change in position moves the depth a lot.
MIN_FACET_COSINE = 0.05
# ... and limited to this many cell diagonals, so that a hit on a small feature cannot
# invent a depth far from what the cell really sees.
MAX_CORRECTION_CELLS = 2.0


def escape_depth(scene: TileScene, direction: np.ndarray) -> float:
    """Depth stored where the ray escapes: beyond anything the geometry can be, but finite so
    that moments can be filtered."""
    depth = scene.z_ref - scene.z_min + max(scene.size)
    return float(2.0 * depth / max(float(direction[2]), 1e-3))


def shadow_map(
    scene: TileScene, grid: SampleGrid, hits: PrimaryHits, direction: np.ndarray, face_normals: np.ndarray
) -> np.ndarray:
    """The shadow map of one direction: (rows, cols) float32 depth of each cell's sample, moved to
    the cell centre, in metres.

    Each cell holds one sample, so its second moment is the square of its depth and need not be
    stored: the lookup forms both moments over its bilinear footprint. (A [1 2 1] prefilter of the
    moments was tried and removed: on a block tile it raised the mean error against exact shadow
    rays by about 40 %, all of it false shadowing next to depth steps.)
    """
    w = np.asarray(direction, np.float64)
    depth = np.where(hits.tri >= 0, hits.depth, escape_depth(scene, w))
    hit = np.nonzero(hits.tri >= 0)[0]
    if len(hit):
        n = face_normals[hits.tri[hit]]
        n_dot_w = n @ w
        offset = grid.cell_centres[hit] - hits.origins[hit, :2]
        with np.errstate(divide="ignore", invalid="ignore"):
            correction = np.einsum("ij,ij->i", n[:, :2], offset) / n_dot_w
        limit = MAX_CORRECTION_CELLS * float(np.hypot(*grid.cell_size))
        ok = (np.abs(n_dot_w) >= MIN_FACET_COSINE) & (np.abs(correction) <= limit)
        depth[hit[ok]] += correction[ok]
    rows, cols = grid.map_shape
    row, col = grid.cell_index
    out = np.empty((rows, cols), np.float32)
    out[row, col] = depth
    return out
