"""The network of points that carries interreflections (paper 3.2.1), shared by every (view, light).

1. Points: stratified sampling after Nehab and Shilane. The tile's box is cut into cells of a
   kd-tree whose leaves are cubes of side `spacing` (the tile's x, y periods divided evenly, so the
   stratification repeats with the tile); in every leaf that holds surface, the surface point
   closest to the leaf centre is kept (chosen among dense area-uniform candidates), then points
   closer than half a spacing to an earlier one are deleted. Surfaces are two-sided
   (docs/DESIGN.md section 2), so every surface point gives two network points, one per side.
2. Visibility factor: alpha(x) = the cosine-weighted fraction of x's hemisphere in which a ray hits
   the meso-geometry, from stratified rays (256 by default). The paper writes the plain solid-angle
   integral of V; the cosine weight is what makes alpha the right normalisation for links that are
   cosine-sampled and conditioned on hitting something (see `usdbtf/shade/indirect.py`).
3. Links: each point gets at most one link, to a mutually visible point. Its direction is one of
   the point's alpha rays that hit, chosen uniformly: a cosine-distributed direction conditioned on
   hitting, so every point with alpha > 0 has one. Among the network points near the hit, one
   facing the point is chosen with probability proportional to its form factor cos_x cos_y / d^2,
   then rechecked with a shadow ray; a failed recheck is retried along fresh cosine directions.
   Links may cross tile borders: a link stores its direction, not a position.

Everything is seeded from (seed, stream) so any process rebuilds the same network.
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.materials import cutout_mask
from usdbtf.core.network import LINK_RADIUS, Network, PointIndex, SurfacePoints, connect, network_rng, surface_points
from usdbtf.core.sampling import cosine_directions
from usdbtf.core.scene import TileScene
from usdbtf.core.scene_arrays import interpolate_corners
from usdbtf.core.trace import PeriodicTracer

# Candidates drawn per wanted network point, so that each leaf has several to choose from.
CANDIDATES_PER_POINT = 8
# Points closer than this fraction of the spacing to an earlier point are deleted.
MIN_DISTANCE = 0.5
# Cosine-sampled directions tried for a point whose own hitting ray did not connect.
LINK_ATTEMPTS = 8


def _candidates(scene: TileScene, tracer: PeriodicTracer, count: int, rng: np.random.Generator):
    """Area-uniform random points on the solid triangles: (tri, b1, b2)."""
    solid = tracer.solid_triangles
    c = scene.corners[solid]
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    pick = solid[np.minimum(np.searchsorted(np.cumsum(area) / area.sum(), rng.random(count)), len(solid) - 1)]
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    b1, b2 = (s * (1.0 - r2)).astype(np.float32), (s * r2).astype(np.float32)
    keep = ~cutout_mask(scene.materials, scene.material, scene.st, pick, b1, b2)
    return pick[keep], b1[keep], b2[keep], float(area.sum())


class LeafGrid:
    """The kd-tree's leaves: cubes of side ~`spacing`, periodic in x and y."""

    def __init__(self, scene: TileScene, spacing: float):
        size = np.asarray(scene.size, np.float64)
        self.counts = np.maximum(1, np.round(size / spacing)).astype(np.int64)
        self.cell = np.r_[size / self.counts, spacing]
        self.lo = np.r_[np.asarray(scene.origin, np.float64), scene.z_min - 1e-9]
        self.nz = int(np.floor((scene.z_ref - scene.z_min) / spacing)) + 1

    def cell_of(self, position: np.ndarray) -> np.ndarray:
        """(N, 3) int64 leaf coordinates of points inside the footprint."""
        c = np.floor((position - self.lo) / self.cell).astype(np.int64)
        c[:, 0] %= self.counts[0]
        c[:, 1] %= self.counts[1]
        c[:, 2] = np.clip(c[:, 2], 0, self.nz - 1)
        return c

    def key(self, cell: np.ndarray) -> np.ndarray:
        return (cell[:, 2] * self.counts[1] + cell[:, 1]) * self.counts[0] + cell[:, 0]

    def centre(self, cell: np.ndarray) -> np.ndarray:
        return self.lo + (cell + 0.5) * self.cell


def sample_points(scene: TileScene, tracer: PeriodicTracer, target: int, rng: np.random.Generator):
    """Stratified surface points, about `target` of them: (tri, b1, b2, spacing)."""
    tri, b1, b2, area = _candidates(scene, tracer, CANDIDATES_PER_POINT * target, rng)
    if len(tri) == 0:
        return tri, b1, b2, 1.0
    position = interpolate_corners(scene.corners[tri], b1, b2)
    origin, size = np.asarray(scene.origin), np.asarray(scene.size)
    position[:, :2] = origin + np.mod(position[:, :2] - origin, size)
    spacing = np.sqrt(area / target)
    for _ in range(3):  # a surface crosses more leaves than its area alone says: refit the spacing
        leaves = LeafGrid(scene, spacing)
        occupied = len(np.unique(leaves.key(leaves.cell_of(position))))
        spacing *= np.sqrt(occupied / target)
    leaves = LeafGrid(scene, spacing)
    cells = leaves.cell_of(position)
    key = leaves.key(cells)
    dist = np.linalg.norm(position - leaves.centre(cells), axis=1)
    order = np.lexsort((dist, key))  # by leaf, nearest to the leaf centre first
    first = order[np.r_[True, key[order][1:] != key[order][:-1]]]
    keep = _thin(position[first], MIN_DISTANCE * spacing, scene)
    chosen = first[keep]
    return tri[chosen], b1[chosen], b2[chosen], float(spacing)


