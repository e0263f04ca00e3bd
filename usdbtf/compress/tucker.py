"""The default compression of a relative error target: a Tucker transform ("tucker-sqrt").

Every texel's level-normalised matrix A'_t (views x RGB lights, of the BTF's square roots) is
written in one view basis U and one light basis W shared by the whole BTF, the leading
eigenvectors of its two second-moment matrices sum_t A'_t A'_t^T and sum_t A'_t^T A'_t:

    A'_t ~ U D_t W^T,   D_t = U^T A'_t W   (Kv x Kl, the texel's core)

and each core is quantised with one step q for the whole BTF, which the textures' entropy coder
turns into bytes (most coefficients round to 0). Both bases are orthonormal, so every error is
known exactly on the cores, without decoding: dropping components costs ||A'||^2 - sum ||D_t||^2,
and quantising costs sum (D_t - q round(D_t / q))^2. The step is the largest that fits what the
truncation left of the target.

Against the per-texel NMF and PCA (nmf_pca.py), measured on the braid at 16x32 directions
(docs/COMPRESSION.md): at 16x32 directions a texel needs rank 120 to 140 for a 1 % error, which
the NMF does not reach, while the shared bases and a per-texel core hold that error at about
twice the ratio of a per-texel SVD coded the same way.

In the compressed form (format.py) slot a's view factor is view basis column a (U / the view
gains) and its light coefficients are row a of the core (q round(D_t / q) / the texel's gain; its
light basis is W q / the light gains), so a stored coefficient is an integer times a power of two.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np
from numba import njit, prange

from usdbtf.compress.blocks import PIECE
from usdbtf.compress.checkpoint import Checkpoint, fold_blocks, texels
from usdbtf.compress.entropy import entropy_bits, quantising_pays
from usdbtf.compress.quantise import stored_value
from usdbtf.compress.report import finish
from usdbtf.compress.visual import SliceSearch, visual_step
from usdbtf.core.compress_settings import CompressSettings
from usdbtf.formats.compressed import FILES, TUCKER, offsets, read_texel_matrices
from usdbtf.formats.store import RawStore, release_pages

# Of the squared-error target, the share that the dropped basis components may take (split evenly
# between the view and the light basis); quantisation takes the rest.
TRUNCATION_SHARE = 0.1
# Stored coefficients are integers up to this size (the integer textures' range, textures.py).
INTEGER_LIMIT = 32767
# Bisection steps of the quantisation step search (each one pass over the cores).
STEP_SEARCH = 24
# The step search's sample of texels, the factor its answer is bracketed by, and how close the
# exact bisections within that bracket come to the step (from a bracket of 1.1 ** 2: 6 passes).
STEP_SAMPLE = 128
STEP_BRACKET = 1.1
STEP_PRECISION = 1.003
# Texels of cores read at once when scanning them.
CORE_CHUNK = 256
# Core coefficients whose entropy decides whether quantising pays (_quantising_pays).
PAYS_SAMPLE = 512


def _moments_piece(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m, n, 3L) float32 -> sum_t A_t A_t^T (n, n) and sum_t A_t^T A_t (3L, 3L), float64."""
    m, n, cols = a.shape
    rows = a.reshape(m * n, cols)
    views = np.ascontiguousarray(a.transpose(1, 0, 2)).reshape(n, m * cols)
    return (views @ views.T).astype(np.float64), (rows.T @ rows).astype(np.float64)


# -- The units of the passes over the raw store --------------------------------------------------
# Each is a function of (store, rect, pool, *shared) for one block of texels: a pure function of
# the raw store and its arguments, so that a runner may hand the blocks to any process (a Dask
# worker: usdbtf.pipeline.cluster) and the parent reduces the results in block order, the same bytes every way.


def read_block(store: RawStore, rect, levels) -> np.ndarray:
    """The block's level-normalised square roots, texel matrices (m, n, 3L) float32."""
    return read_texel_matrices(store, rect, TUCKER, (levels.texels(rect), levels.view, levels.cols))


