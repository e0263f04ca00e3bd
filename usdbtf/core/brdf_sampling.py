"""Sampling the material model's BRDF (docs/DESIGN.md section 2) for path tracing: the diffuse lobe by
its cosine, the GGX lobe by its distribution of visible normals (Heitz 2018, "Sampling the GGX
Distribution of Visible Normals"), one lobe per sample, chosen by the lobes' estimated weights.
`brdf_pdf` is the mixture's solid-angle density, which multiple importance sampling weighs light
samples against.
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.brdf import ggx_d, smith_g1
from usdbtf.core.lights import luminance
from usdbtf.core.materials import ShadingInputs
from usdbtf.core.sampling import cosine_directions, tangent_frames

# The specular lobe is sampled as if alpha were at least this: a smoother lobe's directions all
# but coincide with the mirror direction, where the density overflows float64 arithmetic. The
# estimator stays unbiased (the mixture's pdf is the one evaluated), only less efficient there.
ALPHA_MIN = 1e-3
# Each lobe present keeps at least this probability, so that a lobe the estimate undervalues (a
# dark diffuse base under a bright Fresnel rim) is still sampled.
LOBE_FLOOR = 0.1


def specular_probability(inputs: ShadingInputs) -> np.ndarray:
    """(N,) the probability of sampling the GGX lobe: its reflectance at normal incidence against
    the diffuse albedo, each lobe present at least LOBE_FLOOR; 0 without a specular lobe, 1 without
    a diffuse one."""
    spec = np.where(inputs.specular, luminance(inputs.f0), 0.0)
    diff = luminance(inputs.diffuse)
    total = spec + diff
    p = np.where(total > 0, spec / np.where(total > 0, total, 1.0), 0.0)
    both = (spec > 0) & (diff > 0)
    return np.where(both, np.clip(p, LOBE_FLOOR, 1.0 - LOBE_FLOOR), p)


def _alpha(inputs: ShadingInputs) -> np.ndarray:
    return np.maximum(np.asarray(inputs.alpha, np.float64), ALPHA_MIN)


def _visible_normals(wo_local: np.ndarray, alpha: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """(N, 3) microfacet normals in the local frame (normal +z), distributed as GGX's visible normals
    seen from wo_local (N, 3), cos_o > 0."""
    # The view stretched to the unit-roughness configuration, and a frame about it.
    v = np.stack([alpha * wo_local[:, 0], alpha * wo_local[:, 1], wo_local[:, 2]], axis=1)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    lensq = v[:, 0] ** 2 + v[:, 1] ** 2
    inv = np.where(lensq > 0, 1.0 / np.sqrt(np.where(lensq > 0, lensq, 1.0)), 0.0)
    t1 = np.where(
        (lensq > 0)[:, None],
        np.stack([-v[:, 1] * inv, v[:, 0] * inv, np.zeros_like(inv)], axis=1),
        np.array([1.0, 0.0, 0.0]),
    )
    t2 = np.cross(v, t1)
    # A point on the disk, warped onto the visible half of the projected hemisphere.
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
    s = 0.5 * (1.0 + v[:, 2])
    p2 = (1.0 - s) * np.sqrt(np.maximum(1.0 - p1 * p1, 0.0)) + s * p2
    p3 = np.sqrt(np.maximum(1.0 - p1 * p1 - p2 * p2, 0.0))
    nh = p1[:, None] * t1 + p2[:, None] * t2 + p3[:, None] * v
    # Unstretched back to the material's roughness.
    h = np.stack([alpha * nh[:, 0], alpha * nh[:, 1], np.maximum(nh[:, 2], 0.0)], axis=1)
    return h / np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-300)


def sample_brdf(
    normal: np.ndarray, wo: np.ndarray, inputs: ShadingInputs, u: np.ndarray, p_spec: np.ndarray
) -> np.ndarray:
    """(N, 3) unit directions wi for unit normals and views wo (N, 3) and uniform numbers u (N, 3):
    u[:, 0] < p_spec picks the GGX lobe (reflection about a visible normal), else the cosine. A
    GGX sample may point below the surface: its BRDF is 0 there, the caller drops it."""
    wi = cosine_directions(normal, u[:, 1], u[:, 2])
    spec = np.nonzero(u[:, 0] < p_spec)[0]
    if len(spec):
        n, o = normal[spec], wo[spec]
        t, s = tangent_frames(n)
        local = np.stack(
            [np.einsum("ij,ij->i", o, t), np.einsum("ij,ij->i", o, s), np.maximum(np.einsum("ij,ij->i", o, n), 1e-6)],
            axis=1,
        )
        local /= np.linalg.norm(local, axis=1, keepdims=True)
        h = _visible_normals(local, _alpha(inputs)[spec], u[spec, 1], u[spec, 2])
        h_world = h[:, :1] * t + h[:, 1:2] * s + h[:, 2:3] * n
        wi[spec] = 2.0 * np.einsum("ij,ij->i", o, h_world)[:, None] * h_world - o
        wi[spec] /= np.maximum(np.linalg.norm(wi[spec], axis=1, keepdims=True), 1e-300)
    return wi


def brdf_pdf(
    normal: np.ndarray, wo: np.ndarray, wi: np.ndarray, inputs: ShadingInputs, p_spec: np.ndarray
) -> np.ndarray:
    """(N,) solid-angle density of sample_brdf producing wi: (1 - p_spec) cos_i / pi plus p_spec
    times the GGX visible-normal density reflected, G1(wo) D(h) / (4 cos_o); 0 below the surface."""
    cos_i = np.einsum("ij,ij->i", normal, wi)
    cos_o = np.maximum(np.einsum("ij,ij->i", normal, wo), 1e-6)
    pdf = (1.0 - p_spec) * np.maximum(cos_i, 0.0) / np.pi
    h = wi + wo
    length = np.linalg.norm(h, axis=1)
    ok = (cos_i > 0) & (length > 1e-12) & (p_spec > 0)
    if ok.any():
        alpha2 = _alpha(inputs)[ok] ** 2
        n_dot_h = np.clip(np.einsum("ij,ij->i", normal[ok], h[ok]) / length[ok], 0.0, 1.0)
        spec = smith_g1(cos_o[ok], alpha2) * ggx_d(n_dot_h, alpha2) / (4.0 * cos_o[ok])
        pdf[ok] += p_spec[ok] * spec
    return pdf
