"""A coffered ceiling tile: one square coffer framed by half beams, with stepped mouldings.

Layout (tile frame, metres): the tile [0, S) x [0, S) holds one coffer. Beams of width
`beam_width` run along the tile borders, half of each beam on either side, so the beams of
neighbouring tiles join into one grid. Going inward from a beam's centre line (d = distance to the
nearest tile border), the surface follows one profile z(d):

    beam top (flat, z = 0) - rounded edge (convex quarter round) - vertical drop - fillet -
    45 degree bevel - cove (concave quarter round) - fillet - vertical drop to the coffer floor -
    45 degree bevel up - the flat top of a raised central panel.

The profile is swept round the coffer as four trapezoidal strips meeting on the diagonals (mitred
corners), so vertical steps and overhang-free mouldings are exact; the central panel is a square
grid sharing the innermost strip nodes. Normals are the profile's own (smooth across each moulding,
creased where two parts of the profile meet, where the vertices are duplicated). Every length of
the profile scales with `depth`, so its arcs stay circular.
"""

from __future__ import annotations

from dataclasses import dataclass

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

PLASTER_MATERIAL = MaterialSpec("Plaster", diffuse=(0.80, 0.76, 0.64), roughness=0.6)

# Fewest segments on a quarter-round moulding, whatever the cell size, so it stays round.
ARC_MIN_SEGMENTS = 2
# The profile is drawn in units of depth / 7: 1 for the rounded beam edge, 2 for the vertical
# drop, 1.5 for the bevel, 1.5 for the cove and 1 for the last drop to the floor.
PROFILE_UNITS = 7.0


@dataclass
class _Part:
    """One smooth piece of the profile: nodes (d, z) and their 2D normals (n_d, n_z), n_d inward."""

    d: np.ndarray
    z: np.ndarray
    nd: np.ndarray
    nz: np.ndarray


def ceiling(
    triangles: int | None = 20000,
    *,
    size: float = 0.5,
    beam_width: float = 0.1,
    depth: float = 0.07,
    panel: float = 0.2,
) -> TileSpec:
    """A periodic coffered-ceiling tile (see the module docstring), about `triangles` triangles.

    size (tile side S), beam_width (a whole beam, half of it at each tile border) and depth (beam top
    to coffer floor) in metres; panel is the raised central panel's width as a fraction of S. The
    beam tops are at z = 0, the reference plane. Cream plaster, UsdPreviewSurface roughness 0.6.
    """
    target = check_target(triangles) or 20000
    size, beam_width, depth, panel = float(size), float(beam_width), float(depth), float(panel)
    if not (size > 0 and beam_width > 0 and depth > 0):
        raise ValueError("size, beam_width and depth must be positive")
    unit = depth / PROFILE_UNITS
    half_beam = 0.5 * beam_width
    panel_half = 0.5 * panel * size
    floor_end = 0.5 * size - panel_half - unit  # where the bevel up to the central panel starts
    if not half_beam > unit:
        raise ValueError(f"beam_width must exceed 2 depth / {PROFILE_UNITS:g} for the rounded beam edge")
    if not (panel > 0 and floor_end > half_beam + 6.5 * unit):
        raise ValueError(
            "the mouldings and the central panel do not fit in the coffer: "
            "use a larger size or a smaller beam_width, depth or panel"
        )

    def parts(cell):
        return _profile(half_beam, unit, floor_end, cell)

    def along(cell):
        return divisions(size, cell)

    def count(cell):
        m = along(cell)
        return 8 * m * sum(len(p.d) - 1 for p in parts(cell)) + 2 * m * m

    # Surface area, for the first guess of the cell size: the footprint plus about 4 units of depth
    # of walls and slanted mouldings all round the coffer.
    area = size * size + 4 * 4 * unit * (size - 2 * half_beam)
    cell = fit_cell_size(count, target, np.sqrt(2.0 * area / target))
    m = along(cell)

    mesh = MeshBuilder()
    t = np.arange(m + 1) / m
    last = None
    for part in parts(cell):
        for side in range(4):
            pts, nrm, quads = _strip(part, t, size, side)
            mesh.add(pts, quads, nrm)
        last = part
    # Central panel: a grid on the innermost ring's nodes.
    d, z = float(last.d[-1]), float(last.z[-1])
    u = _ring_axis(d, t, size)
    pts = rectilinear_points(u, u, z)
    mesh.add(pts, grid_quads(m, m), np.broadcast_to((0.0, 0.0, 1.0), pts.shape))

    spec_mesh = mesh.build("Coffer", material=PLASTER_MATERIAL.name)
    doc = (
        f"Coffered ceiling: one {size * 1000:g} mm coffer between {beam_width * 1000:g} mm beams, "
        f"{depth * 1000:g} mm deep, stepped mouldings and a raised central panel."
    )
    return TileSpec(
        [spec_mesh],
        materials=[PLASTER_MATERIAL],
        tile_size=(size, size),
        tile_origin=(0.0, 0.0),
        name="CofferedCeiling",
        doc=doc,
    )


