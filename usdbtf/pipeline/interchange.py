"""The research interchange format: `usdbtf export --format ubo2014` writes a bake as Bonn's DFMF
`.btf` (the UBO2014 measured BTFs' format, usdbtf.formats.ubo2014), and `usdbtf import` turns
such a file into a BTF material, flat and without a VMF, that `usdbtf render` renders on any mesh.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from pathlib import Path

import numpy as np

from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.progress import Progress, no_progress
from usdbtf.core.record import BakeRecord
from usdbtf.errors import InputError
from usdbtf.formats.store import RawStoreWriter, plan_layout
from usdbtf.formats.textures import vmf_columns as vmf_atlas_columns
from usdbtf.formats.textures import write_albedo, write_vmf
from usdbtf.formats.ubo2014 import Dfmf, angles_of, read_dfmf, write_dfmf
from usdbtf.pipeline.bake import (
    ALBEDO_FILE,
    COMPRESSED_WORK,
    RAW_DIR,
    TEXTURES_DIR,
    VMF_FILE,
    data_dir_for,
    mean_albedo,
    publish_compressed,
)
from usdbtf.pipeline.publish import publish

log = logging.getLogger("usdbtf")

FORMATS = ("ubo2014",)
# The export's default truncation: each channel keeps the components a 0.5 % relative error needs
# (below the compressed BTF's own), at most what FACTOR_BYTES of the SVD's factors (pairs x
# components, float64, the range and its basis, 3 channels) hold: every component of a BTF of
# 32 x 32 texels at 8 x 16 directions; about 150 at the paper's 64 x 64 and 16 x 32.
DEFAULT_RELATIVE_RMSE = 0.005
FACTOR_BYTES = 2**31


def default_components(pairs: int, texels: int) -> int:
    from usdbtf.compress.pair_svd import OVERSAMPLE

    return int(max(1, min(texels, FACTOR_BYTES // (3 * pairs * 8 * 2) - OVERSAMPLE)))


def export_btf(
    layer: str | Path,
    out: str | Path,
    fmt: str = "ubo2014",
    *,
    components: int | None = None,
    max_relative_rmse: float = DEFAULT_RELATIVE_RMSE,
    progress: Progress | None = None,
) -> dict:
    """Write the BTF of `layer` (a bake, or file.usda:/Material) as a DFMF file at `out`: each RGB
    channel a truncated SVD of its pairs x texels matrix, decoded from the published textures (or
    from the raw store of a bake without them), with the fewest components (at most `components`,
    default default_components) whose error is within max_relative_rmse. A channel that misses the
    target warns. Returns a summary."""
    from usdbtf.compress.pair_svd import factor_pairs
    from usdbtf.usd.bake_layer import open_btf

    if fmt not in FORMATS:
        raise InputError(f"unknown export format {fmt!r} (usdbtf writes {', '.join(FORMATS)})")
    if components is not None and components < 1:
        raise InputError(f"--components must be at least 1, got {components}")
    t0 = time.perf_counter()
    btf = open_btf(layer)
    source = btf.compressed if btf.compressed is not None else btf.raw
    w, h = btf.resolution
    d = len(btf.directions)
    components = components or default_components(d * d, w * h)
    factors = factor_pairs(source.texel_block, (h, w, d, d), components, max_relative_rmse, progress=progress)
    angles = angles_of(btf.directions)
    rec = btf.record
    dfmf = Dfmf(
        views=angles,
        lights=angles,
        width=w,
        height=h,
        u=factors.u,
        sxv=factors.sxv,
        pixels_per_mm=w / (rec.tile_size[0] * 1000.0),
        cosine_flag=1,  # usdbtf's values include cos theta_i (docs/DESIGN.md section 4)
        measurement_setup="usdbtf simulated BTF",
        image_sensor="parallel projection",
        light_source="directional",
        xml=json.dumps({"source": rec.source, "prim": rec.prim_path, "tileSize": list(rec.tile_size)}),
    )
    write_dfmf(out, dfmf)
    missed = [e for e in factors.relative_rmse if e > max_relative_rmse]
    warnings = []
    if max_relative_rmse > 0 and missed:
        warnings.append(
            f"{out}: {components} components a channel leave a truncation error of up to {max(missed):.1%} "
            f"(target {max_relative_rmse:.1%}); the BTF needs more (--components) than this export holds"
        )
        for line in warnings:
            log.warning(line)
    return {
        "warnings": warnings,
        "output": str(out),
        "components": [int(u.shape[1]) for u in factors.u],
        "relative_rmse": factors.relative_rmse,
        "bytes": Path(out).stat().st_size,
        "seconds": round(time.perf_counter() - t0, 3),
    }


def import_btf(
    path: str | Path,
    out: str | Path,
    *,
    compress: CompressSettings | None = None,
    progress: Progress | None = None,
) -> dict:
    """Turn the DFMF file at `path` into a BTF material layer at `out` (its data in OUT.btf/): the
    values as a raw store, compressed and published like a bake's, a VMF of zeros (a flat BTF: the
    surface lies on the reference plane) and the mean albedo as the fallback. Returns a summary."""
    from usdbtf.compress import compress_store
    from usdbtf.usd.bake_layer import write_bake_layer

    t0 = time.perf_counter()
    progress = progress or no_progress
    dfmf = read_dfmf(path)
    directions = dfmf.light_directions
    if len(dfmf.views) != len(dfmf.lights) or not np.allclose(dfmf.view_directions, directions, atol=1e-6):
        raise InputError(
            f"{path}: its {len(dfmf.views)} views and {len(dfmf.lights)} lights are different direction "
            f"sets; a usdbtf BTF shares one set between views and lights"
        )
    if np.any(directions[:, 2] <= 0.0):
        raise InputError(f"{path}: a direction lies at or below the horizon (theta >= 90 degrees)")
    out = Path(out)
    final_dir = data_dir_for(out)
    work = final_dir.with_name(f".{final_dir.name}.tmp")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    try:
        w, h, n = dfmf.width, dfmf.height, len(directions)
        layout = plan_layout(h, w, n, n)
        writer = RawStoreWriter(work / RAW_DIR, layout)
        value_sum = np.zeros((h, w, 3))
        # A stored value without the light's cosine (cosine flag 0) gains it: usdbtf's values include it.
        cosine = 1.0 if dfmf.cosine_flag else directions[:, 2].astype(np.float32)
        for group in range(layout.view_groups):
            views = np.asarray(layout.view_range(group))
            rows = (views[:, None] * n + np.arange(n)[None, :]).ravel()
            values = dfmf.values(rows).reshape(len(views), n, h, w, 3) * np.reshape(cosine, (1, -1, 1, 1, 1))
            values = np.ascontiguousarray(values.transpose(2, 3, 0, 1, 4), np.float32)  # (H, W, views, lights, 3)
            writer.write_view_group(group, values)
            value_sum += values.sum(axis=(2, 3))
        writer.finish()
        vmf_columns = vmf_atlas_columns(n, None)
        write_vmf(work / VMF_FILE, np.zeros((n, h, w), np.float32), vmf_columns)
        write_albedo(work / ALBEDO_FILE, mean_albedo(value_sum, directions))
        report = compress_store(work / RAW_DIR, work / COMPRESSED_WORK, compress or CompressSettings(), progress)
        textures = publish_compressed(work / COMPRESSED_WORK, work / TEXTURES_DIR, report)
        shutil.rmtree(work / RAW_DIR)
        size_m = (w / dfmf.pixels_per_mm / 1000.0, h / dfmf.pixels_per_mm / 1000.0)
        record = BakeRecord(
            directions=directions,
            direction_grid=None,
            resolution=(w, h),
            tile_origin=(0.0, 0.0),
            tile_size=size_m,
            reference_height=0.0,
            tile_depth=0.0,
            data_dir=final_dir.name,
            raw_store="",
            vmf=VMF_FILE,
            vmf_columns=vmf_columns,
            albedo=ALBEDO_FILE,
            textures=textures,
            compression=report,
            settings={"imported": str(Path(path).resolve()), "format": "ubo2014"},
            source=str(Path(path).resolve()),
        )
        publish(work, final_dir, lambda: write_bake_layer(out, record))
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return {
        "output": str(out),
        "resolution": (w, h),
        "directions": n,
        "tile_size_m": size_m,
        "ratio": report.get("ratio"),
        "seconds": round(time.perf_counter() - t0, 3),
    }
