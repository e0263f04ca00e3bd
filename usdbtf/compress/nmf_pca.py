"""The paper's compression (3.2.3; CompressSettings.method "nmf-pca", and always for an absolute or
lossless target or a beta): a non-negative factorisation of every texel, and a PCA of the factors
across texels.

The values: with a relative target, the level-normalised square roots of the BTF (levels.py; a
decoder squares the factors' sum), absolute and lossless targets the values as they are. Errors and
gains below are of the values compressed; the report's rmse and relative_rmse are of the decoded
BTF against the raw one. Three passes over the raw store, after the levels:

1. factor: each block of texels is read from the raw store (all views x lights x RGB), each texel
   factored by NMF (nmf.py) at the smallest rank whose SVD tail fits its share of the target
   (NMF_SHARE; refined, and at full rank where HALS cannot reach it), or at the rank of eq. 3 when a
   beta is given; its factors go to a scratch file and into the second-moment matrices of the view
   and light factor sets (pca.py).
2. PCA: the NMF's squared error is known exactly after pass 1; the PCA may add what is left of the
   target. Bases come from the moments, the first-order energy of every coefficient of every slot
   from the scratch factors; the greedy allocation's budget is then searched so that the
   truncation's error measured on the factors (||F^T G - Fd^T Gd||^2, clamping and float16
   rounding included) fits TRUNCATION_SHARE of the PCA's target, and then the quantisation step
   of the kept coefficients so that the whole PCA error just fits (kept only where it lowers the
   maps' entropy: QUANTISE_MIN_GAIN).
3. encode: each block's factors are projected onto the bases and written into the coefficient
   maps (float16); the block is read from the raw store again and compared with its decoded values,
   which gives the exact error of the result. The raw values add a cross term between the NMF
   residual and the PCA error, so the factors' target is calibrated by what a pass measured and
   the maps encoded again (at most MAX_ENCODES passes, plus one to write back the best): the
   result is the smallest plan tried whose measured error is within the target. The stored bases
   and light coefficients have the levels' gains divided out (exact: powers of two), so a decoder
   never sees the normalisation.

Memory is bounded by the block budget (a block's raw values, its float64 Gram matrices and the
working copies of one piece per thread), whatever the resolution.
"""

from __future__ import annotations

import shutil
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from usdbtf.compress import nmf
from usdbtf.compress.blocks import PIECE, Steps
from usdbtf.compress.entropy import QUANTISE_MIN_GAIN, entropy_bits, quantising_pays
from usdbtf.compress.levels import Levels
from usdbtf.compress.pca import Moments, allocate, components_for_tail
from usdbtf.compress.report import finish
from usdbtf.core.compress_settings import HALS_TOLERANCE, CompressSettings
from usdbtf.formats.compressed import FILES, SQUARED, read_texel_matrices, to_flat
from usdbtf.formats.store import RawStore

# Texels per task when a plan's coefficients are computed (one matrix product per rank in it).
COEFFICIENT_PIECE = 32
# The error-driven rank rule: of a texel's share of the target (squared error), the NMF may take
# NMF_SHARE and the PCA the rest; the first rank tried is the smallest whose SVD tail fits SVD_SHARE
# of the NMF's part (NMF error is above the SVD's at the same rank), and a texel whose NMF misses its
# part is factored again at the rank whose tail fits a quarter of it.
NMF_SHARE = 0.5
SVD_SHARE = 0.5
# A texel whose error-driven rank is over this share of full rank is stored at full rank at once.
FULL_RANK_SHARE = 0.5
# The cost a lossy target may spend on a texel: ranks up to CAP_RANK at CAP_VIEWS views (full rank
# at 8x16 directions). A rank-k texel costs HALS about k^2 (n + 3L) a sweep, and a full-rank one
# the PCA's searches a reconstruction of its n x 3L values a step: at 8x16 directions block's 32x32
# bake compressed in 90 s, while at 16x32 (n = 512) full rank for an 8x8-texel colored_bumps bake
# had not finished after 10 minutes. So past CAP_VIEWS views the rank stops where k^2 (n + 3L)
# equals that of full rank at CAP_VIEWS (64 at 16x32), and the target may be missed (reported).
CAP_VIEWS = CAP_RANK = 128
# Lossless (target 0): HALS runs longer and to a tighter tolerance at the numerical rank; a texel
# it still does not reproduce (within LOSSLESS_RELATIVE_RMSE of its level) is stored at full rank.
LOSSLESS_ITERATIONS = 100
LOSSLESS_TOLERANCE = 1e-7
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
# The budgets and steps the searches try lie on a grid of 2^(1/SEARCH_GRID) (1.1 %, finer than
# PCA_SEARCH_TOL): see _on_grid.
SEARCH_GRID = 64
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
            f = flat[pos : pos + k * self.n].reshape(k, self.n)
            pos += k * self.n
            g = flat[pos : pos + k * self.cols].reshape(k, self.cols)
            pos += k * self.cols
            out.append((f, g))
        return out


