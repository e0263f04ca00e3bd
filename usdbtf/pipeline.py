"""bake = read -> precompute -> shade -> write, one function per step, over plain arrays."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import resource
import shutil
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .budget import bake_footprint, require_resources
from .cache import content_hash, is_cache_entry
from .compress.settings import CompressSettings
from .errors import InputError, UsageError
from .materials import texture_files
from .precompute.hits import SampleGrid, direction_rng, sample_grid, trace_direction
from .precompute.network import Network, build_network, network_rng
from .precompute.shadows import shadow_map
from .publish import publish
from .record import BAKE_FORMAT_VERSION, BakeRecord
from .scene import TileScene
from .settings import BakeSettings
from .shade.visibility import MapFrame
from .sampling import cosine_directions
from .shade.direct import ViewSamples, exact_visibility, prepare_view, shade_view
from .shade.indirect import LightVisibility, ViewLinks, link_view, network_shading, shade_indirect
from .shade.pathtrace import pathtrace_view
from .store import RawStoreWriter, plan_layout
from .textures import TextureSet, write_albedo, write_compressed, write_pages_here, write_vmf
from .textures import vmf_columns as vmf_atlas_columns
from .trace import PeriodicTracer
from .workarea import GroupResult, WorkArea, shard_groups

log = logging.getLogger("usdbtf")
# A face whose unit normal has less than this along Z is vertical (for the degenerate-tile warning).
VERTICAL_NZ = 1e-6

Progress = Callable[[str, int, int], None]

# The data folder OUT.btf/ (names the layer's assets are relative to):
RAW_DIR = "raw"  # the uncompressed BTF, kept with --keep-raw
VMF_FILE = "vmf.exr"  # the VMF atlas
ALBEDO_FILE = "albedo.exr"  # mean albedo: the UsdPreviewSurface fallback's diffuse texture
TEXTURES_DIR = "textures"  # the compressed BTF's textures, replaced as a whole by `usdbtf compress`
COMPRESSED_WORK = ".compressed"  # the compressor's .npy output, converted to textures, then deleted


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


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


def map_frame(grid: SampleGrid) -> MapFrame:
    """Shadow maps share the sample grid: one cell per primary sample (paper: 384^2 for 64^2 x 6^2)."""
    rows, cols = grid.map_shape
    return MapFrame(grid.origin[0], grid.origin[1], grid.cell_size[0], grid.cell_size[1], grid.z_ref, cols, rows)


def default_output(stage_path: str) -> Path:
    p = Path(stage_path)
    return p.with_name(f"{p.stem}_btf.usda")


def data_dir_for(out: Path) -> Path:
    return out.with_name(f"{out.stem}.btf")


def precompute(scene: TileScene, tracer: PeriodicTracer, settings: BakeSettings, scratch: Path,
               progress: Progress = _no_progress) -> Precomputed:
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
    return Precomputed(grid, tri, b1, b2, maps, vmf, n_dirs * (n + w * h), trace_seconds, network,
                       time.perf_counter() - t)


@dataclass
class _ViewInputs:
    view: ViewSamples
    visibility: np.ndarray | None  # (D, N) exact light visibility, with --shadows exact
    links: ViewLinks | None  # with the network
    prepare_seconds: float  # the view's hit points and exact shadow rays
    link_seconds: float


def _view_rng(settings: BakeSettings, o: int) -> np.random.Generator:
    """The interreflections' random numbers of view o: they depend only on (seed, view)."""
    return network_rng(settings.seed, 1000 + o)


def _one_ahead(fn: Callable, items: list) -> Iterator:
    """fn(item) for each item in order, each computed on a thread while the caller works on the one
    before. The kernels release the GIL, so the numpy and embree work of preparing a view fills
    the cores between and beside them; every result is the same as in order (nothing is shared).
    In order on the caller's thread where numba's threading layer cannot take parallel kernels
    from two threads at once (workqueue)."""
    if not _threads_may_share_numba():
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(1, thread_name_prefix="usdbtf-view") as pool:
        pending = deque(pool.submit(fn, item) for item in items[:1])
        for item in items[1:]:
            pending.append(pool.submit(fn, item))
            yield pending.popleft().result()
            # at most two views' inputs held: the one in use and the next
        while pending:
            yield pending.popleft().result()