def _line(p0, p1, cell) -> _Part:
    """A straight profile piece from p0 to p1 (d, z), in segments of about `cell`."""
    (d0, z0), (d1, z1) = p0, p1
    n = divisions(float(np.hypot(d1 - d0, z1 - z0)), cell)
    s = np.arange(n + 1) / n
    d, z = d0 + (d1 - d0) * s, z0 + (z1 - z0) * s
    d[-1], z[-1] = d1, z1
    length = np.hypot(d1 - d0, z1 - z0)
    # Normal: the tangent (dd, dz) turned by +90 degrees, (-dz, dd): up on a flat, inward on a drop.
    nd = np.full(n + 1, -(z1 - z0) / length)
    nz = np.full(n + 1, (d1 - d0) / length)
    return _Part(d, z, nd, nz)


def _arc(centre, radius, a0, a1, cell, end) -> _Part:
    """A quarter-round moulding: the circle about `centre` from angle a0 to a1 (degrees), ending
    exactly at `end` (d, z)."""
    a0, a1 = np.radians(a0), np.radians(a1)
    n = max(ARC_MIN_SEGMENTS, divisions(radius * abs(a1 - a0), cell))
    a = a0 + (a1 - a0) * np.arange(n + 1) / n
    d, z = centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)
    d[-1], z[-1] = end
    sign = np.sign(a1 - a0)
    td, tz = -sign * np.sin(a), sign * np.cos(a)  # unit tangent in the direction of travel
    return _Part(d, z, -tz, td)


def _profile(hb: float, u: float, floor_end: float, cell: float) -> list[_Part]:
    """The moulding profile from the beam's centre line (d = 0) to the central panel's edge."""
    k = {
        "edge": (hb, -u),
        "drop": (hb, -3 * u),
        "fillet": (hb + 1.5 * u, -3 * u),
        "bevel": (hb + 3 * u, -4.5 * u),
        "cove": (hb + 4.5 * u, -6 * u),
        "step": (hb + 5.5 * u, -6 * u),
        "floor": (hb + 5.5 * u, -7 * u),
        "floor_end": (floor_end, -7 * u),
        "panel": (floor_end + u, -6 * u),
    }
    return [
        _line((0.0, 0.0), (hb - u, 0.0), cell),  # beam top
        _arc((hb - u, -u), u, 90.0, 0.0, cell, k["edge"]),  # rounded beam edge
        _line(k["edge"], k["drop"], cell),  # vertical drop
        _line(k["drop"], k["fillet"], cell),  # fillet
        _line(k["fillet"], k["bevel"], cell),  # 45 degree bevel
        _arc((hb + 4.5 * u, -4.5 * u), 1.5 * u, 180.0, 270.0, cell, k["cove"]),  # cove
        _line(k["cove"], k["step"], cell),  # fillet
        _line(k["step"], k["floor"], cell),  # drop to the floor
        _line(k["floor"], k["floor_end"], cell),  # coffer floor
        _line(k["floor_end"], k["panel"], cell),  # bevel up to the panel
    ]


def _ring_axis(d: float, t: np.ndarray, size: float) -> np.ndarray:
    """Node positions along one side of the ring at inset d: from d to size - d, both exact."""
    u = d + (size - 2.0 * d) * t
    u[0], u[-1] = d, size - d
    return u


# Per side: inward direction (x, y) and whether its along-axis runs against the side's
# counter-clockwise direction (then the quads are reversed so they face up).
_SIDES = (((0.0, 1.0), False), ((-1.0, 0.0), False), ((0.0, -1.0), True), ((1.0, 0.0), True))


def _strip(part: _Part, t: np.ndarray, size: float, side: int):
    """Points, normals and quads of one profile part swept along one side of the coffer.

    Side 0 runs along y = d (bottom), 1 along x = S - d (right), 2 along y = S - d (top),
    3 along x = d (left). Rings are the profile nodes; each ring spans the side between the
    diagonals (mitres)."""
    (ix, iy), reverse = _SIDES[side]
    rows = []
    for d, z in zip(part.d, part.z):
        u = _ring_axis(float(d), t, size)
        w = np.full_like(u, d if side in (0, 3) else size - d)
        if side == 3 or side == 1:
            x, y = w, u
        else:
            x, y = u, w
        rows.append(np.stack([x, y, np.full_like(u, z)], axis=-1))
    pts = np.stack(rows)  # (k+1, m+1, 3)
    nrm = np.stack([part.nd * ix, part.nd * iy, part.nz], axis=-1) + 0.0
    nrm = np.broadcast_to(nrm[:, None, :], pts.shape)
    quads = grid_quads(len(t) - 1, len(part.d) - 1)
    if reverse:
        quads = quads[..., ::-1]
    return pts, nrm, quads
