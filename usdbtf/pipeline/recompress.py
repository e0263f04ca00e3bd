"""Compressing a published bake again: `usdbtf compress` (other settings, from the raw BTF it kept)
and its rate-distortion sweep."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.progress import Progress
from usdbtf.core.record import BAKE_FORMAT_VERSION
from usdbtf.errors import InputError
from usdbtf.pipeline.bake import (
    COMPRESSED_WORK,
    LIGHT_IMPORTANCE_FILE,
    TEXTURES_DIR,
    data_dir_for,
    publish_compressed,
)
from usdbtf.pipeline.cache import is_cache_entry
from usdbtf.pipeline.publish import publish


def compress_bake(
    layer: str | Path, settings: CompressSettings | None = None, *, progress: Progress | None = None
) -> dict:
    """Compress (again) the raw store of a bake made with keep_raw into its data folder's
    textures/, and record it in the bake layer. Returns the compression report. On failure the
    previous textures and layer stay as they were."""
    import dataclasses

    from usdbtf.compress import compress_store
    from usdbtf.usd.bake_layer import open_btf, write_bake_layer

    btf = open_btf(layer)
    raw = btf.raw  # InputError when the bake kept no raw store
    data = raw.path.parent
    if data != data_dir_for(btf.path).resolve() or is_cache_entry(btf.path):  # a scene's layer or cache
        raise InputError(
            f"{layer}: usdbtf compress rewrites the layer of a tile bake; this BTF belongs to a "
            f"scene's bakes, so bake the scene again with the new settings"
        )
    work = data / f".{TEXTURES_DIR}.tmp{os.getpid()}"
    shutil.rmtree(work, ignore_errors=True)
    try:
        work.mkdir()
        report = compress_store(raw.path, work / COMPRESSED_WORK, settings, progress)
        textures = publish_compressed(work / COMPRESSED_WORK, work / TEXTURES_DIR, report)
        names = lambda f: os.path.relpath(f, data)  # noqa: E731 - the layer's names are relative to data
        record = dataclasses.replace(
            btf.record.renamed(names),
            data_dir=data.name,
            textures=textures,
            compression=report,
            format_version=BAKE_FORMAT_VERSION,  # the textures are written in today's format
            bake_hash="",
        )  # the hash covered the old compression settings: no cache may take this for it
        grid = record.direction_grid
        # baked before format version 6 had it, or written here by an earlier `usdbtf compress`
        # into the textures/ that this one replaces
        if grid is not None and (not record.light_importance or Path(record.light_importance).parts[0] == TEXTURES_DIR):
            from usdbtf.compress.importance import light_importance
            from usdbtf.formats.textures import write_light_importance

            write_light_importance(work / TEXTURES_DIR / LIGHT_IMPORTANCE_FILE, light_importance(raw, grid))
            record = dataclasses.replace(record, light_importance=f"{TEXTURES_DIR}/{LIGHT_IMPORTANCE_FILE}")
        publish(work / TEXTURES_DIR, data / TEXTURES_DIR, lambda: write_bake_layer(btf.path, record))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report


def rate_distortion(
    layer: str | Path, png: str | Path, points: list[tuple[str, CompressSettings]], *, progress: Progress | None = None
) -> list[dict]:
    """Compress a kept raw store at each of points ((label, settings), for example one per method
    and error target, or per beta), plot error and slice FLIP against ratio to png (a line per
    method), and return the rows. The bake itself is not changed."""
    from usdbtf.compress import compress_store
    from usdbtf.compress.plot import write_rate_distortion
    from usdbtf.usd.bake_layer import open_btf

    btf = open_btf(layer)
    raw = btf.raw
    png = Path(png)
    if not png.parent.is_dir():
        raise InputError(f"output folder {png.parent} does not exist")
    rows = []
    for label, settings in points:
        work = raw.path.parent / f".rate_distortion.tmp{os.getpid()}"
        shutil.rmtree(work, ignore_errors=True)
        try:
            work.mkdir()
            r = compress_store(raw.path, work / COMPRESSED_WORK, settings, progress)
            publish_compressed(work / COMPRESSED_WORK, work / TEXTURES_DIR, r)  # sizes as a bake stores them
        finally:
            shutil.rmtree(work, ignore_errors=True)
        rows.append(
            {
                "label": label,
                "method": "tucker" if settings.tucker else "nmf-pca",  # the one that ran
                "settings": settings.to_json(),
                "ratio": r["ratio"],
                "rmse": r["rmse"],
                "relative_rmse": r["relative_rmse"],
                "normalised_rmse": r["normalised_rmse"],
                "target_met": r["target_met"],
                "flip_mean": r["slice_flip"]["mean"],
                "flip_p95": r["slice_flip"]["p95"],
                "rank_mean": r["ranks"]["mean"],
                "rank_max": r["ranks"]["max"],
                "compressed_bytes": r["compressed_bytes"],
                "seconds": r["seconds"]["total"],
                "step_seconds": r["seconds"].get("step"),
                "visual_search": r.get("visual_search"),
            }
        )
    write_rate_distortion(rows, png, btf.path.name)
    return rows
