"""BTF values at batches of hit points, straight from the compressed factors (docs/FORMAT.md
section 4), in one numba kernel: per texel slot j, F_j(o) = max(0, view coefficients . view basis)
and G_j(c, i) = max(0, light coefficients . light basis), summed over slots (and squared for the
"sqrt" encodings) at the neighbouring texels and grid directions, and blended between them. For
"tucker-sqrt", F_j(o) is column j of the view basis and no factor is clamped.

The coefficient maps are decoded from their textures once per render (BtfSampler). What is decoded
from them then depends on what fits the table budget (default_table_budget), fastest first: the
values themselves at every texel and direction pair, in half precision (eval_values: one read a
grid point; a Tucker BTF's values take half the bytes of its factor tables, whose slots number
about its views), or the factors at every direction (eval_tables: a dot product over the slots a
grid point, 11-14x faster than the coefficients on the Figure 13 bake), or nothing (eval_compressed,
the factors formed from the coefficients at each lookup; benchmarks/bench_render.py,
docs/RENDERING.md). Blending all
neighbours costs 4 texels x 4 view x 4 light directions; the renderer blends the four view
neighbours each at the four texels around where it sees the point (parallax; from the values in
one kernel, eval_values_blending_views), and takes the light neighbours that keep the point's
shadow (usdbtf.renderer.light_shadows). Picking one texel or one light at random instead
(BtfLookups.texel_lookups, light_lookups "pick") averages to the same image over a pixel's
samples at less cost a lookup and more noise.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from usdbtf.core.machine import machine_memory
from usdbtf.errors import UsageError
from usdbtf.formats.btf import BTF
from usdbtf.formats.compressed import SQUARED, TUCKER, offsets, to_dense
from usdbtf.renderer.footprint import Levels, half_pyramid, pick_levels, pyramid_bytes
from usdbtf.renderer.light_shadows import shadowed_light_weights
from usdbtf.renderer.lookup import direction_weights, steeper_rings, texel_weights


@njit(inline="always", cache=True)
def _pick(weights, xi):
    """Index k with probability weights[k] (they sum to 1); the rest are zeroed, k's set to 1."""
    acc = 0.0
    k = 3
    for j in range(4):
        acc += weights[j]
        if xi < acc and weights[j] > 0.0:
            k = j
            break
    while weights[k] == 0.0 and k > 0:  # rounding left xi past the last positive weight
        k -= 1
    for j in range(4):
        weights[j] = 1.0 if j == k else 0.0


@njit(inline="always", cache=True)
def _neighbours(n, fu, fv, wo, wi, xi, pick_texel, pick_light, light_idx, light_w, width, height, n_theta, n_phi, dirs):
    """Point n's texel, view and light neighbours and their weights (one view picked when xi has
    rows, and one texel too with pick_texel, one light with pick_light). With rows, light_idx,
    light_w (N, 4) are the light neighbours and weights (usdbtf.renderer.light_shadows) instead of
    wi's."""
    iu = np.empty(4, np.int64)
    iv = np.empty(4, np.int64)
    wt = np.empty(4)
    oi = np.empty(4, np.int64)
    ow = np.empty(4)
    ii = np.empty(4, np.int64)
    iw = np.empty(4)
    texel_weights(fu[n], fv[n], width, height, iu, iv, wt)
    direction_weights(wo[n, 0], wo[n, 1], wo[n, 2], n_theta, n_phi, dirs, oi, ow)
    if light_idx.shape[0]:
        for k in range(4):
            ii[k] = light_idx[n, k]
            iw[k] = light_w[n, k]
    else:
        direction_weights(wi[n, 0], wi[n, 1], wi[n, 2], n_theta, n_phi, dirs, ii, iw)
    if xi.shape[0]:
        if pick_texel:
            _pick(wt, xi[n, 0])
        _pick(ow, xi[n, 1])
        if pick_light:
            _pick(iw, xi[n, 2])
    return iu, iv, wt, oi, ow, ii, iw


@njit(inline="always", cache=True)
def _add_grid_point(out, n, weight, s0, s1, s2, square):
    """out[n] += weight x the value at one (texel, view, light) grid point whose factors sum to
    (s0, s1, s2): that sum, or its square for the "sqrt" encoding."""
    if square:
        s0 *= s0
        s1 *= s1
        s2 *= s2
    out[n, 0] += weight * s0
    out[n, 1] += weight * s1
    out[n, 2] += weight * s2


@njit(parallel=True, cache=True)
def eval_compressed(
    fu,
    fv,
    wo,
    wi,
    xi,
    pick_texel,
    pick_light,
    light_idx,
    light_w,
    view_coeffs,
    view_basis,
    light_coeffs,
    light_basis,
    view_counts,
    light_counts,
    view_off,
    light_off,
    rank,
    square,
    tucker,
    n_theta,
    n_phi,
    dirs,
    out,
):
    """out (N, 3) = BTF(fu, fv, wo, wi) for tile fractions fu, fv (N,) and unit tile-frame
    directions wo, wi (N, 3); 0 where either points below the surface.

    view_coeffs (H, W, Nv), view_basis (D, Pv), light_coeffs (H, W, Nl), light_basis (D, Pl, 3)
    float32, the coefficient maps as stored (slot j's components from view_off[j], light_off[j]
    on); view_counts, light_counts (K,) components per slot; rank (H, W) slots in use per texel;
    square: the factors' sum is the square root of the value (encodings "sqrt", "tucker-sqrt");
    tucker: slot j's view factor is view_basis[o, j] and no factor is clamped ("tucker-sqrt").
    xi (N, 3) uniform numbers: with N rows, one view neighbour is picked with probability equal to
    its interpolation weight, and with pick_texel one texel, with pick_light one light (stochastic
    filtering: the expected value is the interpolated BTF at up to a 16th of the cost, at the price
    of noise); with 0 rows the values at every neighbouring (texel, view, light) grid point are
    blended.
    light_idx, light_w (N, 4) int64 and float64, or with 0 rows: the light neighbours and their
    weights, when something other than wi's interpolation chose them (light_shadows).
    """
    height, width = rank.shape
    rank_cap = light_counts.shape[0]
    for n in prange(fu.shape[0]):
        out[n, 0] = 0.0
        out[n, 1] = 0.0
        out[n, 2] = 0.0
        if wo[n, 2] <= 0.0 or wi[n, 2] <= 0.0:
            continue
        iu, iv, wt, oi, ow, ii, iw = _neighbours(
            n, fu, fv, wo, wi, xi, pick_texel, pick_light, light_idx, light_w, width, height, n_theta, n_phi, dirs
        )
        view_factor = np.empty(rank_cap)
        for k in range(4):
            y = iv[k]
            x = iu[k]
            for a in range(4):
                if wt[k] * ow[a] == 0.0:
                    continue
                # F_j at this view, once for all four light neighbours
                for j in range(rank[y, x]):
                    if tucker:
                        view_factor[j] = view_basis[oi[a], j]
                        continue
                    f = 0.0
                    for p in range(view_counts[j]):
                        f += view_coeffs[y, x, view_off[j] + p] * view_basis[oi[a], p]
                    view_factor[j] = max(f, 0.0)
                for b in range(4):
                    weight = wt[k] * ow[a] * iw[b]
                    if weight == 0.0:
                        continue
                    s0 = 0.0
                    s1 = 0.0
                    s2 = 0.0
                    for j in range(rank[y, x]):
                        f = view_factor[j]
                        if f == 0.0:
                            continue
                        g0 = 0.0
                        g1 = 0.0
                        g2 = 0.0
                        for q in range(light_counts[j]):
                            c = light_coeffs[y, x, light_off[j] + q]
                            g0 += c * light_basis[ii[b], q, 0]
                            g1 += c * light_basis[ii[b], q, 1]
                            g2 += c * light_basis[ii[b], q, 2]
                        if not tucker:
                            g0 = max(g0, 0.0)
                            g1 = max(g1, 0.0)
                            g2 = max(g2, 0.0)
                        s0 += f * g0
                        s1 += f * g1
                        s2 += f * g2
                    _add_grid_point(out, n, weight, s0, s1, s2, square)