@contextlib.contextmanager
def _store_thread() -> Iterator[Callable]:
    """submit(fn, *args) -> a future: on one thread beside the caller's where numba allows it (the
    store's sums are compiled), else run at once. Leaving waits for what was submitted."""
    if not _threads_may_share_numba():
        def run_now(fn, *args):
            future = Future()
            future.set_result(fn(*args))
            return future
        yield run_now
        return
    with ThreadPoolExecutor(1, thread_name_prefix="usdbtf-store") as pool:
        yield pool.submit


def _threads_may_share_numba() -> bool:
    """Whether numba's threading layer (omp or tbb; not workqueue) runs parallel kernels launched
    from two threads at once. The layer is chosen at the first parallel launch: one is made here if
    none was yet."""
    import numba

    try:
        layer = numba.threading_layer()
    except ValueError:
        cosine_directions(np.array([[0.0, 0.0, 1.0]]), np.zeros(1), np.zeros(1))
        layer = numba.threading_layer()
    return layer != "workqueue"


def shade(scene: TileScene, tracer: PeriodicTracer, settings: BakeSettings, pre: Precomputed,
          writer: RawStoreWriter, groups, group_done: Callable[[int, GroupResult], None],
          progress: Progress = _no_progress, views_done: int = 0) -> float:
    """Direct light and interreflections for every (view, light) pair of the view groups `groups`,
    written to the raw store one view group at a time; group_done(g, result) after each.
    Returns the seconds spent on the network's radiance (once per run)."""
    grid = pre.grid
    dirs = settings.directions.vectors
    lay = writer.layout
    face_normals = scene.face_normals()
    frame = map_frame(grid)
    visibility = LightVisibility(dirs, frame, shadow_maps=pre.shadow_maps) if settings.shadows == "vsm" \
        else LightVisibility(dirs, frame, tracer=tracer)
    shading, network_seconds = None, 0.0
    if pre.network is not None and len(groups):
        t = time.perf_counter()
        shading = network_shading(pre.network, visibility, settings.bounces, settings.seed)
        network_seconds = time.perf_counter() - t
    exact = settings.shadows == "exact"
    linked = settings.bounces > 0 and shading is not None

    def view_inputs(o: int) -> _ViewInputs:
        """What view o's kernels need that is not the kernels' own work: its hit points, its exact
        shadow rays and its links (numpy and embree: run on a thread, beside the previous view's kernels)."""
        t = time.perf_counter()
        view = prepare_view(scene, face_normals, np.asarray(pre.hit_tri[o]), np.asarray(pre.hit_b1[o]),
                            np.asarray(pre.hit_b2[o]), dirs[o])
        visibility_rays = exact_visibility(tracer, view, dirs) if exact else None
        links, prepared = None, time.perf_counter()
        if linked:
            links = link_view(tracer, pre.network, view, dirs[o], settings.links, _view_rng(settings, o),
                              settings.bounces)
        return _ViewInputs(view, visibility_rays, links, prepared - t, time.perf_counter() - prepared)

    group_views = [list(lay.view_range(g)) for g in groups]

    def store_group(g: int, group: np.ndarray, result: GroupResult, started: float) -> GroupResult:
        """The group's value sums and its raw values written (on the store thread, beside the next
        group's kernels: at the paper's size a group's write took 0.2 to 1.3 s of the main thread)."""
        for k in range(group.shape[1]):
            # float32 over the lights (a float64 pass over the whole group was slow), float64 over the views
            result.value_sum += group[:, k].sum(axis=1).reshape(grid.height, grid.width, 3)
        writer.write_view_group(g, group.reshape(grid.height, grid.width, group.shape[1], len(dirs), 3))
        result.seconds = time.perf_counter() - started
        return result

    # closed on the way out, also by an error: the view being prepared is finished and dropped, the
    # group being written is written (without its completion mark, so a resume shades it again)
    with contextlib.closing(_one_ahead(view_inputs, [o for views in group_views for o in views])) as inputs, \
            _store_thread() as store:
        done = views_done
        stored = None  # (group, future) of the group being written
        for g, views in zip(groups, group_views):
            started = time.perf_counter()
            result = GroupResult(np.zeros((grid.height, grid.width, 3)))
            # texel-major, as the store keeps it: each view's values are written in place (two groups
            # are held: this one and the one being written, as budget.py counts)
            group = np.empty((grid.height * grid.width, len(views), len(dirs), 3), np.float32)
            for k, o in enumerate(views):
                ready = next(inputs)
                view = ready.view
                light = {"visibility": ready.visibility} if exact else {"shadow_maps": pre.shadow_maps}
                t = time.perf_counter()
                values = shade_view(view, dirs[o], dirs, grid.samples_per_texel, frame, **light, out=group[:, k])
                result.kernel_seconds += time.perf_counter() - t
                result.direct_seconds += time.perf_counter() - t + ready.prepare_seconds
                result.evaluations += int(view.valid.sum()) * len(dirs)
                if settings.bounces > 0:
                    t = time.perf_counter()
                    if ready.links is not None:
                        shade_indirect(ready.links, shading, grid.samples_per_texel, values)
                        result.links += ready.links.count
                    else:
                        result.links += pathtrace_view(tracer, scene, view, dirs[o], settings.links,
                                                       settings.bounces, visibility, grid.samples_per_texel,
                                                       _view_rng(settings, o), values)
                    result.indirect_seconds += time.perf_counter() - t + ready.link_seconds
                done += 1
                progress("shade", done, len(dirs))
            if stored is not None:
                group_done(stored[0], stored[1].result())
            stored = g, store(store_group, g, group, result, started)
            group = values = None
        if stored is not None:
            group_done(stored[0], stored[1].result())
    return network_seconds


