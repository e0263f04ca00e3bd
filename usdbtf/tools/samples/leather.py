"""Leather grain: a periodic height field of rounded pebbles separated by creases, with a colour texture.

The height is the sum of three periodic terms over the tile [0, S)^2 (every one wraps exactly):

- pebbles: a cellular (Worley) pattern with one jittered feature point per cell of a g x g grid,
  distances taken across the tile border, in cell units. e = F2 - F1 (second minus first nearest
  feature distance) is 0 on the cell borders; the pebble rises from a crease there,
  `grain` (1 - (1 - min(e / w, 1))^2) (1 - k F1^2), to a top rounded about its feature point.
- wrinkles: long creases along the zero lines of a smooth periodic value noise n,
  -`wrinkle` exp(-(r / w')^2), r = |n| / |grad n| (about the distance to the zero line).
- fine relief: periodic value noise of amplitude `fine_relief`.

The surface is a regular grid (the node rows and columns on opposite borders carry identical heights
and normals) with an `st` primvar; its material's diffuse colour comes from a small periodic EXR
texture (mottled brown, darker in the creases) that the stage writer saves beside the stage.
Specular workflow, specularColor 0.05, roughness 0.5. The highest point is z = 0.
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.tilespec import MaterialSpec, MeshSpec, TileSpec
from usdbtf.tools.samples._geometry import (
    check_target,
    heightfield_triangles,
    periodic_heightfield_normals,
    periodic_value_noise,
    rectilinear_points,
)

TEXTURE_NAME = "color.exr"
BASE_COLOR = np.array([0.20, 0.095, 0.045])  # linear brown
# Colour variation of the texture: mottling amplitude (relative), crease darkening (relative).
MOTTLE = 0.18
CREASE_DARKENING = 0.45
# Pebble crown width (in F2 - F1, cell units); feature-point jitter range within a cell
# (kept off the cell edges).
CROWN_WIDTH = 0.4
# Rounding of a pebble's top: its height falls by this fraction of `grain` per (cell size)^2 of
# squared distance from its feature point.
DOME = 0.6
JITTER = (0.15, 0.85)
# Cell offsets searched for the two nearest feature points: with the jitter above, every point
# nearer than the second nearest lies within two cells.
NEIGHBOURS = (-2, -1, 0, 1, 2)
# Wrinkle noise: lattice cells across the tile; the crease half-width relative to the pebble cell
# size; the finite-difference step (relative to the tile) of the noise gradient.
WRINKLE_LATTICE = 3
WRINKLE_WIDTH = 0.25
GRADIENT_STEP = 1e-4
# Fine relief lattice: cells per pebble cell.
FINE_PER_CELL = 3


def leather(
    triangles: int | None = 50000,
    seed: int = 0,
    *,
    size: float = 0.02,
    cells: int = 12,
    grain: float = 0.00025,
    wrinkle: float = 0.00012,
    fine_relief: float = 0.00002,
    texture_size: int = 64,
) -> TileSpec:
    """A periodic leather-grain tile (see the module docstring), about `triangles` triangles.

    size (tile side), grain (pebble height), wrinkle (crease depth), fine_relief in metres;
    cells pebble cells per side; texture_size the colour texture's width and height in pixels.
    """
    target = check_target(triangles) or 50000
    if not (size > 0 and grain > 0 and wrinkle >= 0 and fine_relief >= 0):
        raise ValueError("size and grain must be positive, wrinkle and fine_relief non-negative")
    if cells < 2:
        raise ValueError(f"cells must be >= 2, got {cells}")
    if texture_size < 4:
        raise ValueError(f"texture_size must be >= 4, got {texture_size}")
    size = float(size)
    rng = np.random.default_rng(seed)
    field = _GrainField(rng, size, cells, grain, wrinkle, fine_relief)
    mottle = [rng.standard_normal((8, 8)), rng.standard_normal((16, 16))]

    # A square grid of n x n cells, 2 n^2 triangles.
    n = max(2, int(round(np.sqrt(target / 2.0))))
    xs = size * np.arange(n + 1) / n
    xs[-1] = size
    gx, gy = np.meshgrid(xs, xs)
    z = field.height(gx, gy)
    z[:, -1] = z[:, 0]  # periodic copies, bit for bit
    z[-1, :] = z[0, :]
    z -= z.max()
    z += 0.0
    pts = rectilinear_points(xs, xs, z)
    tris = heightfield_triangles(z).reshape(-1, 3)
    normals = periodic_heightfield_normals(pts, tris, z.shape).reshape(-1, 3)
    st = np.stack([gx / size, gy / size], axis=-1).reshape(-1, 2)
    material = MaterialSpec(
        "Leather",
        diffuse=tuple(BASE_COLOR),
        specular=(0.05, 0.05, 0.05),
        roughness=0.5,
        use_specular_workflow=True,
        diffuse_texture=TEXTURE_NAME,
    )
    mesh = MeshSpec(
        "Grain",
        pts,
        np.full(len(tris), 3, np.int32),
        tris.ravel().astype(np.int32),
        normals=normals,
        st=st,
        material=material.name,
    )
    texture = _color_texture(field, mottle, size, texture_size)
    doc = (
        f"Leather grain, {cells} x {cells} pebbles over {size * 1000:g} mm, grain {grain * 1e6:g} um, "
        f"wrinkles {wrinkle * 1e6:g} um, seed {seed}; diffuse colour from {TEXTURE_NAME}."
    )
    return TileSpec(
        [mesh],
        materials=[material],
        tile_size=(size, size),
        tile_origin=(0.0, 0.0),
        name="Leather",
        doc=doc,
        textures={TEXTURE_NAME: texture},
    )


class _GrainField:
    """The random parts of the grain (drawn once, in a fixed order) and its periodic height."""

    def __init__(self, rng, size, cells, grain, wrinkle, fine_relief):
        self.size, self.cells = size, cells
        self.grain, self.wrinkle_depth, self.relief = grain, wrinkle, fine_relief
        self.features = rng.uniform(*JITTER, (cells, cells, 2))  # (cy, cx, xy) in cell units
        self.wrinkle_lattices = [
            rng.standard_normal((WRINKLE_LATTICE, WRINKLE_LATTICE)),
            rng.standard_normal((2 * WRINKLE_LATTICE, 2 * WRINKLE_LATTICE)),
        ]
        fine = FINE_PER_CELL * cells
        self.fine_lattice = rng.standard_normal((fine, fine))

    def worley(self, x: np.ndarray, y: np.ndarray):
        """F1 and F2 - F1 of the periodic Worley pattern, in pebble cell units (F2 - F1 is 0 on
        the pebble borders)."""
        g = self.cells
        cw = self.size / g
        ux, uy = np.asarray(x) / cw, np.asarray(y) / cw
        cx, cy = np.floor(ux).astype(np.int64), np.floor(uy).astype(np.int64)
        f1 = np.full(ux.shape, np.inf)
        f2 = np.full(ux.shape, np.inf)
        for dj in NEIGHBOURS:
            for di in NEIGHBOURS:
                nx, ny = cx + di, cy + dj
                fp = self.features[ny % g, nx % g]  # feature of the wrapped cell, at the unwrapped place
                d = np.hypot(nx + fp[..., 0] - ux, ny + fp[..., 1] - uy)
                f2 = np.where(d < f1, f1, np.minimum(f2, d))
                f1 = np.minimum(f1, d)
        return f1, f2 - f1

    def _wrinkle_noise(self, x, y) -> np.ndarray:
        s = (self.size, self.size)
        return periodic_value_noise(x, y, self.wrinkle_lattices[0], s) + 0.5 * periodic_value_noise(
            x, y, self.wrinkle_lattices[1], s
        )

    def wrinkle(self, x, y) -> np.ndarray:
        """0 to 1 (the bottom of a wrinkle): a crease of even width along the noise's zero lines."""
        h = GRADIENT_STEP * self.size
        n = self._wrinkle_noise(x, y)
        gx = (self._wrinkle_noise(x + h, y) - self._wrinkle_noise(x - h, y)) / (2 * h)
        gy = (self._wrinkle_noise(x, y + h) - self._wrinkle_noise(x, y - h)) / (2 * h)
        r = np.abs(n) / np.maximum(np.hypot(gx, gy), 1e-12)
        return np.exp(-((r / (WRINKLE_WIDTH * self.size / self.cells)) ** 2))

    def crease(self, x, y) -> np.ndarray:
        """0 (flat) to 1 (the bottom of a crease) for the pebble borders and the wrinkles."""
        _, e = self.worley(x, y)
        pebble = (1.0 - np.minimum(e / CROWN_WIDTH, 1.0)) ** 2
        return np.maximum(pebble, self.wrinkle(x, y))

    def height(self, x, y) -> np.ndarray:
        f1, e = self.worley(x, y)
        t = np.minimum(e / CROWN_WIDTH, 1.0)
        z = self.grain * (1.0 - (1.0 - t) ** 2) * (1.0 - DOME * f1 * f1)
        z -= self.wrinkle_depth * self.wrinkle(x, y)
        z += self.relief * periodic_value_noise(x, y, self.fine_lattice, (self.size, self.size))
        return z


def _color_texture(field: _GrainField, mottle, size: float, res: int) -> np.ndarray:
    """(res, res, 3) linear colours at the texel centres, row 0 at the top (v = 1)."""
    c = (np.arange(res) + 0.5) / res * size
    gx, gy = np.meshgrid(c, c)  # row = v upward
    m = periodic_value_noise(gx, gy, mottle[0], (size, size)) + 0.5 * periodic_value_noise(
        gx, gy, mottle[1], (size, size)
    )
    shade = (1.0 + MOTTLE * np.tanh(m)) * (1.0 - CREASE_DARKENING * field.crease(gx, gy))
    rgb = BASE_COLOR[None, None, :] * shade[..., None]
    return rgb[::-1].astype(np.float32)
