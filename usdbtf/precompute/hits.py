"""Parallel-projection primary hits: W x H texels x spp^2 jittered samples per direction.

Samples are ordered texel-major (sample s = texel * spp^2 + k, texel = iv * W + iu), and the
same rays are the shadow-map rays of that direction: sample (iv, iu, sv, su) lands in shadow-map
cell (iv * spp + sv, iu * spp + su). Camera and light share one structure, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdbtf.core.precomputed import SampleGrid
from usdbtf.core.trace import PeriodicTracer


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


def trace_direction(
    tracer: PeriodicTracer, grid: SampleGrid, direction: np.ndarray, rng: np.random.Generator
) -> tuple[PrimaryHits, np.ndarray]:
    """The parallel rays of one direction w, cast in one batch: the jittered samples (primary
    hits and shadow-map samples) and the texel centres (the VMF slice, docs/DESIGN.md section 5: (H, W)
    metres from each texel centre along -w to the first hit, +inf where the ray escapes)."""
    origins = grid.jittered_origins(rng)
    centres = grid.texel_centres()
    hits, depth = trace_from_reference_plane(tracer, np.concatenate([origins, centres]), direction)
    n = len(origins)
    primary = PrimaryHits(origins, hits.tri[:n], hits.b1[:n], hits.b2[:n], depth[:n])
    vmf = depth[n:].reshape(grid.height, grid.width).astype(np.float32)
    return primary, vmf