def degenerate_result(scene, value_sum: np.ndarray, vmf: np.ndarray) -> list[str]:
    """Warnings for a bake that ran but shows nothing a user would want: a BTF that is zero
    everywhere, a VMF that never meets the geometry, a tile with no surface facing +Z. Values that
    are not finite are refused (InputError): such a BTF must not be published."""
    where = scene.source or "the tile"
    if not np.all(np.isfinite(value_sum)):
        raise InputError(f"{where}: the bake produced values that are not finite (NaN or infinite): nothing was "
                         "published")
    warnings = []
    if not (np.abs(scene.face_normals()[:, 2]) > VERTICAL_NZ).any():
        warnings.append(f"{where}: every face of the tile is vertical, none faces the surface normal +Z: is it "
                        "modelled in another up axis?")
    if not np.isfinite(vmf).any():
        warnings.append(f"{where}: the VMF is infinite everywhere: no texel sees the geometry in any direction")
    elif float(np.max(value_sum)) <= 0.0:
        warnings.append(f"{where}: the BTF is zero everywhere (black in every view and light): check the "
                        "materials' colours and the tile's orientation")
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
    from .compress.format import load_arrays

    started = time.perf_counter()
    meta, arrays = load_arrays(compressed, mmap=True)  # written a page of atlases at a time
    textures.mkdir()
    tex = write_compressed(textures, arrays, meta["view_components"], meta["light_components"], meta["encoding"],
                           pages)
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


def bake(stage_path: str, out: str | Path | None = None, settings: BakeSettings | None = None, *,
         prim_path: str | None = None, progress: Progress | None = None,
         compress: CompressSettings | None = CompressSettings(), bake_hash: str = "", resume: bool = False,
         shard: tuple[int, int] | None = None, merge: bool = False, compress_units=None) -> dict:
    """Bake the tile of `stage_path` into OUT.usda and its data folder OUT.btf/.

    The raw BTF is compressed with `compress` (usdbtf.compress) and then deleted unless
    settings.keep_raw; compress=None skips compression and keeps the raw store.

    The bake's units (view groups) are done in its work area (usdbtf.workarea). resume: continue
    the unfinished bake there, if it is one of the same inputs and settings, and keep the work
    area if this run fails too; otherwise a failure leaves nothing behind. shard (K, N): shade only
    the K-th of N slices of the view groups into the work area and publish nothing (`merge`
    publishes once every shard is done). merge: shade nothing; publish the work area's bake,
    refusing (InputError) if any shard is missing. compress_units: where the compression's passes
    over the raw store and its textures' pages are written (usdbtf.cluster.ClusterUnits, as
    compress_store's units and publish_compressed's pages; None: in this process).

    Returns a summary (paths, counts, timings in seconds, bytes; for a shard, what it did). The
    input is never written. bake_hash is recorded in the layer (usdbtf.scenes' cache key).
    """
    from .usd.read import check_stage_file, read_tile, split_prim_path

    settings = settings or BakeSettings()
    if not isinstance(settings, BakeSettings):
        raise UsageError(f"settings must be a usdbtf.settings.BakeSettings, got {type(settings).__name__}")
    if compress is not None and not isinstance(compress, CompressSettings):
        raise UsageError(f"compress must be a usdbtf.compress.settings.CompressSettings or None, got "
                         f"{type(compress).__name__}")
    progress = progress or _no_progress
    if prim_path is None:
        stage_path, prim_path = split_prim_path(str(stage_path))
    check_stage_file(stage_path)  # before default_output, which needs a file name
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
    job = {"bake_hash": bake_hash, "stage": str(Path(stage_path).resolve()), "prim": prim_path,
           "settings": settings.to_full_json(), "compress": compress.to_json() if compress else None,
           "view_groups": layout.view_groups}
    keep_work = resume or shard is not None or merge
    with area.locked(shared=shard is not None):
        try:
            return _bake_units(scene, stage_path, out, settings, compress, area, job, layout, shard=shard,
                               merge=merge, resume=keep_work, timings=timings, t0=t0, progress=progress,
                               compress_units=compress_units)
        except BaseException:
            if not keep_work:
                shutil.rmtree(work, ignore_errors=True)
            raise


