"""The tile bake: read the tile (usdbtf.usd), precompute (usdbtf.precompute.run), shade
(usdbtf.shade.run) into the raw store, compress and publish, over a work area that resumes and
runs as farm shards; and the merge of those shards."""

from __future__ import annotations

import dataclasses
import logging
import os
import resource
import shutil
import time
from pathlib import Path

import numpy as np

from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.materials import texture_files
from usdbtf.core.progress import Progress, no_progress
from usdbtf.core.record import BakeRecord, TextureSet
from usdbtf.core.scene import TileScene
from usdbtf.core.settings import BakeSettings
from usdbtf.core.trace import PeriodicTracer
from usdbtf.errors import InputError, UsageError
from usdbtf.formats.store import RawStore, RawStoreWriter, plan_layout
from usdbtf.formats.textures import vmf_columns as vmf_atlas_columns
from usdbtf.formats.textures import (
    write_albedo,
    write_compressed,
    write_fallback_maps,
    write_light_importance,
    write_pages_here,
    write_vmf,
)
from usdbtf.pipeline.budget import bake_footprint, require_resources
from usdbtf.pipeline.cache import content_hash
from usdbtf.pipeline.publish import publish
from usdbtf.pipeline.workarea import WorkArea, shard_groups
from usdbtf.precompute.run import precompute
from usdbtf.shade.relief import fallback_maps
from usdbtf.shade.run import GroupResult, shade
from usdbtf.usd.stage import StageFile, stage_file

log = logging.getLogger("usdbtf")
# A face whose unit normal has less than this along Z is vertical (for the degenerate-tile warning).
VERTICAL_NZ = 1e-6

# The data folder OUT.btf/ (names the layer's assets are relative to):
RAW_DIR = "raw"  # the uncompressed BTF, kept with --keep-raw
VMF_FILE = "vmf.exr"  # the VMF atlas
ALBEDO_FILE = "albedo.exr"  # mean albedo: the UsdPreviewSurface fallback's diffuse texture
LIGHT_IMPORTANCE_FILE = "light_importance.exr"  # what bounces off the BTF are sampled from
TEXTURES_DIR = "textures"  # the compressed BTF's textures, replaced as a whole by `usdbtf compress`
COMPRESSED_WORK = ".compressed"  # the compressor's .npy output, converted to textures, then deleted


def default_output(stage_path: str) -> Path:
    p = Path(stage_path)
    return p.with_name(f"{p.stem}_btf.usda")


def data_dir_for(out: Path) -> Path:
    return out.with_name(f"{out.stem}.btf")


def degenerate_result(scene, value_sum: np.ndarray, vmf: np.ndarray) -> list[str]:
    """Warnings for a bake that ran but shows nothing a user would want: a BTF that is zero
    everywhere, a VMF that never meets the geometry, a tile with no surface facing +Z. Values that
    are not finite are refused (InputError): such a BTF must not be published."""
    where = scene.source or "the tile"
    if not np.all(np.isfinite(value_sum)):
        raise InputError(
            f"{where}: the bake produced values that are not finite (NaN or infinite): nothing was published"
        )
    warnings = []
    if not (np.abs(scene.face_normals()[:, 2]) > VERTICAL_NZ).any():
        warnings.append(
            f"{where}: every face of the tile is vertical, none faces the surface normal +Z: is it "
            "modelled in another up axis?"
        )
    if not np.isfinite(vmf).any():
        warnings.append(f"{where}: the VMF is infinite everywhere: no texel sees the geometry in any direction")
    elif float(np.max(value_sum)) <= 0.0:
        warnings.append(
            f"{where}: the BTF is zero everywhere (black in every view and light): check the "
            "materials' colours and the tile's orientation"
        )
    return warnings


