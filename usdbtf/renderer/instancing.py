"""The ground truth's geometry: a tile's meso-geometry instantiated on every BTF-mapped triangle,
as real triangles, through the same prisms the BTF's shell uses (usdbtf.renderer.shell).

A prism is a base triangle extruded along its vertex normals. A point of the tile at tile-frame
(x, y, z) lands at barycentrics b of (x - x0, y - y0) in the base triangle's texture-space corners
(one repeat = one footprint, so every repeat (i, j) is the tile shifted by (i Sx, j Sy)) and at
height (z - z_min) * scale along the interpolated normal:

    p(x, y, z) = sum_k b_k (P_k + (z - z_min) * scale * N_k)

Each tile triangle is clipped, in texture space, against the base triangles its footprint
overlaps, so the pieces of one tile triangle in neighbouring prisms meet on their shared edge:
the instanced surface is as watertight as the tile itself, across base triangles and tile borders.
Nothing here reads a BTF or a VMF; the ground truth must stay independent of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from usdbtf.core.render_scene import SurfaceMaterial
from usdbtf.core.scene import TileScene
from usdbtf.errors import InputError
from usdbtf.renderer.shell import base_prisms

# Memory per instanced triangle, all copies counted: corners, normals (float64), st, colour,
# material in the scene arrays, embree's float32 copy and its BVH (measured on the sample scenes,
# rounded up).
BYTES_PER_TRIANGLE = 600
# The ground truth refuses to instance more than this fraction of the machine's memory.
MEMORY_FRACTION = 0.5
# Pieces mapped at once: bounds the mapping's temporaries to some hundreds of MB.
CHUNK_PIECES = 1 << 17
# Clipped pieces with less area than this fraction of their tile triangle's are dropped (slivers
# where a tile vertex lies on a base edge).
SLIVER_FRACTION = 1e-12


@dataclass
class Instanced:
    """Instanced meso-geometry in world space (the fields of usdbtf.renderer.integrator.Solids):
    corners, normals (T, 3, 3), st (T, 3, 2), color (T, 3, 3), material (T,) index into the tile's
    materials. repeats: tile repeats covered (area / footprint area), for the statistics."""

    corners: np.ndarray
    normals: np.ndarray
    st: np.ndarray
    color: np.ndarray
    material: np.ndarray
    repeats: float


def memory_limit_bytes() -> int:
    """MEMORY_FRACTION of the machine's memory (physical, or its control group's limit)."""
    from usdbtf.core.machine import machine_memory

    return int(MEMORY_FRACTION * machine_memory())


@njit(cache=True)
def _clip_polygon(px, py, pu, pv, n, ax, ay, bx, by, orient, qx, qy, qu, qv):
    """Sutherland-Hodgman: the polygon (px, py) with per-vertex tile barycentrics (pu, pv), n
    vertices, clipped to the left (orient > 0) or right side of the line a -> b; the result is
    written to q* and its vertex count returned. The crossing is computed along the edge from its
    lexicographically smaller end, so two prisms that share a base edge find the same points."""
    m = 0
    ex = bx - ax
    ey = by - ay
    for k in range(n):
        k1 = (k + 1) % n
        s0 = orient * (ex * (py[k] - ay) - ey * (px[k] - ax))
        s1 = orient * (ex * (py[k1] - ay) - ey * (px[k1] - ax))
        if s0 >= 0:
            qx[m] = px[k]
            qy[m] = py[k]
            qu[m] = pu[k]
            qv[m] = pv[k]
            m += 1
        if (s0 >= 0) != (s1 >= 0):
            lo, hi, slo, shi = k, k1, s0, s1
            if (px[k1] < px[k]) or (px[k1] == px[k] and py[k1] < py[k]):
                lo, hi, slo, shi = k1, k, s1, s0
            t = slo / (slo - shi)
            qx[m] = px[lo] + t * (px[hi] - px[lo])
            qy[m] = py[lo] + t * (py[hi] - py[lo])
            qu[m] = pu[lo] + t * (pu[hi] - pu[lo])
            qv[m] = pv[lo] + t * (pv[hi] - pv[lo])
            m += 1
    return m


@njit(cache=True)
def _instance_kernel(base_tex, tile_xy, tile_box, size, fill, out_slab, out_tile, out_shift, out_bary):
    """Clip every tile triangle (tile_xy (T, 3, 2), footprint-relative) of every repeat against
    every base triangle (base_tex (P, 3, 2)) it overlaps. With fill False only count the output
    triangles; otherwise write them: slab, tile triangle, repeat (i, j), and for each corner its
    barycentrics (u, v) in the tile triangle. Returns the triangle count."""
    sx = size[0]
    sy = size[1]
    count = 0
    px = np.empty(9)
    py = np.empty(9)
    pu = np.empty(9)
    pv = np.empty(9)
    qx = np.empty(9)
    qy = np.empty(9)
    qu = np.empty(9)
    qv = np.empty(9)
    for s in range(base_tex.shape[0]):
        x0, y0 = base_tex[s, 0, 0], base_tex[s, 0, 1]
        x1, y1 = base_tex[s, 1, 0], base_tex[s, 1, 1]
        x2, y2 = base_tex[s, 2, 0], base_tex[s, 2, 1]
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if det == 0.0:
            continue  # no texture area: nothing of the tile lands on this triangle
        orient = 1.0 if det > 0 else -1.0
        cx = min(x0, x1, x2)
        dx = max(x0, x1, x2)
        cy = min(y0, y1, y2)
        dy = max(y0, y1, y2)
        for t in range(tile_xy.shape[0]):
            i_lo = math.ceil((cx - tile_box[t, 1]) / sx)
            i_hi = math.floor((dx - tile_box[t, 0]) / sx)
            j_lo = math.ceil((cy - tile_box[t, 3]) / sy)
            j_hi = math.floor((dy - tile_box[t, 2]) / sy)
            for i in range(i_lo, i_hi + 1):
                for j in range(j_lo, j_hi + 1):
                    for k in range(3):
                        px[k] = tile_xy[t, k, 0] + i * sx
                        py[k] = tile_xy[t, k, 1] + j * sy
                    pu[0], pv[0] = 0.0, 0.0
                    pu[1], pv[1] = 1.0, 0.0
                    pu[2], pv[2] = 0.0, 1.0
                    n = 3
                    n = _clip_polygon(px, py, pu, pv, n, x0, y0, x1, y1, orient, qx, qy, qu, qv)
                    n = _clip_polygon(qx, qy, qu, qv, n, x1, y1, x2, y2, orient, px, py, pu, pv)
                    n = _clip_polygon(px, py, pu, pv, n, x2, y2, x0, y0, orient, qx, qy, qu, qv)
                    for k in range(1, n - 1):
                        # Measured in the tile triangle's barycentrics (whole: 1), so that vertical
                        # triangles, which have no area in texture space, keep their pieces.
                        piece = abs((qu[k] - qu[0]) * (qv[k + 1] - qv[0]) - (qu[k + 1] - qu[0]) * (qv[k] - qv[0]))
                        if piece <= SLIVER_FRACTION:
                            continue
                        if fill:
                            out_slab[count] = s
                            out_tile[count] = t
                            out_shift[count, 0] = i
                            out_shift[count, 1] = j
                            out_bary[count, 0, 0], out_bary[count, 0, 1] = qu[0], qv[0]
                            out_bary[count, 1, 0], out_bary[count, 1, 1] = qu[k], qv[k]
                            out_bary[count, 2, 0], out_bary[count, 2, 1] = qu[k + 1], qv[k + 1]
                        count += 1
    return count


def _clip(base_tex: np.ndarray, tile: TileScene, name: str, limit_bytes: int):
    """(slab, tile triangle, repeat shift (N, 2), corner barycentrics (N, 3, 2)) of the clipped
    pieces; InputError when they would not fit limit_bytes."""
    tile_xy = np.ascontiguousarray(tile.corners[..., :2] - np.asarray(tile.origin, np.float64))
    box = np.stack(
        [
            tile_xy[..., 0].min(axis=1),
            tile_xy[..., 0].max(axis=1),
            tile_xy[..., 1].min(axis=1),
            tile_xy[..., 1].max(axis=1),
        ],
        axis=1,
    )
    size = np.asarray(tile.size, np.float64)
    base_tex = np.ascontiguousarray(base_tex, np.float64)
    # Every repeat holds every tile triangle at least once: refuse what cannot fit before the count
    # pass, whose loops run over the repeats (1e40 of them for a huge surface).
    e1, e2 = base_tex[:, 1] - base_tex[:, 0], base_tex[:, 2] - base_tex[:, 0]
    repeats = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum() / (size[0] * size[1])
    _refuse_over(repeats * len(tile_xy), name, limit_bytes)
    none_i, none_s, none_b = np.zeros(0, np.int64), np.zeros((0, 2), np.int64), np.zeros((0, 3, 2))
    count = _instance_kernel(base_tex, tile_xy, box, size, False, none_i, none_i, none_s, none_b)
    _refuse_over(count, name, limit_bytes)
    slab, tri = np.zeros(count, np.int64), np.zeros(count, np.int64)
    shift, bary = np.zeros((count, 2), np.int64), np.zeros((count, 3, 2))
    _instance_kernel(base_tex, tile_xy, box, size, True, slab, tri, shift, bary)
    return slab, tri, shift, bary


def _refuse_over(triangles: float, name: str, limit_bytes: int) -> None:
    if triangles * BYTES_PER_TRIANGLE > limit_bytes:
        shown = f"{triangles:,.0f}" if triangles < 1e12 else f"{triangles:.2g}"
        raise InputError(
            f"{name}: its ground truth needs {shown} instanced triangles, about "
            f"{triangles * BYTES_PER_TRIANGLE / 2**30:.3g} GB, over the {limit_bytes / 2**30:.1f} GB "
            "left for it (half of this machine's memory in all): render fewer BTF-mapped surfaces "
            "at once, or a larger tile repeat"
        )


def _corner_values(values: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Per-corner values (T, 3, K) of tile triangles interpolated at the pieces' corners -> (N, 3, K)."""
    v = values[tri].astype(np.float64)  # (N, 3, K)
    u, w = bary[..., 0:1], bary[..., 1:2]
    return (1.0 - u - w) * v[:, None, 0] + u * v[:, None, 1] + w * v[:, None, 2]


