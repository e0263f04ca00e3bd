"""The material model of docs/DESIGN.md section 2, as scalar kernels shared by every hot loop.

f(wi, wo) = kd/pi + F(wi.h) D(h) G1(wi) G1(wo) / (4 cos_i cos_o), GGX with alpha = roughness^2,
separable Smith G, Schlick F. The kernels work with the BTF's own unit, pi * f * cos_i.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# Below this value of n.h or of 1 + wi.wo the half vector is undefined (wi = -wo); the lobe is 0.
HALF_VECTOR_EPS = np.float32(1e-12)


# Constants are float32 so that the kernels' float32 arithmetic stays float32 (a float64 constant
# would promote it); float64 callers lose nothing that matters at BTF precision.
PI = np.float32(math.pi)
ONE = np.float32(1.0)
TWO = np.float32(2.0)
HALF = np.float32(0.5)
ZERO = np.float32(0.0)


@njit(inline="always", cache=True)
def ggx_d(n_dot_h, alpha2):
    """GGX normal distribution D(h) for alpha^2."""
    den = n_dot_h * n_dot_h * (alpha2 - ONE) + ONE
    return alpha2 / (PI * den * den)


@njit(inline="always", cache=True)
def smith_g1(n_dot_w, alpha2):
    """Smith masking G1 for GGX: 2 cos / (cos + sqrt(alpha^2 + (1 - alpha^2) cos^2))."""
    return TWO * n_dot_w / (n_dot_w + np.sqrt(alpha2 + (ONE - alpha2) * n_dot_w * n_dot_w))


@njit(inline="always", cache=True)
def view_specular_factor(n_dot_wo, alpha2):
    """G1(wo) / (4 cos_o), written so that it stays finite as cos_o -> 0."""
    return HALF / (n_dot_wo + np.sqrt(alpha2 + (ONE - alpha2) * n_dot_wo * n_dot_wo))


@njit(inline="always", cache=True)
def half_vector_terms(wo_dot_wi):
    """(1 / |wi + wo|, (1 - wi.h)^5) for a pair of unit directions, or (0, 0) if wi = -wo.
    Branch-free (selects), so that loops over lights vectorise; of the type of wo_dot_wi."""
    s = TWO + TWO * wo_dot_wi
    inv_len = ONE / np.sqrt(max(s, HALF_VECTOR_EPS))
    c = max(ONE - (ONE + wo_dot_wi) * inv_len, ZERO)
    c2 = c * c
    defined = s > HALF_VECTOR_EPS
    return (inv_len if defined else inv_len * 0), (c2 * c2 * c if defined else c * 0)


@njit(inline="always", cache=True)
def specular_common(n_dot_wi, n_dot_wo, inv_len, alpha2, spec_o):
    """pi * D(h) * G1(wi) * G1(wo) / (4 cos_o); multiply by F per channel for pi f_spec cos_i.
    Branch-free (0 when h is below the surface) so that loops over points vectorise. n.h is held
    at 1: the direct kernel floors n.wi at 1e-6 for a light behind the surface, whose visibility
    is then 0, and that floor can push the sum past 1 up to D's pole (1 - n.h^2 (1 - alpha^2) = 0),
    where an infinite D times a visibility of 0 would be NaN."""
    n_dot_h = min((n_dot_wi + n_dot_wo) * inv_len, ONE)
    value = PI * ggx_d(n_dot_h, alpha2) * smith_g1(n_dot_wi, alpha2) * spec_o
    return value if n_dot_h > 0 else value * 0


@njit(cache=True)
def _pair_terms(wo, lights, out):
    for i in range(lights.shape[0]):
        out[i, 0], out[i, 1] = half_vector_terms(wo[0] * lights[i, 0] + wo[1] * lights[i, 1] + wo[2] * lights[i, 2])


def pair_terms(wo: np.ndarray, lights: np.ndarray) -> np.ndarray:
    """(D, 2) float32 [1 / |wi + wo|, (1 - wi.h)^5] of view wo with every light wi."""
    out = np.empty((len(lights), 2))
    _pair_terms(np.asarray(wo, np.float64), np.ascontiguousarray(lights, np.float64), out)
    return out.astype(np.float32)


@njit(inline="always", cache=True)
def point_pi_f_cos(n, wo, wi, kd, f0, alpha2, specular):
    """pi * f(wi, wo) * cos_i at one point: n, wo, wi unit 3-vectors, kd and f0 RGB. Returns
    (r, g, b), zero where wi or wo is below the surface."""
    ndl = n[0] * wi[0] + n[1] * wi[1] + n[2] * wi[2]
    ndv = n[0] * wo[0] + n[1] * wo[1] + n[2] * wo[2]
    if ndl <= 0.0 or ndv < 0.0:
        return 0.0, 0.0, 0.0
    common = 0.0
    c5 = 0.0
    if specular:
        inv_len, c5 = half_vector_terms(wo[0] * wi[0] + wo[1] * wi[1] + wo[2] * wi[2])
        common = specular_common(ndl, ndv, inv_len, alpha2, view_specular_factor(ndv, alpha2))
    return (
        kd[0] * ndl + (f0[0] + (1.0 - f0[0]) * c5) * common,
        kd[1] * ndl + (f0[1] + (1.0 - f0[1]) * c5) * common,
        kd[2] * ndl + (f0[2] + (1.0 - f0[2]) * c5) * common,
    )


@njit(parallel=True, cache=True, nogil=True)
def pi_f_cos(normals, wo, wi, diffuse, f0, alpha, specular, out):
    """pi * f(wi, wo) * cos_i at N points (normals, wo, wi (N, 3) unit; diffuse, f0 (N, 3);
    alpha, specular (N,)), written to out (N, 3). Zero where wi or wo is below the surface."""
    for s in prange(normals.shape[0]):
        out[s, 0], out[s, 1], out[s, 2] = point_pi_f_cos(
            normals[s], wo[s], wi[s], diffuse[s], f0[s], alpha[s] * alpha[s], specular[s]
        )


def evaluate_pi_f_cos(normals, wo, wi, inputs) -> np.ndarray:
    """Vectorised pi * f * cos_i for ShadingInputs `inputs` at N points -> (N, 3) float64."""
    n = len(normals)
    out = np.zeros((n, 3))
    as64 = lambda a, shape: np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float64), shape))  # noqa: E731
    pi_f_cos(
        as64(normals, (n, 3)),
        as64(wo, (n, 3)),
        as64(wi, (n, 3)),
        as64(inputs.diffuse, (n, 3)),
        as64(inputs.f0, (n, 3)),
        as64(inputs.alpha, (n,)),
        np.ascontiguousarray(inputs.specular, bool),
        out,
    )
    return out
