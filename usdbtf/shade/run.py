"""The shade stage's driver: direct light and interreflections for every (view, light) pair of some
view groups, written to the raw store a view group at a time (paper 3.2.2)."""

from __future__ import annotations

import contextlib
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from usdbtf.core.network import network_rng
from usdbtf.core.precomputed import Precomputed, SampleGrid
from usdbtf.core.progress import Progress, no_progress
from usdbtf.core.sampling import cosine_directions
from usdbtf.core.scene import TileScene
from usdbtf.core.settings import BakeSettings
from usdbtf.core.trace import PeriodicTracer
from usdbtf.formats.store import RawStoreWriter
from usdbtf.shade.direct import ViewSamples, exact_visibility, light_strata, prepare_view, shade_view
from usdbtf.shade.indirect import LightVisibility, ViewLinks, link_view, network_shading, shade_indirect
from usdbtf.shade.pathtrace import pathtrace_view
from usdbtf.shade.visibility import MapFrame


@dataclass
class GroupResult:
    """What shading one view group gives besides its raw values."""

    value_sum: np.ndarray  # (H, W, 3) float64: the group's BTF values summed per texel
    evaluations: int = 0
    links: int = 0
    # Seconds: the group's wall time, and the work of its parts, each timed on the thread that did
    # it. A view is prepared (hit points, exact shadow rays, links) beside the kernels of the view
    # before it, so the parts may add up to more than the wall time.
    seconds: float = 0.0  # shading the group, all of it
    direct_seconds: float = 0.0  # direct light: view preparation, exact shadow rays, the kernel
    kernel_seconds: float = 0.0  # of which in the direct-light kernel
    indirect_seconds: float = 0.0  # interreflections: links and the gathering kernel (or path tracing)
    shard: tuple[int, int] | None = None  # the shard that shaded it


def map_frame(grid: SampleGrid) -> MapFrame:
    """Shadow maps share the sample grid: one cell per primary sample (paper: 384^2 for 64^2 x 6^2)."""
    rows, cols = grid.map_shape
    return MapFrame(grid.origin[0], grid.origin[1], grid.cell_size[0], grid.cell_size[1], grid.z_ref, cols, rows)


@dataclass
class _ViewInputs:
    view: ViewSamples
    visibility: np.ndarray | None  # (D, N) exact light visibility, with --shadows exact
    links: ViewLinks | None  # with the network
    prepare_seconds: float  # the view's hit points and exact shadow rays
    link_seconds: float


def view_rng(settings: BakeSettings, o: int) -> np.random.Generator:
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


def shade(
    scene: TileScene,
    tracer: PeriodicTracer,
    settings: BakeSettings,
    pre: Precomputed,
    writer: RawStoreWriter,
    groups,
    group_done: Callable[[int, GroupResult], None],
    progress: Progress = no_progress,
    views_done: int = 0,
) -> float:
    """Direct light and interreflections for every (view, light) pair of the view groups `groups`,
    written to the raw store one view group at a time; group_done(g, result) after each.
    Returns the seconds spent on the network's radiance (once per run)."""
    grid = pre.grid
    dirs = settings.directions.vectors
    lay = writer.layout
    face_normals = scene.face_normals()
    frame = map_frame(grid)
    strata = light_strata(settings.directions, grid.samples_per_texel, settings.light_footprint)
    visibility = (
        LightVisibility(dirs, frame, shadow_maps=pre.shadow_maps)
        if settings.shadows == "vsm"
        else LightVisibility(dirs, frame, tracer=tracer)
    )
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
        view = prepare_view(
            scene,
            face_normals,
            np.asarray(pre.hit_tri[o]),
            np.asarray(pre.hit_b1[o]),
            np.asarray(pre.hit_b2[o]),
            dirs[o],
        )
        visibility_rays = exact_visibility(tracer, view, dirs) if exact else None
        links, prepared = None, time.perf_counter()
        if linked:
            links = link_view(
                tracer, pre.network, view, dirs[o], settings.links, view_rng(settings, o), settings.bounces
            )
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
    with (
        contextlib.closing(_one_ahead(view_inputs, [o for views in group_views for o in views])) as inputs,
        _store_thread() as store,
    ):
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
                values = shade_view(
                    view, dirs[o], dirs, grid.samples_per_texel, frame, **light, strata=strata, out=group[:, k]
                )
                result.kernel_seconds += time.perf_counter() - t
                result.direct_seconds += time.perf_counter() - t + ready.prepare_seconds
                result.evaluations += int(view.valid.sum()) * len(dirs)
                if settings.bounces > 0:
                    t = time.perf_counter()
                    if ready.links is not None:
                        shade_indirect(ready.links, shading, grid.samples_per_texel, values)
                        result.links += ready.links.count
                    else:
                        result.links += pathtrace_view(
                            tracer,
                            scene,
                            view,
                            dirs[o],
                            settings.links,
                            settings.bounces,
                            visibility,
                            grid.samples_per_texel,
                            view_rng(settings, o),
                            values,
                        )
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