def block_moments(store: RawStore, rect, pool, levels) -> tuple[np.ndarray, np.ndarray]:
    """Pass 1: the block's share of sum_t A_t A_t^T and sum_t A_t^T A_t (float64), its pieces summed
    in order."""
    a = read_block(store, rect, levels)
    mv = ml = None
    for pv, pl in pool.map(_moments_piece, [a[s : s + PIECE] for s in range(0, len(a), PIECE)]):
        if mv is None:
            mv, ml = pv, pl
        else:
            mv += pv
            ml += pl
    return mv, ml


def block_cores(store: RawStore, rect, pool, levels, basis_v: np.ndarray, basis_l: np.ndarray) -> np.ndarray:
    """Pass 2: the block's cores U^T A'_t W, (m, Kv, Kl) float32."""
    a = read_block(store, rect, levels)
    return np.concatenate(
        list(pool.map(lambda s: basis_v.T @ (a[s] @ basis_l), [slice(s, s + PIECE) for s in range(0, len(a), PIECE)]))
    )


def block_error(
    store: RawStore, rect, pool, out_dir: Path, counts, view_basis: np.ndarray, light_rows: np.ndarray
) -> float:
    """Pass 3: the squared error, in the BTF's units, of the block's texels decoded from out_dir's
    stored coefficients and the bases (view_basis (n, K); light_rows (3L, P): the light basis by
    column) against the raw store."""
    p = light_rows.shape[1]
    coeffs = np.load(out_dir / FILES["light_coeffs"], mmap_mode="r")
    off = offsets(np.asarray(counts))
    iv0, iv1, iu0, iu1 = rect
    raw = read_texel_matrices(store, rect, "linear")
    m = len(raw)
    flat = np.asarray(coeffs[iv0:iv1, iu0:iu1]).reshape(m, -1)
    dense = np.zeros((m, len(counts), p), np.float32)
    for j, c in enumerate(counts):
        dense[:, j, :c] = flat[:, off[j] : off[j] + c]
    return sum(
        pool.map(
            lambda s: _error_piece(raw[s], dense[s], view_basis, light_rows),
            [slice(s, s + PIECE) for s in range(0, m, PIECE)],
        )
    )


def run_here(unit: Callable, store: RawStore, pool, blocks, *shared):
    """The runner of an in-process compression: the units one block after another on this process's
    thread pool, their results in block order."""
    return (unit(store, rect, pool, *shared) for rect in blocks)


def leading_basis(moments: np.ndarray, tail_budget: float) -> tuple[np.ndarray, float]:
    """The fewest leading eigenvectors of a second-moment matrix whose dropped eigenvalues sum to
    at most tail_budget: (basis (d, k) float32, that sum)."""
    lam, vec = np.linalg.eigh(moments)
    lam, vec = np.maximum(lam[::-1], 0.0), vec[:, ::-1]
    tail = np.concatenate([np.cumsum(lam[::-1])[::-1], [0.0]])  # tail[k]: the error of keeping k
    k = int(np.argmax(tail <= tail_budget))
    return np.ascontiguousarray(vec[:, :k], np.float32), float(tail[k])


def _quantisation_error(cores: np.ndarray, step: float) -> float:
    """sum over cores of (d - step round(d / step))^2, in float64; a chunk of texels at a time, whose
    pages of the memory-mapped cores are then released."""
    total = 0.0
    for start in range(0, len(cores), CORE_CHUNK):
        total += _chunk_quantisation_error(cores[start : start + CORE_CHUNK], step)
        release_pages(cores)
    return total