def mean_albedo(value_sum: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(H, W, 3): the mean BTF over all (view, light) pairs divided by the lights' mean cos theta_i,
    so that a Lambertian plane gives its diffuse colour (the preview fallback's texture)."""
    pairs = len(directions) ** 2
    return (value_sum / pairs / max(float(np.mean(directions[:, 2])), 1e-12)).astype(np.float32)


def publish_compressed(compressed: Path, textures: Path, report: dict, pages=write_pages_here) -> TextureSet:
    """Turn the compressor's arrays (folder `compressed`, deleted afterwards) into the textures of
    folder `textures` (their coefficient pages written by `pages`: textures.write_compressed);
    report's compressed bytes and ratio become those of the textures."""
    from usdbtf.formats.compressed import load_arrays

    started = time.perf_counter()
    meta, arrays = load_arrays(compressed, mmap=True)  # written a page of atlases at a time
    textures.mkdir()
    tex = write_compressed(textures, arrays, meta["view_components"], meta["light_components"], meta["encoding"], pages)
    shutil.rmtree(compressed)
    # Not in seconds.total (the compressor's own time): writing the textures comes after it.
    report.setdefault("seconds", {})["publish"] = round(time.perf_counter() - started, 3)
    report["compressed_bytes"] = sum((textures / f).stat().st_size for f in tex.files())
    report["ratio"] = report["raw_bytes"] / max(report["compressed_bytes"], 1)
    # The values the decoder uses as the compressor stored them (float16 or float32), without the
    # textures' entropy coding and headers: the figure to compare with the paper's ratios, which
    # count the factors' values only.
    report["payload_bytes"] = sum(int(a.nbytes) for a in arrays.values())
    report["payload_ratio"] = report["raw_bytes"] / max(report["payload_bytes"], 1)
    return tex.renamed(lambda n: f"{textures.name}/{n}")  # names relative to the data folder


def bake(
    stage_path: str | StageFile,
    out: str | Path | None = None,
    settings: BakeSettings | None = None,
    *,
    prim_path: str | None = None,
    progress: Progress | None = None,
    compress: CompressSettings | None = CompressSettings(),
    bake_hash: str = "",
    resume: bool = False,
    shard: tuple[int, int] | None = None,
    merge: bool = False,
    compress_units=None,
) -> dict:
    """Bake the tile of `stage_path` into OUT.usda and its data folder OUT.btf/.

    The raw BTF is compressed with `compress` (usdbtf.compress) and then deleted unless
    settings.keep_raw; compress=None skips compression and keeps the raw store.

    The bake's units (view groups) are done in its work area (usdbtf.pipeline.workarea). resume: continue
    the unfinished bake there, if it is one of the same inputs and settings, and keep the work
    area if this run fails too; otherwise a failure leaves nothing behind. shard (K, N): shade only
    the K-th of N slices of the view groups into the work area and publish nothing (`merge`
    publishes once every shard is done). merge: shade nothing; publish the work area's bake,
    refusing (InputError) if any shard is missing. compress_units: where the compression's passes
    over the raw store and its textures' pages are written (usdbtf.pipeline.cluster.ClusterUnits, as
    compress_store's units and publish_compressed's pages; None: in this process).

    Returns a summary (paths, counts, timings in seconds, bytes; for a shard, what it did). The
    input is never written. bake_hash is recorded in the layer (usdbtf.pipeline.scenes' cache key).
    """
    from usdbtf.usd.read import read_tile

    settings = settings or BakeSettings()
    if not isinstance(settings, BakeSettings):
        raise UsageError(f"settings must be a usdbtf.core.settings.BakeSettings, got {type(settings).__name__}")
    if compress is not None and not isinstance(compress, CompressSettings):
        raise UsageError(
            f"compress must be a usdbtf.core.compress_settings.CompressSettings or None, got {type(compress).__name__}"
        )
    progress = progress or no_progress
    source = stage_file(stage_path, prim_path)  # before default_output, which needs a file name
    stage_path, prim_path = source.path, source.prim
    out = Path(out) if out is not None else default_output(stage_path)
    if out.suffix not in (".usda", ".usd", ".usdc"):
        raise UsageError(f"output must be a .usda, .usdc or .usd layer, got {out}")
    if Path(stage_path).exists() and out.exists() and out.resolve() == Path(stage_path).resolve():
        raise InputError("the output would overwrite the input stage; choose another -o")
    if not out.parent.is_dir():
        raise InputError(f"output folder {out.parent} does not exist")
    t0 = time.perf_counter()
    timings = {}
    scene = read_tile(stage_path, prim_path, settings.time)
    if not bake_hash:
        bake_hash = content_hash(stage_path, prim_path, settings, compress)
    # A texture gone since it was read would be hashed as missing: the record would not say
    # what the BTF was baked from.
    for texture in texture_files(scene.materials):
        if not os.path.isfile(texture):
            raise InputError(f"texture {texture} disappeared during the bake (it was read, then moved or deleted)")
    timings["read"] = time.perf_counter() - t0

    final_dir = data_dir_for(out)
    area = WorkArea(out, final_dir)
    work = area.path
    w, h = settings.resolution
    n_dirs = len(settings.directions)
    layout = plan_layout(h, w, n_dirs, n_dirs, dtype=settings.raw_dtype)
    job = {
        "bake_hash": bake_hash,
        "stage": str(Path(stage_path).resolve()),
        "prim": prim_path,
        "settings": settings.to_full_json(),
        "compress": compress.to_json() if compress else None,
        "view_groups": layout.view_groups,
    }
    keep_work = resume or shard is not None or merge
    with area.locked(shared=shard is not None):
        try:
            return _bake_units(
                scene,
                stage_path,
                out,
                settings,
                compress,
                area,
                job,
                layout,
                shard=shard,
                merge=merge,
                resume=keep_work,
                timings=timings,
                t0=t0,
                progress=progress,
                compress_units=compress_units,
            )
        except BaseException:
            if not keep_work:
                shutil.rmtree(work, ignore_errors=True)
            raise


def _bake_units(
    scene: TileScene,
    stage_path: str,
    out: Path,
    settings: BakeSettings,
    compress,
    area: WorkArea,
    job: dict,
    layout,
    *,
    shard,
    merge: bool,
    resume: bool,
    timings: dict,
    t0: float,
    progress,
    compress_units,
) -> dict:
    """bake() once its inputs are read and its lock held: the units not done yet, then (unless a
    shard) the publication of the whole."""
    done_before = area.open(job, resume=resume)
    mine = [g for g in shard_groups(shard, layout.view_groups) if g not in area.done_groups()]
    if merge and area.missing(layout.view_groups):
        raise InputError(_missing_shards(area, layout.view_groups, out))
    require_resources(area.path.parent, bake_footprint(settings, scene.triangle_count, layout, compress))
    shaded_now, network_seconds = _shade_groups(scene, settings, area, layout, mine, shard, timings, progress)
    vmf, counters = area.load_precompute()
    if shard is not None:
        left = area.missing(layout.view_groups)
        shading = _shading_figures(shaded_now, network_seconds)
        timings.update(
            direct=shading["direct_seconds"],
            direct_kernel=shading["kernel_seconds"],
            indirect=shading["indirect_seconds"],
            network=counters["network_seconds"] if mine else 0.0,
            total=time.perf_counter() - t0,
        )
        return {
            "output": str(out),
            "shard": list(shard),
            "view_groups": [mine[0], mine[-1]] if mine else [],
            "view_groups_done_before": done_before,
            "view_groups_left": len(left),
            "work": str(area.path),
            "seconds": {k: round(v, 3) for k, v in timings.items()},
        }
    return _publish(
        scene,
        stage_path,
        out,
        settings,
        compress,
        area,
        job,
        layout,
        vmf,
        counters,
        network_seconds=network_seconds,
        done_before=done_before,
        timings=timings,
        t0=t0,
        progress=progress,
        compress_units=compress_units,
    )


def _shade_groups(
    scene: TileScene,
    settings: BakeSettings,
    area: WorkArea,
    layout,
    mine: list[int],
    shard,
    timings: dict,
    progress,
) -> tuple[list[GroupResult], float]:
    """Precompute (unless a finished run left nothing to shade and saved its VMF), then shade the
    view groups `mine` into the work area's raw store. Returns this run's group results and the
    seconds of the network's radiance."""
    work = area.path
    pre, timings["precompute"], network_seconds = None, 0.0, 0.0
    timings["shade"] = 0.0
    shaded_now = []  # this run's view groups
    if mine or area.load_precompute() is None:
        tracer = PeriodicTracer(scene)
        t = time.perf_counter()
        pre = precompute(scene, tracer, settings, work / ".scratch", progress)
        timings["precompute"] = time.perf_counter() - t
        area.save_precompute(
            pre.vmf,
            {
                "primary_rays": pre.primary_rays,
                "trace_seconds": pre.trace_seconds,
                "network_seconds": pre.network_seconds,
                "network_points": len(pre.network) if pre.network else 0,
                "network_links": int((pre.network.link >= 0).sum()) if pre.network is not None else 0,
            },
        )
        writer = RawStoreWriter(area.raw, layout)

        def group_done(g: int, result: GroupResult) -> None:
            area.save_group(g, dataclasses.replace(result, shard=shard))
            shaded_now.append(result)

        t = time.perf_counter()
        network_seconds = shade(
            scene,
            tracer,
            settings,
            pre,
            writer,
            mine,
            group_done,
            progress,
            views_done=sum(len(layout.view_range(g)) for g in area.done_groups()),
        )
        timings["shade"] = time.perf_counter() - t
        del pre
        shutil.rmtree(work / ".scratch", ignore_errors=True)
    return shaded_now, network_seconds


def _publish(
    scene: TileScene,
    stage_path: str,
    out: Path,
    settings: BakeSettings,
    compress,
    area: WorkArea,
    job: dict,
    layout,
    vmf: np.ndarray,
    counters: dict,
    *,
    network_seconds: float,
    done_before: int,
    timings: dict,
    t0: float,
    progress,
    compress_units,
) -> dict:
    """Every view group shaded: the VMF and albedo textures, the compression, the bake record, and
    the data folder and layer published in one step. Returns the bake's summary."""
    from usdbtf.usd.bake_layer import write_bake_layer

    work, final_dir = area.path, data_dir_for(out)
    w, h = settings.resolution
    missing = area.missing(layout.view_groups)
    if missing:  # a lost shard's groups, or a run cut short: nothing to publish yet
        raise InputError(_missing_shards(area, layout.view_groups, out))
    # Sums over the groups in group order, whichever process shaded each: the same bytes every way.
    results = [area.load_group(g) for g in range(layout.view_groups)]
    value_sum = np.zeros((h, w, 3))
    for r in results:
        value_sum += r.value_sum
    shading = _shading_figures(results, network_seconds)
    timings.update(
        network=counters["network_seconds"], direct=shading["direct_seconds"], indirect=shading["indirect_seconds"]
    )

    for warning in degenerate_result(scene, value_sum, vmf):
        log.warning(warning)
        scene.warnings.append(warning)
    t = time.perf_counter()
    RawStoreWriter(area.raw, layout).finish()
    dirs = settings.directions
    vmf_columns = vmf_atlas_columns(len(dirs), dirs.grid)
    write_vmf(work / VMF_FILE, vmf, vmf_columns)
    albedo = mean_albedo(value_sum, dirs.vectors)
    write_albedo(work / ALBEDO_FILE, albedo)
    del vmf
    write_seconds = time.perf_counter() - t
    if dirs.grid is not None:  # what the renderer samples bounces from: one pass over the raw store
        from usdbtf.compress.importance import light_importance

        t = time.perf_counter()
        write_light_importance(work / LIGHT_IMPORTANCE_FILE, light_importance(RawStore(area.raw), dirs.grid))
        timings["light_importance"] = time.perf_counter() - t
    t = time.perf_counter()
    maps = fallback_maps(PeriodicTracer(scene), settings.resolution, settings.seed, albedo)
    fallback = write_fallback_maps(work, maps)
    timings["fallback"] = time.perf_counter() - t
    compression, textures, keep_raw = {}, None, settings.keep_raw or compress is None
    if compress is not None:
        from usdbtf.compress import compress_store

        t = time.perf_counter()
        # A compression cut short (killed) in this work area continues; textures it was publishing are redone.
        compression = compress_store(area.raw, work / COMPRESSED_WORK, compress, progress, compress_units, resume=True)
        shutil.rmtree(work / TEXTURES_DIR, ignore_errors=True)
        textures = publish_compressed(
            work / COMPRESSED_WORK,
            work / TEXTURES_DIR,
            compression,
            compress_units.pages if compress_units is not None else write_pages_here,
        )
        timings["compress"] = time.perf_counter() - t
    raw_bytes = sum(f.stat().st_size for f in area.raw.iterdir())
    if not keep_raw:
        shutil.rmtree(area.raw)
    t = time.perf_counter()
    record = BakeRecord(
        directions=settings.directions.vectors,
        direction_grid=settings.directions.grid,
        resolution=settings.resolution,
        tile_origin=scene.origin,
        tile_size=scene.size,
        reference_height=scene.z_ref,
        tile_depth=scene.z_ref - scene.z_min,
        data_dir=final_dir.name,
        raw_store=RAW_DIR if keep_raw else "",
        vmf=VMF_FILE,
        vmf_columns=vmf_columns,
        albedo=ALBEDO_FILE,
        light_importance=LIGHT_IMPORTANCE_FILE if dirs.grid is not None else "",
        fallback=fallback,
        textures=textures,
        compression=compression,
        settings=settings.to_json(),
        source=str(Path(stage_path).resolve()),
        source_prim=scene.tile_path,
        bake_hash=job["bake_hash"],
        warnings=list(scene.warnings),
    )
    area.strip()
    publish(work, final_dir, lambda: write_bake_layer(out, record))
    timings["write"] = write_seconds + time.perf_counter() - t  # the store and the layer, not compression
    timings["total"] = time.perf_counter() - t0
    return {
        "output": str(out),
        "data": str(final_dir),
        "source": str(stage_path),
        "tile": scene.tile_path,
        "triangles": scene.triangle_count,
        "tile_size_m": list(scene.size),
        "settings": settings.to_json(),
        "directions": len(settings.directions),
        "primary_rays": counters["primary_rays"],
        "evaluations": shading["evaluations"],
        "seconds": {k: round(v, 3) for k, v in timings.items()},
        "network_points": counters["network_points"],
        "network_links": counters["network_links"],
        "hit_links": shading["links"],
        "primary_rays_per_second": counters["primary_rays"] / max(counters["trace_seconds"], 1e-9),
        "evaluations_per_second": shading["evaluations"] / max(shading["direct_seconds"], 1e-9),
        "kernel_evaluations_per_second": shading["evaluations"] / max(shading["kernel_seconds"], 1e-9),
        "view_groups_resumed": done_before,
        "raw_bytes": raw_bytes,
        "raw_kept": keep_raw,
        "compression": compression,
        "vmf_bytes": (final_dir / VMF_FILE).stat().st_size,
        "peak_memory_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "warnings": scene.warnings,
    }


def _shading_figures(results: list[GroupResult], network_seconds: float) -> dict:
    """Totals over view groups' results, whichever runs shaded them: direct-light evaluations,
    links, and the seconds of work (GroupResult) of the direct light, its kernel, and the
    interreflections with this run's network radiance."""
    return {
        "evaluations": sum(r.evaluations for r in results),
        "links": sum(r.links for r in results),
        "direct_seconds": sum(r.direct_seconds for r in results),
        "kernel_seconds": sum(r.kernel_seconds for r in results),
        "indirect_seconds": network_seconds + sum(r.indirect_seconds for r in results),
    }


def merge(out: str | Path, *, progress: Progress | None = None, compress_units=None) -> dict:
    """Publish the bake into `out` whose shards (bake(..., shard=(K, N))) are all done: the stage,
    prim and settings are those the shards recorded in the work area; the tile is read again, and a
    change since the shards ran is refused. compress_units: as bake's. Returns bake()'s summary."""
    out = Path(out)
    area = WorkArea(out, data_dir_for(out))
    job = area.job() if area.path.is_dir() else None
    if job is None:
        raise InputError(
            f"{out}: no shards to merge (no work area {area.path}: bake with --shard K/N first, with -o {out})"
        )
    compress = CompressSettings.from_json(job["compress"]) if job["compress"] is not None else None
    return bake(
        job["stage"],
        out,
        BakeSettings.from_full_json(job["settings"]),
        prim_path=job["prim"],
        progress=progress,
        compress=compress,
        merge=True,
        compress_units=compress_units,
    )


def _missing_shards(area: WorkArea, groups: int, out: Path) -> str:
    """One line naming what is not done: the shards (K/N, from the shards that did run) or the
    view groups."""
    missing = area.missing(groups)
    shards = {r.shard for r in (area.load_group(g) for g in area.done_groups()) if r.shard}
    if len({n for _, n in shards}) == 1:
        n = next(iter(shards))[1]
        lost = sorted({k for k in range(1, n + 1) if set(shard_groups((k, n), groups)) & set(missing)})
        return (
            f"{out}: shard{'s' if len(lost) > 1 else ''} {', '.join(f'{k}/{n}' for k in lost)} of the bake "
            f"{'are' if len(lost) > 1 else 'is'} missing ({len(missing)} of {groups} view groups not shaded): "
            f"run usdbtf bake ... --shard K/{n} for {'them' if len(lost) > 1 else 'it'}, then merge"
        )
    return (
        f"{out}: {len(missing)} of {groups} view groups are not shaded yet: run usdbtf bake ... --resume "
        f"(or the missing --shard K/N), then merge"
    )


__all__ = ["bake", "merge", "default_output", "data_dir_for"]
