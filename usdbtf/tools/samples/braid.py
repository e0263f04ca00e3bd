"""A plain-weave braiding: strands going over and under each other, with open gaps between them.

Layout (tile frame, metres): `strands` weft strands run along X at y_j = (j + 1/2) p and as many
warp strands along Y at x_i = (i + 1/2) p, p = `pitch`; the tile is N p x N p with N = strands
(even, so the over-under alternation repeats). Each strand is a tube whose cross-section in the
vertical plane across it is an ellipse of half-width a and half-thickness b, centred on a
sinusoidal path:

    warp i:  z(y) =  A (-1)^i cos(pi (y - p/2) / p)      weft j:  z(x) = -A (-1)^j cos(pi (x - p/2) / p)

so at every crossing (x_i, y_j) one strand is A above the mid-plane and the other A below it. With
2a < p the strands leave square holes between them: the braiding is see-through at normal view
there, and there is no ground. The footprint [0, N p)^2 is authored on the tile because the holes
touch its border.

Strands cross the tile border as whole tubes cut by the border plane: the ring of nodes on x = S
is a copy of the ring on x = 0 (positions shifted by S, normals identical), so the tubes join
exactly when the tile repeats. Normals are the analytic normals of the tube surface.
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.tilespec import MaterialSpec, TileSpec
from usdbtf.tools.samples._geometry import MeshBuilder, check_target, fit_cell_size, normalize

WARP_MATERIAL = MaterialSpec("Warp", diffuse=(0.42, 0.26, 0.12), roughness=0.45)
WEFT_MATERIAL = MaterialSpec("Weft", diffuse=(0.50, 0.36, 0.18), roughness=0.45)

# Fewest nodes round a strand's cross-section (a multiple of 4, so the top and sides are nodes).
MIN_AROUND = 8
# Strands must clear each other at the crossings by at least this fraction of the pitch.
MIN_CLEARANCE = 0.002
# Samples per axis over a crossing square when checking the clearance.
CLEARANCE_SAMPLES = 65


def braid(
    triangles: int | None = 20000,
    *,
    strands: int = 2,
    pitch: float = 0.01,
    width: float = 0.72,
    thickness: float = 0.2,
    amplitude: float = 0.12,
) -> TileSpec:
    """A periodic plain-weave braiding tile (see the module docstring), about `triangles` triangles.

    strands : strands per direction, even (2 is the smallest repeat of the weave).
    pitch : centre spacing of neighbouring strands, metres.
    width, thickness, amplitude : strand width 2a, thickness 2b and the path's amplitude A, as
        fractions of the pitch. The strands must not touch (a ValueError says so), and
        width < 1 leaves the gaps.
    The highest point (the top of a strand at a crossing) is z = 0, the reference plane.
    """
    target = check_target(triangles) or 20000
    if strands < 2 or strands % 2:
        raise ValueError(f"strands must be even and >= 2 so the over-under weave repeats, got {strands}")
    if not pitch > 0:
        raise ValueError(f"pitch must be positive, got {pitch!r}")
    if not (0.0 < width < 1.0 and thickness > 0.0 and amplitude > 0.0):
        raise ValueError("width must be in (0, 1) (gaps between strands); thickness and amplitude positive")
    p = float(pitch)
    a, b, amp = 0.5 * width * p, 0.5 * thickness * p, amplitude * p
    clearance = _crossing_clearance(a, b, amp, p)
    if clearance < MIN_CLEARANCE * p:
        raise ValueError(
            f"strands intersect at the crossings (clearance {clearance:.3g} m): "
            "raise the amplitude or lower the thickness or width"
        )
    size = strands * p
    perimeter = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))  # Ramanujan's ellipse perimeter

    def counts(c):
        # Along: a multiple of 2 N so the crossings (the path's crests) are node rings; around: a
        # multiple of 4 so the crest line is a node column.
        along = 2 * strands * max(1, int(round(size / (2 * strands * c))))
        around = 4 * max(MIN_AROUND // 4, int(round(perimeter / (4 * c))))
        return along, around

    def count(c):
        along, around = counts(c)
        return 2 * strands * 2 * along * around

    area = 2 * strands * size * perimeter
    along, around = counts(fit_cell_size(count, target, np.sqrt(2.0 * area / target)))

    warp, weft = MeshBuilder(), MeshBuilder()
    for k in range(strands):
        centre = (k + 0.5) * p
        # Weft k runs along X with path sign -(-1)^k.
        pts, nrm, quads = _strand(size, centre, a, b, -amp * (-1.0) ** k, p, along, around)
        weft.add(pts, quads, nrm)
        # Warp k, sign (-1)^k, is the same tube turned to run along Y: swapping x and y mirrors
        # it, so its quads are reversed to keep them facing out.
        pts, nrm, quads = _strand(size, centre, a, b, amp * (-1.0) ** k, p, along, around)
        warp.add(pts[:, [1, 0, 2]], quads[:, ::-1], nrm[:, [1, 0, 2]])
    meshes = [warp.build("Warp", material=WARP_MATERIAL.name), weft.build("Weft", material=WEFT_MATERIAL.name)]
    z_top = max(float(m.points[:, 2].max()) for m in meshes)  # the crests: shift them to z = 0
    for m in meshes:
        m.points[:, 2] -= z_top
        m.points += 0.0
        m.normals += 0.0
    doc = (
        f"Plain-weave braiding, {strands} x {strands} strands at {p * 1000:g} mm pitch, "
        f"{width * p * 1000:g} mm wide and {thickness * p * 1000:g} mm thick, open gaps between strands."
    )
    return TileSpec(
        meshes,
        materials=[WARP_MATERIAL, WEFT_MATERIAL],
        tile_size=(size, size),
        tile_origin=(0.0, 0.0),
        name="Braiding",
        doc=doc,
    )


def _path(t: np.ndarray, amp: float, p: float):
    """Height of a strand's centre line and its slope at positions t along it."""
    w = np.pi / p
    return amp * np.cos(w * (t - 0.5 * p)), -amp * w * np.sin(w * (t - 0.5 * p))


