"""compress_store: raw store -> compressed BTF, streaming blocks of texels (paper 3.4).

1. factor: each block of texels is read from the raw store (all views x lights x RGB), each texel
   factored by NMF with the rank of eq. 3 (nmf.py); its factors go to a scratch file and into the
   second-moment matrices of the view and light factor sets (pca.py).
2. PCA: one total-error target, settings.max_rmse. The NMF's squared error is known exactly after
   pass 1; the PCA may add what is left, max_rmse^2 - nmf_rmse^2 per BTF value. Bases come from the
   moments, the first-order energy of every coefficient of every slot from the scratch factors;
   the greedy allocation's budget is then searched so that the truncation's error measured on the
   factors (||F^T G - Fd^T Gd||^2, clamping and float16 rounding included) fits TRUNCATION_SHARE
   of the PCA's target, and then the quantisation step of the kept coefficients so that the whole
   PCA error just fits.
3. encode: each block's factors are projected onto the bases and written into the coefficient
   maps (float16); the block is read from the raw store again and compared with its decoded values,
   which gives the exact RMSE of the result. The raw values add a cross term between the NMF
   residual and the PCA error, so the factors' target is calibrated by what a pass measured and
   the maps encoded again (at most MAX_ENCODES passes, plus one to write back the best): the
   result is the smallest plan tried whose measured RMSE is within max_rmse.

Memory is bounded by the block budget (a block's raw values, its float64 Gram matrices and the
working copies of one piece per thread), whatever the resolution.
"""

from __future__ import annotations

import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..store import RawStore
from . import nmf
from .format import FILES, CompressedBTF, to_flat, write_manifest
from .pca import Moments, allocate, components_for_tail
from .quality import slice_flip
from .settings import CompressSettings

Progress = Callable[[str, int, int], None]

# Texels per task handed to a thread (small enough to balance 2 threads over a block).
PIECE = 4
# Share of the PCA error budget that the components past the per-set cut-off may take.
TAIL_SHARE = 0.05
# When the NMF alone misses the target, the PCA may add this fraction of the NMF's RMS error (in
# quadrature: the result is within 12 % of the NMF's error) instead of keeping every component.
UNREACHABLE_SHARE = 0.5
# With --max-rmse 0 (lossless) the target is met when the round trip is exact up to float32
# arithmetic: an RMSE this far below the BTF's RMS value.
LOSSLESS_RELATIVE_RMSE = 1e-5
# Coefficient maps are stored as float16 when the PCA has an error budget: its rounding (2^-11
# relative) is counted in that budget like any truncation, and halves the files
# (docs/COMPRESSION.md). Without a budget they stay float32 (exact round trip); the light maps fall
# back to float32 if a light factor's norm (the bound of its coefficients) nears float16's maximum.
COEFF_DTYPE = np.float16
COEFF_MAX = 6.0e4
# Budget search on the factors: at most this many allocations tried, stopping once the PCA error is
# within PCA_SEARCH_TOL of its budget from below (or the bracket is that narrow).
PCA_SEARCH_STEPS = 12
PCA_SEARCH_TOL = 0.03
# Of the PCA's squared-error target, the share that truncation (the components each slot keeps)
# may take; quantising the kept coefficients takes the rest. The coefficients are rounded to
# power-of-two steps, so a float16 coefficient keeps few significant bits and many become 0, which
# the textures' zip compression turns into bytes. Of the shares tried on ceiling's 32x32 bake
# (0.55 to 0.95) 0.85 gave the smallest files; a larger share keeps fewer channels (payload).
TRUNCATION_SHARE = 0.85
# A view coefficient's error stays in its slot's colour (it scales F_j, and G_j holds the RGB); a
# light coefficient's error does not, since the light basis mixes the channels: on a saturated red
# texel it shows as green and blue. So light coefficients are quantised this much finer: at 1.0
# test_colour_survives fails; 0.5 passes it, gives colored_bumps the same chromaticity error as
# 0.25, and files up to 12 % smaller on the 32x32 bakes (docs/COMPRESSION.md).
LIGHT_STEP = 0.5
# Encode passes (each reads the raw store again) calibrating the PCA's budget against the measured
# RMSE: stop once it is within ENCODE_TOL (of the squared error) under the target; a pass over the
# target aims ENCODE_MARGIN lower next.
MAX_ENCODES = 4
ENCODE_TOL = 0.06
ENCODE_MARGIN = 0.05


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


