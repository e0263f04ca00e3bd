"""What a bake will need, estimated from its settings before it starts, and checked against the
machine: memory per phase and disk (docs/BAKING.md#memory-and-disk).

The estimate counts the arrays each phase holds at once (sizes known from the settings) plus
per-sample working sets calibrated by benchmarks/study_bake_memory.py. It is meant to be a little
high: a bake it lets through should not run out of memory hours in, and one it refuses would
have.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from usdbtf.core.machine import machine_memory
from usdbtf.errors import UsdbtfError
from usdbtf.formats.store import RawLayout

# What any bake holds beyond the tile reader's process: compiled kernels, embree, thread pools
# (measured 0.38 GB on a 5k-triangle tile).
FIXED_BYTES = 450 * 10**6
# Bytes per jittered sample while one direction is traced (its origins, ray and hit buffers).
TRACE_BYTES_PER_SAMPLE = 320
# Bytes per sample while one view is shaded (its hit points, normals and BRDF inputs in float64,
# the kernel's packed records, texture lookups).
VIEW_BYTES_PER_SAMPLE = 800
# Bytes per sample and link while one view is linked into the network of points.
LINK_BYTES_PER_SAMPLE = 120
# Bytes per network point and light (its radiance table, 4 float32) and per point (its geometry).
NETWORK_BYTES_PER_POINT_LIGHT = 16
NETWORK_BYTES_PER_POINT = 400
NETWORK_BATCH = 4096  # usdbtf.precompute.network.visibility_factors' batch_points
# Bytes per tile triangle (the arrays of the tile, embree's scene and the periodic tracer's cells).
TRIANGLE_BYTES = 600
# Compression holds about two copies of one block of raw values (the block, its decoded values),
# and per texel being factored (threads x texels per piece) this many copies of its raw values
# (Gram matrix, NMF working arrays in float64). Fitted to 3.7 GB measured at 16x32 directions
# (3.1 MB a texel) and 0.7 GB at 8x16 (0.2 MB a texel), 2 threads, 256 MB blocks.
COMPRESS_BLOCK_COPIES = 2
COMPRESS_TEXEL_COPIES = 128
# The Tucker transform holds a few copies of the texels a thread transforms (the values, their
# product with the light basis, the decoded values of the error pass).
TUCKER_TEXEL_COPIES = 4
# Bytes per primary-hit record in the scratch files (triangle, b1, b2). They are memory-mapped, and
# counted in memory too: their pages stay resident while the views are shaded.
HIT_BYTES = 12


@dataclass(frozen=True)
class BakeFootprint:
    """phases: for each phase (precompute, shade, compress), the bytes of what it holds at once,
    by name; disk: the bytes the bake writes (raw store, scratch), by name."""

    phases: dict[str, dict[str, int]]
    disk: dict[str, int]

    def phase_bytes(self, phase: str) -> int:
        return sum(self.phases[phase].values())

    @property
    def largest_phase(self) -> str:
        return max(self.phases, key=self.phase_bytes)

    @property
    def memory(self) -> int:
        return self.phase_bytes(self.largest_phase)

    @property
    def disk_total(self) -> int:
        return sum(self.disk.values())


def bake_footprint(settings, triangles: int, layout: RawLayout | None = None, compress=None) -> BakeFootprint:
    """The memory and disk a bake of `triangles` with `settings` (usdbtf.core.settings.BakeSettings)
    needs. layout: the raw store's (default: planned from the settings); compress: the
    CompressSettings it compresses with (None: no compression phase).
    """
    from usdbtf.compress.blocks import PIECE
    from usdbtf.compress.nmf_pca import lossy_rank_cap
    from usdbtf.formats.store import plan_layout

    w, h = settings.resolution
    d = len(settings.directions)
    layout = layout or plan_layout(h, w, d, d, dtype=settings.raw_dtype)
    samples = w * h * settings.spp * settings.spp
    hits = d * samples * HIT_BYTES
    resident = {
        "kernels and libraries": FIXED_BYTES,
        "shadow maps": d * samples * 4,
        "VMF": d * w * h * 4,
        "tile": triangles * TRIANGLE_BYTES,
        "primary hits": hits,
    }
    precompute = {**resident, "tracing one direction": samples * TRACE_BYTES_PER_SAMPLE}
    group = h * w * layout.views_per_chunk * d * 12
    shade = {
        **resident,
        "two view groups (one shaded, one being written)": 2 * group,
        "shading one view": samples * VIEW_BYTES_PER_SAMPLE,
    }
    if settings.bounces > 0 and settings.gi == "network":
        points = settings.network_points
        # visibility factors are traced for NETWORK_BATCH points at a time, alpha_rays each
        precompute["building the network"] = (
            points * NETWORK_BYTES_PER_POINT + min(points, NETWORK_BATCH) * settings.alpha_rays * TRACE_BYTES_PER_SAMPLE
        )
        shade["network"] = points * (d * NETWORK_BYTES_PER_POINT_LIGHT + NETWORK_BYTES_PER_POINT)
        shade["linking one view"] = samples * settings.links * LINK_BYTES_PER_SAMPLE
    raw = h * w * d * d * 12  # float32, as shaded and as the compressor reads it
    phases = {"precompute": precompute, "shade": shade}
    disk = {"raw BTF": raw // 2 if settings.raw_dtype == "float16" else raw, "primary hits (scratch)": hits}
    if compress is not None:
        texel = d * d * 12
        block = {
            "kernels and libraries": FIXED_BYTES,
            "one block of raw values": COMPRESS_BLOCK_COPIES * min(raw, compress.block_bytes),
        }
        if compress.tucker:
            # every texel's core, float32: at most D view x 3D light components; at the default
            # target the view basis keeps about D and the light basis D to 2.3 D (64x64 texels,
            # 16x32 directions: braid 615, spheres 1,172 of 1,536). The stored coefficient maps
            # (nearly every core coefficient) are written while the cores are still on disk.
            disk["Tucker cores (scratch)"] = h * w * d * d * 4
            disk["stored coefficients (scratch)"] = h * w * d * d * 4
            # its checkpoint (usdbtf.compress.checkpoint): the two moment matrices, float64, saved
            # anew before the last save is removed
            disk["compression checkpoint"] = 2 * 10 * d * d * 8
            # the two moment matrices (D^2 and 9 D^2 float64), their eigendecompositions, and each
            # thread's share of the sums (float32, then float64)
            phases["compress"] = {
                **block,
                "moment matrices": 28 * d * d * 8,
                "summing the moments": compress.threads * 9 * d * d * 12,
                "transforming texels": TUCKER_TEXEL_COPIES * min(w * h, compress.threads * PIECE) * texel,
            }
        else:
            # the NMF factors of every texel, at the highest rank the target may give (full rank
            # when lossless): F (k, d) and G (k, 3d) float32
            rank = d if compress.lossless else lossy_rank_cap(d, 3 * d)
            disk["NMF factors (scratch)"] = h * w * rank * 4 * d * 4
            phases["compress"] = {
                **block,
                "factoring texels": COMPRESS_TEXEL_COPIES * min(w * h, compress.threads * PIECE) * texel,
            }
    return BakeFootprint(phases, disk)


def _gb(n: int) -> str:
    return f"{n / 1e9:.1f} GB"


def require_resources(folder: Path, footprint: BakeFootprint, memory: int | None = None) -> None:
    """UsdbtfError, before any work, when the bake's disk needs exceed what is free where it writes
    or its estimated memory exceeds the machine's."""
    free = shutil.disk_usage(folder).free
    if footprint.disk_total > free:
        parts = ", ".join(f"{name} {_gb(size)}" for name, size in footprint.disk.items())
        raise UsdbtfError(
            f"the raw BTF needs {_gb(footprint.disk_total)} in {folder} ({parts}) but {_gb(free)} "
            f"are free (fewer texels or directions need less)"
        )
    memory = machine_memory() if memory is None else memory
    if footprint.memory > memory:
        top = sorted(footprint.phases[footprint.largest_phase].items(), key=lambda kv: -kv[1])[:2]
        parts = ", ".join(f"{name} {_gb(size)}" for name, size in top)
        raise UsdbtfError(
            f"the bake needs about {_gb(footprint.memory)} of memory ({parts}) but the machine has "
            f"{_gb(memory)} (fewer directions, texels or --spp need less)"
        )
