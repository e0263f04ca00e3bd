"""Coloured bumps: smooth bell-shaped bumps of several diffuse colours on a flat ground.

Layout (tile frame, metres): the tile [0, S)^2 is cut into k x k cells; each holds one bump with a
random centre, radius R, height and colour, kept inside its cell so that no bump crosses the tile
border (the ground repeats exactly there, and nothing else reaches it). A bump is a truncated
Gaussian bell, z(rho) = h (g(rho) - g(R)) / (1 - g(R)) with g(rho) = exp(-rho^2 / (2 (R/2)^2)), which
rises from the ground (z = 0) at rho = R with a small slope and has its peak h at the centre.

Each bump is a polar mesh (a centre node and rings of nodes) with analytic normals; the bumps of
one colour form one mesh with its own UsdPreviewSurface. The ground is a flat grid at z = 0 with the
cells wholly under a bump left out (the bump's rim polygon covers the rest). The tallest bump's peak
is the reference plane.
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.tilespec import MaterialSpec, TileSpec
from usdbtf.tools.samples._geometry import (
    MeshBuilder,
    check_target,
    divisions,
    fit_cell_size,
    grid_quads,
    rectilinear_points,
)

GROUND_MATERIAL = MaterialSpec("Ground", diffuse=(0.55, 0.55, 0.52), roughness=0.7)
BUMP_MATERIALS = (
    MaterialSpec("Red", diffuse=(0.60, 0.07, 0.05), roughness=0.4),
    MaterialSpec("Green", diffuse=(0.08, 0.42, 0.10), roughness=0.4),
    MaterialSpec("Blue", diffuse=(0.06, 0.14, 0.55), roughness=0.4),
    MaterialSpec("Yellow", diffuse=(0.70, 0.55, 0.06), roughness=0.4),
)

# Bump radius range as a fraction of the cell size, and the gap kept to the cell's border.
RADIUS_RANGE = (0.28, 0.40)
CELL_MARGIN = 0.04
# Bump heights as a fraction of `height` (the tallest is exactly `height`).
HEIGHT_RANGE = (0.5, 1.0)
# Gaussian width of the bell relative to its radius.
BELL_SIGMA = 0.5
# Fewest nodes round a bump and rings across it.
MIN_SECTORS, MIN_RINGS = 8, 2
# Ground cells whose corners lie this far (relative to R) inside a bump's rim polygon are left out.
HIDDEN_MARGIN = 1e-3


def colored_bumps(
    triangles: int | None = 20000,
    seed: int = 0,
    *,
    size: float = 0.02,
    bumps_per_side: int = 4,
    height: float = 0.0015,
    colors: int = 4,
) -> TileSpec:
    """A periodic tile of coloured bumps on a ground plane (see the module docstring).

    size (tile side) and height (the tallest bump) in metres; bumps_per_side^2 bumps in `colors`
    (1 to 4) colours, dealt out evenly and shuffled by `seed`. About `triangles` triangles.
    """
    target = check_target(triangles) or 20000
    if not (size > 0 and height > 0):
        raise ValueError("size and height must be positive")
    if bumps_per_side < 1:
        raise ValueError(f"bumps_per_side must be >= 1, got {bumps_per_side}")
    if not 1 <= colors <= len(BUMP_MATERIALS):
        raise ValueError(f"colors must be in 1..{len(BUMP_MATERIALS)}, got {colors}")
    size, height = float(size), float(height)
    rng = np.random.default_rng(seed)
    k = bumps_per_side
    cell_size = size / k
    n = k * k
    radius = cell_size * rng.uniform(*RADIUS_RANGE, n)
    free = 0.5 * cell_size - radius - CELL_MARGIN * cell_size  # how far the centre may move
    offset = rng.uniform(-1.0, 1.0, (n, 2)) * free[:, None]
    iy, ix = np.divmod(np.arange(n), k)
    centres = (np.stack([ix, iy], axis=1) + 0.5) * cell_size + offset
    scale = rng.uniform(*HEIGHT_RANGE, n)
    heights = height * (scale / scale.max())  # the tallest bump is exactly `height`
    color = rng.permutation(np.arange(n) % colors)

    profile = _profile_length(radius, heights)

    def layout(c):
        sectors = np.maximum(MIN_SECTORS, np.round(2 * np.pi * radius / c)).astype(int)
        rings = np.maximum(MIN_RINGS, np.round(profile / c)).astype(int)
        m = divisions(size, c)
        keep = _ground_cells(m, size, centres, radius * np.cos(np.pi / sectors))
        return sectors, rings, m, keep

    def count(c):
        sectors, rings, _, keep = layout(c)
        return int(np.sum(sectors * (2 * rings - 1))) + 2 * int(keep.sum())

    area = size * size + float(np.sum(np.pi * radius**2 * 0.5))
    sectors, rings, m, keep = layout(fit_cell_size(count, target, np.sqrt(2.0 * area / target)))

    ground = MeshBuilder()
    xs = size * np.arange(m + 1) / m
    xs[-1] = size
    pts = rectilinear_points(xs, xs)
    ground.add(pts, grid_quads(m, m)[keep], np.broadcast_to((0.0, 0.0, 1.0), pts.shape))
    builders = [MeshBuilder() for _ in range(colors)]
    for b in range(n):
        builders[color[b]].add(*_bump(centres[b], radius[b], heights[b], sectors[b], rings[b]))

    meshes = [ground.build("Ground", material=GROUND_MATERIAL.name)]
    materials = [GROUND_MATERIAL]
    for mat, builder in zip(BUMP_MATERIALS, builders):
        if builder.faces:
            meshes.append(builder.build(f"{mat.name}Bumps", material=mat.name))
            materials.append(mat)
    doc = (
        f"{n} coloured bell-shaped bumps up to {height * 1000:g} mm high on a {size * 1000:g} mm "
        f"ground tile, {colors} colours, seed {seed}."
    )
    return TileSpec(
        meshes, materials=materials, tile_size=(size, size), tile_origin=(0.0, 0.0), name="ColoredBumps", doc=doc
    )


def _bell(rho: np.ndarray, radius: float, h: float):
    """Height and slope dz/drho of the truncated Gaussian bell at distances rho from its centre."""
    sigma = BELL_SIGMA * radius
    g = np.exp(-0.5 * (rho / sigma) ** 2)
    g_rim = np.exp(-0.5 * (radius / sigma) ** 2)
    z = h * (g - g_rim) / (1.0 - g_rim)
    slope = -h * rho / sigma**2 * g / (1.0 - g_rim)
    return z, slope


def _profile_length(radius: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """Arc length of each bump's profile from its centre to its rim."""
    s = np.linspace(0.0, 1.0, 65)
    out = []
    for r, h in zip(radius, heights):
        z, _ = _bell(s * r, r, h)
        out.append(np.sum(np.hypot(np.diff(s * r), np.diff(z))))
    return np.asarray(out)


