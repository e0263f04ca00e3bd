"""The visual target of the Tucker transform: the coarsest quantisation step whose decoded BTF
slices stay within a slice FLIP limit (mean and 95th percentile) against the raw ones.

An RMSE target holds every BTF to the same relative error, but what a viewer sees of that error
differs from tile to tile: at 0.8 % the braid's slices sit at FLIP 0.015 / 0.032 and the spheres'
at 0.014 / 0.034, inside the 0.02 / 0.05 where differences start to be seen (docs/COMPRESSION.md).
The visual target spends that headroom: it keeps the bases the RMSE default chose and coarsens
the one step until the slices would show it.

The search decodes its slices from the cores themselves, for several steps in one pass over them
(the cores of a paper-size BTF are gigabytes): slice (o, i) of texel t at step q is

    s[t, c] = sum_jk U[o, j] q round(D_t[j, k] / q) W[c L + i, k]

then un-levelled and squared the way the stored form decodes it, so the FLIP it measures is the
FLIP of what will be written, at the exposure the report judges slices at. Its (view, light)
pairs are drawn apart from the report's (quality.py), so that the report's slice FLIP is an
independent check of the search.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numba import njit, prange

from usdbtf.compress.quality import exposure
from usdbtf.compress.quantise import stored_value
from usdbtf.formats.store import RawStore, release_pages

# The search's sample: this many views, each with this many lights (one view row of the basis serves
# all of a view's lights, so pairs that share views are cheap), drawn with their own seed.
SEARCH_VIEWS = 16
SEARCH_LIGHTS = 4
SEARCH_SEED = 1
# Steps tried per pass over the cores: first a ladder of LADDER steps 2^(1/2) apart from just
# under the RMSE default's step (the braid's and the spheres' errors came out at 1.35 and 1.25
# times the default's), then
# INNER steps within the bracket it found (to 2^(1/8): 9 % of the step).
LADDER = 5
LADDER_RATIO = 2**0.5
INNER = 3
# Texels decoded at once (their slices for every step tried).
SEARCH_CHUNK = 64


def search_pairs(views: int, lights: int) -> tuple[np.ndarray, np.ndarray]:
    """The search's views (V,) and, per view, its lights (V, P), sorted, from SEARCH_SEED."""
    rng = np.random.default_rng(SEARCH_SEED)
    chosen = np.sort(rng.choice(views, min(SEARCH_VIEWS, views), replace=False))
    per_view = min(SEARCH_LIGHTS, lights)
    return chosen, np.stack([np.sort(rng.choice(lights, per_view, replace=False)) for _ in chosen])


@njit(parallel=True, cache=True, nogil=True)
def _decode_slices(cores, steps, view_rows, light_rows, out):
    """out[s, t, v, p, c] = sum_jk view_rows[j, v] steps[s] round(cores[t, j, k] / steps[s])
    light_rows[v, p, c, k]: the level-normalised square roots of the search's slices as stored at
    each of the (ascending) steps. Each core coefficient is read once for all of them: one under
    half a step rounds to 0 there and at every coarser step."""
    m, kv, kl = cores.shape
    nv, np_ = light_rows.shape[0], light_rows.shape[1]
    ns = len(steps)
    for t in prange(m):
        acc = np.zeros((ns, kl, nv), np.float32)  # acc[s, k, v] = sum_j view_rows[j, v] round(d_jk / q_s)
        for j in range(kv):
            row = cores[t, j]
            view = view_rows[j]
            for k in range(kl):
                x = row[k]
                for s in range(ns):
                    if abs(x) < 0.5 * steps[s]:
                        break
                    d = stored_value(x, steps[s])
                    a = acc[s, k]
                    for v in range(nv):
                        a[v] += view[v] * d
        for s in range(ns):
            for v in range(nv):
                for p in range(np_):
                    for c in range(3):
                        x = 0.0
                        for k in range(kl):
                            x += acc[s, k, v] * light_rows[v, p, c, k]
                        out[s, t, v, p, c] = x * steps[s]