def _bake_units(scene: TileScene, stage_path: str, out: Path, settings: BakeSettings, compress, area: WorkArea,
                job: dict, layout, *, shard, merge: bool, resume: bool, timings: dict, t0: float, progress,
                compress_units) -> dict:
    """bake() once its inputs are read and its lock held: the units not done yet, then (unless a
    shard) the publication of the whole."""
    from .usd.bake_layer import write_bake_layer

    work, final_dir = area.path, data_dir_for(out)
    w, h = settings.resolution
    n_dirs = len(settings.directions)
    done_before = area.open(job, resume=resume)
    mine = [g for g in shard_groups(shard, layout.view_groups) if g not in area.done_groups()]
    if merge and area.missing(layout.view_groups):
        raise InputError(_missing_shards(area, layout.view_groups, out))
    require_resources(work.parent, bake_footprint(settings, scene.triangle_count, layout, compress))
    pre, timings["precompute"], network_seconds = None, 0.0, 0.0
    timings["shade"] = 0.0
    shaded_now = []  # this run's view groups
    if mine or area.load_precompute() is None:
        tracer = PeriodicTracer(scene)
        t = time.perf_counter()
        pre = precompute(scene, tracer, settings, work / ".scratch", progress)
        timings["precompute"] = time.perf_counter() - t
        area.save_precompute(pre.vmf, {
            "primary_rays": pre.primary_rays, "trace_seconds": pre.trace_seconds,
            "network_seconds": pre.network_seconds, "network_points": len(pre.network) if pre.network else 0,
            "network_links": int((pre.network.link >= 0).sum()) if pre.network is not None else 0})
        writer = RawStoreWriter(area.raw, layout)

        def group_done(g: int, result: GroupResult) -> None:
            area.save_group(g, dataclasses.replace(result, shard=shard))
            shaded_now.append(result)

        t = time.perf_counter()
        network_seconds = shade(scene, tracer, settings, pre, writer, mine, group_done, progress,
                                views_done=sum(len(layout.view_range(g)) for g in area.done_groups()))
        timings["shade"] = time.perf_counter() - t
        del pre
        shutil.rmtree(work / ".scratch", ignore_errors=True)
    vmf, counters = area.load_precompute()
    if shard is not None:
        left = area.missing(layout.view_groups)
        shading = _shading_figures(shaded_now, network_seconds)
        timings.update(direct=shading["direct_seconds"], direct_kernel=shading["kernel_seconds"],
                       indirect=shading["indirect_seconds"],
                       network=counters["network_seconds"] if mine else 0.0, total=time.perf_counter() - t0)
        return {"output": str(out), "shard": list(shard), "view_groups": [mine[0], mine[-1]] if mine else [],
                "view_groups_done_before": done_before, "view_groups_left": len(left), "work": str(work),
                "seconds": {k: round(v, 3) for k, v in timings.items()}}
    missing = area.missing(layout.view_groups)
    if missing:  # a lost shard's groups, or a run cut short: nothing to publish yet
        raise InputError(_missing_shards(area, layout.view_groups, out))
    # Sums over the groups in group order, whichever process shaded each: the same bytes every way.
    results = [area.load_group(g) for g in range(layout.view_groups)]
    value_sum = np.zeros((h, w, 3))
    for r in results:
        value_sum += r.value_sum
    shading = _shading_figures(results, network_seconds)
    timings.update(network=counters["network_seconds"], direct=shading["direct_seconds"],
                   indirect=shading["indirect_seconds"])

    for warning in degenerate_result(scene, value_sum, vmf):
        log.warning(warning)
        scene.warnings.append(warning)
    t = time.perf_counter()
    RawStoreWriter(area.raw, layout).finish()
    dirs = settings.directions
    vmf_columns = vmf_atlas_columns(len(dirs), dirs.grid)
    write_vmf(work / VMF_FILE, vmf, vmf_columns)
    write_albedo(work / ALBEDO_FILE, mean_albedo(value_sum, dirs.vectors))
    del vmf
    write_seconds = time.perf_counter() - t
    compression, textures, keep_raw = {}, None, settings.keep_raw or compress is None
    if compress is not None:
        from .compress import compress_store

        t = time.perf_counter()
        # A compression cut short (killed) in this work area continues; textures it was publishing are redone.
        compression = compress_store(area.raw, work / COMPRESSED_WORK, compress, progress, compress_units, resume=True)
        shutil.rmtree(work / TEXTURES_DIR, ignore_errors=True)
        textures = publish_compressed(work / COMPRESSED_WORK, work / TEXTURES_DIR, compression,
                                      compress_units.pages if compress_units is not None else write_pages_here)
        timings["compress"] = time.perf_counter() - t
    raw_bytes = sum(f.stat().st_size for f in area.raw.iterdir())
    if not keep_raw:
        shutil.rmtree(area.raw)
    t = time.perf_counter()
    record = BakeRecord(
        directions=settings.directions.vectors, direction_grid=settings.directions.grid,
        resolution=settings.resolution, tile_origin=scene.origin, tile_size=scene.size,
        reference_height=scene.z_ref, tile_depth=scene.z_ref - scene.z_min, data_dir=final_dir.name,
        raw_store=RAW_DIR if keep_raw else "",
        vmf=VMF_FILE, vmf_columns=vmf_columns, albedo=ALBEDO_FILE, textures=textures, compression=compression,
        settings=settings.to_json(), source=str(Path(stage_path).resolve()), source_prim=scene.tile_path,
        bake_hash=job["bake_hash"], warnings=list(scene.warnings))
    area.strip()
    publish(work, final_dir, lambda: write_bake_layer(out, record))
    timings["write"] = write_seconds + time.perf_counter() - t  # the store and the layer, not compression
    timings["total"] = time.perf_counter() - t0
    return {
        "output": str(out), "data": str(final_dir), "source": str(stage_path), "tile": scene.tile_path,
        "triangles": scene.triangle_count, "tile_size_m": list(scene.size), "settings": settings.to_json(),
        "directions": n_dirs, "primary_rays": counters["primary_rays"], "evaluations": shading["evaluations"],
        "seconds": {k: round(v, 3) for k, v in timings.items()},
        "network_points": counters["network_points"], "network_links": counters["network_links"],
        "hit_links": shading["links"],
        "primary_rays_per_second": counters["primary_rays"] / max(counters["trace_seconds"], 1e-9),
        "evaluations_per_second": shading["evaluations"] / max(shading["direct_seconds"], 1e-9),
        "kernel_evaluations_per_second": shading["evaluations"] / max(shading["kernel_seconds"], 1e-9),
        "view_groups_resumed": done_before,
        "raw_bytes": raw_bytes, "raw_kept": keep_raw, "compression": compression,
        "vmf_bytes": (final_dir / VMF_FILE).stat().st_size,
        "peak_memory_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "warnings": scene.warnings,
    }