@njit(parallel=True, cache=True)
def eval_tables(
    fu,
    fv,
    wo,
    wi,
    xi,
    pick_texel,
    pick_light,
    light_idx,
    light_w,
    view_table,
    light_table,
    rank,
    square,
    n_theta,
    n_phi,
    dirs,
    out,
):
    """eval_compressed over decoded factors: view_table (H, W, D, K) = F_j(o) and light_table
    (H, W, D, K, 3) = G_j(c, i), both already clamped at zero where the encoding clamps (the same
    values, fewer operations: 4 loads per slot instead of P_j + 3 Q_j multiply-adds)."""
    height, width = rank.shape
    for n in prange(fu.shape[0]):
        out[n, 0] = 0.0
        out[n, 1] = 0.0
        out[n, 2] = 0.0
        if wo[n, 2] <= 0.0 or wi[n, 2] <= 0.0:
            continue
        iu, iv, wt, oi, ow, ii, iw = _neighbours(
            n, fu, fv, wo, wi, xi, pick_texel, pick_light, light_idx, light_w, width, height, n_theta, n_phi, dirs
        )
        for k in range(4):
            y = iv[k]
            x = iu[k]
            for a in range(4):
                for b in range(4):
                    weight = wt[k] * ow[a] * iw[b]
                    if weight == 0.0:
                        continue
                    s0 = 0.0
                    s1 = 0.0
                    s2 = 0.0
                    for j in range(rank[y, x]):
                        f = view_table[y, x, oi[a], j]
                        s0 += f * light_table[y, x, ii[b], j, 0]
                        s1 += f * light_table[y, x, ii[b], j, 1]
                        s2 += f * light_table[y, x, ii[b], j, 2]
                    _add_grid_point(out, n, weight, s0, s1, s2, square)


@njit(inline="always", cache=True)
def _add_value(out, n, weight, point, half):
    """out[n] += weight x one grid point's value, point (3,) the bits of its half-precision RGB."""
    out[n, 0] += weight * half[point[0]]
    out[n, 1] += weight * half[point[1]]
    out[n, 2] += weight * half[point[2]]


@njit(inline="always", cache=True)
def _add_level_value(out, n, weight, values, upper, upper_off, lv, y, x, o, i, half):
    """out[n] += weight x the value at texel (y, x), view o, light i of level lv: of values (H, W,
    D, L, 3) at level 0, else of the flat levels above it (upper, upper_off: footprint.Levels)."""
    if lv == 0:
        _add_value(out, n, weight, values[y, x, o, i], half)
        return
    d, lights = values.shape[2], values.shape[3]
    at = upper_off[lv] + (((y * (values.shape[1] >> lv) + x) * d + o) * lights + i) * 3
    out[n, 0] += weight * half[upper[at]]
    out[n, 1] += weight * half[upper[at + 1]]
    out[n, 2] += weight * half[upper[at + 2]]


@njit(parallel=True, cache=True)
def eval_values(
    fu,
    fv,
    wo,
    wi,
    xi,
    pick_texel,
    pick_light,
    light_idx,
    light_w,
    values,
    level,
    upper,
    upper_off,
    half,
    n_theta,
    n_phi,
    dirs,
    out,
):
    """eval_compressed over decoded values: values (H, W, D, D, 3) uint16, the bits of each grid
    point's half-precision value (view, then light), and half (65536,) float32 the value of each
    bit pattern (numba has no float16). level (N,) int64: the level each point reads (of upper,
    upper_off: usdbtf.renderer.footprint.Levels); empty: level 0 throughout."""
    for n in prange(fu.shape[0]):
        out[n, 0] = 0.0
        out[n, 1] = 0.0
        out[n, 2] = 0.0
        if wo[n, 2] <= 0.0 or wi[n, 2] <= 0.0:
            continue
        lv = level[n] if level.shape[0] else 0
        height, width = values.shape[0] >> lv, values.shape[1] >> lv
        iu, iv, wt, oi, ow, ii, iw = _neighbours(
            n, fu, fv, wo, wi, xi, pick_texel, pick_light, light_idx, light_w, width, height, n_theta, n_phi, dirs
        )
        for k in range(4):
            for a in range(4):
                for b in range(4):
                    weight = wt[k] * ow[a] * iw[b]
                    if weight == 0.0:
                        continue
                    _add_level_value(out, n, weight, values, upper, upper_off, lv, iv[k], iu[k], oi[a], ii[b], half)


@njit(inline="always", cache=True)
def _distance_up(hz, view, dirs):
    """How far the point at depth hz (z <= 0 below the reference plane) lies from the plane along
    grid view `view`: what its VMF distance is where that view sees the point."""
    return max(-hz, 0.0) / max(dirs[view, 2], 1e-6)


@njit(inline="always", cache=True)
def _seen_from(hx, hy, hz, view, dirs, vmf, sx, sy, hidden_margin, fu, fv):
    """The tile fractions where grid view `view` sees the point (hx, hy, hz) (tile metres, z <= 0
    below the reference plane): projected up along it to the plane; fu, fv where that view's VMF
    meets the geometry more than hidden_margin (metres) short of the point (hidden from it)."""
    up = _distance_up(hz, view, dirs)
    f = (hx + dirs[view, 0] * up) / sx
    g = (hy + dirs[view, 1] * up) / sy
    height, width = vmf.shape[1], vmf.shape[2]
    iu = int(math.floor((f - math.floor(f)) * width)) % width
    iv = int(math.floor((g - math.floor(g)) * height)) % height
    if vmf[view, iv, iu] < up - hidden_margin:
        return fu, fv
    return f, g