def instance_tile(
    corners: np.ndarray,
    normals: np.ndarray,
    st: np.ndarray,
    material: SurfaceMaterial,
    tile: TileScene,
    name: str = "",
    limit_bytes: int | None = None,
) -> Instanced:
    """The tile's meso-geometry on the triangles (T, 3, 3) (corner normals, st (T, 3, 2)) of one
    BTF material, in world space (module docstring). limit_bytes: the memory it may take (default
    memory_limit_bytes()), refused in one line beyond it."""
    prisms = base_prisms(corners, normals, st, material)
    limit = memory_limit_bytes() if limit_bytes is None else limit_bytes
    slab, tri, shift, bary = _clip(prisms.tex, tile, name, limit)
    n = len(slab)
    out = Instanced(
        corners=np.zeros((n, 3, 3)),
        normals=np.zeros((n, 3, 3), np.float32),
        st=np.zeros((n, 3, 2), np.float32),
        color=np.zeros((n, 3, 3), np.float32),
        material=tile.material[tri].astype(np.int64),
        repeats=0.0,
    )
    # In chunks, so the mapping's temporaries stay small beside the result.
    for lo in range(0, n, CHUNK_PIECES):
        k = slice(lo, min(lo + CHUNK_PIECES, n))
        _map_pieces(prisms, tile, slab[k], tri[k], shift[k], bary[k], out, k)
    e1, e2 = prisms.tex[:, 1] - prisms.tex[:, 0], prisms.tex[:, 2] - prisms.tex[:, 0]
    texture_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    out.repeats = float(texture_area / (tile.size[0] * tile.size[1]))
    return out


