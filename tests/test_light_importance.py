"""A BTF's light importance (usdbtf.core.light_cells): the table integrates to the texel's albedo,
and drawing bounces from it is unbiased and, on a glossy texel, less noisy than the cosine."""

from __future__ import annotations

import numpy as np
import pytest

from usdbtf.core.directions import grid_directions
from usdbtf.core.light_cells import (
    DEFENSIVE,
    LightImportance,
    cell_count,
    cell_shape,
    direction_cells,
    direction_solid_angles,
    texel_importance,
)

GRID = (16, 32)


def _lobe(wi: np.ndarray, wo: np.ndarray, sharpness: float = 40.0) -> np.ndarray:
    """A glossy texel's BTF value (light cosine included) at light directions wi (N, 3) for view wo:
    a lobe about wo's mirror direction, plus a little diffuse."""
    mirror = np.array([-wo[0], -wo[1], wo[2]])
    return wi[:, 2] * (0.05 + np.exp(sharpness * (wi @ mirror - 1.0)))


def _glossy_table(wo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values (1, D, D, 3) of a texel that shows _lobe for every view, its (1, 1, C, C) table)."""
    dirs = grid_directions(*GRID).vectors
    values = np.stack([_lobe(dirs, o) for o in dirs])[None, :, :, None] * np.ones(3, np.float32)
    return values.astype(np.float32), texel_importance(values, GRID)[None]


def test_cells_tile_the_grid_and_the_hemisphere():
    assert cell_shape(GRID) == (4, 8) and cell_shape((8, 16)) == (4, 8) and cell_shape((3, 6)) == (1, 2)
    counts = np.bincount(direction_cells(GRID))
    assert len(counts) == cell_count(GRID) == 32 and (counts == 16).all()
    assert direction_solid_angles(GRID).sum() == pytest.approx(2 * np.pi)


@pytest.mark.parametrize("grid", [(16, 32), (8, 16)])
def test_a_lambertian_texel_reflects_its_albedo_through_the_cells(grid):
    """BTF = rho cos(theta_i) at every view: each view cell's row sums to rho (the midpoint rule
    over the rings, within 0.5 %), and each light cell holds its share of the cosine-weighted
    hemisphere, (sin^2 theta_hi - sin^2 theta_lo) / 2 x its phi width / pi."""
    dirs = grid_directions(*grid).vectors
    rho = np.array([0.8, 0.5, 0.2])
    values = (dirs[None, None, :, 2, None] * rho * np.ones((1, len(dirs), 1, 1))).astype(np.float32)
    table = texel_importance(values, grid)[0]
    np.testing.assert_allclose(table.sum(axis=1), rho.mean(), rtol=5e-3)
    rings, sectors = cell_shape(grid)
    edges = np.arange(rings + 1) * (0.5 * np.pi / rings)
    share = (np.sin(edges[1:]) ** 2 - np.sin(edges[:-1]) ** 2) / 2 * (2 * np.pi / sectors) / np.pi
    np.testing.assert_allclose(table[0], rho.mean() * np.repeat(share, sectors), rtol=0.02)


def test_the_table_is_the_solid_angle_weighted_mean_of_each_cell():
    """The definition (FORMAT.md section 5), term by term, on random values."""
    grid = (4, 16)
    rng = np.random.default_rng(3)
    values = rng.random((2, 64, 64, 3)).astype(np.float32)
    table = texel_importance(values, grid)
    cells, omega = direction_cells(grid), direction_solid_angles(grid)
    want = np.zeros((2, cell_count(grid), cell_count(grid)))
    for o in range(64):
        for i in range(64):
            want[:, cells[o], cells[i]] += values[:, o, i].mean(axis=1) * omega[i] / np.pi / (cells == cells[o]).sum()
    np.testing.assert_allclose(table, want, rtol=1e-5)


def _uniform_hemisphere(n: int, rng) -> np.ndarray:
    z = rng.random(n)
    phi = 2 * np.pi * rng.random(n)
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def test_drawing_from_the_table_is_unbiased_and_its_density_integrates_to_one():
    """On a glossy texel: the estimate of (1/pi) int BTF dw from the table's directions (BTF over
    pi times their density) agrees with uniform hemisphere sampling within 5 sigma; the density
    sample() reports is the one density() gives, and it integrates to 1 over the hemisphere."""
    wo = np.array([0.5, 0.2, 0.0])
    wo[2] = np.sqrt(1 - wo[0] ** 2 - wo[1] ** 2)
    _, table = _glossy_table(wo)
    importance = LightImportance(table, GRID)
    rng = np.random.default_rng(0)
    n = 400_000
    at = (np.full(n, 0.4), np.full(n, 0.7), np.tile(wo, (n, 1)))
    wi, density = importance.sample(*at, rng.random((n, 3)))
    assert (wi[:, 2] > 0).all() and np.allclose(np.linalg.norm(wi, axis=1), 1.0)
    np.testing.assert_allclose(importance.density(*at, wi), density, rtol=1e-12)
    drawn = _lobe(wi, wo) / np.pi / density
    w_u = _uniform_hemisphere(n, rng)
    uniform = _lobe(w_u, wo) / np.pi * (2 * np.pi)
    z = abs(drawn.mean() - uniform.mean()) / np.sqrt(drawn.var() / n + uniform.var() / n)
    assert z < 5.0, z
    assert (importance.density(*at, w_u) * 2 * np.pi).mean() == pytest.approx(1.0, abs=0.01)
    # what it is for: a quieter estimate than the cosine's on a glossy texel
    u = rng.random((n, 2))
    r = np.sqrt(u[:, 0])
    w_c = np.stack([r * np.cos(2 * np.pi * u[:, 1]), r * np.sin(2 * np.pi * u[:, 1]), np.sqrt(1 - u[:, 0])], axis=1)
    cosine = _lobe(w_c, wo) / w_c[:, 2]
    assert drawn.var() < 0.25 * cosine.var(), (drawn.var(), cosine.var())


def test_cells_are_drawn_in_proportion_to_the_mixture():
    """Chi-square over the 32 light cells: the share of directions falling in each is DEFENSIVE x
    the cosine's mass there + the rest x E_c / sum E."""
    wo = np.array([0.0, -0.6, 0.8])
    _, table = _glossy_table(wo)
    importance = LightImportance(table, GRID)
    rng = np.random.default_rng(1)
    n = 200_000
    wi, _ = importance.sample(np.full(n, 0.5), np.full(n, 0.5), np.tile(wo, (n, 1)), rng.random((n, 3)))
    theta = np.arccos(wi[:, 2])
    phi = np.mod(np.arctan2(wi[:, 1], wi[:, 0]) + np.pi / GRID[1], 2 * np.pi)
    rings, sectors = cell_shape(GRID)
    cell = np.minimum((theta / (np.pi / 2) * rings).astype(int), rings - 1) * sectors + np.minimum(
        (phi / (2 * np.pi) * sectors).astype(int), sectors - 1
    )
    observed = np.bincount(cell, minlength=rings * sectors)
    view_cell = direction_cells(GRID)[np.argmax(grid_directions(*GRID).vectors @ wo)]
    row = table[0, 0, view_cell].astype(np.float64)
    edges = np.arange(rings + 1) * (0.5 * np.pi / rings)
    cosine_mass = np.repeat((np.sin(edges[1:]) ** 2 - np.sin(edges[:-1]) ** 2) / sectors, sectors)
    expected = n * (DEFENSIVE * cosine_mass + (1 - DEFENSIVE) * row / row.sum())
    used = expected > 5
    chi2 = float((((observed - expected) ** 2)[used] / expected[used]).sum())
    assert chi2 < 70, chi2  # 31 degrees of freedom: p < 1e-4 above 70


def test_a_texel_that_reflects_nothing_draws_the_cosine():
    importance = LightImportance(np.zeros((2, 2, 32, 32), np.float32), GRID)
    rng = np.random.default_rng(2)
    n = 10_000
    at = (rng.random(n), rng.random(n), np.tile([0.0, 0.0, 1.0], (n, 1)))
    wi, density = importance.sample(*at, rng.random((n, 3)))
    np.testing.assert_allclose(density, wi[:, 2] / np.pi)
    assert wi[:, 2].mean() == pytest.approx(2 / 3, abs=0.01)  # the cosine's mean cos theta