def _sum_of_squares(a: np.ndarray) -> float:
    """The sum of a's squares, accumulated in float64 (without a float64 copy of a)."""
    flat = a.reshape(-1)
    return float(np.einsum("i,i->", flat, flat, dtype=np.float64))


def _factor_piece(a: np.ndarray, g: np.ndarray, k: int, iterations: int, tol: float):
    """NMF of texels sharing rank k: factors and each texel's squared error."""
    f, h = nmf.factor(a, g, k, iterations, tol)
    return f, h, nmf.squared_error(a, f, h)


def _moments(factors) -> tuple[np.ndarray, np.ndarray]:
    """Texels' contributions to the PCA moments: view factors weighted by ||G_j||^2, light factors.
    In float64: float32 products left the bases, and so the plans, dependent on how the texels were
    split into blocks (the order of the sums)."""
    fv = np.concatenate([f for f, _ in factors]).astype(np.float64)
    hv = np.concatenate([g for _, g in factors]).astype(np.float64)
    weight = np.einsum("ij,ij->i", hv, hv)
    return (fv * weight[:, None]).T @ fv, hv.T @ hv


def lossy_rank_cap(views: int, cols: int) -> int:
    """The highest rank a lossy target may give a texel of `views` x `cols` values (see CAP_RANK)."""
    if views <= CAP_VIEWS:
        return views
    return max(1, int(CAP_RANK * np.sqrt((CAP_VIEWS + 3 * CAP_VIEWS) / (views + cols))))