class SliceSearch:
    """The search's slices: the raw ones (read once) against those decoded at trial steps."""

    def __init__(self, store: RawStore, cores: np.ndarray, order: np.ndarray, basis_v, basis_l, levels):
        """cores (T, Kv, Kl) in the compressor's order: core row r is texel order[r] of the
        row-major (H, W) grid."""
        lay = store.layout
        self.shape = (lay.height, lay.width)
        self.cores = cores
        self.views, self.light_sel = search_pairs(lay.views, lay.lights)
        raw = [[store.image(int(o), int(i)) for i in lights] for o, lights in zip(self.views, self.light_sel)]
        self.exposure = exposure([im for row in raw for im in row])  # judged as the report judges (quality.py)
        self.raw = [[im * np.float32(self.exposure) for im in row] for row in raw]
        self.view_rows = np.ascontiguousarray(basis_v[self.views].T, np.float32)  # (Kv, V)
        cols = self.light_sel[:, :, None] + lay.lights * np.arange(3)[None, None, :]  # (V, P, 3): c L + i
        self.light_rows = np.ascontiguousarray(basis_l[cols], np.float32)  # (V, P, 3, Kl)
        # the un-levelling of a decoded square root: 1 / (texel gain * view gain * column gain)
        self.order = order
        self.texel_gain = levels.texel.ravel()[order]
        self.pair_gain = levels.view[self.views][:, None, None] * levels.cols[cols]  # (V, P, 3)
        self.passes = 0

    @property
    def pairs(self) -> int:
        return self.light_sel.size

    def flip(self, steps: np.ndarray) -> list[tuple[float, float]]:
        """(mean, p95) slice FLIP over the search's texels at each of the ascending steps: one pass
        over the cores."""
        from usdbtf.core.compare import flip_error

        steps = np.asarray(steps, np.float64)
        texels = len(self.cores)
        nv, np_ = self.light_sel.shape
        s = np.empty((len(steps), texels, nv, np_, 3), np.float64)
        for start in range(0, texels, SEARCH_CHUNK):
            chunk = self.cores[start : start + SEARCH_CHUNK]
            _decode_slices(chunk, steps, self.view_rows, self.light_rows, s[:, start : start + len(chunk)])
            release_pages(self.cores)
        self.passes += 1
        s /= self.texel_gain[None, :, None, None, None]
        s /= self.pair_gain[None, None]
        np.square(s, out=s)  # the decoder squares the sum
        s *= self.exposure
        h, w = self.shape
        images = np.empty_like(s, np.float32)
        images[:, self.order] = s  # core rows to the texel grid
        figures = []
        for decoded in images.reshape(len(steps), h, w, nv, np_, 3):
            maps = [flip_error(self.raw[v][p], decoded[:, :, v, p]) for v in range(nv) for p in range(np_)]
            values = np.concatenate([m.ravel() for m in maps])
            figures.append((float(values.mean()), float(np.percentile(values, 95))))
        return figures


def visual_step(
    flip: Callable[[np.ndarray], list[tuple[float, float]]],
    anchor: float,
    floor: float,
    ceiling: float,
    limits: tuple[float, float],
) -> tuple[float, tuple[float, float]]:
    """The coarsest step in [floor, ceiling] whose slice FLIP (flip(steps) -> [(mean, p95)]) is
    within limits, with that FLIP; the step before the first that fails, so that a search over
    a figure that is not quite monotone stays on the side that passes. floor and its FLIP when
    even floor fails. anchor: where the ladder starts (the RMSE default's step)."""

    def within(f: tuple[float, float]) -> bool:
        return f[0] <= limits[0] and f[1] <= limits[1]

    def first_failure(steps: np.ndarray) -> tuple[int, list]:
        figures = flip(steps)
        fails = [k for k, f in enumerate(figures) if not within(f)]
        return (fails[0] if fails else len(steps)), figures

    # 1. a ladder around the anchor, moved down or up until it brackets the limit
    lo = max(floor, min(anchor / LADDER_RATIO, ceiling))
    passed: tuple[float, tuple[float, float]] | None = None
    while True:
        steps = np.unique(np.clip(lo * LADDER_RATIO ** np.arange(LADDER), floor, ceiling))
        fail, figures = first_failure(steps)
        if fail > 0:
            passed = (float(steps[fail - 1]), figures[fail - 1])
        if fail == len(steps) and steps[-1] < ceiling:  # all pass: go up
            lo = float(steps[-1]) * LADDER_RATIO
        elif fail == 0 and passed is None and steps[0] > floor:  # none has passed yet: go down
            lo = max(floor, float(steps[0]) / LADDER_RATIO**LADDER)
        else:
            break
    if passed is None:
        return floor, figures[0]
    if fail == len(steps):  # the ceiling passes: every coefficient may round away
        return passed
    # 2. within the bracket: INNER steps between the last that passed and the first that failed
    lo, hi = passed[0], float(steps[fail])
    inner = lo * (hi / lo) ** (np.arange(1, INNER + 1) / (INNER + 1))
    fail, figures = first_failure(inner)
    return (float(inner[fail - 1]), figures[fail - 1]) if fail > 0 else passed