def _shading_figures(results: list[GroupResult], network_seconds: float) -> dict:
    """Totals over view groups' results, whichever runs shaded them: direct-light evaluations,
    links, and the seconds of work (GroupResult) of the direct light, its kernel, and the
    interreflections with this run's network radiance."""
    return {"evaluations": sum(r.evaluations for r in results), "links": sum(r.links for r in results),
            "direct_seconds": sum(r.direct_seconds for r in results),
            "kernel_seconds": sum(r.kernel_seconds for r in results),
            "indirect_seconds": network_seconds + sum(r.indirect_seconds for r in results)}


def merge(out: str | Path, *, progress: Progress | None = None, compress_units=None) -> dict:
    """Publish the bake into `out` whose shards (bake(..., shard=(K, N))) are all done: the stage,
    prim and settings are those the shards recorded in the work area; the tile is read again, and a
    change since the shards ran is refused. compress_units: as bake's. Returns bake()'s summary."""
    out = Path(out)
    area = WorkArea(out, data_dir_for(out))
    job = area.job() if area.path.is_dir() else None
    if job is None:
        raise InputError(f"{out}: no shards to merge (no work area {area.path}: bake with --shard K/N first, "
                         f"with -o {out})")
    compress = CompressSettings.from_json(job["compress"]) if job["compress"] is not None else None
    return bake(job["stage"], out, BakeSettings.from_full_json(job["settings"]), prim_path=job["prim"],
                progress=progress, compress=compress, merge=True, compress_units=compress_units)


