"""The cells of a direction grid that a BTF's light importance is kept in (docs/FORMAT.md section 5,
docs/RENDERING.md "Bounces off BTF surfaces"), and the density that samples them.

A cell is a block of the grid's theta rings and phi sectors: at most CELL_RINGS x CELL_SECTORS over
the hemisphere (4 x 8 on the paper's 16x32 grid: 22.5 by 45 degrees). Grid direction (k, j) covers
theta in [k, k + 1] x 90 / n_theta degrees and phi in [j - 1/2, j + 1/2] x 360 / n_phi, so a cell's
directions tile it exactly. A BTF's light importance is, per texel and view cell, the share of the
light it reflects that arrives through each light cell:

    E[t, v, c] = mean over the views o of cell v of  1/pi sum over the lights i of cell c  of
                 mean_rgb(BTF[t, o, i]) Omega_i,

Omega_i the solid angle of grid direction i, so that sum_c E[t, v, c] is texel t's directional
albedo, averaged over the view cell (a quadrature of 1/pi int BTF dw_i). Sampling picks a cell with
probability E / sum E and a direction uniformly in its solid angle, mixed with the cosine (a share
DEFENSIVE of the samples), so no direction the coarse cells call dark is left unsampled. A hit reads
the row of the texel under it and of its view direction's cell, without interpolating: the table is
a density to draw from, and the renderer divides by the same density it drew with.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

CELL_RINGS, CELL_SECTORS = 4, 8
# The share of bounces drawn from the cosine instead of the cells (a defensive mixture: the cells
# are coarse, and a texel's table may call a direction dark that its BTF lights).
DEFENSIVE = 0.25


def cell_shape(grid: tuple[int, int]) -> tuple[int, int]:
    """(rings, sectors) of cells on an (n_theta, n_phi) grid: blocks of whole rings and sectors."""
    n_theta, n_phi = grid
    return math.gcd(n_theta, CELL_RINGS), math.gcd(n_phi, CELL_SECTORS)


def cell_count(grid: tuple[int, int]) -> int:
    """Cells C of an (n_theta, n_phi) grid: the light importance has C view by C light cells a texel."""
    rings, sectors = cell_shape(grid)
    return rings * sectors


def direction_cells(grid: tuple[int, int]) -> np.ndarray:
    """(D,) int64: the cell of each grid direction d = k * n_phi + j."""
    n_theta, n_phi = grid
    rings, sectors = cell_shape(grid)
    k, j = np.divmod(np.arange(n_theta * n_phi), n_phi)
    return (k // (n_theta // rings)) * sectors + j // (n_phi // sectors)


def direction_solid_angles(grid: tuple[int, int]) -> np.ndarray:
    """(D,) the solid angle of each grid direction's patch (they sum to 2 pi)."""
    n_theta, n_phi = grid
    edges = np.cos(np.arange(n_theta + 1) * (0.5 * np.pi / n_theta))
    return np.repeat((edges[:-1] - edges[1:]) * (2 * np.pi / n_phi), n_phi)


