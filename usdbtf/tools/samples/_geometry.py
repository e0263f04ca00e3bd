"""Mesh-building helpers shared by the sample generators (pure numpy, tile frame, metres)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from usdbtf.core.tilespec import MeshSpec

# Bisection steps when searching the tessellation density that meets a triangle target; the count
# is a step function of the cell size, so 40 halvings of the log-interval are more than enough.
FIT_STEPS = 40


def color3(kd) -> tuple[float, float, float]:
    """A scalar or an RGB triple as an RGB tuple of floats."""
    c = np.broadcast_to(np.asarray(kd, np.float64), (3,))
    if not np.all(np.isfinite(c)) or np.any(c < 0):
        raise ValueError(f"colour must be finite and non-negative, got {kd!r}")
    return (float(c[0]), float(c[1]), float(c[2]))


def check_target(triangles) -> int | None:
    """Validate a `triangles` argument (None = the generator's coarsest exact tessellation)."""
    if triangles is None:
        return None
    if isinstance(triangles, bool) or int(triangles) != triangles or triangles < 1:
        raise ValueError(f"triangles must be a positive integer, got {triangles!r}")
    return int(triangles)


def fit_cell_size(count: Callable[[float], int], target: int, guess: float) -> float:
    """The cell size c whose triangle count `count(c)` (non-increasing in c) is closest to `target`.

    Searches c in [guess/64, guess*64] by bisection on log c, starting from `guess` (usually
    sqrt(2 * area / target)), and keeps the best size seen.
    """
    lo, hi = np.log(guess / 64.0), np.log(guess * 64.0)
    best_c, best_err = guess, abs(count(guess) - target)
    for _ in range(FIT_STEPS):
        mid = 0.5 * (lo + hi)
        c = float(np.exp(mid))
        n = count(c)
        if abs(n - target) < best_err:
            best_c, best_err = c, abs(n - target)
        if n == target:
            break
        if n > target:
            lo = mid  # too many triangles: larger cells
        else:
            hi = mid
    return best_c


def divisions(length: float, cell: float | None) -> int:
    """How many cells of about `cell` cover `length` (at least one; one when cell is None)."""
    if cell is None:
        return 1
    return max(1, int(round(length / cell)))


def subdivided_axis(breaks, cell: float | None) -> np.ndarray:
    """Sorted breakpoints with every interval split into cells of about `cell`.

    The breakpoints themselves are kept bit-exact, so geometry aligned with them stays aligned.
    """
    breaks = np.asarray(breaks, np.float64)
    pieces = []
    for a, b in zip(breaks[:-1], breaks[1:]):
        n = divisions(b - a, cell)
        pieces.append(a + (b - a) * np.arange(n) / n)
    pieces.append(breaks[-1:])
    return np.concatenate(pieces)


def grid_quads(nx: int, ny: int) -> np.ndarray:
    """(ny, nx, 4) vertex indices of the cells of an (ny+1) x (nx+1) node grid, counter-clockwise
    seen from +Z (x right, y up): (j,i), (j,i+1), (j+1,i+1), (j+1,i)."""
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    return np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], axis=-1)