@njit(inline="always", cache=True)
def _meets_point(hz, view, f, g, dirs, vmf, hidden_margin):
    """Whether grid view `view`'s VMF at tile fractions (f, g) meets the geometry at the point at
    depth hz, within hidden_margin: not short of it (hidden) and not past it (the point then lies
    in space that view looks through)."""
    height, width = vmf.shape[1], vmf.shape[2]
    iu = int(math.floor((f - math.floor(f)) * width)) % width
    iv = int(math.floor((g - math.floor(g)) * height)) % height
    return abs(vmf[view, iv, iu] - _distance_up(hz, view, dirs)) <= hidden_margin


@njit(inline="always", cache=True)
def _keep_seeing_views(hx, hy, hz, oi, ow, n_phi, dirs, vmf, sx, sy, hidden_margin, fu, fv, seen_u, seen_v):
    """Zero the weights ow of the view neighbours oi from which the point (hx, hy, hz) is hidden
    (_seen_from) and renormalise the rest. Where none sees it (near the horizon, what lies between
    tall or floating geometry), each neighbour gives way in oi to the nearest of the grid
    directions up to STEEPER_DEGREES steeper at its azimuth whose VMF meets the point
    (_meets_point), and all four stay where none of those does either. seen_u, seen_v (4,) get
    where each neighbour sees the point (fu, fv for a hidden one, as _seen_from has it). Returns
    whether any does. A hidden neighbour's texel shows what hides the point (a floating sphere,
    lit) or, read at the view's own texel, another point: either brings its light into the
    point's shadow."""
    seen = 0.0
    for a in range(4):
        seen_u[a], seen_v[a] = fu, fv
        if ow[a] > 0.0:
            # NaN where hidden, until the weights are known
            seen_u[a], seen_v[a] = _seen_from(hx, hy, hz, oi[a], dirs, vmf, sx, sy, hidden_margin, np.nan, np.nan)
            if seen_u[a] == seen_u[a]:
                seen += ow[a]
    if seen == 0.0 and n_phi > 0:  # (an explicit direction set has no rings)
        for a in range(4):
            if ow[a] == 0.0:
                continue
            ring, azimuth = divmod(oi[a], n_phi)
            for r in range(ring - 1, max(ring - steeper_rings(len(dirs) // n_phi), 0) - 1, -1):
                b = r * n_phi + azimuth
                f, g = _seen_from(hx, hy, hz, b, dirs, vmf, sx, sy, hidden_margin, np.nan, np.nan)
                if f == f and _meets_point(hz, b, f, g, dirs, vmf, hidden_margin):
                    oi[a], seen_u[a], seen_v[a] = b, f, g
                    seen += ow[a]
                    break
    for a in range(4):
        hidden = seen_u[a] != seen_u[a]
        if hidden:
            seen_u[a], seen_v[a] = fu, fv
        if seen > 0.0:
            ow[a] = 0.0 if hidden else ow[a] / seen
    return seen > 0.0


@njit(inline="always", cache=True)
def _keep_texels_seeing(hz, view, dirs, vmf, hidden_margin, iu, iv, wt):
    """Zero the weights wt of the texels iu, iv (4,) from which grid view `view` does not see the
    point at depth hz below the reference plane, and renormalise the rest; all stay where none
    sees it. A texel sees the point where its VMF distance is the point's along the view, within
    hidden_margin: where a sphere's outline crosses the four, the others show the sphere in front
    of the point or the ground far behind it, which blending would bring into its shading."""
    up = _distance_up(hz, view, dirs)
    kept = 0.0
    for k in range(4):
        if wt[k] > 0.0 and abs(vmf[view, iv[k], iu[k]] - up) <= hidden_margin:
            kept += wt[k]
    if kept > 0.0:
        for k in range(4):
            wt[k] = wt[k] / kept if abs(vmf[view, iv[k], iu[k]] - up) <= hidden_margin else 0.0


@njit(parallel=True, cache=True)
def texels_seeing(fu, fv, view, hit, level, sharp, dirs, vmf, sx, sy, hidden_margin, nearest, pick, xi, cu, cv, cw):
    """The texels a lookup of grid view view[n] reads for the point hit[n], as
    eval_values_blending_views reads them: the four bilinear ones of the point's level (level
    (N,), or none: level 0) where the view sees the point (_seen_from), at level 0 and where sharp
    (N,) holds (none: everywhere) only those that see it (_keep_texels_seeing); around (fu, fv)[n],
    all four, where it is hidden from the view.
    With nearest, the nearest alone; with pick, one of them picked by xi[n, 0]. Written as their
    centres' tile fractions cu, cv and their weights cw (N, 4), for the lookups that take a
    position rather than texels (a texel's centre reads that texel alone)."""
    height0, width0 = vmf.shape[1], vmf.shape[2]
    for n in prange(fu.shape[0]):
        iu = np.empty(4, np.int64)
        iv = np.empty(4, np.int64)
        wt = np.empty(4)
        lv = level[n] if level.shape[0] else 0
        width, height = width0 >> lv, height0 >> lv
        f, g = _seen_from(hit[n, 0], hit[n, 1], hit[n, 2], view[n], dirs, vmf, sx, sy, hidden_margin, np.nan, np.nan)
        seen = f == f
        texel_weights(f if seen else fu[n], g if seen else fv[n], width, height, iu, iv, wt)
        if nearest:
            best = np.argmax(wt)
            for k in range(4):
                wt[k] = 1.0 if k == best else 0.0
        elif lv == 0 and seen and (sharp.shape[0] == 0 or sharp[n]):
            _keep_texels_seeing(hit[n, 2], view[n], dirs, vmf, hidden_margin, iu, iv, wt)
        if pick:
            _pick(wt, xi[n, 0])
        for k in range(4):
            cu[n, k] = (iu[k] + 0.5) / width
            cv[n, k] = (iv[k] + 0.5) / height
            cw[n, k] = wt[k]


@njit(parallel=True, cache=True)
def eval_values_blending_views(
    fu,
    fv,
    wo,
    wi,
    xi,
    pick_texel,
    pick_light,
    light_idx,
    light_w,
    hit,
    sharp,
    vmf,
    sx,
    sy,
    hidden_margin,
    values,
    level,
    upper,
    upper_off,
    half,
    n_theta,
    n_phi,
    dirs,
    out,
):
    """eval_values with every grid view neighbour of wo read at the texels where it sees hit
    (_seen_from; at level 0 and where sharp (N,) holds, or everywhere for an empty sharp, only
    those that see it: _keep_texels_seeing) and blended, in one pass: the same values as
    evaluating each view neighbour in turn (BtfSampler._blend_views), without the passes of numpy
    between. xi (N, 3) picks the texel with pick_texel and the light with pick_light as
    eval_compressed does, level the level as eval_values takes it. As there, a light below the
    surface gives 0; a view below it still gives its grid neighbours' values (a view neighbour's
    lookup sees only the grid direction)."""
    for n in prange(fu.shape[0]):
        out[n, 0] = 0.0
        out[n, 1] = 0.0
        out[n, 2] = 0.0
        if wi[n, 2] <= 0.0:
            continue
        lv = level[n] if level.shape[0] else 0
        height, width = values.shape[0] >> lv, values.shape[1] >> lv
        oi = np.empty(4, np.int64)
        ow = np.empty(4)
        ii = np.empty(4, np.int64)
        iw = np.empty(4)
        iu = np.empty(4, np.int64)
        iv = np.empty(4, np.int64)
        wt = np.empty(4)
        direction_weights(wo[n, 0], wo[n, 1], wo[n, 2], n_theta, n_phi, dirs, oi, ow)
        seen_u = np.empty(4)
        seen_v = np.empty(4)
        hx, hy, hz = hit[n, 0], hit[n, 1], hit[n, 2]
        seeing = _keep_seeing_views(
            hx, hy, hz, oi, ow, n_phi, dirs, vmf, sx, sy, hidden_margin, fu[n], fv[n], seen_u, seen_v
        )
        if light_idx.shape[0]:
            for b in range(4):
                ii[b] = light_idx[n, b]
                iw[b] = light_w[n, b]
        else:
            direction_weights(wi[n, 0], wi[n, 1], wi[n, 2], n_theta, n_phi, dirs, ii, iw)
        if pick_light:
            _pick(iw, xi[n, 2])
        for a in range(4):
            if ow[a] == 0.0:
                continue
            texel_weights(seen_u[a], seen_v[a], width, height, iu, iv, wt)
            if lv == 0 and seeing and (sharp.shape[0] == 0 or sharp[n]):
                _keep_texels_seeing(hit[n, 2], oi[a], dirs, vmf, hidden_margin, iu, iv, wt)
            if pick_texel:
                _pick(wt, xi[n, 0])
            for k in range(4):
                if wt[k] == 0.0:
                    continue
                for b in range(4):
                    weight = ow[a] * wt[k] * iw[b]
                    if weight == 0.0:
                        continue
                    _add_level_value(out, n, weight, values, upper, upper_off, lv, iv[k], iu[k], oi[a], ii[b], half)


# The kernels' level arguments where every point reads level 0.
_LEVEL_0 = (np.zeros(0, np.int64), np.zeros(0, np.uint16), np.zeros(1, np.int64))


def _level_args(picked) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(level, upper, upper_off) for the values kernels from picked (level (N,), Levels) or None."""
    if picked is None:
        return _LEVEL_0
    level, levels = picked
    return np.ascontiguousarray(level, np.int64), levels.flat, levels.offsets


def _rows(rows, light_idx, light_w, picked, sharp):
    """((light_idx, light_w), picked, sharp) of the lookups `rows` only (the light neighbours,
    where given per point; the levels picked and which lookups are sharp, where any)."""
    lights = (light_idx[rows], light_w[rows]) if len(light_idx) else (light_idx, light_w)
    return lights, None if picked is None else (picked[0][rows], picked[1]), None if sharp is None else sharp[rows]


def _sharp_arg(sharp):
    """sharp (N,) bool for the kernels, as (0,) for all."""
    return np.zeros(0, np.bool_) if sharp is None else np.ascontiguousarray(sharp, np.bool_)


def _float64(*arrays):
    """The arrays as C-contiguous float64 (what the kernels take); None stays None."""
    return tuple(None if a is None else np.ascontiguousarray(a, np.float64) for a in arrays)


# Rings and meridians of the quadrature that integrates the light interpolation's weights.
WEIGHT_QUADRATURE = (256, 512)


def light_integral_weights(dirs: np.ndarray, n_theta: int, n_phi: int) -> np.ndarray:
    """(D,) the solid angle each grid direction's interpolation weight integrates to over the
    hemisphere (they sum to 2 pi): sum_i w_i f_i is then the integral of the interpolated f, to
    the quadrature's precision (midpoints of WEIGHT_QUADRATURE cells, exact solid angles)."""
    rings, meridians = WEIGHT_QUADRATURE
    edges = np.linspace(0.0, 0.5 * np.pi, rings + 1)
    theta = 0.5 * (edges[:-1] + edges[1:])
    phi = (np.arange(meridians) + 0.5) * (2 * np.pi / meridians)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    w = np.ascontiguousarray(np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3))
    solid = np.repeat((np.cos(edges[:-1]) - np.cos(edges[1:])) * (2 * np.pi / meridians), meridians)
    idx, weights = np.empty((len(w), 4), np.int64), np.empty((len(w), 4))
    view_neighbours(w, n_theta, n_phi, np.ascontiguousarray(dirs, np.float64), idx, weights)
    return np.bincount(idx.ravel(), (weights * solid[:, None]).ravel(), minlength=len(dirs))


# The float32 value of every half-precision bit pattern: eval_values' decoder.
HALF_VALUES = np.arange(1 << 16, dtype=np.uint16).view(np.float16).astype(np.float32)
# Bytes of float32 work per block of texels while their values are decoded.
VALUE_BLOCK_BYTES = 64 << 20


@njit(parallel=True, cache=True)
def view_neighbours(wo, n_theta, n_phi, dirs, idx, weights):
    """idx, weights (N, 4): the grid view neighbours of each wo and their blend weights."""
    for n in prange(wo.shape[0]):
        oi = np.empty(4, np.int64)
        ow = np.empty(4)
        direction_weights(wo[n, 0], wo[n, 1], wo[n, 2], n_theta, n_phi, dirs, oi, ow)
        for a in range(4):
            idx[n, a] = oi[a]
            weights[n, a] = ow[a]


@njit(parallel=True, cache=True)
def view_neighbours_seeing(wo, hit, n_theta, n_phi, dirs, vmf, sx, sy, hidden_margin, idx, weights):
    """view_neighbours, with the weights of the neighbours from which the points hit (N, 3) are
    hidden moved to those that see them (_keep_seeing_views)."""
    for n in prange(wo.shape[0]):
        oi = np.empty(4, np.int64)
        ow = np.empty(4)
        direction_weights(wo[n, 0], wo[n, 1], wo[n, 2], n_theta, n_phi, dirs, oi, ow)
        seen_u, seen_v = np.empty(4), np.empty(4)  # where each neighbour sees the point: not needed here
        _keep_seeing_views(
            hit[n, 0], hit[n, 1], hit[n, 2], oi, ow, n_phi, dirs, vmf, sx, sy, hidden_margin, 0.0, 0.0, seen_u, seen_v
        )
        for a in range(4):
            idx[n, a] = oi[a]
            weights[n, a] = ow[a]


@njit(parallel=True, cache=True)
def picked_views(wo, xi, hit, n_theta, n_phi, dirs, vmf, sx, sy, hidden_margin, out):
    """out (N,) the view neighbour of each wo that sees the point hit (view_neighbours_seeing)
    picked with xi[:, 1]."""
    for n in prange(wo.shape[0]):
        oi = np.empty(4, np.int64)
        ow = np.empty(4)
        direction_weights(wo[n, 0], wo[n, 1], wo[n, 2], n_theta, n_phi, dirs, oi, ow)
        seen_u, seen_v = np.empty(4), np.empty(4)  # where each neighbour sees the point: not needed here
        _keep_seeing_views(
            hit[n, 0], hit[n, 1], hit[n, 2], oi, ow, n_phi, dirs, vmf, sx, sy, hidden_margin, 0.0, 0.0, seen_u, seen_v
        )
        _pick(ow, xi[n, 1])
        k = 0
        while ow[k] == 0.0:
            k += 1
        out[n] = oi[k]


@dataclass(frozen=True)
class BtfLookups:
    """How the renderer's BTF lookups interpolate between grid texels and directions
    (docs/RENDERING.md, "BTF evaluation"); each field's first choice is the default.

    view_interpolation: "parallax", each grid view neighbour read at the texel where it sees the
    point the view saw (reproject), or "blend", read at the same texel. view_lookups (with
    parallax): "blend" all four view neighbours, each at its own texel, or "pick" one with its
    weight's probability. texel_lookups: "blend" the four texels around the point (bilinear), or
    "pick" one with its weight's probability (a quarter of the reads; measured noisier for the same
    time from decoded values, docs/RENDERING.md). light_lookups: "blend" the
    light neighbours, or "pick" one with its weight's probability. shadow_interpolation: "vmf",
    only the light neighbours whose baked shadow agrees with the VMF's for the light
    (usdbtf.renderer.light_shadows), or "blend" them all (shadows cross-fade). texel_filter:
    "bilinear", four texels, or "nearest", the one under the point. footprint_filter: "mip", a
    lookup given its footprint reads the decoded values' level whose texels are that wide
    (usdbtf.renderer.footprint), or "none", level 0 always."""

    view_interpolation: str = "parallax"
    view_lookups: str = "blend"
    texel_lookups: str = "blend"
    light_lookups: str = "blend"
    shadow_interpolation: str = "vmf"
    texel_filter: str = "bilinear"
    footprint_filter: str = "mip"

    CHOICES = {
        "view_interpolation": ("parallax", "blend"),
        "view_lookups": ("blend", "pick"),
        "texel_lookups": ("blend", "pick"),
        "light_lookups": ("blend", "pick"),
        "shadow_interpolation": ("vmf", "blend"),
        "texel_filter": ("bilinear", "nearest"),
        "footprint_filter": ("mip", "none"),
    }

    def __post_init__(self):
        for name, choices in self.CHOICES.items():
            if getattr(self, name) not in choices:
                raise UsageError(f"{name} must be one of {', '.join(choices)}, got {getattr(self, name)!r}")


# A point seen at a texel counts as hidden from a neighbouring view direction when that direction's
# VMF meets the geometry this fraction of the tile's depth short of it.
PARALLAX_OCCLUSION = 0.1


# Decoded factor tables (F and G at every direction, per texel and slot) are built when they take
# at most a quarter of the machine's memory, shared among a render's BTFs, and never less than
# this many bytes; above it, values are computed from the coefficients at each lookup.
TABLE_BUDGET_BYTES = 1 << 30


def default_table_budget(btf_count: int = 1) -> int:
    """Bytes of decoded tables each of a render's btf_count BTFs may take (see TABLE_BUDGET_BYTES)."""
    return max(TABLE_BUDGET_BYTES, machine_memory() // 4 // max(btf_count, 1))


class BtfSampler:
    """One BTF, decoded once, evaluated at batches of points (the renderer's BTF lookups).

    raw=True evaluates the uncompressed BTF kept by `--keep-raw` instead (slower: a gather from
    the raw store's blocks per batch)."""

    FORMS = ("values", "tables", "coefficients")

    def __init__(self, btf: BTF, raw: bool = False, table_budget: int | None = None, form: str | None = None):
        """form: what is decoded for the lookups (FORMS; None: the first that fits table_budget,
        default_table_budget() when None): every value, the factor tables, or only the
        coefficient maps."""
        if form is not None and form not in self.FORMS:
            raise UsageError(f"form must be one of {', '.join(self.FORMS)}, got {form!r}")
        self.btf = btf
        self._vmf = None  # read at the first lookup that needs it (the vmf property)
        self._ambient = None  # built at the first lookup that needs it (the ambient_values property)
        self._levels = {}  # the filtered levels of the values and of ambient's table (_levels_of)
        self.raw = raw or btf.compressed is None
        # what bounces off the BTF are drawn from (usdbtf.core.light_cells); None: the cosine
        self.importance = btf.light_importance()
        grid = btf.record.direction_grid
        self.n_theta, self.n_phi = grid if grid else (0, 0)
        self.dirs = np.ascontiguousarray(btf.directions, np.float64)
        self.form = "raw"
        self.view_table = self.light_table = self.values = None
        if self.raw:
            _ = btf.raw  # an InputError now if the bake kept no raw BTF
            return
        c = btf.compressed
        # The coefficient maps as stored, (H, W, N) float32, read with each slot's offset: the
        # zero-padded (H, W, K, max P) form would be a second copy of gigabytes at the paper's size.
        self.view_coeffs = np.ascontiguousarray(c.flat_coeffs("view"), np.float32)
        self.light_coeffs = np.ascontiguousarray(c.flat_coeffs("light"), np.float32)
        self.view_basis = np.ascontiguousarray(c.view_basis, np.float32)
        self.light_basis = np.ascontiguousarray(c.light_basis, np.float32)
        self.view_counts = np.ascontiguousarray(c.view_counts, np.int64)
        self.light_counts = np.ascontiguousarray(c.light_counts, np.int64)
        self.view_off, self.light_off = offsets(self.view_counts), offsets(self.light_counts)
        self.square = c.encoding in SQUARED
        self.tucker = c.encoding == TUCKER
        self.texels = self.light_coeffs.shape[:2]
        self.rank = None  # the slots in use per texel, for the lookups over slots (_slots_in_use)
        budget = default_table_budget() if table_budget is None else table_budget
        if form is None:
            h, w = self.texels
            values_bytes = self.value_bytes + pyramid_bytes(self.value_bytes, h, w)  # with its levels
            fits = {"values": values_bytes <= budget, "tables": self.table_bytes <= budget}
            form = next((f for f in self.FORMS if fits.get(f, True)), "coefficients")
        if form == "values" and not self._decode_values():
            form = "tables"  # a value past half precision's range: the factors instead
        if form == "tables":
            self._decode_tables()
        if form != "values":
            self.rank = self._slots_in_use()
        self.form = form
        if form == "values":  # the lookups need nothing else: the coefficient maps (gigabytes) go
            self.view_coeffs = self.light_coeffs = None
            btf.forget_compressed()

    def _slots_in_use(self) -> np.ndarray:
        """(H, W) int64 per texel, the slots up to its last in use: past a texel's NMF rank every
        coefficient is zero (a Tucker slot's view factor is a basis column: its light coefficients
        alone say). Slot by slot: no temporary the size of the maps."""
        rank = np.zeros(self.texels, np.int64)
        for j in range(len(self.light_counts)):
            used = np.any(self.light_coeffs[:, :, self.light_off[j] : self.light_off[j + 1]] != 0, axis=2)
            if not self.tucker:
                used &= np.any(self.view_coeffs[:, :, self.view_off[j] : self.view_off[j + 1]] != 0, axis=2)
            rank[used] = j + 1
        return rank

    @property
    def value_bytes(self) -> int:
        """Bytes the decoded values take: H x W x D x D x RGB half floats."""
        h, w = self.texels
        return 2 * 3 * h * w * len(self.view_basis) * len(self.light_basis)

    @property
    def table_bytes(self) -> int:
        """Bytes the decoded tables take: H x W x D x K float32 for views (none for Tucker, whose
        view factors are the basis), 3 times that for lights."""
        h, w = self.texels
        k = len(self.light_counts)
        return 4 * h * w * k * ((0 if self.tucker else len(self.view_basis)) + 3 * len(self.light_basis))

    def _decode_tables(self) -> None:
        """F_j(o) and G_j(c, i) of every texel, slot and direction, clamped (but for Tucker), as BLAS
        products."""
        h, w = self.light_coeffs.shape[:2]
        k = len(self.light_counts)
        clamp = (lambda x: x) if self.tucker else (lambda x: np.maximum(x, 0))
        if self.tucker:  # the same view factors at every texel: the basis, not a copy per texel
            self.view_table = np.broadcast_to(self.view_basis[None, None, :, :k], (h, w, len(self.view_basis), k))
        else:
            view_coeffs = to_dense(self.view_coeffs, self.view_counts)
            self.view_table = np.ascontiguousarray(
                np.maximum(view_coeffs @ self.view_basis.T, 0).transpose(0, 1, 3, 2)
            )  # (H, W, Dv, K)
        light_coeffs = to_dense(self.light_coeffs, self.light_counts)
        self.light_table = np.empty((h, w, len(self.light_basis), k, 3), np.float32)
        for c in range(3):
            self.light_table[..., c] = clamp(light_coeffs @ self.light_basis[:, :, c].T).transpose(0, 1, 3, 2)

    def _value_blocks(self) -> Iterator[tuple[int, int, np.ndarray]]:
        """Every grid point's value, a block of texels at a time: (start, stop, values (m, D, D, 3)
        float32) over the row-major texels, as BLAS products: for Tucker (U C_t) W^T, the cheaper
        order, for the NMF the clamped factors F_t G_t; squared for the "sqrt" encodings. From the
        raw store's blocks for a raw sampler."""
        d = len(self.dirs)  # views and lights share one direction set
        block = max(1, VALUE_BLOCK_BYTES // (4 * d * d * 3))
        if self.raw:
            store = self.btf.raw
            h, w = store.shape[:2]
            rows = max(1, block // w)
            for r0 in range(0, h, rows):
                r1 = min(h, r0 + rows)
                yield r0 * w, r1 * w, store.texel_block(r0, r1, 0, w).reshape((r1 - r0) * w, d, d, 3)
            return
        h, w = self.texels
        k = len(self.light_counts)
        # light basis as (P, D x RGB): a product's rows are then (D, RGB) images of a slot
        light_rows = np.ascontiguousarray(self.light_basis.transpose(1, 0, 2).reshape(-1, d * 3))
        light_coeffs = self.light_coeffs.reshape(h * w, self.light_coeffs.shape[2])
        view_coeffs = self.view_coeffs.reshape(h * w, self.view_coeffs.shape[2])
        for start in range(0, h * w, block):
            stop = min(start + block, h * w)
            light = to_dense(light_coeffs[start:stop], self.light_counts)  # (m, K, P)
            if self.tucker:
                a = (self.view_basis[:, :k] @ light) @ light_rows  # (m, D, D x RGB)
            else:
                view = np.maximum(to_dense(view_coeffs[start:stop], self.view_counts) @ self.view_basis.T, 0)
                a = view.transpose(0, 2, 1) @ np.maximum(light @ light_rows, 0)  # F (m, D, K) G (m, K, D x RGB)
            if self.square:
                np.square(a, out=a)
            yield start, stop, a.reshape(stop - start, d, d, 3)

    def _decode_values(self) -> bool:
        """Every grid point's value, in half precision (_value_blocks). False (nothing kept) where a
        value does not fit half precision."""
        h, w = self.texels
        d = len(self.dirs)
        values = np.empty((h * w, d, d, 3), np.float16)
        for start, stop, a in self._value_blocks():
            if not np.isfinite(a).all() or np.abs(a).max(initial=0.0) > np.finfo(np.float16).max:
                return False
            values[start:stop] = a
        self.values = values.reshape(h, w, d, d, 3).view(np.uint16)
        return True

    @property
    def ambient_values(self) -> np.ndarray:
        """(H, W, D, 1, 3) uint16, the half-precision bits of each texel's and grid view's
        integral over the lights divided by pi (ambient's table), built at the first call."""
        if self._ambient is None:
            weights = light_integral_weights(self.dirs, self.n_theta, self.n_phi).astype(np.float32) / np.float32(np.pi)
            w, h = self.btf.resolution
            out = np.empty((h * w, len(self.dirs), 3), np.float32)
            if self.values is not None:
                flat = self.values.reshape(h * w, len(self.dirs), len(self.dirs), 3)
                block = max(1, VALUE_BLOCK_BYTES // (4 * flat[0].size))
                for start in range(0, h * w, block):
                    a = HALF_VALUES[flat[start : start + block]]
                    out[start : start + block] = np.einsum("tvlc,l->tvc", a, weights)
            else:
                for start, stop, a in self._value_blocks():
                    out[start:stop] = np.einsum("tvlc,l->tvc", a, weights)
            self._ambient = out.astype(np.float16).reshape(h, w, len(self.dirs), 1, 3).view(np.uint16)
        return self._ambient

    @property
    def nbytes(self) -> int:
        """Bytes held for the BTF: the coefficient maps, and the decoded values or tables and the
        filtered levels when built."""
        levels = sum(table.nbytes for table in self._levels.values())
        if self.raw:
            return levels
        if self.values is not None:
            return self.value_bytes + levels
        tables = self.table_bytes if self.light_table is not None else 0
        return self.view_coeffs.nbytes + self.light_coeffs.nbytes + tables + levels

    @property
    def vmf(self) -> np.ndarray:
        """(D, H, W) float32 VMF, read at the first lookup that needs it."""
        if self._vmf is None:
            self._vmf = self.btf.vmf_volume()
        return self._vmf

    def _tile_depth(self, hit: np.ndarray) -> float:
        """The tile's depth in metres (for bakes that did not record it: the deepest point seen)."""
        return self.btf.record.tile_depth or float(np.max(-hit[:, 2], initial=0.0))

    def shadowed_lights(self, hit: np.ndarray, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(indices, weights) (N, 4) of the light neighbours of wi to blend at the points seen, hit
        (tile metres): those whose baked shadow agrees with the VMF's for wi (light_shadows)."""
        idx = np.empty((len(wi), 4), np.int64)
        weights = np.empty((len(wi), 4))
        sx, sy = self.btf.record.tile_size
        shadowed_light_weights(
            hit, wi, self.vmf, self.dirs, self.n_theta, self.n_phi, sx, sy, self._tile_depth(hit), idx, weights
        )
        return idx, weights

    def pick_view(self, wo, xi, hit) -> np.ndarray:
        """(N,) the grid view neighbour of each wo that xi[:, 1] picks (as the blend would weigh
        it) among those that see the point the view saw, hit (N, 3) in tile metres (z <= 0 below
        the reference plane, the march's VMF hit; view_neighbours_seeing); where none does, among
        all four."""
        idx = np.empty(len(wo), np.int64)
        sx, sy = self.btf.record.tile_size
        margin = PARALLAX_OCCLUSION * self._tile_depth(hit)
        picked_views(wo, xi, hit, self.n_theta, self.n_phi, self.dirs, self.vmf, sx, sy, margin, idx)
        return idx

    def _read_seeing(self, fu, fv, view, wi, xi, hit, light_idx, light_w, lookups, table, picked, sharp) -> np.ndarray:
        """(N, 3) grid views view (N,) read where they see the points hit (texels_seeing: blending
        them there rather than at (fu, fv) follows parallax, without it floating and tall geometry
        doubles), one lookup pass per texel; where a view does not see its point, at (fu, fv)."""
        n = len(fu)
        out = np.zeros((n, 3))
        cu, cv, cw = np.empty((n, 4)), np.empty((n, 4)), np.empty((n, 4))
        sx, sy = self.btf.record.tile_size
        margin = PARALLAX_OCCLUSION * self._tile_depth(hit)
        level = np.zeros(0, np.int64) if picked is None else np.ascontiguousarray(picked[0], np.int64)
        nearest, pick = lookups.texel_filter == "nearest", lookups.texel_lookups == "pick"
        view = np.ascontiguousarray(view, np.int64)
        args = (fu, fv, view, hit, level, _sharp_arg(sharp), self.dirs, self.vmf, sx, sy, margin, nearest, pick, xi)
        texels_seeing(*args, cu, cv, cw)
        for k in range(4):
            m = np.flatnonzero(cw[:, k] > 0)
            if len(m) == 0:
                continue
            lights, picked_m, _ = _rows(m, light_idx, light_w, picked, None)
            wo = self.dirs[view[m]]
            value = self._evaluate(cu[m, k], cv[m, k], wo, wi[m], xi[m], *lights, lookups, table, picked_m)
            out[m] += cw[m, k, None] * value
        return out

    def __call__(
        self,
        fu: np.ndarray,
        fv: np.ndarray,
        wo: np.ndarray,
        wi: np.ndarray,
        xi: np.ndarray | None = None,
        hit: np.ndarray | None = None,
        lookups: BtfLookups = BtfLookups(),
        footprint: np.ndarray | None = None,
    ) -> np.ndarray:
        """(N, 3) float64 BTF values (tile fractions fu, fv; tile-frame unit directions wo, wi).
        xi (N, 3) uniform numbers for the lookups' random picks (lookups: a view direction,
        without parallax or with view_lookups "pick"; a texel and a light where texel_lookups and
        light_lookups pick; the footprint's level; see eval_compressed); None blends them all at
        one texel (BTF.eval's value). hit (N, 3): the points seen, in tile metres, which the parallax view interpolation
        (reproject; with xi, on a grid) and the shadow-keeping light lookups follow. footprint
        (N,): how wide each lookup's pixel is on the tile, in tile metres, for the footprint filter
        (with xi, from the decoded values; _filtered)."""
        if len(fu) == 0:
            return np.zeros((0, 3))
        fu, fv, wo, wi, hit = _float64(fu, fv, wo, wi, hit)
        on_grid = hit is not None and self.n_theta > 0
        light_idx, light_w = np.zeros((0, 4), np.int64), np.zeros((0, 4))
        if on_grid and lookups.shadow_interpolation == "vmf":
            light_idx, light_w = self.shadowed_lights(hit, wi)
        return self._filtered(fu, fv, wo, wi, xi, hit, light_idx, light_w, lookups, footprint, "values")

    def ambient(
        self,
        fu: np.ndarray,
        fv: np.ndarray,
        wo: np.ndarray,
        xi: np.ndarray | None = None,
        hit: np.ndarray | None = None,
        lookups: BtfLookups = BtfLookups(),
        footprint: np.ndarray | None = None,
    ) -> np.ndarray:
        """(N, 3) the integral over the light hemisphere, divided by pi, of the BTF as __call__
        reads it with the same arguments and its lights blended (shadow_interpolation and
        light_lookups "blend"): what a constant dome of radiance 1 gives the points, their shadows
        within the tile included, and nothing else in its way. Exact to the interpolant (the grid
        lights' weights integrated once, light_integral_weights), so a control variate built on it
        keeps the render unbiased."""
        n = len(fu)
        if n == 0:
            return np.zeros((0, 3))
        up = np.zeros((n, 3))
        up[:, 2] = 1.0  # any light above the surface: the table's one "light" is the integral
        light_idx, light_w = np.zeros((n, 4), np.int64), np.zeros((n, 4))
        light_w[:, 0] = 1.0
        fu, fv, wo, hit = _float64(fu, fv, wo, hit)
        return self._filtered(fu, fv, wo, up, xi, hit, light_idx, light_w, lookups, footprint, "ambient")

    def _levels_of(self, name: str) -> Levels | None:
        """The filtered levels (usdbtf.renderer.footprint.half_pyramid) of the decoded values
        (name "values") or of ambient's table ("ambient"), built at the first lookup that reads
        them; None for both where the values are not decoded (the dome's control variate needs
        its integral and its values filtered alike)."""
        if self.values is None:
            return None
        if name not in self._levels:
            self._levels[name] = half_pyramid(self.values if name == "values" else self.ambient_values)
        return self._levels[name]

    def _filtered(self, fu, fv, wo, wi, xi, hit, light_idx, light_w, lookups, footprint, name) -> np.ndarray:
        """_lookup over the values or ambient's table (name, _levels_of), each point at the level
        its footprint picks (pick_levels, with what xi's texel column leaves it to pick its texel).
        Without a footprint or xi, or with footprint_filter "none", level 0 throughout. Lookups
        whose footprint is wider than a texel stand for the mean of the texels under it, which a
        refinement of one point's own texels (_keep_texels_seeing) would not keep: they blend
        theirs by position alone (`sharp`)."""
        base = None if name == "values" else self.ambient_values
        sharp = None  # all within a texel (a bounce's hits, a near surface)
        if footprint is not None:
            (width, height), (sx, sy) = self.btf.resolution, self.btf.record.tile_size
            texels = np.asarray(footprint, np.float64) * math.sqrt(width * height / (sx * sy))
            sharp = None if (texels <= 1.0).all() else texels <= 1.0
        levels = None
        if sharp is not None and xi is not None and lookups.footprint_filter == "mip":
            levels = self._levels_of(name)
        if levels is None or levels.count == 1:
            return self._lookup(fu, fv, wo, wi, xi, hit, light_idx, light_w, lookups, base, None, sharp)
        xi = np.array(xi, np.float64)
        level, xi[:, 0] = pick_levels(texels, xi[:, 0], levels.count)
        return self._lookup(fu, fv, wo, wi, xi, hit, light_idx, light_w, lookups, base, (level, levels), sharp)

    def _lookup(
        self, fu, fv, wo, wi, xi, hit, light_idx, light_w, lookups, table, picked=None, sharp=None
    ) -> np.ndarray:
        """__call__ once the light neighbours are known: the view interpolation, then the form's
        kernel; table (H, W, D, L, 3) half bits: read these values instead of the BTF's; picked:
        (level (N,), Levels), the level each point reads of table's or the values' levels; sharp
        (N,) bool: the lookups whose texels are those that see their point (None: all)."""
        if hit is not None and self.n_theta > 0 and lookups.view_interpolation == "parallax" and xi is not None:
            xi = np.ascontiguousarray(xi, np.float64)
            if lookups.view_lookups == "blend":
                return self._blend_views(fu, fv, wo, wi, xi, hit, light_idx, light_w, lookups, table, picked, sharp)
            view = self.pick_view(wo, xi, hit)
            return self._read_seeing(fu, fv, view, wi, xi, hit, light_idx, light_w, lookups, table, picked, sharp)
        return self._evaluate(fu, fv, wo, wi, xi, light_idx, light_w, lookups, table, picked)

    def _blend_views(self, fu, fv, wo, wi, xi, hit, light_idx, light_w, lookups, table=None, picked=None, sharp=None):
        """(N, 3) the four grid view neighbours of each wo, each read at the texels where it sees
        hit (texels_seeing), blended by their weights: in one kernel from the values, else one
        lookup pass per neighbour and texel (_read_seeing)."""
        n = len(fu)
        out = np.zeros((n, 3))
        values = self.values if table is None else table
        if values is not None and lookups.texel_filter == "bilinear":
            sx, sy = self.btf.record.tile_size
            margin = PARALLAX_OCCLUSION * self._tile_depth(hit)
            picks = lookups.texel_lookups == "pick", lookups.light_lookups == "pick"
            args = (fu, fv, wo, wi, xi, *picks, light_idx, light_w, hit, _sharp_arg(sharp), self.vmf, sx, sy, margin)
            levels = _level_args(picked)
            eval_values_blending_views(*args, values, *levels, HALF_VALUES, self.n_theta, self.n_phi, self.dirs, out)
            return out
        idx, weights = np.empty((n, 4), np.int64), np.empty((n, 4))
        sx, sy = self.btf.record.tile_size
        margin = PARALLAX_OCCLUSION * self._tile_depth(hit)
        hit = np.ascontiguousarray(hit, np.float64)
        view_neighbours_seeing(wo, hit, self.n_theta, self.n_phi, self.dirs, self.vmf, sx, sy, margin, idx, weights)
        for a in range(4):
            k = np.flatnonzero(weights[:, a] > 0)
            if len(k) == 0:
                continue
            lights, picked_k, sharp_k = _rows(k, light_idx, light_w, picked, sharp)
            args = (fu[k], fv[k], idx[k, a], wi[k], xi[k], hit[k], *lights, lookups, table, picked_k, sharp_k)
            value = self._read_seeing(*args)
            out[k] += weights[k, a, None] * value
        return out

    def _evaluate(self, fu, fv, wo, wi, xi, light_idx, light_w, lookups, table=None, picked=None) -> np.ndarray:
        """__call__ after the view lookups' reprojection: the form's kernel (the values kernel
        over table, when given, at the levels picked, when given)."""
        out = np.zeros((len(fu), 3))
        if lookups.texel_filter == "nearest":
            width, height = self.btf.resolution
            if picked is not None:  # the texel centres of each point's level
                width, height = width >> picked[0], height >> picked[0]
            fu = (np.floor(np.mod(fu, 1.0) * width) + 0.5) / width
            fv = (np.floor(np.mod(fv, 1.0) * height) + 0.5) / height
        if self.raw and table is None:
            ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
            if ok.any():
                lights = (light_idx[ok], light_w[ok]) if len(light_idx) else None
                out[ok] = self.btf.eval(fu[ok], fv[ok], wo[ok], wi[ok], raw=True, lights=lights)
            return out
        args = (
            fu,
            fv,
            wo,
            wi,
            np.zeros((0, 3)) if xi is None else np.ascontiguousarray(xi, np.float64),
            lookups.texel_lookups == "pick",
            lookups.light_lookups == "pick",
            light_idx,
            light_w,
        )
        if table is not None or self.values is not None:
            values = self.values if table is None else table
            levels = _level_args(picked)
            eval_values(*args, values, *levels, HALF_VALUES, self.n_theta, self.n_phi, self.dirs, out)
        elif self.view_table is not None:
            eval_tables(
                *args,
                self.view_table,
                self.light_table,
                self.rank,
                self.square,
                self.n_theta,
                self.n_phi,
                self.dirs,
                out,
            )
        else:
            eval_compressed(
                *args,
                self.view_coeffs,
                self.view_basis,
                self.light_coeffs,
                self.light_basis,
                self.view_counts,
                self.light_counts,
                self.view_off,
                self.light_off,
                self.rank,
                self.square,
                self.tucker,
                self.n_theta,
                self.n_phi,
                self.dirs,
                out,
            )
        return out
