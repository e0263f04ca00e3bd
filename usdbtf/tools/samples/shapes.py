"""Analytic test tiles with known answers: a flat plane, a V-groove, a block on a plane.

Each is a 1 m x 1 m tile with its footprint authored, coloured with displayColor only (no material,
so usdbtf shades it as a pure Lambertian surface of albedo kd).
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.tilespec import MeshSpec, TileSpec, grid_mesh
from usdbtf.tools.samples._geometry import (
    MeshBuilder,
    check_target,
    color3,
    divisions,
    fit_cell_size,
    grid_quads,
    rectilinear_points,
    subdivided_axis,
)

UNIT_TILE = dict(tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0))


def plane(kd=1.0, *, triangles: int | None = None) -> TileSpec:
    """A flat unit square at z = 0, albedo `kd` (scalar or RGB).

    triangles : None gives the 2-triangle square; a target gives an n x n quad grid with
        2 n^2 close to it.
    """
    target = check_target(triangles)
    n = 1 if target is None else max(1, int(round(np.sqrt(target / 2.0))))
    mesh = grid_mesh("Plane", n, n, display_color=color3(kd))
    return TileSpec([mesh], name="Plane", doc=f"Flat Lambertian plane, kd = {color3(kd)}.", **UNIT_TILE)


def vgroove(angle_deg: float = 90.0, kd=1.0, *, triangles: int | None = None) -> TileSpec:
    """A periodic V-groove: z(x) = depth * (|2x - 1| - 1), two planar facets meeting at x = 0.5.

    The facets open at `angle_deg` (0 < angle <= 180), so depth = 0.5 / tan(angle / 2); the ridge
    tops are at z = 0 on the tile's x borders, and the groove runs along Y over 1 m.

    triangles : None gives one quad per facet (4 triangles); a target tessellates the facets into
        roughly square cells.
    """
    if not 0.0 < angle_deg <= 180.0:
        raise ValueError(f"angle_deg must be in (0, 180], got {angle_deg!r}")
    half = np.radians(angle_deg) / 2.0
    depth = 0.5 / np.tan(half) if angle_deg < 180.0 else 0.0
    slant = 1.0 / np.sin(half)  # facet length along the surface per metre of x

    def cells(c):
        return 2 * divisions(0.5 * slant, c), divisions(1.0, c)  # nx even: a node row on the crease

    target = check_target(triangles)
    cell = None
    if target is not None:
        cell = fit_cell_size(lambda c: 2 * np.prod(cells(c)), target, np.sqrt(2.0 * slant / target))
    nx, ny = cells(cell)
    mesh = grid_mesh(
        "Groove", nx, ny, height=lambda x, y: depth * (np.abs(2.0 * x - 1.0) - 1.0), display_color=color3(kd)
    )
    mesh.points[:, 2] += 0.0  # no negative zeros on the ridges
    doc = f"Periodic V-groove, opening angle {angle_deg} deg, depth {depth:.6g} m, kd = {color3(kd)}."
    return TileSpec([mesh], name="VGroove", doc=doc, **UNIT_TILE)


def block(
    height: float = 0.25, width: float = 0.5, kd=1.0, *, ground_kd=None, triangles: int | None = None
) -> TileSpec:
    """A box `width` x `width` x `height` centred on a unit ground plane at z = 0.

    The ground is cut out under the box and shares its vertices along the box's base edges, so the
    surface is closed without T-junctions. The top of the box (z = height) is the reference plane.
    kd colours the box, ground_kd the ground (default: kd).

    triangles : None gives the coarsest exact mesh (26 triangles); a target tessellates every face
        into roughly square cells.
    """
    if not height > 0.0:
        raise ValueError(f"height must be positive, got {height!r}")
    if not 0.0 < width < 1.0:
        raise ValueError(f"width must be in (0, 1), got {width!r}")
    a, b = 0.5 - 0.5 * width, 0.5 + 0.5 * width

    def counts(c):
        n1, n2, nh = divisions(a, c), divisions(width, c), divisions(height, c)
        return 2 * ((2 * n1 + n2) ** 2 + 4 * n2 * nh)  # ground minus hole, plus top, plus sides

    target = check_target(triangles)
    cell = None
    if target is not None:
        area = 1.0 + 4.0 * width * height
        cell = fit_cell_size(counts, target, np.sqrt(2.0 * area / target))

    # Ground: a rectilinear grid with node lines on the box edges, minus the cells under the box.
    axis = subdivided_axis([0.0, a, b, 1.0], cell)
    ia, ib = int(np.flatnonzero(axis == a)[0]), int(np.flatnonzero(axis == b)[0])
    inner = slice(ia, ib)
    n = len(axis) - 1
    keep = np.ones((n, n), bool)
    keep[inner, inner] = False
    ground = MeshBuilder()
    ground.add(rectilinear_points(axis, axis), grid_quads(n, n)[keep])

    # Box: the top and four sides, on the ground grid's own node lines.
    box = MeshBuilder()
    edge = axis[ia : ib + 1]
    box.add(rectilinear_points(edge, edge, height), grid_quads(ib - ia, ib - ia))
    zs = subdivided_axis([0.0, height], cell)
    lo, hi = np.full_like(edge, a), np.full_like(edge, b)
    # Each side's base runs so that (along x up) points out of the box.
    for xs, ys in ((edge, lo), (edge[::-1], hi), (hi, edge), (lo, edge[::-1])):
        x = np.broadcast_to(xs, (len(zs), len(xs)))
        y = np.broadcast_to(ys, (len(zs), len(xs)))
        z = np.broadcast_to(zs[:, None], (len(zs), len(xs)))
        box.add(np.stack([x, y, z], -1), grid_quads(len(xs) - 1, len(zs) - 1))

    meshes: list[MeshSpec] = [
        ground.build("Ground", display_color=color3(kd if ground_kd is None else ground_kd)),
        box.build("Block", display_color=color3(kd)),
    ]
    doc = f"Box {width} x {width} x {height} m on a unit ground plane, Lambertian (displayColor)."
    return TileSpec(meshes, name="Block", doc=doc, **UNIT_TILE)
