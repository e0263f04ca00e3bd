"""The network of points that carries interreflections (paper 3.2.1) as data, and the queries that
shading makes of it: the points near a ray's hit, chosen by form factor, and the links they make.
usdbtf.precompute.network builds it; usdbtf.shade links each view's samples to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from usdbtf.core.materials import evaluate_materials, shading_normals
from usdbtf.core.scene import TileScene
from usdbtf.core.scene_arrays import interpolate_corners
from usdbtf.core.trace import SURFACE_OFFSET, PeriodicTracer

# Network points near a link ray's hit that may be chosen, and how near (in spacings).
LINK_CANDIDATES = 8
LINK_RADIUS = 1.5
# The point index's grid has at most this many cells per network point.
MAX_CELLS_PER_POINT = 8


@dataclass
class SurfacePoints:
    """Points on the meso-geometry, each with the side its normals face (the two sides of a
    two-sided surface are two points)."""

    position: np.ndarray  # (M, 3) float64, x, y inside the tile footprint
    tri: np.ndarray  # (M,) int32
    b1: np.ndarray  # (M,) float32
    b2: np.ndarray  # (M,) float32
    normal: np.ndarray  # (M, 3) float64 shading normal, on the point's side
    geometric_normal: np.ndarray  # (M, 3) float64, on the point's side
    diffuse: np.ndarray  # (M, 3) float64
    f0: np.ndarray  # (M, 3) float64
    alpha2: np.ndarray  # (M,) float64 GGX alpha^2
    specular: np.ndarray  # (M,) bool

    def __len__(self) -> int:
        return len(self.tri)


@dataclass
class Network:
    points: SurfacePoints
    spacing: float  # leaf size in metres
    alpha: np.ndarray  # (M,) float64 visibility factor
    link: np.ndarray  # (M,) int32 linked point, -1 where none
    link_dir: np.ndarray  # (M, 3) float64 unit direction from the point toward its link
    index: "PointIndex"

    def __len__(self) -> int:
        return len(self.alpha)


def surface_points(
    scene: TileScene, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray, side: np.ndarray
) -> SurfacePoints:
    """Surface data at (tri, b1, b2), normals turned to `side` (+1: the face normal's side)."""
    face = scene.face_normals()[tri] * side[:, None]
    ns = shading_normals(scene.materials, scene.material, scene.corners, scene.normals, scene.st, tri, b1, b2)
    ns *= np.where(np.einsum("ij,ij->i", ns, face) < 0.0, -1.0, 1.0)[:, None]
    position = interpolate_corners(scene.corners[tri], b1, b2)
    origin, size = np.asarray(scene.origin), np.asarray(scene.size)
    position[:, :2] = origin + np.mod(position[:, :2] - origin, size)
    inputs = evaluate_materials(scene.materials, scene.material, scene.st, scene.color, tri, b1, b2)
    return SurfacePoints(
        position,
        tri.astype(np.int32),
        b1.astype(np.float32),
        b2.astype(np.float32),
        ns,
        face,
        inputs.diffuse.astype(np.float64),
        inputs.f0.astype(np.float64),
        inputs.alpha.astype(np.float64) ** 2,
        inputs.specular.copy(),
    )


class PointIndex:
    """The network points within `radius` of arbitrary positions, nearest first (periodic in x and
    y): a uniform grid of cells at least `radius` wide, so that a query searches the 3 x 3 x 3 cells
    around it, in one compiled, threaded pass."""

    def __init__(self, points: SurfacePoints, scene: TileScene, radius: float):
        self.radius = float(radius)
        size = np.asarray(scene.size, np.float64)
        side = self.radius
        while True:  # cells at least `radius` wide, and not many more cells than points (bounded memory)
            counts = np.maximum(1, np.floor(size / side)).astype(np.int64)  # cells tile the period
            layers = int(np.floor(max(scene.z_ref - scene.z_min, 0.0) / side)) + 1
            if counts[0] * counts[1] * layers <= max(MAX_CELLS_PER_POINT * len(points), 64):
                break
            side *= 1.25
        self.shape = np.array([counts[0], counts[1], layers], np.int64)
        # x0, y0, z0, the cell's three sides, the period
        self.frame = np.array([scene.origin[0], scene.origin[1], scene.z_min, *(size / counts), side, *size])
        position = np.ascontiguousarray(points.position, np.float64)
        cell = _grid_cells(position, self.frame, self.shape)
        self.order = np.argsort(cell, kind="stable")
        self.starts = np.searchsorted(cell[self.order], np.arange(int(np.prod(self.shape)) + 1))
        self.position = position[self.order]

    def link_hits(
        self,
        start: np.ndarray,
        direction: np.ndarray,
        t: np.ndarray,
        origin: np.ndarray,
        normal: np.ndarray,
        normals: np.ndarray,
        u: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For rays from surface points `origin` (normals `normal`) that were cast from `start` along
        `direction` and hit at distance t: the network point connected to each, chosen by form factor
        among the LINK_CANDIDATES nearest the hit within the radius with the uniform number u
        (_choose_by_form_factor). Returns (N,) point (-1: none faces the ray's origin), (N, 3)
        unit directions from the origin toward its copy near the hit, and (N,) distances to it."""
        f64 = lambda a: np.ascontiguousarray(a, np.float64)  # noqa: E731
        return _link_hits(
            f64(start),
            f64(direction),
            f64(t),
            f64(origin),
            f64(normal),
            f64(normals),
            f64(u),
            self.position,
            self.order,
            self.starts,
            self.frame,
            self.shape,
            LINK_CANDIDATES,
            self.radius**2,
        )

    def __len__(self) -> int:
        return len(self.order)


@njit(cache=True, nogil=True)
def _grid_cell(x, y, z, frame, shape):
    """Cell coordinates of a point of the footprint (clamped into the grid)."""
    cx = min(max(int(np.floor((x - frame[0]) / frame[3])), 0), shape[0] - 1)
    cy = min(max(int(np.floor((y - frame[1]) / frame[4])), 0), shape[1] - 1)
    cz = min(max(int(np.floor((z - frame[2]) / frame[5])), 0), shape[2] - 1)
    return cx, cy, cz


@njit(cache=True, nogil=True)
def _grid_cells(position, frame, shape):
    cells = np.empty(len(position), np.int64)
    for i in range(len(position)):
        cx, cy, cz = _grid_cell(position[i, 0], position[i, 1], position[i, 2], frame, shape)
        cells[i] = (cz * shape[1] + cy) * shape[0] + cx
    return cells


@njit(cache=True, nogil=True)
def _grid_nearest(px, py, pz, position, order, starts, frame, shape, radius2, idx, offset, dist2):
    """The len(idx) points nearest (px, py, pz) within the radius, nearest first, into idx (their
    index; untouched where fewer are), offset (to each point's nearest periodic copy) and dist2
    (squared distances; inf to start with)."""
    k = len(idx)
    sx, sy = frame[6], frame[7]
    cx, cy, cz = _grid_cell(frame[0] + (px - frame[0]) % sx, frame[1] + (py - frame[1]) % sy, pz, frame, shape)
    # the neighbouring columns, each once even where the period holds fewer than three
    for a in range(min(3, shape[0])):
        ix = (cx - 1 + a) % shape[0] if shape[0] >= 3 else a
        for b in range(min(3, shape[1])):
            iy = (cy - 1 + b) % shape[1] if shape[1] >= 3 else b
            for iz in range(max(cz - 1, 0), min(cz + 2, shape[2])):
                cell = (iz * shape[1] + iy) * shape[0] + ix
                for s in range(starts[cell], starts[cell + 1]):
                    dx = position[s, 0] - px
                    dy = position[s, 1] - py
                    dz = position[s, 2] - pz
                    dx -= sx * np.round(dx / sx)  # the nearest copy
                    dy -= sy * np.round(dy / sy)
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 > radius2 or d2 >= dist2[k - 1]:
                        continue
                    j = k - 1  # insert, keeping the row sorted (ties: the first found first)
                    while j > 0 and dist2[j - 1] > d2:
                        dist2[j] = dist2[j - 1]
                        idx[j] = idx[j - 1]
                        offset[j] = offset[j - 1]
                        j -= 1
                    dist2[j] = d2
                    idx[j] = order[s]
                    offset[j, 0] = dx
                    offset[j, 1] = dy
                    offset[j, 2] = dz


@njit(parallel=True, cache=True, nogil=True)
def _link_hits(start, direction, t, origin, normal, normals, u, position, order, starts, frame, shape, k, radius2):
    """PointIndex.link_hits, one ray per iteration."""
    n, m = len(t), len(order)
    chosen = np.full(n, -1, np.int64)
    unit = np.zeros((n, 3))
    dist = np.zeros(n)
    idx = np.full((n, k), m, np.int64)
    offset = np.zeros((n, k, 3))
    dist2 = np.full((n, k), np.inf)
    weights = np.zeros((n, k))
    for r in prange(n):
        hx = start[r, 0] + direction[r, 0] * t[r]
        hy = start[r, 1] + direction[r, 1] * t[r]
        hz = start[r, 2] + direction[r, 2] * t[r]
        _grid_nearest(hx, hy, hz, position, order, starts, frame, shape, radius2, idx[r], offset[r], dist2[r])
        # offsets from the ray's origin x to each candidate's copy near the hit
        for j in range(k):
            offset[r, j, 0] += hx - origin[r, 0]
            offset[r, j, 1] += hy - origin[r, 1]
            offset[r, j, 2] += hz - origin[r, 2]
        j = _choose_by_form_factor(idx[r], offset[r], normal[r], normals, m, u[r], weights[r])
        if j < 0:
            continue
        chosen[r] = idx[r, j]
        dx, dy, dz = offset[r, j, 0], offset[r, j, 1], offset[r, j, 2]
        dist[r] = np.sqrt(dx * dx + dy * dy + dz * dz)
        unit[r, 0] = dx / dist[r]
        unit[r, 1] = dy / dist[r]
        unit[r, 2] = dz / dist[r]
    return chosen, unit, dist


@njit(cache=True, nogil=True)
def _choose_by_form_factor(idx, offset, nx, normals, m, u, weights):
    """Among a ray's candidate points (idx (k,), M where none; offsets (k, 3) from the ray's origin
    x to each), the one facing x, in front of x's normal nx, chosen with probability proportional
    to cos_x cos_y / d^2 using the uniform number u. Returns its position in idx, -1 if none."""
    k = len(idx)
    total = 0.0
    for j in range(k):
        weights[j] = 0.0
        y = idx[j]
        if y >= m:
            continue
        dx = offset[j, 0]
        dy = offset[j, 1]
        dz = offset[j, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 <= 0.0:
            continue
        cos_x = nx[0] * dx + nx[1] * dy + nx[2] * dz
        cos_y = -(normals[y, 0] * dx + normals[y, 1] * dy + normals[y, 2] * dz)
        if cos_x <= 0.0 or cos_y <= 0.0:
            continue
        weights[j] = cos_x * cos_y / (d2 * d2)  # cosines of unnormalised vectors: / d^2 twice
        total += weights[j]
    if total <= 0.0:
        return -1
    target = u * total
    acc = 0.0
    for j in range(k):
        acc += weights[j]
        if weights[j] > 0.0 and (acc >= target or j == k - 1):
            return j
    return -1


def connect(
    tracer: PeriodicTracer,
    index: PointIndex,
    normals: np.ndarray,
    spacing: float,
    origin: np.ndarray,
    normal: np.ndarray,
    geometric_normal: np.ndarray,
    direction: np.ndarray,
    u: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays from surface points `origin` along `direction` and connect each to a network
    point near its hit, chosen by form factor and rechecked for visibility.

    Returns (N,) linked point (-1: none), (N, 3) unit directions toward it, and (N,) whether the
    ray hit geometry at all (a ray that hit but could not be connected is not an escape)."""
    n = len(origin)
    start = tracer.surface_origins(origin, geometric_normal)
    ok = np.einsum("ij,ij->i", direction, geometric_normal) > 0.0
    target = np.full(n, -1, np.int64)
    unit = np.zeros((n, 3))
    any_hit = np.zeros(n, bool)
    rows = np.nonzero(ok)[0]
    if len(rows) == 0 or len(index) == 0:
        return target, unit, any_hit
    hits = tracer.intersect(start[rows], direction[rows])
    hit = hits.tri >= 0
    rows, t = rows[hit], hits.t[hit]
    any_hit[rows] = True
    chosen, d, dist = index.link_hits(start[rows], direction[rows], t, origin[rows], normal[rows], normals, u[rows])
    good = chosen >= 0
    rows, chosen, d, dist = rows[good], chosen[good], d[good], dist[good]
    # Recheck: nothing between x and the chosen point (stopping short of its surface).
    margin = 2.0 * SURFACE_OFFSET * max(tracer.scene.size) + 1e-3 * spacing
    clear = ~tracer.occluded(start[rows], d, np.maximum(dist - margin, 0.0))
    rows, chosen, d = rows[clear], chosen[clear], d[clear]
    target[rows] = chosen
    unit[rows] = d
    return target, unit, any_hit


def network_rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x4E37, int(stream)]))