@njit(parallel=True, cache=True, nogil=True)
def _chunk_quantisation_error(cores, step):
    """sum over cores of (d - step round(d / step))^2, in float64."""
    m = cores.shape[0]
    per = np.zeros(m)
    for t in prange(m):
        acc = 0.0
        c = cores[t].ravel()
        for x in c:
            e = x - step * np.round(x / step)
            acc += e * e
        per[t] = acc
    return per.sum()


def _last_used(used: np.ndarray) -> np.ndarray:
    """(r, c) bool -> (r,) per row, 1 + the index of its last True (0 for none)."""
    if used.shape[1] == 0:
        return np.zeros(len(used), np.int64)
    return np.where(used.any(axis=1), used.shape[1] - np.argmax(used[:, ::-1], axis=1), 0)


@njit(parallel=True, cache=True, nogil=True)
def _mark_used(cores, step, used):
    """used[j, k] |= some texel of cores (m, Kv, Kl) stores a coefficient other than 0 there."""
    m, kv, kl = cores.shape
    for j in prange(kv):
        for t in range(m):
            for k in range(kl):
                if not used[j, k] and stored_value(cores[t, j, k], step) != 0:
                    used[j, k] = True


@njit(parallel=True, cache=True, nogil=True)
def _stored_maps(cores, step, counts, off, gains, out, ranks):
    """Texel t's stored light coefficients into out[t] (m, sum counts): slot j's first counts[j]
    stored core values over the texel's gain (a power of two: exact); ranks[t], 1 + its last slot
    with a coefficient other than 0."""
    for t in prange(cores.shape[0]):
        rank = 0
        for j in range(len(counts)):
            for k in range(counts[j]):
                q = stored_value(cores[t, j, k], step)
                out[t, off[j] + k] = q / gains[t]
                if q != 0:
                    rank = j + 1
        ranks[t] = rank


def _quantising_pays(cores: np.ndarray, step: float) -> bool:
    """Whether the step lowers the order-0 entropy of the leading core coefficients (those of the
    first slot, PAYS_SAMPLE at most) by QUANTISE_MIN_GAIN against the values unquantised. Copied a
    chunk of texels at a time, their pages then released: a slice of every texel at once made
    the whole memory-mapped file resident (read-ahead)."""
    sample = []
    for start in range(0, len(cores), CORE_CHUNK):
        chunk = cores[start : start + CORE_CHUNK]
        sample.append(np.array(chunk.reshape(len(chunk), -1)[:, :PAYS_SAMPLE]))
        release_pages(cores)
    sample = np.concatenate(sample)
    return quantising_pays(entropy_bits(sample), entropy_bits(np.round(sample / step)))