def importance_weights(grid: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The two matrices E = views^T (mean_rgb BTF) lights applies per texel: views (D, V) with 1 / (the
    cell's views) where a view lies in a view cell, lights (D, C) with Omega_i / pi where a light
    lies in a light cell (float64)."""
    cells = direction_cells(grid)
    count = cell_count(grid)
    lights = np.zeros((len(cells), count))
    lights[np.arange(len(cells)), cells] = direction_solid_angles(grid) / np.pi
    views = np.zeros((len(cells), count))
    views[np.arange(len(cells)), cells] = 1.0 / np.bincount(cells, minlength=count)[cells]
    return views, lights


@njit(inline="always", cache=True)
def _cell_index(x, y, z, rings, sectors, half_sector):
    """The cell of unit tile-frame direction (x, y, z) (z > 0); half_sector: half a grid direction's
    phi sector (pi / n_phi), by which the cells start before phi = 0."""
    theta = math.acos(min(max(z, -1.0), 1.0))
    a = min(int(theta / (0.5 * math.pi) * rings), rings - 1)
    phi = (math.atan2(y, x) + half_sector) % (2.0 * math.pi)
    b = min(int(phi / (2.0 * math.pi) * sectors), sectors - 1)
    return a * sectors + b


@njit(inline="always", cache=True)
def _cell_solid_angle(a, rings, sectors):
    """The solid angle of a cell of ring block a."""
    return (math.cos(a * 0.5 * math.pi / rings) - math.cos((a + 1) * 0.5 * math.pi / rings)) * (2.0 * math.pi / sectors)


@njit(inline="always", cache=True)
def cell_density(row, x, y, z, rings, sectors, half_sector):
    """The density (per steradian) of the mixture at unit direction (x, y, z) for one texel and
    view cell's energies row (C,): DEFENSIVE x cos / pi + the rest x E_c / (sum E x Omega_c);
    the cosine alone where the row is all zero."""
    if z <= 0.0:
        return 0.0
    total = 0.0
    for c in range(row.shape[0]):
        total += max(row[c], 0.0)
    cosine = z / math.pi
    if total <= 0.0:
        return cosine
    c = _cell_index(x, y, z, rings, sectors, half_sector)
    cells = max(row[c], 0.0) / (total * _cell_solid_angle(c // sectors, rings, sectors))
    return DEFENSIVE * cosine + (1.0 - DEFENSIVE) * cells


@njit(inline="always", cache=True)
def sample_cells(row, u0, u1, u2, rings, sectors, half_sector, out, n):
    """out[n] = a direction drawn from the mixture of one texel and view cell's energies row (C,),
    from uniform numbers u0 (which part, and which cell), u1, u2 (where in it)."""
    total = 0.0
    for c in range(row.shape[0]):
        total += max(row[c], 0.0)
    if total <= 0.0 or u0 < DEFENSIVE:
        radius = math.sqrt(u1)
        phi = 2.0 * math.pi * u2
        out[n, 0] = radius * math.cos(phi)
        out[n, 1] = radius * math.sin(phi)
        out[n, 2] = math.sqrt(max(1.0 - u1, 0.0))
        return
    target = (u0 - DEFENSIVE) / (1.0 - DEFENSIVE) * total
    acc = 0.0
    pick = -1
    for c in range(row.shape[0]):
        e = max(row[c], 0.0)
        if e > 0.0:
            pick = c
            acc += e
            if target < acc:
                break
    a, b = pick // sectors, pick % sectors
    z0 = math.cos(a * 0.5 * math.pi / rings)
    z1 = math.cos((a + 1) * 0.5 * math.pi / rings)
    z = z0 - u1 * (z0 - z1)
    phi = (b + u2) * (2.0 * math.pi / sectors) - half_sector
    s = math.sqrt(max(1.0 - z * z, 0.0))
    out[n, 0] = s * math.cos(phi)
    out[n, 1] = s * math.sin(phi)
    out[n, 2] = z


@njit(inline="always", cache=True)
def _texel_row(table, fu, fv):
    """The texel under tile fractions (fu, fv): (iv, iu) of table (H, W, ...)."""
    h, w = table.shape[0], table.shape[1]
    iu = int((fu - math.floor(fu)) * w) % w
    iv = int((fv - math.floor(fv)) * h) % h
    return iv, iu


@njit(parallel=True, cache=True)
def sample_importance(table, fu, fv, wo, u, rings, sectors, half_sector, out, density):
    """Per point n: a light direction out[n] (tile frame) drawn for the texel under (fu, fv) and the
    view cell of wo (table (H, W, V, C) float32), and its density[n] (per steradian)."""
    for n in prange(fu.shape[0]):
        iv, iu = _texel_row(table, fu[n], fv[n])
        v = _cell_index(wo[n, 0], wo[n, 1], wo[n, 2], rings, sectors, half_sector)
        row = table[iv, iu, v]
        sample_cells(row, u[n, 0], u[n, 1], u[n, 2], rings, sectors, half_sector, out, n)
        density[n] = cell_density(row, out[n, 0], out[n, 1], out[n, 2], rings, sectors, half_sector)


@njit(parallel=True, cache=True)
def importance_density(table, fu, fv, wo, wi, rings, sectors, half_sector, density):
    """density[n]: sample_importance's density of tile-frame direction wi[n] at point n."""
    for n in prange(fu.shape[0]):
        iv, iu = _texel_row(table, fu[n], fv[n])
        v = _cell_index(wo[n, 0], wo[n, 1], wo[n, 2], rings, sectors, half_sector)
        density[n] = cell_density(table[iv, iu, v], wi[n, 0], wi[n, 1], wi[n, 2], rings, sectors, half_sector)


class LightImportance:
    """A BTF's light importance table (H, W, C, C) float32 on its direction grid, sampled and
    evaluated at batches of points (tile fractions fu, fv; tile-frame unit directions)."""

    def __init__(self, table: np.ndarray, grid: tuple[int, int]):
        self.rings, self.sectors = cell_shape(grid)
        cells = self.rings * self.sectors
        if table.ndim != 4 or table.shape[2:] != (cells, cells):
            raise ValueError(f"light importance of shape {table.shape}, expected (H, W, {cells}, {cells})")
        self.table = np.ascontiguousarray(table, np.float32)
        self.half_sector = np.pi / grid[1]

    def sample(self, fu, fv, wo, u) -> tuple[np.ndarray, np.ndarray]:
        """(directions (N, 3), densities (N,)) drawn with uniform numbers u (N, 3)."""
        n = len(fu)
        out, density = np.empty((n, 3)), np.empty(n)
        sample_importance(
            self.table, _f64(fu), _f64(fv), _f64(wo), _f64(u), self.rings, self.sectors, self.half_sector, out, density
        )
        return out, density

    def density(self, fu, fv, wo, wi) -> np.ndarray:
        """(N,) the density sample() draws tile-frame directions wi (N, 3) with (0 below the horizon)."""
        density = np.empty(len(fu))
        importance_density(
            self.table, _f64(fu), _f64(fv), _f64(wo), _f64(wi), self.rings, self.sectors, self.half_sector, density
        )
        return density


def texel_importance(values: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """(m, D, D, 3) BTF values of m texels (view, light) -> their (m, C, C) float32 importance."""
    views, lights = importance_weights(grid)
    grey = values.mean(axis=3, dtype=np.float64)  # (m, D, D)
    per_light_cell = grey @ lights  # (m, D, C)
    return np.einsum("vc,mvd->mcd", views, per_light_cell).astype(np.float32)


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, np.float64)