def _strand(size, centre, a, b, amp, p, along, around):
    """A tube along X at y = centre: ((along+1) around, 3) points and normals, and outward quads.

    Nodes are rings at x = size i / along of `around` nodes each (phi = 2 pi k / around). The
    last ring (x = size) copies the first (x = 0) but for x, so the tube wraps exactly."""
    t = size * np.arange(along + 1) / along
    phi = 2.0 * np.pi * np.arange(around) / around
    zc, slope = _path(t, amp, p)
    c, s = np.cos(phi), np.sin(phi)
    x = np.broadcast_to(t[:, None], (along + 1, around))
    y = np.broadcast_to(centre + a * c, (along + 1, around))
    z = zc[:, None] + b * s[None, :]
    pts = np.stack([x, y, z], axis=-1)
    # Outward normal of (t, centre + a cos phi, zc(t) + b sin phi): (-a s zc', b c, a s).
    nrm = normalize(
        np.stack(
            [-a * s[None, :] * slope[:, None], np.broadcast_to(b * c, x.shape), np.broadcast_to(a * s, x.shape)],
            axis=-1,
        )
    )
    pts[-1], nrm[-1] = pts[0], nrm[0]
    pts[-1, :, 0] = size
    # Quads (ring i, node k) -> (i, k), (i, k+1), (i+1, k+1), (i+1, k): node k+1 wraps to 0.
    i, k = np.meshgrid(np.arange(along), np.arange(around), indexing="ij")
    k1 = (k + 1) % around
    quads = np.stack([i * around + k, i * around + k1, (i + 1) * around + k1, (i + 1) * around + k], axis=-1)
    return pts.reshape(-1, 3), nrm.reshape(-1, 3), quads.reshape(-1, 4)


def _crossing_clearance(a: float, b: float, amp: float, p: float) -> float:
    """Smallest vertical gap between the over and the under strand over their crossing square."""
    s = np.linspace(-a, a, CLEARANCE_SAMPLES)
    dx, dy = np.meshgrid(s, s)
    over_centre = amp * np.cos(np.pi * dy / p)  # the strand running along y, at its crest
    under_centre = -amp * np.cos(np.pi * dx / p)
    over_half = b * np.sqrt(np.clip(1 - (dx / a) ** 2, 0, 1))
    under_half = b * np.sqrt(np.clip(1 - (dy / a) ** 2, 0, 1))
    return float(np.min((over_centre - over_half) - (under_centre + under_half)))