def factor_block(
    a: np.ndarray,
    rank_rule: Callable[[np.ndarray, np.ndarray], np.ndarray],
    budget: np.ndarray | None,
    lossless: bool,
    settings: CompressSettings,
    pool,
):
    """NMF of every texel of a block: (factors [(F, G)] per texel, ranks (m,), squared errors (m,)).

    a (m, n, 3L) normalised texel matrices; rank_rule(sigma, budget) the first rank of each texel;
    budget (m,) each texel's squared-error share for the NMF, or None (the paper's rule: the rank
    stands whatever its error); lossless: an exact round trip is asked for (budget 0). A texel
    over its budget is factored again at a higher rank (the one whose SVD tail fits a quarter of
    it, at least one more), and one still over it at full rank, where the factorisation is exact
    (with a budget of 0, lossless, every texel the first
    try did not reproduce). Full rank, and no NMF error, is also what the PCA compresses best
    where most texels miss (measured: docs/COMPRESSION.md).
    """
    m, n, cols = a.shape
    pieces = [slice(s, s + PIECE) for s in range(0, m, PIECE)]
    grams = list(pool.map(lambda s: nmf.gram(a[s]), pieces))
    sigma = np.concatenate(list(pool.map(nmf.singular_values, grams)))
    g = np.concatenate(grams)
    del grams
    iterations = max(settings.iterations, LOSSLESS_ITERATIONS) if lossless else settings.iterations
    tol = LOSSLESS_TOLERANCE if lossless else HALS_TOLERANCE
    empty = (np.zeros((0, n), np.float32), np.zeros((0, cols), np.float32))
    factors, errors = [empty] * m, np.zeros(m)

    def run(texels: np.ndarray) -> None:
        jobs = []
        k = ranks[texels]
        for kk in np.unique(k[k > 0]):
            idx = texels[k == kk]
            jobs += [(idx[s : s + PIECE], int(kk)) for s in range(0, len(idx), PIECE)]
        results = pool.map(lambda job: _factor_piece(a[job[0]], g[job[0]], job[1], iterations, tol), jobs)
        for (idx, _), (f, h, err) in zip(jobs, results):
            for pos, t_idx in enumerate(idx):
                factors[t_idx] = (f[pos], h[pos])
            errors[idx] = err

    ranks = rank_rule(sigma, budget)
    top = lossy_rank_cap(n, cols)
    if budget is not None and not lossless:
        # past FULL_RANK_SHARE of full rank HALS does not reach a tight budget (block, 8x16
        # directions: every texel tried there went on to full rank): go to the top at once
        ranks[ranks > FULL_RANK_SHARE * n] = top
        ranks = np.minimum(ranks, top)
    run(np.arange(m))
    if budget is not None:
        if lossless:  # the exact round trip asked for: what the NMF did not reproduce goes to full rank
            level = np.einsum("mij,mij->m", a, a, dtype=np.float64)
            over = (errors > LOSSLESS_RELATIVE_RMSE**2 * level) & (ranks < n)
            higher = np.full(int(over.sum()), n)
        else:
            over = (errors > budget) & (ranks < top)
            higher = np.minimum(np.maximum(ranks[over] + 1, nmf.rank_for_error(sigma[over], budget[over] / 4)), top)
        if over.any():
            ranks[over] = higher
            run(np.flatnonzero(over))
        # HALS converges slowly at high rank: a texel still over its budget goes to full rank,
        # where the factorisation is exact (F = I, G = A) and costs the PCA nothing of its budget
        # (where full rank is affordable; past CAP_VIEWS views the target may be missed)
        over = (errors > budget) & (ranks < top) if not lossless and top == n else np.zeros(m, bool)
        if over.any():
            ranks[over] = n
            run(np.flatnonzero(over))
    return factors, ranks, errors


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

    def with_dtypes(self, dtypes) -> "_Plan":
        return _Plan(self.counts_v, self.counts_l, self.basis_v, self.basis_l, dtypes, self.step)

    def coefficients(self, factors) -> tuple[np.ndarray, np.ndarray]:
        """Texels' factors -> zero-padded coefficients (m, K, Pv), (m, K, Pl) float32, as stored."""
        m, pv, pl = len(factors), self.basis_v.shape[1], self.basis_l.shape[1]
        cv = np.zeros((m, self.slots, pv), np.float32)
        cl = np.zeros((m, self.slots, pl), np.float32)
        norm = np.zeros((m, self.slots))  # ||G_j||; 0 for slots past a texel's rank
        kept = np.array([min(len(f), self.slots) for f, _ in factors], np.int64)
        for k in np.unique(kept[kept > 0]):  # texels of one rank at once: one product each side
            idx = np.flatnonzero(kept == k)
            f = np.stack([factors[t_idx][0][:k] for t_idx in idx])
            g = np.stack([factors[t_idx][1][:k] for t_idx in idx])
            cv[idx, :k] = (f @ self.basis_v) * self.mask_v[:k]
            cl[idx, :k] = (g @ self.basis_l) * self.mask_l[:k]
            norm[idx, :k] = np.sqrt(np.einsum("tij,tij->ti", g, g, dtype=np.float64))
        if self.step > 0:
            with np.errstate(divide="ignore"):
                cv = quantise(cv, np.where(norm > 0, self.step / norm, 0.0)[..., None])
            cl = quantise(cl, LIGHT_STEP * self.step)
        return cv.astype(self.dtypes[0]).astype(np.float32), cl.astype(self.dtypes[1]).astype(np.float32)

    def decode(self, cv: np.ndarray, cl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coefficients -> clamped factors (m, K, n), (m, K, 3L), as the decoder computes them."""
        return np.maximum(cv @ self.basis_v.T, 0), np.maximum(cl @ self.basis_l.T, 0)

    def errors(
        self, a: np.ndarray, cv: np.ndarray, cl: np.ndarray, levels: "Levels", gains: np.ndarray, encoding: str
    ) -> tuple[float, float]:
        """Squared error of the decoded texels against their normalised matrices a (m, n, 3L), and
        that of the decoded BTF against the raw one, in the BTF's units (levels' gains, gains those
        of the m texels, divided out; squared back for the "sqrt" encoding)."""
        f, g = self.decode(cv, cl)
        d = np.matmul(f.transpose(0, 2, 1), g)
        # in place: blocks of (n, 3L) values per texel, where numpy's temporaries were most of the time
        r = np.subtract(a, d)
        sq = _sum_of_squares(r)
        btf_r = levels.unweight(r, gains)
        if encoding in SQUARED:  # raw - decoded = s^2 - d^2 = (s - d)(s + d)
            d += a
            btf_r *= levels.unweight(d, gains)
        return sq, _sum_of_squares(btf_r)

    def factor_error(self, factors, cv: np.ndarray, cl: np.ndarray) -> float:
        """Squared difference between the texels' NMF products F^T G and their decoded ones:
        ||F^T G - Fd^T Gd||^2 = <F F^T, G G^T> - 2 <F Fd^T, G Gd^T> + <Fd Fd^T, Gd Gd^T> (k x k)."""
        fd, gd = self.decode(cv, cl)
        sq = 0.0
        for t_idx, (f, g) in enumerate(factors):
            k = min(len(f), self.slots)
            a, b = fd[t_idx, :k].astype(np.float64), gd[t_idx, :k].astype(np.float64)
            f, g = f.astype(np.float64), g.astype(np.float64)
            sq += (
                np.sum((f @ f.T) * (g @ g.T))
                - 2 * np.sum((f[:k] @ a.T) * (g[:k] @ b.T))
                + np.sum((a @ a.T) * (b @ b.T))
            )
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


def _largest_within(
    plan_at: Callable[[float], _Plan], error: Callable[[_Plan], float], target: float, start: float, seen: dict
) -> _Plan | None:
    """plan_at(x) for the largest x tried whose error is at most target (None if none was).

    plan_at drops or coarsens more as x grows, and its error is measured exactly (seen caches it by
    plan). From start, x moves by target / error (at least 2x, at most 16x) until the target is
    bracketed, then bisects geometrically, stopping within PCA_SEARCH_TOL of the target from below
    or once the bracket is that narrow; at most PCA_SEARCH_STEPS plans.
    """
    lo = hi = best = None
    x = start
    for _ in range(PCA_SEARCH_STEPS):
        x = _on_grid(x)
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


def _on_grid(x: float) -> float:
    """x rounded to the nearest power of 2^(1/SEARCH_GRID): the searches move by measured errors,
    whose last bits depend on the process's arithmetic (memory alignment, libraries loaded), and
    on a grid those bits cannot change the plan, so one process or many give the same bytes."""
    return float(np.exp2(np.round(np.log2(x) * SEARCH_GRID) / SEARCH_GRID)) if x > 0 else x


def _search(
    plan_for: Callable[[float], _Plan],
    error: Callable[[_Plan], float],
    target: float,
    texels: int,
    bits: Callable[[_Plan], float],
) -> tuple[_Plan, int]:
    """The cheapest plan whose PCA error (measured on the factors) is at most target.

    First the truncation: the greedy allocation's first-order energies are only estimates (factors
    of a texel are not orthogonal; decoding clamps), so the budget handed to it is searched until
    the error fits TRUNCATION_SHARE of the target. Then the largest quantisation step of the kept
    coefficients that fits the whole target, from the uniform quantiser's estimate (step^2 / 12 per
    coefficient), kept only if it lowers the maps' entropy (bits) by QUANTISE_MIN_GAIN. Returns
    (plan, plans measured); every coefficient, unquantised, when none fits.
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
    if quantised is not None and not quantising_pays(bits(truncated), bits(quantised)):
        quantised = None
    return quantised or truncated, len(seen)


