"""Sampling the BRDF (usdbtf.core.brdf_sampling): the sampler draws what its density says, and the
power heuristic splits a contribution between two strategies."""

from __future__ import annotations

import numpy as np
import pytest

from usdbtf.core.brdf_sampling import brdf_pdf, sample_brdf, specular_probability
from usdbtf.core.materials import ShadingInputs
from usdbtf.core.sampling import power_heuristic


def _inputs(n: int, kd: float, f0: float, alpha: float) -> ShadingInputs:
    return ShadingInputs(
        diffuse=np.full((n, 3), kd, np.float32),
        f0=np.full((n, 3), f0, np.float32),
        alpha=np.full(n, alpha, np.float32),
        specular=np.full(n, f0 > 0),
    )


@pytest.mark.parametrize(
    "kd, f0, alpha, theta_o",
    [
        (0.5, 0.9, 0.3, 60.0),
        (0.2, 0.9, 0.05, 30.0),
        (0.0, 0.9, 0.1, 75.0),
        (0.8, 0.04, 0.25, 10.0),
        (0.7, 0.0, 0.5, 40.0),
    ],
)
def test_the_sampler_draws_its_density(kd, f0, alpha, theta_o):
    """A chi-square test: 400,000 directions binned in (cos theta, phi) against the density
    integrated over each bin (12 x 12 points a bin); bins expecting fewer than 20 are left out."""
    rng = np.random.default_rng(7)
    n = 400_000
    t = np.radians(theta_o)
    wo = np.tile([np.sin(t), 0.0, np.cos(t)], (n, 1))
    normal = np.tile([0.0, 0.0, 1.0], (n, 1))
    inputs = _inputs(n, kd, f0, alpha)
    p_spec = specular_probability(inputs)
    wi = sample_brdf(normal, wo, inputs, rng.random((n, 3)), p_spec)
    up = wi[:, 2] > 0
    b_z, b_phi, fine = 20, 40, 12
    z_bin = np.minimum((wi[up, 2] * b_z).astype(int), b_z - 1)
    phi_bin = np.minimum(((np.arctan2(wi[up, 1], wi[up, 0]) + np.pi) / (2 * np.pi) * b_phi).astype(int), b_phi - 1)
    counts = np.bincount(z_bin * b_phi + phi_bin, minlength=b_z * b_phi).reshape(b_z, b_phi)
    z = (np.arange(b_z * fine) + 0.5) / (b_z * fine)
    phi = -np.pi + (np.arange(b_phi * fine) + 0.5) / (b_phi * fine) * 2 * np.pi
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - zz**2)
    d = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    m = len(d)
    density = brdf_pdf(
        np.tile([0.0, 0.0, 1.0], (m, 1)), np.tile(wo[0], (m, 1)), d, _inputs(m, kd, f0, alpha), np.full(m, p_spec[0])
    )
    cell = (1.0 / (b_z * fine)) * (2 * np.pi / (b_phi * fine))  # d(omega) = d(cos theta) d(phi)
    expected = (density * cell).reshape(b_z, fine, b_phi, fine).sum(axis=(1, 3)) * n
    used = expected > 20
    chi2 = float((((counts - expected) ** 2) / np.where(used, expected, 1.0))[used].sum())
    dof = int(used.sum())
    # mean dof, sd sqrt(2 dof): 5 sd is far beyond chance for one of these five fixed seeds
    assert chi2 < dof + 5 * np.sqrt(2 * dof), (chi2, dof)
    # the density integrates to the share of samples above the surface (the rest: the GGX lobe's below)
    assert expected.sum() / n == pytest.approx(up.mean(), abs=2e-3)


def test_a_lobe_missing_is_never_sampled():
    inputs = ShadingInputs(
        diffuse=np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]], np.float32),
        f0=np.array([[0.0, 0.0, 0.0], [0.9, 0.9, 0.9], [0.9, 0.9, 0.9]], np.float32),
        alpha=np.full(3, 0.3, np.float32),
        specular=np.array([False, True, True]),
    )
    p = specular_probability(inputs)
    assert p[0] == 0.0 and p[1] == 1.0 and 0.1 <= p[2] <= 0.9


def test_the_power_heuristic_splits_one_contribution():
    a = np.array([1.0, 2.0, 0.0, np.inf, 3.0, 5.0])
    b = np.array([1.0, 1.0, 1.0, 7.0, np.inf, 0.0])
    w_ab, w_ba = power_heuristic(a, b), power_heuristic(b, a)
    assert np.allclose(w_ab, [0.5, 0.8, 0.0, 1.0, 0.0, 1.0])
    assert np.allclose(w_ab + w_ba, 1.0)
