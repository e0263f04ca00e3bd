"""Direct light for every (view, light) pair: the hot loop of the bake.

For one view direction the hit points of its texel samples are prepared once (position, shading
normal flipped toward the viewer, BRDF inputs); the kernel then runs over lights (parallel) x
texels x samples, reads each light's shadow map while it is in cache, and writes the
texel-averaged BTF values pi * f * cos_i * V (DESIGN section 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..brdf import half_vector_terms, specular_common, view_specular_factor
from ..materials import evaluate_materials
from ..scene import TileScene, interpolate_corners
from ..trace import PeriodicTracer
from .visibility import MapFrame, vsm_visibility

# Shadow rays start this far (relative to the tile size) off the surface, along its normal.
SHADOW_RAY_OFFSET = 1e-5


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


def prepare_view(scene: TileScene, face_normals: np.ndarray, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray,
                 wo: np.ndarray) -> ViewSamples:
    """Surface data at the primary hits (tri, b1, b2) of view direction wo."""
    valid = tri >= 0
    t = np.where(valid, tri, 0)
    position = interpolate_corners(scene.corners[t], b1, b2)
    ng = face_normals[t]
    ns = interpolate_corners(scene.normals[t].astype(np.float64), b1, b2)
    ns /= np.maximum(np.linalg.norm(ns, axis=1, keepdims=True), 1e-30)
    wo = np.asarray(wo, np.float64)
    # Two-sided surfaces: both normals face the viewer (DESIGN section 2).
    ng *= np.where(ng @ wo < 0.0, -1.0, 1.0)[:, None]
    ns *= np.where(ns @ wo < 0.0, -1.0, 1.0)[:, None]
    inputs = evaluate_materials(scene.materials, scene.material, scene.st, scene.color, t, b1, b2)
    n_dot_wo = np.clip(ns @ wo, 0.0, 1.0)
    alpha2 = inputs.alpha.astype(np.float64) ** 2
    spec_o = 0.5 / (n_dot_wo + np.sqrt(alpha2 + (1.0 - alpha2) * n_dot_wo ** 2))
    return ViewSamples(valid, position, ns, ng, n_dot_wo, spec_o, inputs.diffuse.astype(np.float64),
                       inputs.f0.astype(np.float64), alpha2, inputs.specular & valid)


# Texels per work item of the kernel: their samples (packed, ~64 bytes each) stay in cache while
# every light is evaluated, and they project into a small window of each light's shadow map.
BLOCK_TEXELS = 16

# Columns of the packed per-sample record the kernel reads (float32, one row per sample): the
# point in shadow-map units (x, y in cells, height below the plane), normal, BRDF inputs, flags.
_UX, _UY, _H, _NX, _NY, _NZ, _NDV, _SPEC_O, _KD0, _KD1, _KD2, _F00, _F01, _F02, _A2, _FLAGS = range(16)
_VALID, _SPECULAR = 1.0, 2.0


def pack_view(view: ViewSamples, frame: MapFrame) -> np.ndarray:
    """(N, 16) float32 records of the samples of one view, in kernel column order."""
    flags = np.where(view.valid, _VALID, 0.0) + np.where(view.specular, _SPECULAR, 0.0)
    cols = [frame.point_coords(view.position), view.normal, view.n_dot_wo[:, None], view.spec_o[:, None],
            view.diffuse, view.f0, view.alpha2[:, None], flags[:, None]]
    return np.ascontiguousarray(np.concatenate(cols, axis=1), np.float32)


def shade_view(view: ViewSamples, wo: np.ndarray, lights: np.ndarray, samples_per_texel: int,
               frame: MapFrame, *, moments: np.ndarray | None = None,
               visibility: np.ndarray | None = None) -> np.ndarray:
    """BTF values of one view for all lights: (D_lights, texels, 3) float32.

    Light visibility comes from the variance shadow maps `moments` (D, rows, cols, 2) placed by
    `frame`, or from `visibility` (D, N) in [0, 1] (exact shadow rays).
    """
    n_texels = len(view.valid) // samples_per_texel
    out = np.zeros((len(lights), n_texels, 3), np.float32)
    use_maps = visibility is None
    if use_maps:
        visibility = np.zeros((1, 1), np.float32)
    else:
        moments = np.zeros((1, 1, 1, 2), np.float32)
    _direct_kernel(pack_view(view, frame), np.asarray(wo, np.float64), np.ascontiguousarray(lights, np.float64),
                   frame.light_constants(lights), samples_per_texel, BLOCK_TEXELS, use_maps, moments,
                   np.ascontiguousarray(visibility, np.float32), out)
    return out


@njit(parallel=True, cache=True, boundscheck=False, fastmath=True)
def _direct_kernel(rec, wo, lights, light_consts, spp2, block, use_maps, moments, visibility, out):
    n_lights = lights.shape[0]
    n_texels = out.shape[1]
    n_blocks = (n_texels + block - 1) // block
    inv_spp2 = 1.0 / spp2
    map_step = 1 if use_maps else 0
    for b in prange(n_blocks):
        t0 = b * block
        t1 = min(t0 + block, n_texels)
        for i in range(n_lights):
            wx = lights[i, 0]
            wy = lights[i, 1]
            wz = lights[i, 2]
            kx = light_consts[i, 0]
            ky = light_consts[i, 1]
            inv_wz = light_consts[i, 2]
            bias = light_consts[i, 3]
            min_var = light_consts[i, 4]
            inv_len, c5 = half_vector_terms(wo[0] * wx + wo[1] * wy + wo[2] * wz)
            light_map = moments[i * map_step]
            for t in range(t0, t1):
                acc0 = 0.0
                acc1 = 0.0
                acc2 = 0.0
                for s in range(t * spp2, (t + 1) * spp2):
                    flags = rec[s, _FLAGS]
                    if flags == 0.0:
                        continue  # the ray escaped: nothing seen
                    ndl = rec[s, _NX] * wx + rec[s, _NY] * wy + rec[s, _NZ] * wz
                    if ndl <= 0.0:
                        continue  # light from behind the surface contributes nothing
                    if use_maps:
                        v = vsm_visibility(rec[s, _UX], rec[s, _UY], rec[s, _H], kx, ky, inv_wz, bias, min_var,
                                           light_map)
                    else:
                        v = visibility[i, s]
                    if v <= 0.0:
                        continue
                    dcos = ndl * v
                    acc0 += rec[s, _KD0] * dcos
                    acc1 += rec[s, _KD1] * dcos
                    acc2 += rec[s, _KD2] * dcos
                    if flags > _VALID:
                        common = specular_common(ndl, rec[s, _NDV], inv_len, rec[s, _A2], rec[s, _SPEC_O]) * v
                        f = rec[s, _F00]
                        acc0 += (f + (1.0 - f) * c5) * common
                        f = rec[s, _F01]
                        acc1 += (f + (1.0 - f) * c5) * common
                        f = rec[s, _F02]
                        acc2 += (f + (1.0 - f) * c5) * common
                out[i, t, 0] = acc0 * inv_spp2
                out[i, t, 1] = acc1 * inv_spp2
                out[i, t, 2] = acc2 * inv_spp2


def exact_visibility(tracer: PeriodicTracer, view: ViewSamples, lights: np.ndarray) -> np.ndarray:
    """(D_lights, N) float32 light visibility from embree shadow rays (the `exact` reference)."""
    vis = np.zeros((len(lights), len(view.valid)), np.float32)
    rows = np.nonzero(view.valid)[0]
    scale = max(tracer.scene.size)
    start = view.position[rows] + SHADOW_RAY_OFFSET * scale * view.geometric_normal[rows]
    for i, wi in enumerate(np.asarray(lights, np.float64)):
        facing = view.normal[rows] @ wi > 0.0
        sel = rows[facing]
        d = np.broadcast_to(wi, (len(sel), 3))
        vis[i, sel] = ~tracer.occluded(start[facing], d)
    return vis
