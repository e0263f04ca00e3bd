"""A brick wall tile: running bond, recessed mortar joints, bevelled bricks with surface relief.

Layout (tile frame, metres): rows of bricks `brick_size` = (L, H) with joints of width j, so one
brick module is Mx = L + j by My = H + j. Row r spans y in [r My, (r+1) My) with the bed joint
centred on y = r My; odd rows are shifted by Mx / 2 (running bond). An even number of rows makes
the pattern repeat after Sy = rows * My, and Sx = bricks_per_row * Mx. The footprint
[0, Sx) x [0, Sy) is authored on the tile.

Each brick is a height-field cap (flat face with random relief, a rounded bevel of radius
`bevel` all round) with vertical sides that reach below the mortar. A brick that crosses x = Sx is
built whole in its own coordinates and cut at the border into two pieces, one at each side of the
tile, so the two halves share their cut column exactly (positions and normals) when the tile is
wrapped. The mortar is one periodic height field at depth `mortar_depth`, with node lines on every
brick edge; its cells under the bricks are left out.

All randomness (per-brick height, tilt, relief lattices, pits; mortar grain) is drawn before the
tessellation is chosen, so a seed gives the same wall at every triangle count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdbtf.core.tilespec import MaterialSpec, TileSpec
from usdbtf.tools.samples._geometry import (
    MeshBuilder,
    check_target,
    fit_cell_size,
    heightfield_triangles,
    normalize,
    rectilinear_points,
    subdivided_axis,
    value_noise,
    vertex_normals,
)

BRICK_MATERIAL = MaterialSpec("Brick", diffuse=(0.30, 0.10, 0.055), roughness=0.8)
MORTAR_MATERIAL = MaterialSpec("Mortar", diffuse=(0.40, 0.39, 0.36), roughness=0.9)

# Relief: two octaves of value noise (spacings in metres, the second at half amplitude).
FACE_NOISE_SPACING = (0.012, 0.004)
MORTAR_NOISE_SPACING = (0.004, 0.0015)
# Per-brick variation: face height offset (uniform +-), tilt (slope std), pits per brick (mean),
# pit depth and radius ranges. Metres or dimensionless.
HEIGHT_JITTER = 0.0004
TILT_STD = 0.003
PITS_PER_BRICK = 6.0
PIT_DEPTH = (0.0002, 0.0008)
PIT_RADIUS = (0.0008, 0.0025)
# Brick sides reach this far below the lowest mortar node, so no ray slips between them.
SIDE_CLEARANCE = 0.002
# Bevel segments: about 2 per cell size across the bevel, between these bounds.
BEVEL_SEGMENTS = (1, 8)
# An interior node closer than this fraction of a cell to a border cut is dropped (no slivers).
CUT_MERGE = 0.3


@dataclass
class _Brick:
    x0: float  # lower-left corner of the face, tile frame (x0 < Sx; the brick may cross x = Sx)
    y0: float
    base: float  # face height offset
    tilt: tuple[float, float]  # dz/du, dz/dv
    lattices: list  # value-noise lattices, one per FACE_NOISE_SPACING octave
    pits: np.ndarray  # (k, 4): u, v, radius, depth


@dataclass
class _Layout:
    """The tessellation at one cell size: node axes only, no heights."""

    brick_axes: list  # per brick: (u axis, v axis, column of the border cut or None)
    mortar_x: np.ndarray
    mortar_y: np.ndarray
    mortar_keep: np.ndarray  # (ny, nx) bool: cells not under a brick

    @property
    def triangle_count(self) -> int:
        n = 2 * int(self.mortar_keep.sum())
        for u, v, _ in self.brick_axes:
            nu, nv = len(u) - 1, len(v) - 1
            n += 2 * nu * nv + 4 * (nu + nv)  # face grid, and one side quad per border segment
        return n


def brick(
    triangles: int | None = 20000,
    seed: int = 0,
    *,
    brick_size=(0.215, 0.065),
    joint: float = 0.010,
    bricks_per_row: int = 2,
    rows: int = 4,
    mortar_depth: float = 0.008,
    bevel: float = 0.003,
    relief: float = 0.0003,
    mortar_relief: float = 0.0004,
) -> TileSpec:
    """A periodic running-bond brick wall tile (see the module docstring), about `triangles` triangles.

    Default tile: 2 x 4 bricks of 215 x 65 mm with 10 mm joints, Sx x Sy = 0.45 x 0.30 m.
    brick_size (L, H), joint, mortar_depth (joint recess below the brick faces), bevel (edge
    radius), relief and mortar_relief (noise amplitudes) in metres; rows must be even.
    The brick faces' highest point is z = 0, the reference plane.
    """
    target = check_target(triangles) or 20000
    L, H = (float(s) for s in brick_size)
    if not (L > 0 and H > 0 and joint > 0):
        raise ValueError("brick_size and joint must be positive")
    if rows < 2 or rows % 2:
        raise ValueError(f"rows must be even and >= 2 so the running bond tiles, got {rows}")
    if bricks_per_row < 1:
        raise ValueError(f"bricks_per_row must be >= 1, got {bricks_per_row}")
    if not 0 < bevel < min(L, H) / 4:
        raise ValueError(f"bevel must be in (0, {min(L, H) / 4}), got {bevel}")
    if not mortar_depth > bevel + 4 * (relief + mortar_relief):
        raise ValueError("mortar_depth must exceed the bevel plus the relief amplitudes")
    rng = np.random.default_rng(seed)
    mx, my = L + joint, H + joint
    size = (bricks_per_row * mx, rows * my)

    bricks = [
        _draw_brick(rng, k * mx + (r % 2) * 0.5 * mx + 0.5 * joint, r * my + 0.5 * joint, L, H)
        for r in range(rows)
        for k in range(bricks_per_row)
    ]
    mortar_lattices = []
    for s in MORTAR_NOISE_SPACING:
        shape = (max(1, round(size[1] / s)), max(1, round(size[0] / s)))
        mortar_lattices.append(rng.standard_normal(shape))

    def layout(c):
        return _layout(bricks, L, H, bevel, size, c)

    area = size[0] * size[1]
    cell = fit_cell_size(lambda c: layout(c).triangle_count, target, np.sqrt(2.0 * area / target))
    lay = layout(cell)

    # Mortar height field, periodic in both axes.
    xs, ys = lay.mortar_x, lay.mortar_y
    gx, gy = np.meshgrid(xs, ys)
    zm = np.full(gx.shape, -float(mortar_depth))
    for amp, s, lat in zip((1.0, 0.5), MORTAR_NOISE_SPACING, mortar_lattices):
        spacing = (size[0] / lat.shape[1], size[1] / lat.shape[0])
        zm += mortar_relief * amp * value_noise(gx, gy, lat, spacing, periodic=True)
    zm[:, -1] = zm[:, 0]
    zm[-1, :] = zm[0, :]
    z_bottom = float(zm.min()) - SIDE_CLEARANCE

    faces = [_brick_surface(b, u, v, L, H, bevel, relief) for b, (u, v, _) in zip(bricks, lay.brick_axes)]
    z_top = max(float(z.max()) for z in faces)  # shift so that the highest brick point is z = 0

    brick_mesh = MeshBuilder()
    for b, (u, v, cut), z in zip(bricks, lay.brick_axes, faces):
        _add_brick(brick_mesh, b, u, v, cut, z - z_top, z_bottom - z_top, size[0])
    mortar_mesh = MeshBuilder()
    _add_mortar(mortar_mesh, xs, ys, zm - z_top, lay.mortar_keep)

    meshes = [
        brick_mesh.build("Bricks", material=BRICK_MATERIAL.name),
        mortar_mesh.build("Mortar", material=MORTAR_MATERIAL.name),
    ]
    doc = (
        f"Running-bond brick wall, {bricks_per_row} x {rows} bricks of {L * 1000:g} x {H * 1000:g} mm, "
        f"{joint * 1000:g} mm joints recessed {mortar_depth * 1000:g} mm, seed {seed}."
    )
    return TileSpec(
        meshes,
        materials=[BRICK_MATERIAL, MORTAR_MATERIAL],
        tile_size=size,
        tile_origin=(0.0, 0.0),
        name="BrickWall",
        doc=doc,
    )


def _draw_brick(rng, x0, y0, L, H) -> _Brick:
    """Random face of one brick, drawn in a fixed order."""
    base = rng.uniform(-HEIGHT_JITTER, HEIGHT_JITTER)
    tilt = tuple(rng.normal(0.0, TILT_STD, 2))
    lattices = [rng.standard_normal((int(np.ceil(H / s)) + 2, int(np.ceil(L / s)) + 2)) for s in FACE_NOISE_SPACING]
    k = rng.poisson(PITS_PER_BRICK)
    pits = np.stack(
        [rng.uniform(0, L, k), rng.uniform(0, H, k), rng.uniform(*PIT_RADIUS, k), rng.uniform(*PIT_DEPTH, k)], axis=1
    )
    return _Brick(x0, y0, base, tilt, lattices, pits)


def _bevel_axis(length: float, bevel: float, segments: int, cell: float) -> np.ndarray:
    """Node positions across one brick dimension: bevel nodes (uniform in the arc angle), the face
    interior in cells of about `cell`, and the mirrored bevel nodes."""
    phi = np.arange(segments + 1) / segments * (np.pi / 2)
    d = bevel * (1.0 - np.cos(phi))
    interior = subdivided_axis([bevel, length - bevel], cell)
    return np.concatenate([d[:-1], interior, (length - d[::-1])[1:]])


def _layout(bricks, L, H, bevel, size, cell) -> _Layout:
    sx, sy = size
    segments = int(np.clip(round(2 * bevel / cell), *BEVEL_SEGMENTS))
    u_axis = _bevel_axis(L, bevel, segments, cell)
    v_axis = _bevel_axis(H, bevel, segments, cell)
    brick_axes, rects = [], []
    for b in bricks:
        u, cut = u_axis, None
        if b.x0 + L > sx:  # crosses the x border: add a node column on it
            uc = sx - b.x0
            crowd = (np.abs(u - uc) < CUT_MERGE * cell) & (u > bevel) & (u < L - bevel)
            u = np.union1d(u[~crowd], [uc])
            cut = int(np.flatnonzero(u == uc)[0])
            rects += [(b.x0, sx, b.y0, b.y0 + H), (0.0, b.x0 + L - sx, b.y0, b.y0 + H)]
        else:
            rects.append((b.x0, b.x0 + L, b.y0, b.y0 + H))
        brick_axes.append((u, v_axis, cut))

    # Mortar node lines on every brick edge, then cells of about `cell` in between.
    xb = np.unique(np.concatenate([[0.0, sx], [r[0] for r in rects], [r[1] for r in rects]]))
    yb = np.unique(np.concatenate([[0.0, sy], [r[2] for r in rects], [r[3] for r in rects]]))
    xs, ys = subdivided_axis(xb, cell), subdivided_axis(yb, cell)
    cx, cy = 0.5 * (xs[1:] + xs[:-1]), 0.5 * (ys[1:] + ys[:-1])
    under = np.zeros((len(cy), len(cx)), bool)
    for x0, x1, y0, y1 in rects:
        under |= ((cy > y0) & (cy < y1))[:, None] & ((cx > x0) & (cx < x1))[None, :]
    return _Layout(brick_axes, xs, ys, ~under)


def _brick_surface(b: _Brick, u, v, L, H, bevel, relief) -> np.ndarray:
    """(len(v), len(u)) heights of the brick's face and bevel at the nodes u x v (brick coordinates)."""
    gu, gv = np.meshgrid(u, v)
    z = b.base + b.tilt[0] * (gu - 0.5 * L) + b.tilt[1] * (gv - 0.5 * H)
    for amp, s, lat in zip((1.0, 0.5), FACE_NOISE_SPACING, b.lattices):
        z += relief * amp * value_noise(gu, gv, lat, (s, s))
    for pu, pv, radius, depth in b.pits:
        z -= depth * np.exp(-((gu - pu) ** 2 + (gv - pv) ** 2) / (2.0 * radius * radius))
    # Rounded bevel: a quarter circle of radius `bevel` from the face down to the side.
    d = np.minimum(np.minimum(gu, L - gu), np.minimum(gv, H - gv))
    t = np.clip(bevel - d, 0.0, bevel)
    return z - (bevel - np.sqrt(bevel * bevel - t * t))


