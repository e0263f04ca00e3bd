"""Texture coordinates for meshes that have none: charts at one st unit per scene unit of surface.

A BTF repeats a periodic tile, so a chart needs no place in a [0, 1] atlas and charts may overlap;
what matters is each chart's own metric: one st unit is one scene unit of length on the surface
(the tile then repeats every tileSize st units, which is the renderer's business).

How `charts` makes them:

1. xatlas cuts the surface into charts (its segmentation only: its packing is not used).
2. With `faces`, the triangles of one polygon are put in one chart (the one holding most of its
   area), so that a face-varying st authored on the polygons carries each triangle's st exactly.
3. Each edge-connected piece of a chart is flattened by a least-squares conformal map (LSCM)
   solved in float64: an exact isometry on developable surfaces (planes, cylinders, cones) and
   angle-preserving elsewhere. xatlas's own flattening is float32 and iterative, and it projects
   its 'Ortho' charts orthographically (it accepts up to 25 % stretch), so it is not kept.
4. A piece whose map folds over or whose area distortion exceeds MAX_AREA_DISTORTION is split by
   normal direction and flattened again; a piece that still fails is projected orthographically
   on its mean normal. (xatlas's planar-region test chains faces whose normals differ by under
   about 0.8 degrees, so a finely tessellated tube or sphere can come back as one 'planar' chart.)
5. Each piece is rotated so that the tile stands upright on it: t along the up direction
   projected on the surface (on a wall, t points up; on a roof, up the slope), or on a horizontal
   piece s along world x. Then it is scaled isotropically so that its st area equals its surface
   area (the square root of the area ratio), and translated so that its st start at 0 (float32
   keeps its digits).

Degenerate (zero-area) triangles get no chart (-1): their st are those of the same polygon corner
in a non-degenerate triangle of their polygon where there is one, else a neighbouring corner's of
theirs, else 0 (without `faces` each triangle is its own polygon: zeros).

The result is deterministic: xatlas's threads do not change its charts (the same bytes from
repeated calls, on one core and on two), and the rest is single-threaded numpy and SuperLU.

Cost: see `charts` (measured with `python -c "import sys, time; sys.path.insert(0, 'tests');
from test_uv import uv_sphere; from usdbtf.core.uv import charts; p, t = uv_sphere(250, 201);
s = time.perf_counter(); c = charts(p, t); print(c.count, time.perf_counter() - s)"`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xatlas
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve

from usdbtf.errors import InputError

# xatlas works in float32 with absolute thresholds: it ignores faces of area <= FLT_EPSILON and
# merges vertices closer than 1e-4 * max(1, |x|). Points are centred and scaled to this half
# diagonal before xatlas sees them, so that only truly degenerate faces fall under its threshold.
XATLAS_HALF_DIAGONAL = 1000.0
# xatlas's chart area cap, in mean triangle areas: xatlas's chart growing is superlinear in the
# faces of a chart (35 s for one 100k-triangle sphere in 6 charts), and small charts distort less.
CHART_TRIANGLES = 1000
# A piece whose triangles' st-to-surface area ratio strays from the piece's by more than this
# factor (either way) is split again: the tile would visibly change scale across it.
MAX_AREA_DISTORTION = 1.1
# Cube-map bins per cube-face axis for the split of a failed piece: each bin's normals lie within
# about 15 degrees of its centre, so even its orthographic projection distorts area by under 4 %.
NORMAL_BINS = 3
# A chart whose surface tilts from the horizontal by less than about this (the mean length of the
# up direction's projection on it, per unit of its area) is horizontal: its s follows world x
# instead of its t following up.
HORIZONTAL = 0.1
# Triangles with area at most this fraction of the squared bounding-box diagonal are degenerate
# (a little above what xatlas ignores at XATLAS_HALF_DIAGONAL: 1.2e-7 / 2000^2 = 3e-14).
DEGENERATE_AREA_FRACTION = 1e-13


@dataclass(frozen=True)
class Charts:
    """A parameterisation.

    st : (T, 3, 2) float32, st per triangle corner, scene units of surface.
    chart : (T,) int64, the chart (piece) of each triangle, numbered 0.. in order of first
        triangle; -1 for degenerate triangles.
    """

    st: np.ndarray
    chart: np.ndarray

    @property
    def count(self) -> int:
        return int(self.chart.max()) + 1 if self.chart.size else 0


def parameterize(points, triangles, faces=None, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """st for a triangle mesh: (T, 3, 2) float32 per corner, one st unit per scene unit of surface.

    points : (V, 3) float, scene units (world space, so that st are in scene units).
    triangles : (T, 3) int, corner order = winding (st keep that orientation: no mirrored charts).
    faces : optional (T,) int, the polygon each triangle comes from: corners of one polygon that
        are the same point then get the same st, so st can be authored face-varying on polygons.
    up : the scene's up direction, (3,) (a Y-up stage: (0, 1, 0)); t follows it on each chart.

    See `charts` (which also returns the chart of each triangle) for the method and its cost.
    """
    return charts(points, triangles, faces, up).st


def charts(points, triangles, faces=None, up=(0.0, 0.0, 1.0)) -> Charts:
    """Charts and their st for a triangle mesh (see the module docstring for the method).

    Arguments as for `parameterize`. Raises InputError for non-finite points, bad shapes or
    out-of-range indices.

    Cost: xatlas's segmentation dominates (about 70 %), then one sparse solve. measured (2-core
    machine, 100k-triangle UV sphere `uv_sphere(250, 201)` of tests/test_uv.py): 4.3 to 5.4 s,
    137 charts, about 250 MB of peak memory over the process's. A 100k-triangle gently bumped grid
    (one xatlas 'planar' chart, one 50k-vertex solve): 3.2 s. Time grows about linearly with the
    triangle count, since CHART_TRIANGLES bounds the size of xatlas's charts; a piece that fails
    its check is flattened a second time.
    """
    points = np.asarray(points, np.float64)
    tri = np.asarray(triangles)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"points must be (V, 3), got {points.shape}")
    if tri.ndim != 2 or tri.shape[1] != 3 or (tri.size and not np.issubdtype(tri.dtype, np.integer)):
        raise InputError(f"triangles must be (T, 3) integers, got {tri.shape} {tri.dtype}")
    tri = tri.astype(np.int64)
    n_tri = len(tri)
    if n_tri == 0:
        return Charts(np.zeros((0, 3, 2), np.float32), np.zeros(0, np.int64))
    if not np.all(np.isfinite(points)):
        raise InputError("points contain NaN or infinite values")
    if tri.min() < 0 or tri.max() >= len(points):
        raise InputError(f"triangle indices out of range for {len(points)} points")
    if faces is not None:
        faces = np.asarray(faces)
        if faces.shape != (n_tri,):
            raise InputError(f"faces must be ({n_tri},), got {faces.shape}")

    area = triangle_areas(points, tri)
    used = points[np.unique(tri)]
    diagonal = float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))
    live = area > DEGENERATE_AREA_FRACTION * diagonal**2
    chart = np.full(n_tri, -1, np.int64)
    if live.any():
        chart = _xatlas_charts(points, tri, area, live)
    live &= chart >= 0
    chart[~live] = -1
    if faces is not None:
        chart = _one_chart_per_polygon(chart, faces, area)
    weld = np.unique(points, axis=0, return_inverse=True)[1].reshape(-1)

    uv, piece, bad = _flatten(points, tri, chart, live, weld)
    redo = (piece >= 0) & (bad[np.maximum(piece, 0)] if bad.size else False)
    if redo.any():
        # Failed pieces: split by normal direction (whole polygons), flatten again, and project
        # what still fails.
        normal = np.cross(points[tri[:, 1]] - points[tri[:, 0]], points[tri[:, 2]] - points[tri[:, 0]])
        if faces is not None:
            normal = _polygon_sums(normal, faces)
        sub = np.nonzero(redo)[0]
        sub_chart = piece[sub] * (6 * NORMAL_BINS**2) + _normal_bin(normal[sub])
        uv2, piece2, bad2 = _flatten(points, tri[sub], sub_chart, live[sub], weld)
        still = bad2[piece2]
        uv2[still] = _project(points, tri[sub][still], piece2[still])
        uv[sub] = uv2
        piece[sub] = piece.max() + 1 + piece2
    piece = _renumber(piece)
    uv = _upright(uv, points, tri, piece, area, np.asarray(up, np.float64))
    st = _scale_and_translate(uv, piece, area)
    if faces is not None:
        st = _polygon_consistent(st, tri, faces, live)
    return Charts(st.astype(np.float32), piece)


# -- xatlas --------------------------------------------------------------------------------------


def _xatlas_charts(points, tri, area, live) -> np.ndarray:
    """(T,) int64 xatlas chart of each triangle, -1 where xatlas ignored it."""
    used = points[np.unique(tri[live])]
    lo, hi = used.min(axis=0), used.max(axis=0)
    scale = XATLAS_HALF_DIAGONAL / max(float(np.linalg.norm(hi - lo)) / 2, np.finfo(float).tiny)
    positions = ((points - (lo + hi) / 2) * scale).astype(np.float32)
    atlas = xatlas.Atlas()
    atlas.add_mesh(positions, tri.astype(np.uint32))
    options = xatlas.ChartOptions()
    mean_area = float(area[live].mean()) * scale**2
    if live.sum() > CHART_TRIANGLES:
        options.max_chart_area = CHART_TRIANGLES * mean_area
    pack = xatlas.PackOptions()  # packing is unused: the cheapest that still runs
    pack.bilinear = False
    pack.rotate_charts = False
    pack.rotate_charts_to_axis = False
    pack.create_image = False
    atlas.generate(options, pack)
    _, index, _ = atlas.get_mesh(0)
    _, vertex_chart = atlas.get_mesh_vertex_assignment(0)
    chart = vertex_chart[index[:, 0]].astype(np.int64)
    chart[chart == np.iinfo(np.uint32).max] = -1
    return chart


def _one_chart_per_polygon(chart, faces, area) -> np.ndarray:
    """Each polygon's triangles moved to the chart holding most of the polygon's area (ties: the
    lowest chart); polygons with no charted triangle keep -1."""
    face_id = np.unique(faces, return_inverse=True)[1].reshape(-1)
    ok = chart >= 0
    if not ok.any():
        return chart
    pairs, inverse = np.unique(np.stack([face_id[ok], chart[ok]], axis=1), axis=0, return_inverse=True)
    pair_area = np.bincount(inverse.reshape(-1), area[ok], len(pairs))
    order = np.lexsort((pairs[:, 1], -pair_area, pairs[:, 0]))
    first = order[np.r_[True, pairs[order[1:], 0] != pairs[order[:-1], 0]]]
    best = np.full(face_id.max() + 1, -1, np.int64)
    best[pairs[first, 0]] = pairs[first, 1]
    return best[face_id]


# -- flattening ----------------------------------------------------------------------------------


def _pieces(tri, chart, live, weld) -> np.ndarray:
    """(T,) int64 edge-connected piece of each live triangle within its chart, -1 elsewhere."""
    rows = np.nonzero(live)[0]
    piece = np.full(len(tri), -1, np.int64)
    if rows.size == 0:
        return piece
    key = chart[rows, None] * (weld.max() + 1) + weld[tri[rows]]  # (n, 3) chart-local vertex keys
    edges = np.concatenate(
        [np.sort(key[:, [0, 1]], axis=1), np.sort(key[:, [1, 2]], axis=1), np.sort(key[:, [2, 0]], axis=1)]
    )
    edge_id = np.unique(edges, axis=0, return_inverse=True)[1].reshape(-1)
    n = len(rows)
    node = np.tile(np.arange(n), 3)
    graph = coo_matrix((np.ones(3 * n), (node, n + edge_id)), shape=(n + edge_id.max() + 1,) * 2)
    labels = connected_components(graph, directed=False)[1][:n]
    piece[rows] = labels
    return piece


def _flatten(points, tri, chart, live, weld):
    """LSCM of every piece: (uv (T, 3, 2) float64 per corner, zeros off pieces; piece (T,) int64,
    -1 off pieces; bad (pieces,) bool, the pieces that fold over or distort area too much)."""
    piece = _pieces(tri, chart, live, weld)
    uv = np.zeros((len(tri), 3, 2))
    rows = np.nonzero(piece >= 0)[0]
    if rows.size == 0:
        return uv, piece, np.zeros(0, bool)
    key = piece[rows, None] * (weld.max() + 1) + weld[tri[rows]]
    vkey, local = np.unique(key, return_inverse=True)
    local = local.reshape(-1, 3)
    vertex_piece = vkey // (weld.max() + 1)
    vertex_point = points[tri[rows]].reshape(-1, 3)[_first_index(local.reshape(-1), len(vkey))]
    solved = _lscm(points[tri[rows]], local, vertex_point, vertex_piece)
    uv[rows] = solved[local]
    n_pieces = int(piece.max()) + 1
    return uv, piece, _bad_pieces(uv[rows], triangle_areas(points, tri[rows]), piece[rows], n_pieces)


def _first_index(values, n) -> np.ndarray:
    """For each v in 0..n-1, the first position of v in values (each occurs)."""
    first = np.empty(n, np.int64)
    first[values[::-1]] = np.arange(len(values))[::-1]
    return first


def _lscm(corners, local, vertex_point, vertex_piece) -> np.ndarray:
    """Least-squares conformal map, all pieces in one sparse solve.

    corners : (n, 3, 3) float64 triangle corners; local : (n, 3) vertex index of each corner;
    vertex_point : (V, 3) position of each vertex; vertex_piece : (V,) its piece.
    Returns (V, 2) float64 uv, orientation-preserving. Two vertices per piece are pinned (the
    extremes along the piece's longest bounding-box axis, at their 3D distance apart).
    """
    n_vertex = len(vertex_point)
    e1 = corners[:, 1] - corners[:, 0]
    e2 = corners[:, 2] - corners[:, 0]
    x1 = np.linalg.norm(e1, axis=1)
    x2 = np.einsum("ij,ij->i", e2, e1) / x1
    y2 = np.linalg.norm(np.cross(e1, e2), axis=1) / x1  # triangle in its own plane: (0,0), (x1,0), (x2,y2)
    twice_area = x1 * y2
    # d/dx and d/dy of the linear interpolant, per corner (sum_j a_j f_j, sum_j b_j f_j)
    a = np.stack([-y2, y2, np.zeros_like(y2)], axis=1) / twice_area[:, None]
    b = np.stack([x2 - x1, -x2, x1], axis=1) / twice_area[:, None]
    w = np.sqrt(twice_area / 2)[:, None]
    # Cauchy-Riemann residuals, area-weighted: du/dx - dv/dy and du/dy + dv/dx
    n = len(corners)
    row = np.repeat(np.arange(2 * n), 6)
    u_col, v_col = local, local + n_vertex
    col = np.concatenate([np.concatenate([u_col, v_col], axis=1), np.concatenate([u_col, v_col], axis=1)])
    val = np.concatenate([np.concatenate([w * a, -w * b], axis=1), np.concatenate([w * b, w * a], axis=1)])
    matrix = coo_matrix((val.reshape(-1), (row, col.reshape(-1))), shape=(2 * n, 2 * n_vertex)).tocsc()

    pin_a, pin_b = _pins(vertex_point, vertex_piece)
    pinned = np.zeros(2 * n_vertex, bool)
    pinned[np.concatenate([pin_a, pin_b, pin_a + n_vertex, pin_b + n_vertex])] = True
    x = np.zeros(2 * n_vertex)
    x[pin_b] = np.linalg.norm(vertex_point[pin_b] - vertex_point[pin_a], axis=1)  # pin_a at (0, 0)
    free = ~pinned
    m_free = matrix[:, free]
    rhs = -(m_free.T @ (matrix[:, pinned] @ x[pinned]))
    x[free] = spsolve((m_free.T @ m_free).tocsc(), rhs)
    return np.stack([x[:n_vertex], x[n_vertex:]], axis=1)


def _pins(vertex_point, vertex_piece) -> tuple[np.ndarray, np.ndarray]:
    """Two vertex indices per piece: the lowest and highest along its longest bounding-box axis
    (ties: the lowest index)."""
    n_pieces = int(vertex_piece.max()) + 1
    lo = np.full((n_pieces, 3), np.inf)
    hi = np.full((n_pieces, 3), -np.inf)
    np.minimum.at(lo, vertex_piece, vertex_point)
    np.maximum.at(hi, vertex_piece, vertex_point)
    axis = np.argmax(hi - lo, axis=1)[vertex_piece]
    coord = vertex_point[np.arange(len(vertex_point)), axis]
    order = np.lexsort((np.arange(len(coord)), coord, vertex_piece))
    starts = np.searchsorted(vertex_piece[order], np.arange(n_pieces))
    ends = np.r_[starts[1:], len(order)] - 1
    return order[starts], order[ends]


def _bad_pieces(uv, area, piece, n_pieces) -> np.ndarray:
    """(pieces,) bool: a triangle folds over, or its area ratio strays from its piece's by more
    than MAX_AREA_DISTORTION."""
    signed = st_areas(uv)
    with np.errstate(invalid="ignore", divide="ignore"):  # a flattened-away piece gives NaN: wrong
        ratio = signed / area
        piece_ratio = np.bincount(piece, np.abs(signed), n_pieces) / np.bincount(piece, area, n_pieces)
        relative = ratio / piece_ratio[piece]
    wrong = ~((relative > 1 / MAX_AREA_DISTORTION) & (relative < MAX_AREA_DISTORTION))  # NaN is wrong too
    return np.bincount(piece, wrong, n_pieces) > 0


def _normal_bin(normal) -> np.ndarray:
    """(n,) int64 cube-map bin of each (unnormalised) normal: 6 faces x NORMAL_BINS^2 cells."""
    k = NORMAL_BINS
    major = np.argmax(np.abs(normal), axis=1)
    rows = np.arange(len(normal))
    m = normal[rows, major]
    side = major * 2 + (m < 0)
    others = np.stack([(major + 1) % 3, (major + 2) % 3], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ij = normal[rows[:, None], others] / np.abs(m)[:, None]  # in [-1, 1]
    ij = np.nan_to_num(ij)
    cell = np.clip(((ij + 1) / 2 * k).astype(np.int64), 0, k - 1)
    return side * k * k + cell[:, 0] * k + cell[:, 1]


def _project(points, tri, piece) -> np.ndarray:
    """(n, 3, 2) orthographic projection of each piece on the plane of its mean normal (right-
    handed, so that triangles facing the normal keep their orientation)."""
    corners = points[tri]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    labels, inverse = np.unique(piece, return_inverse=True)
    inverse = inverse.reshape(-1)
    mean = np.zeros((len(labels), 3))
    np.add.at(mean, inverse, normal)
    cancelled = np.linalg.norm(mean, axis=1) == 0
    if cancelled.any():  # faces that cancel (a sheet and its reverse): the largest face's normal
        largest = np.zeros(len(labels), np.int64)
        order = np.argsort(np.linalg.norm(normal, axis=1), kind="stable")
        largest[inverse[order]] = order  # the last write, the largest face, wins
        mean[cancelled] = normal[largest[cancelled]]
    length = np.linalg.norm(mean, axis=1, keepdims=True)
    mean = np.where(length > 0, mean / np.maximum(length, np.finfo(float).tiny), [0.0, 0.0, 1.0])
    helper = np.eye(3)[np.argmin(np.abs(mean), axis=1)]
    tangent = np.cross(helper, mean)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    bitangent = np.cross(mean, tangent)
    t, b = tangent[inverse][:, None, :], bitangent[inverse][:, None, :]
    return np.stack([(corners * t).sum(-1), (corners * b).sum(-1)], axis=-1)


def _renumber(piece) -> np.ndarray:
    """Pieces numbered 0.. in order of their first triangle; -1 stays."""
    out = np.full_like(piece, -1)
    ok = piece >= 0
    if ok.any():
        labels, first, inverse = np.unique(piece[ok], return_index=True, return_inverse=True)
        rank = np.empty(len(labels), np.int64)
        rank[np.argsort(first, kind="stable")] = np.arange(len(labels))
        out[ok] = rank[inverse.reshape(-1)]
    return out


def _upright(uv, points, tri, piece, area, up) -> np.ndarray:
    """Each piece rotated so that the up direction, as the piece's map carries it into st, points
    along +t (area-weighted mean over the piece); a horizontal piece has world x along +s."""
    ok = piece >= 0
    if not ok.any():
        return uv
    n = int(piece.max()) + 1
    p = piece[ok]
    corners, flat = points[tri[ok]], uv[ok]
    e = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]], axis=2)  # (n, 3, 2)
    d = np.stack([flat[:, 1] - flat[:, 0], flat[:, 2] - flat[:, 0]], axis=2)  # (n, 2, 2)
    gram = np.einsum("nki,nkj->nij", e, e)

    norm = np.linalg.norm(up)
    up = up / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
    up_st = _carried(e, d, gram, up, p, area[ok], n)
    x_st = _carried(e, d, gram, np.array([1.0, 0.0, 0.0]), p, area[ok], n)
    # Up's projection on a surface of unit area has length sin(tilt); its st image the same times
    # the map's (near-uniform) scale, so compare against the piece's scale.
    scale = np.sqrt(np.bincount(p, np.abs(st_areas(flat)), n) / np.bincount(p, area[ok], n))
    tilted = np.linalg.norm(up_st, axis=1) > HORIZONTAL * scale * np.bincount(p, area[ok], n)
    angle = np.where(tilted, np.pi / 2 - np.arctan2(up_st[:, 1], up_st[:, 0]), -np.arctan2(x_st[:, 1], x_st[:, 0]))
    cos, sin = np.cos(angle)[p, None], np.sin(angle)[p, None]
    rotated = uv.copy()
    rotated[ok] = np.stack([cos * flat[..., 0] - sin * flat[..., 1], sin * flat[..., 0] + cos * flat[..., 1]], axis=-1)
    return rotated


def _carried(e, d, gram, direction, piece, area, n) -> np.ndarray:
    """(pieces, 2) area-weighted sum over each piece of the st image of `direction` (its part
    along each triangle, carried by the triangle's linear map)."""
    c = np.linalg.solve(gram, np.einsum("nki,k->ni", e, direction)[..., None])[..., 0]
    g = np.einsum("nij,nj->ni", d, c)
    total = np.zeros((n, 2))
    np.add.at(total, piece, g * area[:, None])
    return total


def _scale_and_translate(uv, piece, area) -> np.ndarray:
    """Each piece scaled to st area = surface area and moved so that its st start at 0."""
    st = np.zeros_like(uv)
    ok = piece >= 0
    if not ok.any():
        return st
    n = int(piece.max()) + 1
    p = piece[ok]
    st_area = np.bincount(p, np.abs(st_areas(uv[ok])), n)
    # a piece flattened to no st area (all its faces edge-on) keeps its projection's scale
    ratio = np.bincount(p, area[ok], n) / np.where(st_area > 0, st_area, 1.0)
    ratio[st_area <= 0] = 1.0
    scaled = uv[ok] * np.sqrt(ratio)[p, None, None]
    lo = np.full((n, 2), np.inf)
    np.minimum.at(lo, np.repeat(p, 3), scaled.reshape(-1, 2))
    st[ok] = scaled - lo[p, None, :]
    return st


def _polygon_sums(values, faces) -> np.ndarray:
    """Each row replaced by the sum of the rows of its polygon."""
    face_id = np.unique(faces, return_inverse=True)[1].reshape(-1)
    total = np.zeros((face_id.max() + 1,) + values.shape[1:])
    np.add.at(total, face_id, values)
    return total[face_id]


def _polygon_consistent(st, tri, faces, live) -> np.ndarray:
    """st where the corners of one polygon that are one point agree: each takes the value of the
    first live triangle of the polygon that has it; a corner that only degenerate triangles have
    takes a neighbouring corner's (the first corner of its triangle that a live triangle has),
    else keeps its own."""
    st = st.copy()
    face_id = np.unique(faces, return_inverse=True)[1].reshape(-1)
    key = (face_id[:, None] * (tri.max() + 1) + tri).reshape(-1)
    has = np.zeros(len(key), bool)

    def share(priority):
        order = np.lexsort((np.arange(len(key)), priority, key))
        sorted_key = key[order]
        start = np.r_[True, sorted_key[1:] != sorted_key[:-1]]
        source = np.empty_like(order)
        source[order] = order[np.nonzero(start)[0][np.cumsum(start) - 1]]
        flat = st.reshape(-1, 2)
        flat[:] = flat[source]
        return source

    source = share(~np.repeat(live, 3))
    has[:] = np.repeat(live, 3)[source]
    # Corners no live triangle has: a neighbour's st within the triangle, then made to agree.
    have = has.reshape(-1, 3)
    lonely = ~have.all(axis=1) & have.any(axis=1)
    if lonely.any():
        donor = np.argmax(have[lonely], axis=1)
        rows = np.nonzero(lonely)[0]
        fill = ~have[rows]
        st[rows] = np.where(fill[..., None], st[rows, donor][:, None, :], st[rows])
        share(~(has | np.repeat(lonely, 3)))
    return st


# -- measures ------------------------------------------------------------------------------------


def triangle_areas(points, triangles) -> np.ndarray:
    """(T,) float64 surface area of each triangle, scene units squared."""
    p = np.asarray(points, np.float64)[np.asarray(triangles)]
    return np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) / 2


def st_areas(st) -> np.ndarray:
    """(T,) float64 signed st area of each triangle (positive: counter-clockwise, the winding)."""
    s = np.asarray(st, np.float64)
    d1, d2 = s[:, 1] - s[:, 0], s[:, 2] - s[:, 0]
    return (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / 2


def stretch(points, triangles, st) -> np.ndarray:
    """(T, 2) float64 singular values (largest first) of each triangle's map from its surface to
    st: both 1 for an isometry; their product is the st-to-surface area ratio, their quotient the
    anisotropy. A mirrored triangle has its second value negative; a degenerate one gives NaN."""
    p = np.asarray(points, np.float64)[np.asarray(triangles)]
    s = np.asarray(st, np.float64)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        x1 = np.linalg.norm(e1, axis=1)
        x2 = np.einsum("ij,ij->i", e2, e1) / x1
        y2 = np.linalg.norm(np.cross(e1, e2), axis=1) / x1
        d1, d2 = s[:, 1] - s[:, 0], s[:, 2] - s[:, 0]
        # J = [d1 d2] @ inverse([[x1, x2], [0, y2]])
        j11, j21 = d1[:, 0] / x1, d1[:, 1] / x1
        j12 = (d2[:, 0] - j11 * x2) / y2
        j22 = (d2[:, 1] - j21 * x2) / y2
    det = j11 * j22 - j12 * j21
    frob = j11**2 + j12**2 + j21**2 + j22**2
    root = np.sqrt(np.maximum(frob**2 - 4 * det**2, 0))
    big = np.sqrt((frob + root) / 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        small = det / big
    return np.stack([big, small], axis=1)


def chart_area_ratios(points, triangles, st, chart) -> np.ndarray:
    """(charts,) float64 st area / surface area of each chart (1 when the chart is in scene units);
    triangles with chart -1 are left out."""
    chart = np.asarray(chart)
    ok = chart >= 0
    n = int(chart.max()) + 1 if ok.any() else 0
    st_area = np.bincount(chart[ok], np.abs(st_areas(np.asarray(st)[ok])), n)
    return st_area / np.bincount(chart[ok], triangle_areas(points, np.asarray(triangles)[ok]), n)


# -- polygons ------------------------------------------------------------------------------------


def fan_triangulate(counts, hole_indices=(), flip=False) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation of polygons, as usdbtf reads USD meshes.

    counts : (F,) int, corners per polygon (each at least 3); hole_indices : polygons to skip;
    flip : reverse the winding (a leftHanded mesh under a non-mirroring transform, or the reverse).
    Returns (corner (T, 3) int64: face-vertex index (position in the flattened polygon corner
    list) of each triangle corner, triangle (0, k, k+1) of each polygon, k = 1 .. count-2, or
    (0, k+1, k) with flip; face (T,) int64: the polygon of each triangle).
    """
    counts = np.asarray(counts, np.int64)
    n_faces = len(counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]) if n_faces else np.zeros(0, np.int64)
    per_face = np.maximum(counts - 2, 0)
    face = np.repeat(np.arange(n_faces), per_face)
    k = np.arange(len(face)) - np.repeat(np.cumsum(per_face) - per_face, per_face)
    corner = np.stack([starts[face], starts[face] + k + 1, starts[face] + k + 2], axis=1)
    keep = np.ones(n_faces, bool)
    holes = np.asarray(hole_indices, np.int64)
    keep[holes[(holes >= 0) & (holes < n_faces)]] = False
    corner, face = corner[keep[face]], face[keep[face]]
    if flip:
        corner = corner[:, [0, 2, 1]]
    return corner.reshape(-1, 3), face