def _thin(position: np.ndarray, radius: float, scene: TileScene) -> np.ndarray:
    """Greedy minimum distance (periodic in x, y): a point is deleted if it is closer than
    `radius` to an earlier point that was kept."""
    from scipy.spatial import cKDTree

    tree = cKDTree(_tree_coords(position, scene), boxsize=_tree_box(scene))
    pairs = tree.query_pairs(radius, output_type="ndarray")
    keep = np.ones(len(position), bool)
    if len(pairs):
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        for a, b in pairs:
            if keep[a]:
                keep[b] = False
    return keep


def _tree_box(scene: TileScene) -> np.ndarray:
    depth = scene.z_ref - scene.z_min
    return np.array([scene.size[0], scene.size[1], 4.0 * depth + 1.0])


def _tree_coords(position: np.ndarray, scene: TileScene) -> np.ndarray:
    box = _tree_box(scene)
    c = position - np.array([scene.origin[0], scene.origin[1], scene.z_min])
    c[:, :2] = np.mod(c[:, :2], box[:2])
    c[:, 2] = np.clip(c[:, 2], 0.0, box[2] * 0.5)
    return np.minimum(c, np.nextafter(box, 0))


def visibility_factors(
    tracer: PeriodicTracer, points: SurfacePoints, rays: int, rng: np.random.Generator, batch_points: int = 4096
) -> tuple[np.ndarray, np.ndarray]:
    """alpha: cosine-weighted fraction of each point's hemisphere where a ray hits geometry, from
    `rays` stratified directions (a sqrt(rays) x sqrt(rays) jittered grid when square).

    Also returns (M, 3) one of the rays that hit, chosen uniformly (NaN where none did): a
    cosine-distributed direction conditioned on hitting, which is what a link needs."""
    m = len(points)
    alpha = np.zeros(m)
    hit_dir = np.full((m, 3), np.nan)
    side = int(np.sqrt(rays))
    strata = side if side * side == rays else 0
    for p0 in range(0, m, batch_points):
        sl = slice(p0, min(p0 + batch_points, m))
        n = sl.stop - sl.start
        u = rng.random((n, rays, 2))
        if strata:
            k = np.arange(rays)
            u[..., 0] = (k // strata + u[..., 0]) / strata
            u[..., 1] = (k % strata + u[..., 1]) / strata
        normal = np.repeat(points.normal[sl], rays, axis=0)
        d = cosine_directions(normal, u[..., 0].ravel(), u[..., 1].ravel())
        gn = np.repeat(points.geometric_normal[sl], rays, axis=0)
        below = np.einsum("ij,ij->i", d, gn) <= 0.0  # into the point's own surface: blocked
        origin = tracer.surface_origins(np.repeat(points.position[sl], rays, axis=0), gn)
        hit = np.zeros(len(d), bool)
        hit[~below] = tracer.occluded(origin[~below], d[~below])
        alpha[sl] = (below | hit).reshape(n, rays).mean(axis=1)
        # A uniformly chosen hitting ray: the k-th hit, k uniform below the point's hit count.
        hit = hit.reshape(n, rays)
        count = hit.sum(axis=1)
        pick = np.floor(rng.random(n) * count).astype(np.int64)
        rank = np.cumsum(hit, axis=1) - 1
        rows, cols = np.nonzero(hit & (rank == pick[:, None]))
        hit_dir[p0 + rows] = d.reshape(n, rays, 3)[rows, cols]
    return alpha, hit_dir


def link_network(
    tracer: PeriodicTracer,
    points: SurfacePoints,
    index: PointIndex,
    spacing: float,
    first_directions: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """At most one link per point: first along `first_directions` (rays known to hit, NaN where
    none is known), then along cosine-sampled directions, up to LINK_ATTEMPTS times."""
    m = len(points)
    link = np.full(m, -1, np.int32)
    link_dir = np.zeros((m, 3))
    todo = np.arange(m)
    for attempt in range(LINK_ATTEMPTS + 1):
        if len(todo) == 0:
            break
        u = rng.random((len(todo), 3))
        if attempt == 0:
            todo = todo[np.isfinite(first_directions[todo, 0])]
            d = first_directions[todo]
            u = u[: len(todo)]
        else:
            d = cosine_directions(points.normal[todo], u[:, 0], u[:, 1])
        target, unit, _ = connect(
            tracer,
            index,
            points.normal,
            spacing,
            points.position[todo],
            points.normal[todo],
            points.geometric_normal[todo],
            d,
            u[:, 2],
        )
        done = target >= 0
        link[todo[done]] = target[done]
        link_dir[todo[done]] = unit[done]
        todo = todo[~done]
    return link, link_dir


def build_network(scene: TileScene, tracer: PeriodicTracer, target_points: int, alpha_rays: int, seed: int) -> Network:
    """Points (two sides each), visibility factors and links of the tile's network."""
    tri, b1, b2, spacing = sample_points(scene, tracer, max(1, target_points // 2), network_rng(seed, 0))
    both = np.r_[np.ones(len(tri)), -np.ones(len(tri))]
    points = surface_points(scene, np.r_[tri, tri], np.r_[b1, b1], np.r_[b2, b2], both)
    index = PointIndex(points, scene, LINK_RADIUS * spacing)
    alpha, hit_dir = visibility_factors(tracer, points, alpha_rays, network_rng(seed, 1))
    link, link_dir = link_network(tracer, points, index, spacing, hit_dir, network_rng(seed, 2))
    return Network(points, spacing, alpha, link, link_dir, index)