def texel_blocks(height: int, width: int, chunk: int, texels: int) -> list[tuple[int, int, int, int]]:
    """Rectangles (iv0, iv1, iu0, iu1) of at most `texels` texels, inside the raw store's chunks."""
    bw = min(chunk, width, texels)
    bh = min(chunk, height, max(1, texels // bw))
    out = []
    for r0 in range(0, height, chunk):
        for c0 in range(0, width, chunk):
            r_end, c_end = min(r0 + chunk, height), min(c0 + chunk, width)
            for iv in range(r0, r_end, bh):
                for iu in range(c0, c_end, bw):
                    out.append((iv, min(iv + bh, r_end), iu, min(iu + bw, c_end)))
    return out


def texel_matrices(block: np.ndarray) -> np.ndarray:
    """(bh, bw, views, lights, 3) -> (bh*bw, views, 3*lights) float32: [o, c*lights + i]."""
    bh, bw, n, l, _ = block.shape
    return np.ascontiguousarray(block.transpose(0, 1, 2, 4, 3)).reshape(bh * bw, n, 3 * l)


class _Scratch:
    """NMF factors of each block, one flat float32 file per block: per texel F (k, n) then G (k, 3L)."""

    def __init__(self, path: Path, n: int, cols: int):
        self.path, self.n, self.cols = path, n, cols
        path.mkdir(parents=True, exist_ok=True)

    def write(self, b: int, factors: list[tuple[np.ndarray, np.ndarray]]) -> None:
        parts = [x.ravel() for f, g in factors for x in (f, g)]
        np.concatenate(parts or [np.zeros(0, np.float32)]).astype(np.float32).tofile(self.path / f"b{b}.f32")

    def read(self, b: int, ranks: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        flat = np.fromfile(self.path / f"b{b}.f32", np.float32)
        out, pos = [], 0
        for k in ranks:
            f = flat[pos:pos + k * self.n].reshape(k, self.n)
            pos += k * self.n
            g = flat[pos:pos + k * self.cols].reshape(k, self.cols)
            pos += k * self.cols
            out.append((f, g))
        return out


def _factor_piece(a: np.ndarray, g: np.ndarray, k: int, iterations: int):
    """NMF of texels sharing rank k, with their contributions to the PCA moments (float32 products)."""
    f, h = nmf.factor(a, g, k, iterations)
    err = nmf.squared_error(a, f, h)
    fv, hv = f.reshape(-1, f.shape[2]), h.reshape(-1, h.shape[2])
    weight = np.einsum("ij,ij->i", hv, hv)
    mv = (fv * weight[:, None]).T @ fv
    ml = hv.T @ hv
    return f, h, err, mv, ml


def quantise(c: np.ndarray, step) -> np.ndarray:
    """c rounded to multiples of step rounded to a power of two (step broadcasts against c; a
    step of 0 leaves c as it is). A multiple n 2^e with |n| < 2048 is exact in float16."""
    step = np.asarray(step, np.float64)
    with np.errstate(divide="ignore"):
        grid = np.exp2(np.round(np.log2(step)))
    safe = np.where(grid > 0, grid, 1.0)
    return np.where(grid > 0, np.round(c / safe) * safe, c).astype(c.dtype)


class _Plan:
    """Which coefficients each factor slot keeps: slot j the first counts_v[j] view and counts_l[j]
    light components of the bases (prefixes), quantised with `step` and stored rounded to the maps'
    dtypes.

    step is in the BTF's units: a view coefficient of slot j is rounded to a power of two near
    step / ||G_j|| (its error costs ||G_j|| times as much), so that it adds about step^2 / 12 to the
    squared error, and a light coefficient to one near LIGHT_STEP * step. 0: no quantisation.
    """

    def __init__(self, counts_v, counts_l, basis_v, basis_l, dtypes, step: float = 0.0):
        self.counts_v, self.counts_l = counts_v, counts_l
        self.slots = len(counts_v)
        self.basis_v, self.basis_l = basis_v, basis_l
        self.dtypes = dtypes
        self.step = float(step)
        self.mask_v = np.arange(basis_v.shape[1])[None, :] < counts_v[:, None]  # (K, Pv)
        self.mask_l = np.arange(basis_l.shape[1])[None, :] < counts_l[:, None]

    @property
    def size(self) -> int:
        return int(self.counts_v.sum() + self.counts_l.sum())

    @property
    def key(self) -> tuple:
        return self.counts_v.tobytes(), self.counts_l.tobytes(), self.step

    def with_step(self, step: float) -> "_Plan":
        return _Plan(self.counts_v, self.counts_l, self.basis_v, self.basis_l, self.dtypes, step)

    def coefficients(self, factors) -> tuple[np.ndarray, np.ndarray]:
        """Texels' factors -> zero-padded coefficients (m, K, Pv), (m, K, Pl) float32, as stored."""
        m, pv, pl = len(factors), self.basis_v.shape[1], self.basis_l.shape[1]
        cv = np.zeros((m, self.slots, pv), np.float32)
        cl = np.zeros((m, self.slots, pl), np.float32)
        norm = np.zeros((m, self.slots))  # ||G_j||; 0 for slots past a texel's rank
        for t_idx, (f, g) in enumerate(factors):
            k = min(len(f), self.slots)
            cv[t_idx, :k] = (f[:k] @ self.basis_v) * self.mask_v[:k]
            cl[t_idx, :k] = (g[:k] @ self.basis_l) * self.mask_l[:k]
            norm[t_idx, :k] = np.sqrt(np.einsum("ij,ij->i", g[:k], g[:k], dtype=np.float64))
        if self.step > 0:
            with np.errstate(divide="ignore"):
                cv = quantise(cv, np.where(norm > 0, self.step / norm, 0.0)[..., None])
            cl = quantise(cl, LIGHT_STEP * self.step)
        return cv.astype(self.dtypes[0]).astype(np.float32), cl.astype(self.dtypes[1]).astype(np.float32)

    def decode(self, cv: np.ndarray, cl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coefficients -> clamped factors (m, K, n), (m, K, 3L), as the decoder computes them."""
        return np.maximum(cv @ self.basis_v.T, 0), np.maximum(cl @ self.basis_l.T, 0)

    def error(self, a: np.ndarray, cv: np.ndarray, cl: np.ndarray) -> float:
        """Squared error of the decoded texels against their raw matrices a (m, n, 3L)."""
        f, g = self.decode(cv, cl)
        return float(nmf.squared_error(a, f, g).sum())

    def factor_error(self, factors, cv: np.ndarray, cl: np.ndarray) -> float:
        """Squared difference between the texels' NMF products F^T G and their decoded ones:
        ||F^T G - Fd^T Gd||^2 = <F F^T, G G^T> - 2 <F Fd^T, G Gd^T> + <Fd Fd^T, Gd Gd^T> (k x k)."""
        fd, gd = self.decode(cv, cl)
        sq = 0.0
        for t_idx, (f, g) in enumerate(factors):
            k = min(len(f), self.slots)
            a, b = fd[t_idx, :k].astype(np.float64), gd[t_idx, :k].astype(np.float64)
            f, g = f.astype(np.float64), g.astype(np.float64)
            sq += np.sum((f @ f.T) * (g @ g.T)) - 2 * np.sum((f[:k] @ a.T) * (g[:k] @ b.T)) + np.sum(
                (a @ a.T) * (b @ b.T))
        return float(sq)


def _plan(energy_v, energy_l, basis_v, basis_l, budget: float, dtypes) -> _Plan:
    """The greedy allocation (pca.allocate) for a squared-error budget, trimmed to the slots used."""
    pv, pl = basis_v.shape[1], basis_l.shape[1]
    counts_v, counts_l = allocate([energy_v, energy_l], budget)
    # A slot decodes to F_j G_j: a slot with components on one side only would decode to 0.
    counts_v[(counts_v == 0) & (counts_l > 0)] = min(1, pv)
    counts_l[(counts_l == 0) & (counts_v > 0)] = min(1, pl)
    used = np.flatnonzero((counts_v > 0) & (counts_l > 0))
    slots = int(used[-1]) + 1 if len(used) else 0
    counts_v, counts_l = counts_v[:slots], counts_l[:slots]
    pv, pl = int(counts_v.max(initial=0)), int(counts_l.max(initial=0))
    return _Plan(counts_v, counts_l, basis_v[:, :pv], basis_l[:, :pl], dtypes)


def _largest_within(plan_at: Callable[[float], _Plan], error: Callable[[_Plan], float], target: float,
                    start: float, seen: dict) -> _Plan | None:
    """plan_at(x) for the largest x tried whose error is at most target (None if none was).

    plan_at drops or coarsens more as x grows, and its error is measured exactly (seen caches it by
    plan). From start, x moves by target / error (at least 2x, at most 16x) until the target is
    bracketed, then bisects geometrically, stopping within PCA_SEARCH_TOL of the target from below
    or once the bracket is that narrow; at most PCA_SEARCH_STEPS plans.
    """
    lo = hi = best = None
    x = start
    for _ in range(PCA_SEARCH_STEPS):
        plan = plan_at(x)
        if plan.key not in seen:
            seen[plan.key] = error(plan)
        err = seen[plan.key]
        if err <= target:
            best, lo = plan, x  # the largest feasible x so far: bisection only raises lo
            if err >= (1 - PCA_SEARCH_TOL) * target:
                break
        else:
            hi = x
        if lo is not None and hi is not None:
            if hi / lo < 1 + PCA_SEARCH_TOL:
                break
            x = float(np.sqrt(lo * hi))
        elif hi is not None:
            x *= float(np.clip(target / err, 1 / 16, 1 / 2))
        else:
            x *= float(np.clip(target / max(err, 1e-300), 2, 16))
    return best


def _search(plan_for: Callable[[float], _Plan], error: Callable[[_Plan], float], target: float,
            texels: int) -> tuple[_Plan, int]:
    """The cheapest plan whose PCA error (measured on the factors) is at most target.

    First the truncation: the greedy allocation's first-order energies are only estimates (factors
    of a texel are not orthogonal; decoding clamps), so the budget handed to it is searched until
    the error fits TRUNCATION_SHARE of the target. Then the largest quantisation step of the kept
    coefficients that fits the whole target, from the uniform quantiser's estimate (step^2 / 12 per
    coefficient). Returns (plan, plans measured); every coefficient, unquantised, when none fits.
    """
    if target <= 0:
        return plan_for(0.0), 1
    seen = {}
    share = TRUNCATION_SHARE * target
    truncated = _largest_within(plan_for, error, share, share, seen)
    if truncated is None:
        return plan_for(0.0), len(seen) + 1
    room = target - seen[truncated.key]
    start = float(np.sqrt(12 * room / max(texels * truncated.size, 1)))
    quantised = _largest_within(truncated.with_step, error, target, start, seen) if room > 0 else None
    return quantised or truncated, len(seen)


def compress_store(raw_dir: Path, out_dir: Path, settings: CompressSettings | None = None,
                   progress: Progress | None = None) -> dict:
    """Compress the raw store in raw_dir into the (new) folder out_dir. Returns the report.

    The report: raw_bytes (float32 RGB, H*W*D*D*3*4 as the paper counts them), compressed_bytes
    (the files written), ratio (raw / compressed), rmse (over all BTF values, against the raw
    store), nmf_rmse (the factors before PCA), ranks (mean, max, histogram), components, seconds.
    """
    from threadpoolctl import threadpool_limits

    settings = settings or CompressSettings()
    progress = progress or _no_progress
    t_start = time.perf_counter()
    store = RawStore(raw_dir)
    lay = store.layout
    h, w, n, l = lay.height, lay.width, lay.views, lay.lights
    cols = 3 * l
    per_texel = n * l * 3 * 4
    blocks = texel_blocks(h, w, lay.texel_block, max(1, settings.block_bytes // per_texel))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True)
    scratch = _Scratch(out_dir / ".scratch", n, cols)
    ranks = np.zeros((h, w), np.int64)
    moments_v, moments_l = Moments(n), Moments(cols)
    nmf_sq = raw_sq = 0.0
    peak_block = 0
    total_steps = 2 * h * w
    done = 0
    timings = {}

    def read_block(rect):
        nonlocal peak_block
        iv0, iv1, iu0, iu1 = rect
        a = texel_matrices(store.texel_block(iv0, iv1, iu0, iu1))
        peak_block = max(peak_block, a.nbytes)
        return a

    with threadpool_limits(1), ThreadPoolExecutor(settings.threads) as pool:
        # -- 1. factor ------------------------------------------------------------------------
        t = time.perf_counter()
        for b, rect in enumerate(blocks):
            a = read_block(rect)
            m = len(a)
            raw_sq += float(np.einsum("tij,tij->", a, a, dtype=np.float64))
            pieces = [slice(s, s + PIECE) for s in range(0, m, PIECE)]
            grams = list(pool.map(lambda s: nmf.gram(a[s]), pieces))
            sigma = np.concatenate(list(pool.map(nmf.singular_values, grams)))
            g = np.concatenate(grams)
            del grams
            k = nmf.rank_for_beta(sigma, settings.beta)
            jobs = []
            for kk in np.unique(k[k > 0]):
                idx = np.flatnonzero(k == kk)
                jobs += [(idx[s:s + PIECE], int(kk)) for s in range(0, len(idx), PIECE)]
            results = list(pool.map(lambda job: _factor_piece(a[job[0]], g[job[0]], job[1], settings.iterations),
                                    jobs))
            factors = [(np.zeros((0, n), np.float32), np.zeros((0, cols), np.float32))] * m
            for (idx, _), (f, hh, err, mv, ml) in zip(jobs, results):
                for pos, t_idx in enumerate(idx):
                    factors[t_idx] = (f[pos], hh[pos])
                nmf_sq += float(err.sum())
                moments_v.matrix += mv
                moments_l.matrix += ml
            # texels of rank 0 (all zero) have no factors and no error
            scratch.write(b, factors)
            iv0, iv1, iu0, iu1 = rect
            ranks[iv0:iv1, iu0:iu1] = k.reshape(iv1 - iv0, iu1 - iu0)
            del a, g, results, factors
            done += m
            progress("compress", done, total_steps)
        timings["factor"] = time.perf_counter() - t

        # -- 2. PCA: the error budget the NMF left, bases, and the energy of every coefficient -----
        t = time.perf_counter()
        values = h * w * n * l * 3
        # The NMF alone over the target (beta too low for it): the target cannot be met; rather than
        # keep every component, the PCA then adds at most UNREACHABLE_SHARE of the NMF's error.
        reachable = nmf_sq < settings.max_rmse ** 2 * values or settings.max_rmse == 0
        target_sq = settings.max_rmse ** 2 * values if reachable else (1 + UNREACHABLE_SHARE ** 2) * nmf_sq
        pca_sq = max(target_sq - nmf_sq, 0.0)
        lam_v, basis_v = moments_v.basis()
        lam_l, basis_l = moments_l.basis()
        pv = components_for_tail(lam_v, TAIL_SHARE * pca_sq)
        pl = components_for_tail(lam_l, TAIL_SHARE * pca_sq)
        # With a PCA budget the bases are stored as float16 too (relative rounding 2^-11, measured
        # with everything else; lossless without a budget), and the plans use them so rounded.
        half = pca_sq > 0
        basis_dtype = COEFF_DTYPE if half else np.float32
        basis_v = basis_v[:, :pv].astype(basis_dtype).astype(np.float32)
        basis_l = basis_l[:, :pl].astype(basis_dtype).astype(np.float32)
        slots = int(ranks.max(initial=0))
        energy_v, energy_l = np.zeros((slots, pv)), np.zeros((slots, pl))
        total_v, total_l = np.zeros(slots), np.zeros(slots)
        light_norm = 0.0
        for b, rect in enumerate(blocks):
            iv0, iv1, iu0, iu1 = rect
            for f, g in scratch.read(b, ranks[iv0:iv1, iu0:iu1].ravel()):
                k = len(f)
                weight = np.einsum("ij,ij->i", g, g).astype(np.float64)
                energy_v[:k] += weight[:, None] * (f @ basis_v).astype(np.float64) ** 2
                energy_l[:k] += (g @ basis_l).astype(np.float64) ** 2
                total_v[:k] += weight  # view factors are unit vectors
                total_l[:k] += weight
                light_norm = max(light_norm, float(np.sqrt(weight.max(initial=0.0))))
        tail = max((total_v.sum() - energy_v.sum()) + (total_l.sum() - energy_l.sum()), 0.0)
        # Coefficients of an orthonormal basis are at most the factor's norm: 1 for view factors.
        # No PCA budget (max_rmse 0): keep float32, lossless.
        dtypes = (COEFF_DTYPE if half else np.float32,
                  COEFF_DTYPE if half and light_norm < COEFF_MAX else np.float32)

        def plan_for(budget: float) -> _Plan:
            return _plan(energy_v, energy_l, basis_v, basis_l, max(budget - tail, 0.0), dtypes)

        def pca_error(plan: _Plan) -> float:
            """Squared BTF error that the plan's PCA truncation adds to the NMF factors (exact,
            clamping and rounding included; no raw values needed)."""
            sq = 0.0
            for b, rect in enumerate(blocks):
                iv0, iv1, iu0, iu1 = rect
                factors = scratch.read(b, ranks[iv0:iv1, iu0:iu1].ravel())
                cv, cl = plan.coefficients(factors)
                sq += sum(pool.map(lambda s: plan.factor_error(factors[s], cv[s], cl[s]),
                                   [slice(s, s + PIECE) for s in range(0, len(factors), PIECE)]))
            return sq

        plan, searches = _search(plan_for, pca_error, pca_sq, h * w)
        timings["pca"] = time.perf_counter() - t

        # -- 3. encode, and the error against the raw values -----------------------------------
        t = time.perf_counter()

        def encode(plan: _Plan) -> float:
            """Write the plan's coefficient maps; the squared error of the result against the raw store."""
            nonlocal done
            sq = 0.0
            coeffs_v = np.lib.format.open_memmap(out_dir / FILES["view_coeffs"], "w+", dtypes[0],
                                                 (h, w, int(plan.counts_v.sum())))
            coeffs_l = np.lib.format.open_memmap(out_dir / FILES["light_coeffs"], "w+", dtypes[1],
                                                 (h, w, int(plan.counts_l.sum())))
            for b, rect in enumerate(blocks):
                iv0, iv1, iu0, iu1 = rect
                m = (iv1 - iv0) * (iu1 - iu0)
                cv, cl = plan.coefficients(scratch.read(b, ranks[iv0:iv1, iu0:iu1].ravel()))
                coeffs_v[iv0:iv1, iu0:iu1] = to_flat(cv, plan.counts_v).reshape(iv1 - iv0, iu1 - iu0, -1)
                coeffs_l[iv0:iv1, iu0:iu1] = to_flat(cl, plan.counts_l).reshape(iv1 - iv0, iu1 - iu0, -1)
                a = read_block(rect)
                sq += sum(pool.map(lambda s: plan.error(a[s], cv[s], cl[s]),
                                   [slice(s, s + PIECE) for s in range(0, m, PIECE)]))
                del a
                done += m
                progress("compress", done, total_steps)
            coeffs_v.flush()
            coeffs_l.flush()
            return sq

        # The PCA error was measured on the factors; against the raw values it differs by the cross
        # term with the NMF residual (brick at defaults: a third of it; ceiling: more). Calibrate:
        # scale the factors' target by what the last pass measured, keep the smallest plan within
        # the total target, stop once one is within ENCODE_TOL of it.
        # Plans are ordered by the factors' target they were searched for: a larger one truncates
        # and quantises at least as much, so it is the smaller file.
        factor_target = pca_sq
        sq, encodes = encode(plan), 1
        best = (plan, sq, factor_target) if sq <= target_sq else None
        while pca_sq > 0 and encodes < MAX_ENCODES and not (best and best[1] >= (1 - ENCODE_TOL) * target_sq):
            measured = sq - nmf_sq  # what this plan's PCA added, cross term included
            scale = pca_sq / measured if measured > 0 else 4.0
            if sq > target_sq:
                scale *= 1 - ENCODE_MARGIN
            factor_target *= float(np.clip(scale, 0.25, 4.0))
            if best is not None and factor_target <= best[2]:
                break  # no smaller plan to try
            candidate, more = _search(plan_for, pca_error, factor_target, h * w)
            searches += more
            if candidate.key == plan.key or (best is not None and candidate.key == best[0].key):
                break  # the search gave a plan already measured
            plan = candidate
            total_steps += h * w
            sq, encodes = encode(plan), encodes + 1
            if sq <= target_sq and (best is None or factor_target > best[2]):
                best = (plan, sq, factor_target)
        if best is None and pca_sq > 0:
            best = (plan_for(0.0), None, 0.0)  # every component: the NMF's error and float16 rounding only
        if best is not None and best[0] is not plan:
            plan = best[0]
            total_steps += h * w
            sq, encodes = encode(plan), encodes + 1
        timings["encode"] = time.perf_counter() - t

    shutil.rmtree(out_dir / ".scratch")
    counts_v, counts_l, slots = plan.counts_v, plan.counts_l, plan.slots
    np.save(out_dir / FILES["view_basis"], plan.basis_v.astype(basis_dtype))
    # light basis vectors are indexed [c * lights + i]: stored as (lights, P, RGB)
    pl = plan.basis_l.shape[1]
    np.save(out_dir / FILES["light_basis"],
            np.ascontiguousarray(plan.basis_l.reshape(3, l, pl).transpose(1, 2, 0)).astype(basis_dtype))
    timings["total"] = time.perf_counter() - t_start
    raw_bytes = values * 4
    hist = np.bincount(ranks.ravel())
    report = {
        "settings": settings.to_json(),
        "raw_bytes": raw_bytes,
        "rmse": float(np.sqrt(sq / values)),
        # the error relative to the BTF's own RMS value: what the same RMSE means on a dark tile
        "relative_rmse": float(np.sqrt(sq / raw_sq)) if raw_sq > 0 else 0.0,
        "nmf_rmse": float(np.sqrt(max(nmf_sq, 0.0) / values)),
        "max_rmse": settings.max_rmse,
        "target_met": bool(reachable and (sq <= target_sq * (1 + 1e-9)
                                          or settings.max_rmse == 0 and sq <= LOSSLESS_RELATIVE_RMSE ** 2 * raw_sq)),
        "pca_rmse_budget": float(np.sqrt(pca_sq / values)),
        "ranks": {"mean": float(ranks.mean()), "max": int(ranks.max(initial=0)),
                  "histogram": {str(k): int(c) for k, c in enumerate(hist) if c}},
        "slots": slots,
        "view_components": counts_v.tolist(),
        "light_components": counts_l.tolist(),
        "coefficients_per_texel": int(counts_v.sum() + counts_l.sum()),
        "coefficient_dtypes": [np.dtype(d).name for d in dtypes],
        "basis_dtype": np.dtype(basis_dtype).name,
        "quantisation_step": plan.step,
        "pca_searches": searches,
        "encode_passes": encodes,
        "peak_block_bytes": int(peak_block),
        "blocks": len(blocks),
        "seconds": {key: round(v, 3) for key, v in timings.items()},
    }
    write_manifest(out_dir, {"height": h, "width": w, "views": n, "lights": l, "channels": 3,
                             "view_components": counts_v.tolist(), "light_components": counts_l.tolist(),
                             "settings": settings.to_json()})
    t = time.perf_counter()
    report["slice_flip"] = slice_flip(store, CompressedBTF.load(out_dir))
    report["seconds"]["slice_flip"] = round(time.perf_counter() - t, 3)
    report["compressed_bytes"] = sum(f.stat().st_size for f in out_dir.iterdir() if f.is_file())
    report["ratio"] = raw_bytes / report["compressed_bytes"]
    return report


def open_compressed(path: Path) -> CompressedBTF:
    if not Path(path).is_dir():
        raise InputError(f"no compressed BTF at {path}")
    return CompressedBTF.load(path)