def _ground_cells(m: int, size: float, centres: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """(m, m) bool: ground cells not wholly inside a bump's rim polygon (inradius `inner`)."""
    xs = size * np.arange(m + 1) / m
    keep = np.ones((m, m), bool)
    for c, r in zip(centres, inner * (1.0 - HIDDEN_MARGIN)):
        # Only the nodes in the bump's bounding box can be under it.
        i0, i1 = np.searchsorted(xs, [c[0] - r, c[0] + r])
        j0, j1 = np.searchsorted(xs, [c[1] - r, c[1] + r])
        gx, gy = np.meshgrid(xs[i0:i1], xs[j0:j1])
        under = np.hypot(gx - c[0], gy - c[1]) < r
        if under.shape[0] < 2 or under.shape[1] < 2:
            continue
        cell = under[:-1, :-1] & under[:-1, 1:] & under[1:, 1:] & under[1:, :-1]  # convex: corners suffice
        keep[j0 : j1 - 1, i0 : i1 - 1] &= ~cell
    return keep


def _bump(centre, radius: float, h: float, sectors: int, rings: int):
    """Points, triangles and normals of one bump's polar mesh, triangles facing up."""
    rho = radius * np.arange(1, rings + 1) / rings
    phi = 2.0 * np.pi * np.arange(sectors) / sectors
    z, slope = _bell(rho, radius, h)
    z[-1] = 0.0  # the rim sits exactly on the ground
    c, s = np.cos(phi), np.sin(phi)
    ring_pts = np.stack(
        [centre[0] + rho[:, None] * c, centre[1] + rho[:, None] * s, np.broadcast_to(z[:, None], (rings, sectors))],
        axis=-1,
    ).reshape(-1, 3)
    nrm = np.stack([-slope[:, None] * c, -slope[:, None] * s, np.ones((rings, sectors))], axis=-1).reshape(-1, 3)
    pts = np.concatenate([[[centre[0], centre[1], h]], ring_pts])
    nrm = np.concatenate([[[0.0, 0.0, 1.0]], nrm])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    k = np.arange(sectors)
    k1 = (k + 1) % sectors
    fan = np.stack([np.zeros(sectors, int), 1 + k, 1 + k1], axis=1)
    j = np.arange(rings - 1)[:, None]
    quads = np.stack(
        [1 + j * sectors + k, 1 + (j + 1) * sectors + k, 1 + (j + 1) * sectors + k1, 1 + j * sectors + k1], axis=-1
    ).reshape(-1, 4)
    # One face arity per part: the fan's triangles, and each (planar) ring quad split in two.
    tris = np.concatenate([fan, quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return pts, tris, nrm