def _map_pieces(prisms, tile: TileScene, slab, tri, shift, bary, out: Instanced, k: slice) -> None:
    """Map clipped pieces from the tile onto their prisms, into out[k]."""
    point = _corner_values(tile.corners, tri, bary)  # (N, 3, 3) tile frame, metres
    tex = point[..., :2] - np.asarray(tile.origin) + (shift * np.asarray(tile.size))[:, None, :]
    height = (point[..., 2] - tile.z_min) * prisms.height_scale  # scene units above the base

    # Barycentrics in the base triangle, and their derivatives along tile x and y.
    t = prisms.tex[slab]  # (N, 3, 2)
    e1 = t[:, 1] - t[:, 0]
    e2 = t[:, 2] - t[:, 0]
    det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]  # never 0: the kernel skips such bases
    q = tex - t[:, None, 0]
    b1 = (q[..., 0] * e2[:, None, 1] - e2[:, None, 0] * q[..., 1]) / det[:, None]
    b2 = (e1[:, None, 0] * q[..., 1] - q[..., 0] * e1[:, None, 1]) / det[:, None]
    b = np.stack([1.0 - b1 - b2, b1, b2], axis=-1)  # (N, 3 corners, 3 base vertices)
    db_dx = np.stack([-(e2[:, 1] - e1[:, 1]), e2[:, 1], -e1[:, 1]], axis=-1) / det[:, None]  # (N, 3)
    db_dy = np.stack([e2[:, 0] - e1[:, 0], -e2[:, 0], e1[:, 0]], axis=-1) / det[:, None]

    base_p = prisms.points[prisms.tri[slab]]  # (N, 3 base vertices, 3)
    base_n = prisms.normals[prisms.tri[slab]]
    # Each corner's point on its prism, p = sum_k b_k (P_k + h N_k).
    lifted = base_p[:, None] + height[..., None, None] * base_n[:, None]  # (N, 3, 3 base, 3)
    world = np.einsum("nck,nckd->ncd", b, lifted)
    # The mapping's Jacobian columns: d/dx, d/dy (through b) and d/dz (along the normal).
    c1 = np.einsum("nk,nckd->ncd", db_dx, lifted)
    c2 = np.einsum("nk,nckd->ncd", db_dy, lifted)
    c3 = prisms.height_scale * np.einsum("nck,nkd->ncd", b, base_n)
    del lifted
    # Normals transform by the cofactor matrix (det J times J^-T), signed so they keep their side.
    n_tile = _corner_values(tile.normals, tri, bary)
    cof = (
        n_tile[..., 0:1] * np.cross(c2, c3) + n_tile[..., 1:2] * np.cross(c3, c1) + n_tile[..., 2:3] * np.cross(c1, c2)
    )
    det_j = np.einsum("ncd,ncd->nc", c1, np.cross(c2, c3))
    sign = np.where(det_j.mean(axis=1) < 0, -1.0, 1.0)
    n_world = cof * sign[:, None, None]
    n_world /= np.maximum(np.linalg.norm(n_world, axis=-1, keepdims=True), 1e-300)
    st_out = _corner_values(tile.st, tri, bary)
    color = _corner_values(tile.color, tri, bary)
    # A mirroring map (st running clockwise) turns windings over: turn them back, so that each
    # triangle's winding still agrees with its normals.
    flip = sign < 0
    for a in (world, n_world, st_out, color):
        a[flip] = a[flip][:, ::-1]
    out.corners[k], out.normals[k], out.st[k], out.color[k] = world, n_world, st_out, color
