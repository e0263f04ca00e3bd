"""Ray casting against the periodically tiled meso-geometry, with embree behind one small API.

The tile repeats in X and Y. A ray is traced inside the central cell, the prism over the footprint
between the bottom of the geometry and the reference plane; where it leaves through a side it
re-enters from the opposite side, so tiling is exact at every angle. Geometry that overhangs the
footprint is handled by adding the shifted copies whose overhang reaches into the central cell.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh
from numba import njit, prange

from usdbtf.core.materials import cutout_mask
from usdbtf.core.scene import TileScene

# Rays stop when they leave the slab this far (relative to the tile size) below the lowest
# geometry or above the reference plane; the margin keeps boundary triangles inside the slab.
SLAB_MARGIN = 1e-4
# A ray that has crossed this many cell walls is nearly parallel to the tile and is treated as
# escaped (it would otherwise travel sideways forever).
MAX_CELL_CROSSINGS = 4096
# Distance (relative to the tile size) a ray is advanced past a cut-out surface before retracing.
CUTOUT_STEP = 1e-6
# Rays leaving a surface start this far (relative to the tile size) off it, along its normal.
SURFACE_OFFSET = 1e-5
# Below this many rays a batch is traced on one thread.
MIN_RAYS_PER_THREAD = 20000
# Shadow rays of several lights are traced together, about this many at a time (bounded memory).
SHADOW_RAYS_PER_QUERY = 1 << 20


@dataclass
class Hits:
    """First hits of N rays. tri = -1 where the ray escaped (t = inf)."""

    tri: np.ndarray  # (N,) int32, triangle index into the TileScene
    b1: np.ndarray  # (N,) float32 barycentric weight of corner 1
    b2: np.ndarray  # (N,) float32 barycentric weight of corner 2
    t: np.ndarray  # (N,) float64 distance travelled from the ray origin


def thread_count() -> int:
    """Threads for ray casting: USDBTF_THREADS if set, else every CPU."""
    cpus = os.cpu_count() or 1
    return max(1, min(cpus, int(os.environ.get("USDBTF_THREADS", "0")) or cpus))


class PeriodicTracer:
    """Closest-hit and occlusion queries in the periodic tile. Thread-safe for queries."""

    def __init__(self, scene: TileScene, threads: int | None = None):
        self.scene = scene
        self.threads = threads or thread_count()
        self.origin = np.asarray(scene.origin, np.float64)
        self.size = np.asarray(scene.size, np.float64)
        scale = float(max(scene.size))
        self.z_top = scene.z_ref + SLAB_MARGIN * scale
        self.z_bottom = scene.z_min - SLAB_MARGIN * scale
        self.cutout_step = CUTOUT_STEP * scale
        mats = scene.materials
        solid = np.ones(scene.triangle_count, bool)
        self._textured_cutout = np.zeros(len(mats), bool)
        for k, m in enumerate(mats):
            if m.has_cutout and m.cutout_is_constant:
                if float(np.asarray(m.opacity).ravel()[0]) < m.opacity_threshold:
                    solid[scene.material == k] = False  # constant cut-out: not in the scene at all
            elif m.has_cutout:
                self._textured_cutout[k] = True
        self._prim_to_tri = np.nonzero(solid)[0].astype(np.int32)
        self._has_textured_cutout = (
            bool(self._textured_cutout[scene.material[self._prim_to_tri]].any()) if len(self._prim_to_tri) else False
        )
        self._embree = rtcs.EmbreeScene()
        self.copies = self._copy_offsets(scene.corners[solid])
        base = (scene.corners[solid] - np.r_[self.origin, 0.0]).astype(np.float32)
        for dx, dy in self.copies:
            # Corners are stored relative to the footprint origin so float32 keeps its precision.
            TriangleMesh(self._embree, base + np.array([dx, dy, 0.0], np.float32))
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def _copy_offsets(self, corners: np.ndarray) -> list[tuple[float, float]]:
        if len(corners) == 0:
            return [(0.0, 0.0)]
        lo = corners[..., :2].reshape(-1, 2).min(axis=0) - self.origin
        hi = corners[..., :2].reshape(-1, 2).max(axis=0) - self.origin
        ranges = []
        for axis in range(2):
            s = self.size[axis]
            # A copy shifted by k*s is needed if it overlaps [0, s).
            k_min = int(np.floor(-hi[axis] / s)) + 1 if hi[axis] > 0 else 1
            k_max = int(np.ceil((s - lo[axis]) / s)) - 1
            ks = [k for k in range(min(k_min, 0), max(k_max, 0) + 1) if lo[axis] + k * s < s and hi[axis] + k * s > 0]
            ranges.append(ks or [0])
        return [(kx * self.size[0], ky * self.size[1]) for kx in ranges[0] for ky in ranges[1]]

    @property
    def solid_triangles(self) -> np.ndarray:
        """(K,) int32 indices of the triangles in the ray-tracing scene (constant cut-outs removed)."""
        return self._prim_to_tri

    def surface_origins(self, position: np.ndarray, geometric_normal: np.ndarray) -> np.ndarray:
        """Origins for rays leaving surface points toward the side of `geometric_normal`, moved off
        the surface so that they do not hit it again."""
        return position + SURFACE_OFFSET * max(self.scene.size) * geometric_normal

    def light_visibility(
        self, position: np.ndarray, normal: np.ndarray, geometric_normal: np.ndarray, lights: np.ndarray
    ) -> np.ndarray:
        """(D, N) float32: 1 where light direction d reaches surface point n unoccluded (shadow rays),
        0 where it is occluded or behind the shading normal."""
        lights = np.asarray(lights, np.float64)
        vis = np.zeros((len(lights), len(position)), np.float32)
        start = self.surface_origins(position, geometric_normal)
        # Several lights share one query, so that a small view's rays still fill every thread.
        per_query = max(1, SHADOW_RAYS_PER_QUERY // max(1, len(position)))
        for i0 in range(0, len(lights), per_query):
            light, point = np.nonzero(lights[i0 : i0 + per_query] @ np.asarray(normal, np.float64).T > 0.0)
            blocked = self.occluded(start[point], lights[i0 + light])
            vis[i0 + light, point] = ~blocked
        return vis

    # -- queries -----------------------------------------------------------------------------

    def intersect(self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | float = np.inf) -> Hits:
        """Closest hits of rays (origins (N, 3), unit directions (N, 3)) in the tiled geometry."""
        return self._trace(origins, directions, t_max, closest=True)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | float = np.inf) -> np.ndarray:
        """(N,) bool: whether anything lies along each ray within t_max."""
        return self._trace(origins, directions, t_max, closest=False).tri >= 0

    def _trace(self, origins, directions, t_max, closest: bool) -> Hits:
        # An occluder with a textured cut-out may be transparent where it is hit: find out from
        # closest hits.
        closest = closest or self._has_textured_cutout
        n = len(origins)
        cell = np.array([self.origin[0], self.origin[1], self.size[0], self.size[1], self.z_bottom, self.z_top])
        o, d, t_limit, active = _start_rays(
            np.asarray(origins, np.float64).reshape(n, 3),
            np.asarray(directions, np.float64).reshape(n, 3),
            np.broadcast_to(np.asarray(t_max, np.float64), (n,)),
            cell,
        )
        tri = np.full(n, -1, np.int32)
        b1 = np.zeros(n, np.float32)
        b2 = np.zeros(n, np.float32)
        t_total = np.full(n, np.inf)
        travelled = np.zeros(n)
        for _ in range(MAX_CELL_CROSSINGS):
            if len(active) == 0:
                break
            o32, d32, tfar, t_exit, exit_axis = _cell_segments(o, d, active, t_limit, travelled, cell)
            prim, u, v, t_hit = self._run(o32, d32, tfar, closest)
            if self._has_textured_cutout:
                self._skip_cutouts(prim, u, v, t_hit, active, o, d, travelled)
            # Hits are recorded; rays that hit nothing go on into the next cell, or stop at the
            # slab or t_max; rays moved past a cut-out are traced again from where they are.
            state = _cross_cells(
                o,
                d,
                active,
                t_exit,
                exit_axis,
                prim,
                u,
                v,
                t_hit,
                t_limit,
                travelled,
                cell,
                self._prim_to_tri,
                tri,
                b1,
                b2,
                t_total,
            )
            active = np.concatenate([active[state == RETRACE], active[state == NEXT_CELL]])
        return Hits(tri, b1, b2, t_total)

    def _skip_cutouts(self, prim, u, v, t_hit, active, o, d, travelled) -> None:
        """Rays whose hit is cut out by a textured opacity restart just past it: their prim is set
        to -1 and their t_hit to NaN, the mark of a ray to trace again in the same cell."""
        rows = np.nonzero(prim >= 0)[0]
        tri = self._prim_to_tri[prim[rows]]
        cut = cutout_mask(self.scene.materials, self.scene.material, self.scene.st, tri, u[rows], v[rows])
        if not cut.any():
            return
        rows = rows[cut]
        idx = active[rows]
        step = t_hit[rows] + self.cutout_step
        o[idx] += d[idx] * step[:, None]
        travelled[idx] += step
        prim[rows] = -1
        t_hit[rows] = np.nan

    def _run(self, o32, d32, tfar, closest: bool):
        """One embree query over rays (float32, origins relative to the footprint origin) split
        across threads (embree releases the GIL). Returns (prim, b1, b2, t_hit); occlusion queries
        report prim 0 for any occluder."""
        n = len(o32)
        chunks = 1 if self._pool is None else max(1, min(self.threads, n // MIN_RAYS_PER_THREAD))
        bounds = np.linspace(0, n, chunks + 1).astype(int)

        def job(k):
            s = slice(bounds[k], bounds[k + 1])
            if closest:
                r = self._embree.run(o32[s], d32[s], dists=tfar[s].copy(), output=1)
                return r["primID"], r["u"], r["v"], r["tfar"]
            occ = np.asarray(self._embree.run(o32[s], d32[s], dists=tfar[s].copy(), query="OCCLUDED"))
            zero = np.zeros(len(occ), np.float32)
            return np.where(occ >= 0, 0, -1), zero, zero, tfar[s]

        results = list(self._pool.map(job, range(chunks))) if chunks > 1 else [job(0)]
        prim, u, v, t_hit = (np.concatenate([r[k] for r in results]) for k in range(4))
        return prim.astype(np.int32), u.astype(np.float32), v.astype(np.float32), t_hit.astype(np.float64)


# -- the cell crossing, compiled: one pass before and one after each embree query ---------------

# What a ray does after a segment: it is finished, traced again in the same cell, or goes on into
# the next cell.
DONE, RETRACE, NEXT_CELL = 0, 1, 2


@njit(cache=True, nogil=True)
def _start_rays(origins, directions, t_max, cell):
    """Copies of the rays with origins moved into the central cell (periodic in x and y), their
    distance limits, and the rays to trace: those with a finite, non-zero direction."""
    n = len(origins)
    o = np.empty((n, 3))
    d = np.empty((n, 3))
    t_limit = np.empty(n)
    keep = np.empty(n, np.bool_)
    for r in range(n):
        for a in range(3):
            o[r, a] = origins[r, a]
            d[r, a] = directions[r, a]
        for a in range(2):
            o[r, a] = cell[a] + (o[r, a] - cell[a]) % cell[2 + a]
        t_limit[r] = t_max[r]
        keep[r] = (
            np.isfinite(d[r, 0])
            and np.isfinite(d[r, 1])
            and np.isfinite(d[r, 2])
            and abs(d[r, 0]) + abs(d[r, 1]) + abs(d[r, 2]) > 0
        )
    return o, d, t_limit, np.nonzero(keep)[0]


@njit(parallel=True, cache=True, nogil=True)
def _cell_segments(o, d, active, t_limit, travelled, cell):
    """For the active rays: the segment inside the central cell's prism, as embree's float32 input
    (origins relative to the footprint origin, tfar), and the distance to the cell's wall and which
    wall it is (0 x, 1 y, 2 the slab). cell = (x0, y0, width, depth, z_bottom, z_top)."""
    n = len(active)
    o32 = np.empty((n, 3), np.float32)
    d32 = np.empty((n, 3), np.float32)
    tfar = np.empty(n, np.float32)
    t_exit = np.empty(n)
    exit_axis = np.empty(n, np.int8)
    for j in prange(n):
        r = active[j]
        best = np.inf
        axis = 0
        for a in range(3):
            if a < 2:
                lo, hi = cell[a], cell[a] + cell[2 + a]
            else:
                lo, hi = cell[4], cell[5]
            if d[r, a] > 0:
                t = (hi - o[r, a]) / d[r, a]
            elif d[r, a] < 0:
                t = (lo - o[r, a]) / d[r, a]
            else:
                t = np.inf
            t = max(t, 0.0)
            if t < best:  # the first wall on ties
                best = t
                axis = a
        t_exit[j] = best
        exit_axis[j] = axis
        tfar[j] = np.float32(min(min(best, t_limit[r] - travelled[r]), 3.4e38))
        o32[j, 0] = np.float32(o[r, 0] - cell[0])
        o32[j, 1] = np.float32(o[r, 1] - cell[1])
        o32[j, 2] = np.float32(o[r, 2])
        for a in range(3):
            d32[j, a] = np.float32(d[r, a])
    return o32, d32, tfar, t_exit, exit_axis


@njit(parallel=True, cache=True, nogil=True)
def _cross_cells(
    o, d, active, t_exit, exit_axis, prim, u, v, t_hit, t_limit, travelled, cell, prim_to_tri, tri, b1, b2, t_total
):
    """Records the hits of one segment per active ray and moves the rays that go on to the opposite
    wall of the cell (periodic re-entry). Returns each active ray's state (DONE, RETRACE, NEXT_CELL)."""
    n = len(active)
    state = np.zeros(n, np.int8)
    for j in prange(n):
        r = active[j]
        if prim[j] >= 0:
            tri[r] = prim_to_tri[prim[j]]
            b1[r] = u[j]
            b2[r] = v[j]
            t_total[r] = travelled[r] + t_hit[j]
            continue
        if np.isnan(t_hit[j]):
            state[j] = RETRACE
            continue
        if not (t_exit[j] < t_limit[r] - travelled[r] and exit_axis[j] < 2):
            continue
        state[j] = NEXT_CELL
        for a in range(3):
            o[r, a] += d[r, a] * t_exit[j]
        travelled[r] += t_exit[j]
        for a in range(2):
            # The other coordinate may sit a rounding error outside the cell: wrap it.
            lo, size = cell[a], cell[2 + a]
            if o[r, a] < lo or o[r, a] > lo + size:
                o[r, a] = lo + (o[r, a] - lo) % size
        # Re-enter from the opposite wall, set exactly to avoid drifting across it.
        a = exit_axis[j]
        o[r, a] = cell[a] if d[r, a] > 0 else cell[a] + cell[2 + a]
    return state