def _half_pays(*arrays: np.ndarray) -> bool:
    """Whether float16 copies of float32 arrays deflate (as the textures' zip compression does) to
    at least QUANTISE_MIN_GAIN of their float32 size less than the arrays themselves."""
    packed = lambda a: len(zlib.compress(np.ascontiguousarray(a).tobytes(), 6))  # noqa: E731
    saved = sum(packed(a.astype(np.float32)) - packed(a.astype(np.float16)) for a in arrays)
    return saved >= QUANTISE_MIN_GAIN * sum(a.size * 4 for a in arrays)


class _NmfPca:
    """The NMF-PCA compression (the paper's 3.2.3, `--method nmf-pca`): factor each texel's matrix
    (NMF), find the PCA bases of the factors and the plan (components, quantisation) within the
    error target, then encode, calibrating the plan against the raw values."""

    def __init__(
        self,
        store: RawStore,
        settings: CompressSettings,
        blocks: list,
        levels: Levels,
        encoding: str,
        normalise: bool,
        steps: Steps,
        out_dir: Path,
    ):
        lay = store.layout
        self.store, self.settings, self.blocks, self.levels = store, settings, blocks, levels
        self.encoding, self.normalise, self.steps, self.out_dir = encoding, normalise, steps, out_dir
        self.h, self.w, self.n, self.l = lay.height, lay.width, lay.views, lay.lights
        self.cols = 3 * self.l
        self.values = self.h * self.w * self.n * self.l * 3
        self.ranks = np.zeros((self.h, self.w), np.int64)
        self.scratch = _Scratch(out_dir / ".scratch", self.n, self.cols)
        self.peak_block = 0
        self.pool: ThreadPoolExecutor | None = None

    def compress(self, pool: ThreadPoolExecutor, timings: dict) -> dict:
        """Every pass on `pool`; the report without its seconds and its files' figures."""
        self.pool = pool
        t = time.perf_counter()
        self.factor()
        timings["factor"] = time.perf_counter() - t
        t = time.perf_counter()
        plan, searches = self.search_plan()
        timings["pca"] = time.perf_counter() - t
        t = time.perf_counter()
        plan, sq, sq_raw, searches, encodes = self.encode_within_target(plan, searches)
        timings["encode"] = time.perf_counter() - t
        shutil.rmtree(self.out_dir / ".scratch")
        self.save_bases(plan)
        return self.report(plan, sq, sq_raw, searches, encodes)

    def read_block(self, rect) -> np.ndarray:
        """The block's texel matrices of the values compressed, level-normalised."""
        levels = self.levels
        a = read_texel_matrices(self.store, rect, self.encoding, (levels.texels(rect), levels.view, levels.cols))
        self.peak_block = max(self.peak_block, a.nbytes)
        return a

    def block_factors(self, b: int):
        rect = self.blocks[b]
        return self.scratch.read(b, self.ranks[rect[0] : rect[1], rect[2] : rect[3]].ravel())

    # -- 1. factor ----------------------------------------------------------------------------

    def factor(self) -> None:
        """Each texel's NMF factors into the scratch folder, their ranks, the PCA's moments, and the
        squared sums: normalised_sq (of the normalised values), nmf_sq (the NMF's error)."""
        settings, n, cols = self.settings, self.n, self.cols
        moments_v, moments_l = Moments(n), Moments(cols)
        self.normalised_sq = self.nmf_sq = 0.0
        # Each texel's share of the target, as a squared error of its normalised values; the NMF
        # may take NMF_SHARE of it (the rank rule aims at SVD_SHARE of that), the PCA the rest.
        # Lossless unless a beta under 1 asks for fewer ranks: every texel's budget is 0, an exact
        # round trip (a beta under 1 keeps its ranks, and the PCA keeps every component).
        exact = settings.lossless and (settings.beta is None or settings.beta == 1)
        if settings.beta is not None:
            rank_rule = lambda sigma, budget: nmf.rank_for_beta(sigma, settings.beta)  # noqa: E731
        else:
            rank_rule = lambda sigma, budget: nmf.rank_for_error(sigma, SVD_SHARE * budget)  # noqa: E731
        for b, rect in enumerate(self.blocks):
            a = self.read_block(rect)
            m = len(a)
            texel_sq = np.einsum("tij,tij->t", a, a, dtype=np.float64)
            self.normalised_sq += float(texel_sq.sum())
            share = settings.target**2 * (texel_sq if settings.relative else np.full(m, n * cols))
            budget = np.zeros(m) if exact else None if settings.beta is not None else NMF_SHARE * share
            factors, k, errors = factor_block(a, rank_rule, budget, exact, settings, self.pool)
            self.nmf_sq += float(errors.sum())
            pieces = [factors[s : s + PIECE] for s in range(0, m, PIECE)]
            for mv, ml in self.pool.map(_moments, [p for p in pieces if any(len(f) for f, _ in p)]):
                moments_v.matrix += mv
                moments_l.matrix += ml
            # texels of rank 0 (all zero) have no factors and no error
            self.scratch.write(b, factors)
            iv0, iv1, iu0, iu1 = rect
            self.ranks[iv0:iv1, iu0:iu1] = k.reshape(iv1 - iv0, iu1 - iu0)
            del a, factors, pieces
            self.steps.texels_done(m)
        self.raw_sq = self.levels.raw_sq if self.normalise else self.normalised_sq
        self.moments = moments_v, moments_l

    # -- 2. PCA: the error budget the NMF left, bases, and the energy of every coefficient -------

    def search_plan(self) -> tuple[_Plan, int]:
        """The bases, and the plan whose PCA error on the factors meets the budget the NMF left."""
        settings = self.settings
        # The whole target as a squared error of the normalised values.
        full_sq = settings.target**2 * (self.normalised_sq if settings.relative else self.values)
        # The NMF alone over the target (beta too low for it): the target cannot be met; rather than
        # keep every component, the PCA then adds at most UNREACHABLE_SHARE of the NMF's error.
        self.reachable = self.nmf_sq < full_sq or settings.lossless
        self.target_sq = full_sq if self.reachable else (1 + UNREACHABLE_SHARE**2) * self.nmf_sq
        self.pca_sq = max(self.target_sq - self.nmf_sq, 0.0)
        lam_v, basis_v = self.moments[0].basis()
        lam_l, basis_l = self.moments[1].basis()
        pv = components_for_tail(lam_v, TAIL_SHARE * self.pca_sq)
        pl = components_for_tail(lam_l, TAIL_SHARE * self.pca_sq)
        # With a PCA budget the bases are stored as float16 too (relative rounding 2^-11, measured
        # with everything else; lossless without a budget), and the plans use them so rounded.
        half = self.pca_sq > 0
        self.basis_dtype = COEFF_DTYPE if half else np.float32
        exact_v, exact_l = basis_v[:, :pv], basis_l[:, :pl]
        self.basis_v = exact_v.astype(self.basis_dtype).astype(np.float32)
        self.basis_l = exact_l.astype(self.basis_dtype).astype(np.float32)
        light_norm = self._coefficient_energy(pv, pl)
        # Coefficients of an orthonormal basis are at most the factor's norm: 1 for view factors;
        # stored view coefficients are those, light coefficients are divided by the texel's gain.
        # No PCA budget (lossless): keep float32.
        self.dtypes = (
            COEFF_DTYPE if half else np.float32,
            COEFF_DTYPE if half and light_norm < COEFF_MAX else np.float32,
        )
        plan, searches = _search(self.plan_for, self.pca_error, self.pca_sq, self.h * self.w, self.stored_bits)
        if half and plan.step == 0:
            # Unquantised maps and bases stay float32 where float16 would not make them smaller (a
            # flat plane's constant maps and smooth bases): its rounding, which the square of the
            # "sqrt" encoding doubles, would be error bought for nothing.
            self.dtypes = tuple(
                dtype if _half_pays(maps) else np.float32
                for dtype, maps in zip(self.dtypes, self.stored_maps(plan.with_dtypes((np.float32, np.float32))))
            )
            if not _half_pays(exact_v, exact_l):
                self.basis_dtype, self.basis_v, self.basis_l = np.float32, exact_v, exact_l
            plan = _Plan(plan.counts_v, plan.counts_l, self.basis_v, self.basis_l, self.dtypes, plan.step)
        return plan, searches

    def _coefficient_energy(self, pv: int, pl: int) -> float:
        """The energy of every coefficient slot in the bases (for the plans), the tail the bases
        leave out; returns the bound of the stored light coefficients (in the BTF's units)."""
        slots = int(self.ranks.max(initial=0))
        energy_v, energy_l = np.zeros((slots, pv)), np.zeros((slots, pl))
        total_v, total_l = np.zeros(slots), np.zeros(slots)
        light_norm = 0.0
        for b, rect in enumerate(self.blocks):
            for (f, g), gain in zip(self.block_factors(b), self.levels.texels(rect)):
                k = len(f)
                weight = np.einsum("ij,ij->i", g, g).astype(np.float64)
                energy_v[:k] += weight[:, None] * (f @ self.basis_v).astype(np.float64) ** 2
                energy_l[:k] += (g @ self.basis_l).astype(np.float64) ** 2
                total_v[:k] += weight  # view factors are unit vectors
                total_l[:k] += weight
                light_norm = max(light_norm, float(np.sqrt(weight.max(initial=0.0))) / float(gain))
        self.energy_v, self.energy_l = energy_v, energy_l
        self.tail = max((total_v.sum() - energy_v.sum()) + (total_l.sum() - energy_l.sum()), 0.0)
        return light_norm

    def plan_for(self, budget: float) -> _Plan:
        return _plan(
            self.energy_v, self.energy_l, self.basis_v, self.basis_l, max(budget - self.tail, 0.0), self.dtypes
        )

    def coefficients(self, plan: _Plan, factors) -> tuple[np.ndarray, np.ndarray]:
        """plan.coefficients of a block's factors, COEFFICIENT_PIECE texels a task on the pool
        (pieces of a fixed size, whatever the threads: the same products every way)."""
        parts = list(
            self.pool.map(
                lambda s: plan.coefficients(factors[s : s + COEFFICIENT_PIECE]),
                range(0, len(factors), COEFFICIENT_PIECE),
            )
        )
        if not parts:
            return plan.coefficients(factors)
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def pca_error(self, plan: _Plan) -> float:
        """Squared error that the plan's PCA truncation adds to the NMF factors (exact,
        clamping and rounding included; no raw values needed)."""
        sq = 0.0
        for b in range(len(self.blocks)):
            factors = self.block_factors(b)
            cv, cl = self.coefficients(plan, factors)
            sq += sum(
                self.pool.map(
                    lambda s: plan.factor_error(factors[s], cv[s], cl[s]),
                    [slice(s, s + PIECE) for s in range(0, len(factors), PIECE)],
                )
            )
        return sq

    def stored_maps(self, plan: _Plan) -> tuple[np.ndarray, np.ndarray]:
        """The plan's view and light coefficient maps (texels, channels), as stored."""
        parts_v, parts_l = [], []
        for b in range(len(self.blocks)):
            cv, cl = self.coefficients(plan, self.block_factors(b))
            parts_v.append(to_flat(cv, plan.counts_v).astype(plan.dtypes[0]))
            parts_l.append(to_flat(cl, plan.counts_l).astype(plan.dtypes[1]))
        return np.concatenate(parts_v), np.concatenate(parts_l)

    def stored_bits(self, plan: _Plan) -> float:
        """The entropy of the plan's coefficient maps (as stored)."""
        return sum(entropy_bits(maps) for maps in self.stored_maps(plan))

    # -- 3. encode, and the error against the raw values -------------------------------------

    def encode(self, plan: _Plan) -> tuple[float, float]:
        """Write the plan's coefficient maps; the squared error of the result against the raw
        store, of the normalised values and in the BTF's units."""
        h, w, levels = self.h, self.w, self.levels
        sq = sq_raw = 0.0
        coeffs_v = np.lib.format.open_memmap(
            self.out_dir / FILES["view_coeffs"], "w+", self.dtypes[0], (h, w, int(plan.counts_v.sum()))
        )
        coeffs_l = np.lib.format.open_memmap(
            self.out_dir / FILES["light_coeffs"], "w+", self.dtypes[1], (h, w, int(plan.counts_l.sum()))
        )
        for b, rect in enumerate(self.blocks):
            iv0, iv1, iu0, iu1 = rect
            m = (iv1 - iv0) * (iu1 - iu0)
            gains = levels.texels(rect)
            cv, cl = self.coefficients(plan, self.block_factors(b))
            coeffs_v[iv0:iv1, iu0:iu1] = to_flat(cv, plan.counts_v).reshape(iv1 - iv0, iu1 - iu0, -1)
            # a power-of-two gain: dividing it out is exact
            coeffs_l[iv0:iv1, iu0:iu1] = (to_flat(cl, plan.counts_l) / gains[:, None]).reshape(iv1 - iv0, iu1 - iu0, -1)
            a = self.read_block(rect)
            for s_sq, s_raw in self.pool.map(
                lambda s: plan.errors(a[s], cv[s], cl[s], levels, gains[s], self.encoding),
                [slice(s, s + PIECE) for s in range(0, m, PIECE)],
            ):
                sq += s_sq
                sq_raw += s_raw
            a = None  # free the block before the next is read
            self.steps.texels_done(m)
        coeffs_v.flush()
        coeffs_l.flush()
        return sq, sq_raw

    def encode_within_target(self, plan: _Plan, searches: int) -> tuple[_Plan, float, float, int, int]:
        """The plan encoded, calibrated against the raw values: (plan, sq, sq_raw, searches, encodes).

        The PCA error was measured on the factors; against the raw values it differs by the cross
        term with the NMF residual (brick at defaults: a third of it; ceiling: more). Calibrate:
        scale the factors' target by what the last pass measured, keep the smallest plan within
        the total target, stop once one is within ENCODE_TOL of it. Plans are ordered by the
        factors' target they were searched for: a larger one truncates and quantises at least as
        much, so it is the smaller file."""
        pca_sq, target_sq, texels = self.pca_sq, self.target_sq, self.h * self.w
        factor_target = pca_sq
        (sq, sq_raw), encodes = self.encode(plan), 1
        best = (plan, sq, factor_target) if sq <= target_sq else None
        while pca_sq > 0 and encodes < MAX_ENCODES and not (best and best[1] >= (1 - ENCODE_TOL) * target_sq):
            added = sq - self.nmf_sq  # what this plan's PCA added, cross term included
            scale = pca_sq / added if added > 0 else 4.0
            if sq > target_sq:
                scale *= 1 - ENCODE_MARGIN
            factor_target *= float(np.clip(scale, 0.25, 4.0))
            if best is not None and factor_target <= best[2]:
                break  # no smaller plan to try
            candidate, more = _search(self.plan_for, self.pca_error, factor_target, texels, self.stored_bits)
            searches += more
            if candidate.key == plan.key or (best is not None and candidate.key == best[0].key):
                break  # the search gave a plan already measured
            plan = candidate
            self.steps.total += texels
            (sq, sq_raw), encodes = self.encode(plan), encodes + 1
            if sq <= target_sq and (best is None or factor_target > best[2]):
                best = (plan, sq, factor_target)
        if best is None and pca_sq > 0:
            best = (self.plan_for(0.0), None, 0.0)  # every component: the NMF's error and float16 rounding only
        if best is not None and best[0] is not plan:
            plan = best[0]
            self.steps.total += texels
            (sq, sq_raw), encodes = self.encode(plan), encodes + 1
        return plan, sq, sq_raw, searches, encodes

    def save_bases(self, plan: _Plan) -> None:
        """The bases in the BTF's units: the normalisation's gains divided out (powers of two: exact)."""
        levels, l = self.levels, self.l
        np.save(self.out_dir / FILES["view_basis"], (plan.basis_v / levels.view[:, None]).astype(self.basis_dtype))
        # light basis vectors are indexed [c * lights + i]: stored as (lights, P, RGB)
        pl = plan.basis_l.shape[1]
        light_basis = (plan.basis_l / levels.cols[:, None]).reshape(3, l, pl).transpose(1, 2, 0)
        np.save(self.out_dir / FILES["light_basis"], np.ascontiguousarray(light_basis).astype(self.basis_dtype))

    def report(self, plan: _Plan, sq: float, sq_raw: float, searches: int, encodes: int) -> dict:
        settings, values, ranks = self.settings, self.values, self.ranks
        raw_sq, normalised_sq, nmf_sq, normalise = self.raw_sq, self.normalised_sq, self.nmf_sq, self.normalise
        hist = np.bincount(ranks.ravel())
        lossless_met = settings.lossless and sq_raw <= LOSSLESS_RELATIVE_RMSE**2 * raw_sq
        target_scale = normalised_sq if settings.relative else values  # what the target's squared error is over
        return {
            "settings": settings.to_json(),
            "raw_bytes": values * 4,
            "error_target": "relative" if settings.relative else "absolute",
            "max_relative_rmse": settings.relative_rmse if settings.relative else None,
            "max_rmse": settings.max_rmse,
            "rank_rule": "error" if settings.beta is None else "beta",
            "value_encoding": self.encoding,
            "rmse": float(np.sqrt(sq_raw / values)),
            # the error relative to the BTF's own RMS value: what the same RMSE means on a dark tile
            "relative_rmse": float(np.sqrt(sq_raw / raw_sq)) if raw_sq > 0 else 0.0,
            # the same on the level-normalised BTF (equal to relative_rmse for an absolute target)
            "normalised_rmse": float(np.sqrt(sq / normalised_sq)) if normalised_sq > 0 else 0.0,
            # the NMF's error in the target's measure (the RMSE for an absolute target)
            "nmf_error": float(np.sqrt(nmf_sq / target_scale)) if target_scale > 0 else 0.0,
            "nmf_rmse": None if normalise else float(np.sqrt(nmf_sq / values)),
            "nmf_share": float(nmf_sq / sq) if sq > 0 else 0.0,
            "target_met": bool(
                lossless_met or not settings.lossless and self.reachable and sq <= self.target_sq * (1 + 1e-9)
            ),
            "pca_rmse_budget": float(np.sqrt(self.pca_sq / values)) if not normalise else None,
            "ranks": {
                "mean": float(ranks.mean()),
                "max": int(ranks.max(initial=0)),
                "histogram": {str(k): int(c) for k, c in enumerate(hist) if c},
            },
            "slots": plan.slots,
            "view_components": plan.counts_v.tolist(),
            "light_components": plan.counts_l.tolist(),
            "coefficients_per_texel": int(plan.counts_v.sum() + plan.counts_l.sum()),
            "coefficient_dtypes": [np.dtype(d).name for d in self.dtypes],
            "basis_dtype": np.dtype(self.basis_dtype).name,
            "quantisation_step": plan.step,
            "pca_searches": searches,
            "encode_passes": encodes,
            "peak_block_bytes": int(self.peak_block),
            "blocks": len(self.blocks),
        }


def compress(
    store: RawStore,
    out_dir: Path,
    settings: CompressSettings,
    blocks: list,
    levels: Levels,
    encoding: str,
    normalise: bool,
    steps: Steps,
    pool: ThreadPoolExecutor,
    timings: dict,
    t_start: float,
) -> dict:
    """The NMF-PCA of the raw store into out_dir's arrays and manifest, on `pool`; returns the report.
    normalise: the values are level-normalised (a relative, lossy target)."""
    report = _NmfPca(store, settings, blocks, levels, encoding, normalise, steps, out_dir).compress(pool, timings)
    timings["total"] = time.perf_counter() - t_start
    report["seconds"] = {name: round(v, 3) for name, v in timings.items()}
    return finish(store, out_dir, report, settings, report["view_components"], report["light_components"], encoding)
