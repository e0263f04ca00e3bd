"""The precompute stage's driver (paper 3.2.1): every direction's primary hits, variance shadow map
and VMF slice, then the network of points, as a Precomputed for shading."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from usdbtf.core.precomputed import Precomputed, sample_grid
from usdbtf.core.progress import Progress, no_progress
from usdbtf.core.scene import TileScene
from usdbtf.core.settings import BakeSettings
from usdbtf.core.trace import PeriodicTracer
from usdbtf.precompute.hits import direction_rng, trace_direction
from usdbtf.precompute.network import build_network
from usdbtf.precompute.shadows import shadow_map


def precompute(
    scene: TileScene, tracer: PeriodicTracer, settings: BakeSettings, scratch: Path, progress: Progress = no_progress
) -> Precomputed:
    """Primary hits, variance shadow map and VMF slice of every direction (paper 3.2.1)."""
    w, h = settings.resolution
    grid = sample_grid(scene, w, h, settings.spp)
    dirs = settings.directions.vectors
    n_dirs, n = len(dirs), grid.sample_count
    scratch.mkdir(parents=True, exist_ok=True)
    mm = lambda name, dtype: np.lib.format.open_memmap(scratch / name, "w+", dtype, (n_dirs, n))  # noqa: E731
    tri, b1, b2 = mm("tri.npy", np.int32), mm("b1.npy", np.float32), mm("b2.npy", np.float32)
    rows, cols = grid.map_shape
    maps = np.empty((n_dirs, rows, cols), np.float32)
    vmf = np.empty((n_dirs, h, w), np.float32)
    face_normals = scene.face_normals()
    trace_seconds = 0.0
    for d, wd in enumerate(dirs):
        t = time.perf_counter()
        hits, vmf[d] = trace_direction(tracer, grid, wd, direction_rng(settings.seed, d))
        trace_seconds += time.perf_counter() - t
        tri[d], b1[d], b2[d] = hits.tri, hits.b1, hits.b2
        maps[d] = shadow_map(scene, grid, hits, wd, face_normals)
        progress("precompute", d + 1, n_dirs)
    network, t = None, time.perf_counter()
    if settings.bounces > 0 and settings.gi == "network":
        network = build_network(scene, tracer, settings.network_points, settings.alpha_rays, settings.seed)
    return Precomputed(
        grid, tri, b1, b2, maps, vmf, n_dirs * (n + w * h), trace_seconds, network, time.perf_counter() - t
    )