def _bisect(fits: Callable[[float], bool], lo: float, hi: float, steps: int) -> float:
    """The largest step found in [lo, hi] by `steps` bisections in log space, given fits(lo)."""
    for _ in range(steps):
        mid = float(np.sqrt(lo * hi))
        if fits(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _step_range(cores: np.ndarray) -> tuple[float, float]:
    """The steps worth trying on cores (T, Kv, Kl): from what keeps every integer within
    INTEGER_LIMIT to twice the largest coefficient (every one rounds to 0); (0, 0) for zero cores."""
    peak = 0.0
    for start in range(0, len(cores), CORE_CHUNK):
        peak = max(peak, float(np.abs(cores[start : start + CORE_CHUNK]).max(initial=0.0)))
        release_pages(cores)
    return peak / INTEGER_LIMIT, 2 * peak


def _estimated_step(cores: np.ndarray, budget: float, floor: float, ceiling: float) -> float:
    """The largest step whose quantisation error fits budget on an evenly spaced sample of
    STEP_SAMPLE texels, the error scaled to all of them."""
    stride = max(1, len(cores) // STEP_SAMPLE)
    sample = np.array(cores[::stride])
    release_pages(cores)
    scale = len(cores) / len(sample)
    return _bisect(lambda q: _chunk_quantisation_error(sample, q) * scale <= budget, floor, ceiling, STEP_SEARCH)


def quantisation_step(cores: np.ndarray, budget: float) -> float:
    """The largest step whose quantisation error over cores (T, Kv, Kl) fits budget (squared); at
    least what keeps every integer within INTEGER_LIMIT. Each full pass reads every core, so the
    search runs on an evenly spaced sample of STEP_SAMPLE texels first (its error, scaled, is an
    estimate) and then needs only a bracket of its answer and a few exact passes within it."""
    floor, ceiling = _step_range(cores)
    if ceiling == 0.0:
        return 0.0

    def fits(step: float) -> bool:
        return _quantisation_error(cores, step) <= budget

    if not fits(floor):
        return floor  # the target is out of reach of the integer range: the finest step it allows
    if len(cores) // STEP_SAMPLE <= 1:  # the sample would be every texel: bisect exactly
        return _bisect(fits, floor, ceiling, STEP_SEARCH)
    estimate = _estimated_step(cores, budget, floor, ceiling)
    lo, hi = max(estimate / STEP_BRACKET, floor), min(estimate * STEP_BRACKET, ceiling)
    factor = STEP_BRACKET
    while lo > floor and not fits(lo):  # a poor estimate: widen the bracket down, faster each time
        factor *= factor
        lo, hi = max(lo / factor, floor), lo
    factor = STEP_BRACKET
    while hi < ceiling and fits(hi):  # or up
        factor *= factor
        lo, hi = hi, min(hi * factor, ceiling)
    return _bisect(fits, lo, hi, max(0, int(np.ceil(np.log2(np.log(hi / lo) / np.log(STEP_PRECISION))))))


def _visual_step(store: RawStore, cores: np.ndarray, blocks, basis_v, basis_l, levels, budget, limits):
    """The visual target's step (visual.py): the coarsest whose slices keep within limits, the
    search starting from the (estimated) step of the RMSE budget. Returns (step, the search's
    figures)."""
    floor, ceiling = _step_range(cores)
    if ceiling == 0.0:
        return 0.0, None
    w = store.layout.width
    order = np.concatenate([(np.arange(r[0], r[1])[:, None] * w + np.arange(r[2], r[3])).ravel() for r in blocks])
    search = SliceSearch(store, cores, order, basis_v, basis_l, levels)
    step, flip = visual_step(search.flip, _estimated_step(cores, budget, floor, ceiling), floor, ceiling, limits)
    return step, {
        "pairs": search.pairs,
        "exposure": search.exposure,
        "mean": flip[0],
        "p95": flip[1],
        "passes": search.passes,
    }


def compress(
    store: RawStore,
    out_dir: Path,
    blocks,
    levels,
    target_sq_share: float,
    pool,
    units: Callable,
    texels_done: Callable[[int], None],
    timings: dict,
    checkpoint: Checkpoint,
    visual: tuple[float, float] | None = None,
) -> dict:
    """Compress the raw store's level-normalised square roots into out_dir's arrays; the passes over
    the raw store run as units (block_moments, block_cores) on units(unit, store, pool, blocks,
    *shared) (run_here, or a cluster's runner), and continue from what checkpoint saved (its
    folder holds the cores). target_sq_share: the target as a share of the normalised BTF's
    squared sum (max_relative_rmse^2); visual: the visual target's (mean, p95) slice FLIP, which
    then decides the step (the target's RMSE still decides the bases). Returns the figures the report needs."""
    written = checkpoint.get("written")
    if written is not None:  # the stored arrays are all in out_dir
        texels_done(2 * sum(texels(r) for r in blocks))
        return {**written["figures"], "ranks": checkpoint.array("written", "ranks")}
    lay = store.layout
    h, w, n, l = lay.height, lay.width, lay.views, lay.lights
    cols = 3 * l
    # -- 1. the two second-moment matrices, the blocks' shares summed in block order ----------------
    t = time.perf_counter()

    def add_moments(state: dict, b: int, result) -> None:
        state["v"] += result[0]
        state["l"] += result[1]

    moments = fold_blocks(
        checkpoint,
        "moments",
        blocks,
        lambda todo: units(block_moments, store, pool, todo, levels),
        add_moments,
        {"v": np.zeros((n, n)), "l": np.zeros((cols, cols))},
        texels_done,
    )
    normalised_sq = float(np.trace(moments["v"]))
    target_sq = target_sq_share * normalised_sq
    basis_v, tail_v = leading_basis(moments["v"], TRUNCATION_SHARE / 2 * target_sq)
    basis_l, tail_l = leading_basis(moments["l"], TRUNCATION_SHARE / 2 * target_sq)
    kv, kl = basis_v.shape[1], basis_l.shape[1]
    moments = None
    timings["moments"] = time.perf_counter() - t

    # -- 2. the cores, into the checkpoint's folder ---------------------------------------------------
    t = time.perf_counter()
    path = checkpoint.folder / "cores.npy"
    if not path.is_file():  # what was saved of the cores and their step is of cores no longer there
        checkpoint.passes.pop("cores", None)
        checkpoint.passes.pop("step", None)
    cores = np.lib.format.open_memmap(path, "r+" if checkpoint.get("cores") else "w+", np.float32, (h * w, kv, kl))
    starts = np.cumsum([0] + [texels(r) for r in blocks])

    def put_cores(state: dict, b: int, block: np.ndarray) -> None:
        state["core_sq"] += float(np.einsum("i,i->", block.ravel(), block.ravel(), dtype=np.float64))
        cores[starts[b] : starts[b + 1]] = block
        release_pages(cores)

    core_sq = fold_blocks(
        checkpoint,
        "cores",
        blocks,
        lambda todo: units(block_cores, store, pool, todo, levels, basis_v, basis_l),
        put_cores,
        {"core_sq": 0.0},
        texels_done,
        cores.flush,
    )["core_sq"]
    truncation_sq = max(normalised_sq - core_sq, 0.0)
    timings["cores"] = time.perf_counter() - t

    # -- 3. one quantisation step, the largest within what the truncation left ------------------------
    t = time.perf_counter()
    values = np.asarray(cores)  # a plain array over the memory map, for the compiled kernel
    saved_step = checkpoint.get("step")
    if saved_step is not None:
        step, quantisation_sq, search = saved_step["step"], saved_step["quantisation_sq"], saved_step.get("search")
    else:
        budget = max(target_sq - truncation_sq, 0.0)
        search = None
        if visual is None:
            step = quantisation_step(values, budget)
        else:
            step, search = _visual_step(store, values, blocks, basis_v, basis_l, levels, budget, visual)
        if step > 0 and not _quantising_pays(values, step):
            step, search = 0.0, None  # simple data (a flat plane): quantising would spend the budget and save nothing
        quantisation_sq = float(_quantisation_error(values, step)) if step > 0 else 0.0
        checkpoint.save("step", step=step, quantisation_sq=quantisation_sq, search=search)
    timings["step"] = time.perf_counter() - t

    # -- 4. the stored arrays: slot a = view component a ------------------------------------------------
    t = time.perf_counter()
    used = np.zeros((kv, kl), np.bool_)  # positions where some texel's stored core is not 0
    for start in range(0, h * w, CORE_CHUNK):
        _mark_used(values[start : start + CORE_CHUNK], step, used)
        release_pages(cores)
    # each slot keeps the light components up to its last one in use (a prefix)
    counts = _last_used(used)
    slots = int(np.flatnonzero(counts)[-1]) + 1 if counts.any() else 0
    counts = counts[:slots]
    coeffs = np.lib.format.open_memmap(out_dir / FILES["light_coeffs"], "w+", np.float32, (h, w, int(counts.sum())))
    ranks = np.zeros((h, w), np.int64)  # per texel, the slots up to its last one with a coefficient
    off = offsets(counts)
    start = 0
    for rect in blocks:
        iv0, iv1, iu0, iu1 = rect
        m = (iv1 - iv0) * (iu1 - iu0)
        maps, block_ranks = np.empty((m, int(off[-1])), np.float32), np.empty(m, np.int64)
        _stored_maps(values[start : start + m], step, counts, off, levels.texels(rect), maps, block_ranks)
        coeffs[iv0:iv1, iu0:iu1] = maps.reshape(iv1 - iv0, iu1 - iu0, -1)
        ranks[iv0:iv1, iu0:iu1] = block_ranks.reshape(iv1 - iv0, iu1 - iu0)
        release_pages(cores)
        release_pages(coeffs)
        start += m
    coeffs.flush()
    coeffs = cores = None  # the memory maps dropped, their pages with them
    values = None
    np.save(out_dir / FILES["view_coeffs"], np.zeros((h, w, 0), np.float32))
    pl = int(counts.max(initial=0))
    np.save(out_dir / FILES["view_basis"], np.ascontiguousarray(basis_v[:, :slots] / levels.view[:, None]))
    # light basis vectors are indexed [c * lights + i]: stored as (lights, P, RGB), the step folded in
    light_basis = (
        (basis_l[:, :pl] * np.float32(step or 1.0) / levels.cols[:, None]).reshape(3, l, pl).transpose(1, 2, 0)
    )
    np.save(out_dir / FILES["light_basis"], np.ascontiguousarray(light_basis, np.float32))
    figures = {
        "normalised_sq": normalised_sq,
        "target_sq": target_sq,
        "error_sq": truncation_sq + quantisation_sq,
        "truncation_sq": truncation_sq,
        "components": [kv, kl],
        "slots": slots,
        "light_components": counts.tolist(),
        "step": step,
        "visual_search": search,
    }
    checkpoint.save("written", {"ranks": ranks}, figures=figures)
    path.unlink()
    timings["write"] = time.perf_counter() - t
    return {**figures, "ranks": ranks}


def _visual_met(search: dict | None, limits: tuple[float, float]) -> bool:
    """Whether the visual search's slices at the chosen step are within limits (no search: the
    step is 0, the cores exact)."""
    return search is None or (search["mean"] <= limits[0] and search["p95"] <= limits[1])


def _error_piece(raw: np.ndarray, coeffs: np.ndarray, view_basis: np.ndarray, light_rows: np.ndarray) -> float:
    """Squared error, in the BTF's units, of decoded texels (coeffs (m, K, P)) against raw (m, n, 3L)."""
    d = view_basis @ coeffs @ light_rows.T  # (m, n, 3L): the square roots
    np.square(d, out=d)
    np.subtract(raw, d, out=d)
    flat = d.reshape(-1)
    return float(np.einsum("i,i->", flat, flat, dtype=np.float64))


def raw_error(
    store: RawStore,
    blocks,
    out_dir: Path,
    counts,
    pool,
    units: Callable,
    texels_done: Callable[[int], None],
    checkpoint: Checkpoint,
) -> float:
    """The squared error of the stored arrays' decoded BTF against the raw store, in its units: the
    blocks' errors (block_error, on units) summed in block order."""
    view_basis = np.load(out_dir / FILES["view_basis"])
    light_basis = np.load(out_dir / FILES["light_basis"])  # (L, P, 3)
    l, p, _ = light_basis.shape
    light_rows = np.ascontiguousarray(light_basis.transpose(2, 0, 1).reshape(3 * l, p))

    def add(state: dict, b: int, block_sq: float) -> None:
        state["sq"] += block_sq

    return fold_blocks(
        checkpoint,
        "error",
        blocks,
        lambda todo: units(block_error, store, pool, todo, out_dir, list(counts), view_basis, light_rows),
        add,
        {"sq": 0.0},
        texels_done,
    )["sq"]


def compress_store(
    store: RawStore,
    out_dir: Path,
    settings: CompressSettings,
    blocks,
    levels,
    pool,
    units: Callable | None,
    steps,
    timings: dict,
    t_start: float,
    checkpoint: Checkpoint,
    passes: int,
) -> dict:
    """The Tucker transform of the raw store into out_dir's arrays and manifest (compress, then the
    error against the raw values); returns the report."""
    units = units or run_here
    done = steps.texels_done
    visual = settings.slice_flip_limits if settings.visual else None
    figures = compress(
        store, out_dir, blocks, levels, settings.target**2, pool, units, done, timings, checkpoint, visual
    )
    t = time.perf_counter()
    sq_raw = raw_error(store, blocks, out_dir, figures["light_components"], pool, units, done, checkpoint)
    timings["error"] = time.perf_counter() - t
    lay = store.layout
    peak_block = max((r[1] - r[0]) * (r[3] - r[2]) for r in blocks) * lay.views * lay.lights * 3 * 4  # float32
    return _report(
        store, out_dir, settings, figures, sq_raw, levels.raw_sq, timings, t_start, peak_block, len(blocks), passes
    )


def _report(
    store: RawStore,
    out_dir: Path,
    settings: CompressSettings,
    figures: dict,
    sq_raw: float,
    raw_sq: float,
    timings: dict,
    t_start: float,
    peak_block: int,
    blocks: int,
    passes: int,
) -> dict:
    """The report of a Tucker compression (tucker.py), with the keys of the NMF's where they apply:
    a texel's "rank" is the slots (view components) up to the last its core uses."""
    lay = store.layout
    values = lay.height * lay.width * lay.views * lay.lights * 3
    timings["total"] = time.perf_counter() - t_start
    slots, counts, ranks = figures["slots"], figures["light_components"], figures["ranks"]
    sq, normalised_sq = figures["error_sq"], figures["normalised_sq"]
    report = {
        "settings": settings.to_json(),
        "raw_bytes": values * 4,
        "error_target": "visual" if settings.visual else "relative",
        "max_relative_rmse": settings.relative_rmse,  # a visual target's bases are of the default's
        "max_rmse": None,
        "max_slice_flip": list(settings.slice_flip_limits) if settings.visual else None,
        "visual_search": figures["visual_search"],
        "rank_rule": "tucker",
        "value_encoding": TUCKER,
        "rmse": float(np.sqrt(sq_raw / values)),
        "relative_rmse": float(np.sqrt(sq_raw / raw_sq)) if raw_sq > 0 else 0.0,
        "normalised_rmse": float(np.sqrt(sq / normalised_sq)) if normalised_sq > 0 else 0.0,
        "truncation_error": float(np.sqrt(figures["truncation_sq"] / normalised_sq)) if normalised_sq > 0 else 0.0,
        "target_met": _visual_met(figures["visual_search"], settings.slice_flip_limits)
        if settings.visual
        else bool(sq <= figures["target_sq"] * (1 + 1e-9)),
        "basis_components": list(figures["components"]),
        "ranks": {
            "mean": float(ranks.mean()),
            "max": int(ranks.max(initial=0)),
            "histogram": {str(k): int(c) for k, c in enumerate(np.bincount(ranks.ravel())) if c},
        },
        "slots": slots,
        "view_components": [0] * slots,
        "light_components": counts,
        "coefficients_per_texel": int(sum(counts)),
        "coefficient_dtypes": ["float32", "float32"],
        "basis_dtype": "float32",
        "quantisation_step": figures["step"],
        "passes": passes,  # over the raw store: (levels,) moments, cores, the error
        "peak_block_bytes": int(peak_block),
        "blocks": blocks,
        "seconds": {key: round(v, 3) for key, v in timings.items()},
    }
    return finish(store, out_dir, report, settings, [0] * slots, counts, TUCKER)
