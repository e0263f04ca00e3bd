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
from .visibility import vsm_visibility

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


def shade_view(view: ViewSamples, wo: np.ndarray, lights: np.ndarray, samples_per_texel: int, *,
               vsm_mean: np.ndarray | None = None, vsm_variance: np.ndarray | None = None,
               map_frame: tuple | None = None, visibility: np.ndarray | None = None) -> np.ndarray:
    """BTF values of one view for all lights: (D_lights, texels, 3) float32.

    Light visibility comes from the variance shadow maps (vsm_mean, vsm_variance (D, rows, cols)
    with map_frame = (x0, y0, cell_x, cell_y, z_ref)) or from `visibility` (D, N) in [0, 1].
    """
    n_texels = len(view.valid) // samples_per_texel
    out = np.zeros((len(lights), n_texels, 3), np.float32)
    use_maps = visibility is None
    if use_maps:
        visibility = np.zeros((1, 1), np.float32)
    else:
        vsm_mean = vsm_variance = np.zeros((1, 1, 1), np.float32)
        map_frame = (0.0, 0.0, 1.0, 1.0, 0.0)
    _direct_kernel(view.valid, view.position, view.normal, view.n_dot_wo, view.spec_o, view.diffuse, view.f0,
                   view.alpha2, view.specular, np.asarray(wo, np.float64), np.ascontiguousarray(lights, np.float64),
                   samples_per_texel, use_maps, vsm_mean, vsm_variance, *map_frame, visibility, out)
    return out


@njit(parallel=True, cache=True, boundscheck=False)
def _direct_kernel(valid, pos, nrm, n_dot_wo, spec_o, diffuse, f0, alpha2, specular, wo, lights, spp2,
                   use_maps, vsm_mean, vsm_var, x0, y0, cell_x, cell_y, z_ref, visibility, out):
    n_texels = out.shape[1]
    inv_spp2 = 1.0 / spp2
    map_step = 1 if use_maps else 0
    for i in prange(lights.shape[0]):
        wx = lights[i, 0]
        wy = lights[i, 1]
        wz = lights[i, 2]
        inv_len, c5 = half_vector_terms(wo[0] * wx + wo[1] * wy + wo[2] * wz)
        mean = vsm_mean[i * map_step]
        var = vsm_var[i * map_step]
        for t in range(n_texels):
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            for s in range(t * spp2, (t + 1) * spp2):
                if not valid[s]:
                    continue
                ndl = nrm[s, 0] * wx + nrm[s, 1] * wy + nrm[s, 2] * wz
                if ndl <= 0.0:
                    continue  # light from behind the surface contributes nothing
                if use_maps:
                    v = vsm_visibility(pos[s, 0], pos[s, 1], pos[s, 2], wx, wy, wz, mean, var,
                                       x0, y0, cell_x, cell_y, z_ref)
                else:
                    v = visibility[i, s]
                if v <= 0.0:
                    continue
                dcos = ndl * v
                acc0 += diffuse[s, 0] * dcos
                acc1 += diffuse[s, 1] * dcos
                acc2 += diffuse[s, 2] * dcos
                if specular[s]:
                    common = specular_common(ndl, n_dot_wo[s], inv_len, alpha2[s], spec_o[s]) * v
                    acc0 += (f0[s, 0] + (1.0 - f0[s, 0]) * c5) * common
                    acc1 += (f0[s, 1] + (1.0 - f0[s, 1]) * c5) * common
                    acc2 += (f0[s, 2] + (1.0 - f0[s, 2]) * c5) * common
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
