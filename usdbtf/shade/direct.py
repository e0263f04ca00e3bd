"""Direct light for every (view, light) pair: the hot loop of the bake.

For one view direction the hit points of its texel samples are prepared once (position, shading
normal flipped toward the viewer, BRDF inputs); the kernel then runs over lights (parallel) x
texels x samples, reads each light's shadow map while it is in cache, and writes the
texel-averaged BTF values pi * f * cos_i * V (docs/DESIGN.md section 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from usdbtf.core.brdf import pair_terms, specular_common, view_specular_factor
from usdbtf.core.directions import DirectionSet, cell_strata
from usdbtf.core.materials import evaluate_materials, shading_normals
from usdbtf.core.scene import TileScene
from usdbtf.core.scene_arrays import interpolate_corners
from usdbtf.core.settings import MAX_SPP
from usdbtf.core.trace import PeriodicTracer
from usdbtf.shade.stack import stack_f32
from usdbtf.shade.visibility import MapFrame, vsm_visibility


@dataclass
class ViewSamples:
    """The hit points of one view direction, ready for the kernel (N samples, texel-major)."""

    valid: np.ndarray  # (N,) bool: the sample's ray hit the geometry
    position: np.ndarray  # (N, 3) float64
    normal: np.ndarray  # (N, 3) float64 shading normal, flipped toward the viewer
    geometric_normal: np.ndarray  # (N, 3) float64, flipped toward the viewer
    n_dot_wo: np.ndarray  # (N,) float64
    spec_o: np.ndarray  # (N,) float64 G1(wo) / (4 cos_o)
    diffuse: np.ndarray  # (N, 3) float64
    f0: np.ndarray  # (N, 3) float64
    alpha2: np.ndarray  # (N,) float64
    specular: np.ndarray  # (N,) bool


def prepare_view(
    scene: TileScene, face_normals: np.ndarray, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray, wo: np.ndarray
) -> ViewSamples:
    """Surface data at the primary hits (tri, b1, b2) of view direction wo."""
    valid = tri >= 0
    t = np.where(valid, tri, 0)
    position = interpolate_corners(scene.corners[t], b1, b2)
    ng = face_normals[t]
    ns = shading_normals(scene.materials, scene.material, scene.corners, scene.normals, scene.st, t, b1, b2)
    wo = np.asarray(wo, np.float64)
    # Two-sided surfaces: both normals face the viewer (docs/DESIGN.md section 2).
    ng *= np.where(ng @ wo < 0.0, -1.0, 1.0)[:, None]
    ns *= np.where(ns @ wo < 0.0, -1.0, 1.0)[:, None]
    inputs = evaluate_materials(scene.materials, scene.material, scene.st, scene.color, t, b1, b2)
    n_dot_wo = np.clip(ns @ wo, 0.0, 1.0)
    alpha2 = inputs.alpha.astype(np.float64) ** 2
    spec_o = view_specular_factor(n_dot_wo, alpha2)
    return ViewSamples(
        valid,
        position,
        ns,
        ng,
        n_dot_wo,
        spec_o,
        inputs.diffuse.astype(np.float64),
        inputs.f0.astype(np.float64),
        alpha2,
        inputs.specular & valid,
    )


# Texels per work item of the kernel: their samples (packed, 64 bytes each) stay in cache while
# the lights of a pass are evaluated, and project into a small window of each light's map.
BLOCK_TEXELS = 64
# Lights per pass over a view, so that their shadow maps can stay in cache while every block reads
# them (the 512 maps of a bake, 300 MB at 64x64 texels and 6x6 samples, cannot). On one view of
# the benchmark this gave 60-66 M evaluations/s against 52-53 M/s for all lights in one pass; over
# a whole bake the two measured alike (54 and 56 M/s), within this machine's noise.
LIGHTS_PER_PASS = 16
# The kernel holds a block's light visibility in a stack buffer of this many samples (16 KB), so
# blocks shrink at more than 8x8 samples per texel, down to one texel at the largest spp.
MAX_BLOCK_SAMPLES = MAX_SPP * MAX_SPP

# Rows of the packed per-sample records the kernel reads (float32, one column per sample): the
# point in shadow-map units (x, y in cells, height below the plane), normal, BRDF inputs, flags.
_UX, _UY, _H, _NX, _NY, _NZ, _NDV, _SPEC_O, _KD0, _KD1, _KD2, _F00, _F01, _F02, _A2, _FLAGS = range(16)
_VALID, _SPECULAR = 1.0, 2.0


def pack_view(view: ViewSamples, frame: MapFrame) -> np.ndarray:
    """(16, N) float32 records of the samples of one view (structure of arrays)."""
    flags = np.where(view.valid, _VALID, 0.0) + np.where(view.specular, _SPECULAR, 0.0)
    rows = [
        frame.point_coords(view.position).T,
        view.normal.T,
        view.n_dot_wo[None],
        view.spec_o[None],
        view.diffuse.T,
        view.f0.T,
        view.alpha2[None],
        flags[None],
    ]
    return np.ascontiguousarray(np.concatenate(rows, axis=0), np.float32)


def light_strata(directions: DirectionSet, samples_per_texel: int, footprint: str) -> np.ndarray:
    """(D, samples_per_texel, 3): the direction at which each sample of a texel evaluates the
    specular lobe of each light (docs/DESIGN.md section 4). Under the `cell` footprint on a grid,
    the texel's spp^2 samples take the spp^2 strata of the light's cell, one each, in an order that
    does not follow the samples' rows (stratum (s g) mod spp^2, g coprime near 0.618 spp^2), so the
    texel average is also the lobe's average over the cell; under `point`, every sample takes the
    light itself."""
    per_axis = math.isqrt(samples_per_texel) if footprint == "cell" else 1
    strata = cell_strata(directions, per_axis)
    n = per_axis * per_axis
    step = next(g for g in range(max(1, round(0.618 * n)), 2 * n + 1) if math.gcd(g, n) == 1)
    order = (np.arange(samples_per_texel) * step) % n
    return np.ascontiguousarray(strata[:, order])


def shade_view(
    view: ViewSamples,
    wo: np.ndarray,
    lights: np.ndarray,
    samples_per_texel: int,
    frame: MapFrame,
    *,
    shadow_maps: np.ndarray | None = None,
    visibility: np.ndarray | None = None,
    strata: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """BTF values of one view for all lights: (texels, D_lights, 3) float32, written into `out`
    (which may be a view into the raw store's group) or a new array.

    Light visibility comes from the variance shadow maps `shadow_maps` (D, rows, cols) placed by
    `frame`, or from `visibility` (D, N) in [0, 1] (exact shadow rays). `strata` (D,
    samples_per_texel, 3) from `light_strata` gives the direction each sample evaluates the
    specular lobe at; without it every sample takes the light itself (the `point` footprint). The
    diffuse term and the visibility are always the light's own.
    """
    n_texels = len(view.valid) // samples_per_texel
    if out is None:
        out = np.empty((n_texels, len(lights), 3), np.float32)
    use_maps = visibility is None
    if use_maps:
        visibility = np.zeros((1, 1), np.float32)
    else:
        shadow_maps = np.zeros((1, 1, 1), np.float32)
    wo = np.asarray(wo, np.float64)
    lights = np.ascontiguousarray(lights, np.float64)
    rec = pack_view(view, frame)
    if strata is None:
        strata = np.repeat(lights[:, None, :], samples_per_texel, axis=1)
    lights32, consts = lights.astype(np.float32), frame.light_constants(lights)
    visibility = np.ascontiguousarray(visibility, np.float32)
    block = max(1, min(BLOCK_TEXELS, MAX_BLOCK_SAMPLES // samples_per_texel))
    for g in range(0, len(lights), LIGHTS_PER_PASS):
        sl = slice(g, g + LIGHTS_PER_PASS)
        _direct_kernel(
            rec,
            lights32[sl],
            _lobe_rows(wo, strata[sl], block),
            consts[sl],
            samples_per_texel,
            block,
            use_maps,
            shadow_maps[sl] if use_maps else shadow_maps,
            visibility[sl] if not use_maps else visibility,
            out[:, sl],
        )
    return out


# Rows of a light's lobe records, one column per sample of a block (the block's texels repeat the
# same strata): the direction the sample evaluates the lobe at, 1 / |wi + wo|, (1 - wi.h)^5.
_LX, _LY, _LZ, _INV_LEN, _C5 = range(5)


def _lobe_rows(wo: np.ndarray, strata: np.ndarray, block: int) -> np.ndarray:
    """(D, 5, block * spp^2) float32 lobe records of the D lights whose strata are `strata` (D,
    spp^2, 3), laid out like a block's samples so that the kernel's sample loop reads them in step
    (and vectorises)."""
    n_lights, spp2 = strata.shape[:2]
    pairs = pair_terms(wo, strata.reshape(-1, 3)).reshape(n_lights, spp2, 2)
    rows = np.concatenate([strata.transpose(0, 2, 1), pairs.transpose(0, 2, 1)], axis=1)
    return np.ascontiguousarray(np.tile(rows, (1, 1, block)), np.float32)


# No fastmath in the shading kernels: with it, code compiled afresh and code loaded from numba's
# cache rounded differently (last bits of the raw BTF), so one process and many disagreed; without
# it the kernel measured as fast (bench_kernel.py: 238 against 246 M/s with lookups, 443 against 432 alone).
@njit(parallel=True, cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _direct_kernel(rec, lights, lobes, light_consts, spp2, block, use_maps, shadow_maps, visibility, out):
    """For each block of texels (parallel) and each light: the visibility of every sample (into a
    stack buffer, see stack.py), then the BRDF (the specular lobe at the sample's stratum of the
    light, from lobes[i]), then the texel averages. The sample loops are branch-free so that they
    vectorise."""
    n_lights = lights.shape[0]
    n_texels = out.shape[0]
    n_blocks = (n_texels + block - 1) // block
    inv_spp = 1.0 / spp2
    zero = np.float32(0.0)
    one = np.float32(1.0)
    rows = shadow_maps.shape[1]
    cols = shadow_maps.shape[2]
    for b in prange(n_blocks):
        t0 = b * block
        t1 = min(t0 + block, n_texels)
        s0 = t0 * spp2
        s1 = t1 * spp2
        ns = s1 - s0
        ux, uy, hh = rec[_UX, s0:s1], rec[_UY, s0:s1], rec[_H, s0:s1]
        nx, ny, nz = rec[_NX, s0:s1], rec[_NY, s0:s1], rec[_NZ, s0:s1]
        ndv, spec_o, a2, flags = rec[_NDV, s0:s1], rec[_SPEC_O, s0:s1], rec[_A2, s0:s1], rec[_FLAGS, s0:s1]
        kd0, kd1, kd2 = rec[_KD0, s0:s1], rec[_KD1, s0:s1], rec[_KD2, s0:s1]
        f00, f01, f02 = rec[_F00, s0:s1], rec[_F01, s0:s1], rec[_F02, s0:s1]
        vis = stack_f32(MAX_BLOCK_SAMPLES)
        value = np.empty((3, ns), np.float32)
        for i in range(n_lights):
            wx, wy, wz = lights[i, 0], lights[i, 1], lights[i, 2]
            kx, ky, inv_wz = light_consts[i, 0], light_consts[i, 1], light_consts[i, 2]
            bias, min_var = light_consts[i, 3], light_consts[i, 4]
            # Light visibility, 0 where the light is behind the surface or the ray escaped.
            if use_maps:
                light_map = shadow_maps[i].ravel()
                for k in range(ns):
                    v = vsm_visibility(ux[k], uy[k], hh[k], kx, ky, inv_wz, bias, min_var, light_map, rows, cols)
                    front = (nx[k] * wx + ny[k] * wy + nz[k] * wz > zero) & (flags[k] > zero)
                    vis[k] = v if front else zero
            else:
                for k in range(ns):
                    front = (nx[k] * wx + ny[k] * wy + nz[k] * wz > zero) & (flags[k] > zero)
                    vis[k] = visibility[i, s0 + k] if front else zero
            # pi * f * cos_i * V (docs/DESIGN.md section 2 in the BTF's unit), the lobe at the
            # sample's stratum (the light itself under the point footprint).
            lx, ly, lz = lobes[i, _LX], lobes[i, _LY], lobes[i, _LZ]
            inv_len, c5 = lobes[i, _INV_LEN], lobes[i, _C5]
            for k in range(ns):
                ndl = max(nx[k] * wx + ny[k] * wy + nz[k] * wz, np.float32(1e-6))
                ndl_lobe = max(nx[k] * lx[k] + ny[k] * ly[k] + nz[k] * lz[k], np.float32(1e-6))
                v = vis[k]
                common = specular_common(ndl_lobe, ndv[k], inv_len[k], a2[k], spec_o[k]) * v
                common = common if flags[k] > np.float32(_VALID) else zero
                dcos = ndl * v
                fresnel = c5[k]
                value[0, k] = kd0[k] * dcos + (f00[k] + (one - f00[k]) * fresnel) * common
                value[1, k] = kd1[k] * dcos + (f01[k] + (one - f01[k]) * fresnel) * common
                value[2, k] = kd2[k] * dcos + (f02[k] + (one - f02[k]) * fresnel) * common
            # Texel averages over the spp^2 samples, summed in float64: in order, without fastmath,
            # a float32 sum of 64 x 64 samples drifts by 4e-5.
            for t in range(t0, t1):
                acc0 = 0.0
                acc1 = 0.0
                acc2 = 0.0
                for k in range((t - t0) * spp2, (t - t0 + 1) * spp2):
                    acc0 += value[0, k]
                    acc1 += value[1, k]
                    acc2 += value[2, k]
                out[t, i, 0] = np.float32(acc0 * inv_spp)
                out[t, i, 1] = np.float32(acc1 * inv_spp)
                out[t, i, 2] = np.float32(acc2 * inv_spp)


def exact_visibility(tracer: PeriodicTracer, view: ViewSamples, lights: np.ndarray) -> np.ndarray:
    """(D_lights, N) float32 light visibility from embree shadow rays (the `exact` reference)."""
    vis = np.zeros((len(lights), len(view.valid)), np.float32)
    rows = np.nonzero(view.valid)[0]
    vis[:, rows] = tracer.light_visibility(view.position[rows], view.normal[rows], view.geometric_normal[rows], lights)
    return vis