def _add_brick(mesh: MeshBuilder, b: _Brick, u, v, cut, z, z_bottom, sx) -> None:
    """Add one brick's face grid and sides, cut at column `cut` (if any) into two border pieces."""
    gu, gv = np.meshgrid(u, v)
    pts = np.stack([b.x0 + gu, b.y0 + gv, z], axis=-1)
    tris = heightfield_triangles(z).reshape(-1, 3)
    nrm = normalize(vertex_normals(pts.reshape(-1, 3), tris)).reshape(pts.shape)  # whole brick, before the cut
    nu = len(u) - 1
    pieces = [(0, nu, 0.0)]
    if cut is not None:
        pts[:, cut, 0] = sx  # exactly on the border
        pieces = [(0, cut, 0.0), (cut, nu, sx)]
    for i0, i1, shift in pieces:
        p = pts[:, i0 : i1 + 1].copy()
        p[..., 0] -= shift
        n = nrm[:, i0 : i1 + 1]
        mesh.add(p, heightfield_triangles(p[..., 2]), n)
        # Sides, each walked so that cross(-z, along) points out of the brick.
        sides = [(p[0, :], (0.0, -1.0, 0.0)), (p[-1, ::-1], (0.0, 1.0, 0.0))]
        if i0 == 0:
            sides.append((p[::-1, 0], (-1.0, 0.0, 0.0)))
        if i1 == nu:
            sides.append((p[:, -1], (1.0, 0.0, 0.0)))
        for top, outward in sides:
            _add_side(mesh, top, z_bottom, outward)


def _add_side(mesh: MeshBuilder, top: np.ndarray, z_bottom: float, outward) -> None:
    """A vertical strip from the nodes `top` (m, 3) down to z_bottom, one quad per segment."""
    m = len(top)
    bottom = top.copy()
    bottom[:, 2] = z_bottom
    i = np.arange(m - 1)
    quads = np.stack([i, m + i, m + i + 1, i + 1], axis=1)
    mesh.add(np.concatenate([top, bottom]), quads, np.broadcast_to(outward, (2 * m, 3)))


def _add_mortar(mesh: MeshBuilder, xs, ys, z, keep) -> None:
    """The mortar height field; normals are summed across the periodic borders so they match."""
    pts = rectilinear_points(xs, ys, z)
    tris = heightfield_triangles(z)
    n = vertex_normals(pts, tris.reshape(-1, 3)).reshape(len(ys), len(xs), 3)
    n[:, 0] += n[:, -1]
    n[:, -1] = n[:, 0]
    n[0, :] += n[-1, :]
    n[-1, :] = n[0, :]
    mesh.add(pts, tris[keep], n)