def heightfield_triangles(z: np.ndarray) -> np.ndarray:
    """(ny, nx, 2, 3) triangles of the node grid z (ny+1, nx+1), counter-clockwise from +Z.

    Each cell is split along the diagonal whose midpoint is higher. For a concave height (a
    bevel's mitred corner, min of ramps) that is the diagonal along the crease, so creases
    aligned with the grid are reproduced exactly.
    """
    ny, nx = z.shape[0] - 1, z.shape[1] - 1
    q = grid_quads(nx, ny)
    a, b, c, d = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    zf = z.ravel()
    main = zf[a] + zf[c] >= zf[b] + zf[d]  # diagonal a-c
    t0 = np.where(main[..., None], np.stack([a, b, c], -1), np.stack([a, b, d], -1))
    t1 = np.where(main[..., None], np.stack([a, c, d], -1), np.stack([b, c, d], -1))
    return np.stack([t0, t1], axis=-2)


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(P, 3) area-weighted, unnormalised vertex normals of `triangles` (T, 3) over `points`."""
    p = points[triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    out = np.zeros_like(points)
    for k in range(3):
        np.add.at(out, triangles[:, k], n)
    return out


def normalize(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(length > 0, length, 1.0)


def value_noise(
    x: np.ndarray, y: np.ndarray, lattice: np.ndarray, spacing: tuple[float, float], periodic: bool = False
) -> np.ndarray:
    """Smooth value noise: `lattice` (Ny, Nx) random values at nodes `spacing` apart, blended with
    a smoothstep. With `periodic`, indices wrap, so the noise repeats every (Nx, Ny) spacings."""
    ny, nx = lattice.shape
    gx, gy = np.asarray(x) / spacing[0], np.asarray(y) / spacing[1]
    ix, iy = np.floor(gx).astype(np.int64), np.floor(gy).astype(np.int64)
    fx, fy = gx - ix, gy - iy
    wx, wy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    if periodic:
        x0, x1, y0, y1 = ix % nx, (ix + 1) % nx, iy % ny, (iy + 1) % ny
    else:
        x0, x1 = np.clip(ix, 0, nx - 1), np.clip(ix + 1, 0, nx - 1)
        y0, y1 = np.clip(iy, 0, ny - 1), np.clip(iy + 1, 0, ny - 1)
    top = lattice[y0, x0] * (1 - wx) + lattice[y0, x1] * wx
    bottom = lattice[y1, x0] * (1 - wx) + lattice[y1, x1] * wx
    return top * (1 - wy) + bottom * wy


@dataclass
class MeshBuilder:
    """Collects parts (points + faces of one arity) into one MeshSpec, dropping unused points."""

    points: list = field(default_factory=list)
    normals: list = field(default_factory=list)
    faces: list = field(default_factory=list)
    _count: int = 0

    def add(self, points: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None) -> None:
        points = np.asarray(points, np.float64).reshape(-1, 3)
        faces = np.asarray(faces, np.int64)
        faces = faces.reshape(-1, faces.shape[-1])
        if len(faces) == 0:
            return
        self.points.append(points)
        self.normals.append(None if normals is None else np.asarray(normals, np.float64).reshape(-1, 3))
        self.faces.append(faces + self._count)
        self._count += len(points)

    def build(self, name: str, **kwargs) -> MeshSpec:
        points = np.concatenate(self.points)
        has_normals = any(n is not None for n in self.normals)
        if has_normals and any(n is None for n in self.normals):
            raise ValueError(f"{name}: either every part has normals or none")
        counts = np.concatenate([np.full(len(f), f.shape[1]) for f in self.faces])
        indices = np.concatenate([f.ravel() for f in self.faces])
        used = np.zeros(len(points), bool)
        used[indices] = True
        remap = np.cumsum(used) - 1
        normals = normalize(np.concatenate(self.normals)[used]) if has_normals else None
        return MeshSpec(
            name, points[used], counts.astype(np.int32), remap[indices].astype(np.int32), normals=normals, **kwargs
        )


def rectilinear_points(xs: np.ndarray, ys: np.ndarray, z: np.ndarray | float = 0.0) -> np.ndarray:
    """(len(ys) * len(xs), 3) nodes of the grid xs x ys (x fastest) at heights z (ny+1, nx+1)."""
    x, y = np.meshgrid(xs, ys)
    return np.stack([x, y, np.broadcast_to(z, x.shape)], axis=-1).reshape(-1, 3)


def periodic_heightfield_normals(points: np.ndarray, triangles: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(ny+1, nx+1, 3) unit vertex normals of a height field that repeats in x and y.

    points (P, 3) are the (ny+1) x (nx+1) grid nodes (x fastest), triangles (T, 3). The normals
    of the first and last node columns (and rows) are summed, so a node and its periodic copy
    on the opposite border carry bit-identical normals.
    """
    n = vertex_normals(points, triangles).reshape(shape[0], shape[1], 3)
    n[:, 0] += n[:, -1]
    n[:, -1] = n[:, 0]
    n[0, :] += n[-1, :]
    n[-1, :] = n[0, :]
    return normalize(n) + 0.0  # + 0.0: no negative zeros


def periodic_value_noise(x: np.ndarray, y: np.ndarray, lattice: np.ndarray, size: tuple[float, float]) -> np.ndarray:
    """Value noise that repeats exactly over a tile of `size`: the lattice (Ny, Nx) spans the tile."""
    ny, nx = lattice.shape
    return value_noise(x, y, lattice, (size[0] / nx, size[1] / ny), periodic=True)