def _missing_shards(area: WorkArea, groups: int, out: Path) -> str:
    """One line naming what is not done: the shards (K/N, from the shards that did run) or the
    view groups."""
    missing = area.missing(groups)
    shards = {r.shard for r in (area.load_group(g) for g in area.done_groups()) if r.shard}
    if len({n for _, n in shards}) == 1:
        n = next(iter(shards))[1]
        lost = sorted({k for k in range(1, n + 1) if set(shard_groups((k, n), groups)) & set(missing)})
        return (f"{out}: shard{'s' if len(lost) > 1 else ''} {', '.join(f'{k}/{n}' for k in lost)} of the bake "
                f"{'are' if len(lost) > 1 else 'is'} missing ({len(missing)} of {groups} view groups not shaded): "
                f"run usdbtf bake ... --shard K/{n} for {'them' if len(lost) > 1 else 'it'}, then merge")
    return (f"{out}: {len(missing)} of {groups} view groups are not shaded yet: run usdbtf bake ... --resume "
            f"(or the missing --shard K/N), then merge")


def compress_bake(layer: str | Path, settings: CompressSettings | None = None, *,
                  progress: Progress | None = None) -> dict:
    """Compress (again) the raw store of a bake made with keep_raw into its data folder's
    textures/, and record it in the bake layer. Returns the compression report. On failure the
    previous textures and layer stay as they were."""
    import dataclasses

    from .btf import open_btf
    from .compress import compress_store
    from .usd.bake_layer import write_bake_layer

    btf = open_btf(layer)
    raw = btf.raw  # InputError when the bake kept no raw store
    data = raw.path.parent
    if data != data_dir_for(btf.path).resolve() or is_cache_entry(btf.path):  # a scene's layer or cache
        raise InputError(f"{layer}: usdbtf compress rewrites the layer of a tile bake; this BTF belongs to a "
                         f"scene's bakes, so bake the scene again with the new settings")
    work = data / f".{TEXTURES_DIR}.tmp{os.getpid()}"
    shutil.rmtree(work, ignore_errors=True)
    try:
        work.mkdir()
        report = compress_store(raw.path, work / COMPRESSED_WORK, settings, progress)
        textures = publish_compressed(work / COMPRESSED_WORK, work / TEXTURES_DIR, report)
        names = lambda f: os.path.relpath(f, data)  # noqa: E731 - the layer's names are relative to data
        record = dataclasses.replace(
            btf.record, data_dir=data.name, raw_store=names(btf.record.raw_store), vmf=names(btf.record.vmf),
            albedo=names(btf.record.albedo), textures=textures, compression=report,
            format_version=BAKE_FORMAT_VERSION,  # the textures are written in today's format
            bake_hash="")  # the hash covered the old compression settings: no cache may take this for it
        publish(work / TEXTURES_DIR, data / TEXTURES_DIR, lambda: write_bake_layer(btf.path, record))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report


def rate_distortion(layer: str | Path, png: str | Path, points: list[tuple[str, CompressSettings]], *,
                    progress: Progress | None = None) -> list[dict]:
    """Compress a kept raw store at each of points ((label, settings), for example one per error
    target or per beta), plot error and slice FLIP against ratio to png, and return the rows. The
    bake itself is not changed."""
    from .btf import open_btf
    from .compress import compress_store
    from .compress.plot import write_rate_distortion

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
        rows.append({"label": label, "settings": settings.to_json(), "ratio": r["ratio"], "rmse": r["rmse"],
                     "relative_rmse": r["relative_rmse"], "normalised_rmse": r["normalised_rmse"],
                     "target_met": r["target_met"], "flip_mean": r["slice_flip"]["mean"],
                     "flip_p95": r["slice_flip"]["p95"], "rank_mean": r["ranks"]["mean"],
                     "rank_max": r["ranks"]["max"], "compressed_bytes": r["compressed_bytes"],
                     "seconds": r["seconds"]["total"]})
    write_rate_distortion(rows, png, btf.path.name)
    return rows


__all__ = ["bake", "precompute", "shade", "default_output", "data_dir_for", "compress_bake", "rate_distortion"]
