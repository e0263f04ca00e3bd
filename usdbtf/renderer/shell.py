"""The shell over BTF-mapped meshes (paper 3.3, Figure 6): each base triangle extruded along its
interpolated vertex normals by the tile's scaled depth into a slab (a prism), the slabs joined
through their shared side faces into a one-layer volume.

A slab maps linearly, face by face, to texture space: a point with barycentrics b on a face has
texture coordinates sum_k b_k (x_k, y_k, z_k), x, y the tile's coordinates in metres (from st, one
repeat = one footprint) and z = (w - 1) * depth, w = 0 on the base mesh and 1 on the top; so z = 0
is the reference plane, where the texels and the VMF start, and z = -depth the tile's lowest point.
The side face between two slabs is the same pair of triangles for both (its diagonal is chosen by
the global vertex order), which is what makes the marching watertight.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from usdbtf.core.render_scene import RenderScene, SurfaceMaterial
from usdbtf.errors import InputError

log = logging.getLogger("usdbtf")

# Face codes of a slab: 0 the base triangle, 1 the top, 2 + 2 e + j the j-th triangle of the side
# face over edge e (corners e, e + 1).
BOTTOM, TOP = 0, 1
# Welding: corners in one cell of a grid this fine (relative to the mesh's extent) are one vertex.
WELD_FRACTION = 1e-6
# A flat tile (depth 0) still gets a slab this thick (relative to its footprint), so that rays can
# enter and leave it; the VMF distances of a flat tile are 0, met at once.
MIN_DEPTH_FRACTION = 1e-3
# A shell whose thickness exceeds this fraction of its mesh's extent is most likely a wrong
# tileSize (a tile repeat as large as the object): said in a warning.
THICK_SHELL_FRACTION = 0.25


@dataclass
class BtfTable:
    """Per BTF material, what the marching kernel reads (M materials, concatenated arrays).

    vmf : flat float32 buffer of every material's VMF, (D, H, W) each at vmf_offset[m];
    size : (M, 2) footprint Sx, Sy (metres); depth : (M,) tile depth (metres);
    resolution : (M, 2) W, H; grid : (M, 2) (n_theta, n_phi), (0, 0) for an explicit set;
    directions : (sum D, 3) unit vectors at dir_offset[m], dir_count[m] of them.
    """

    vmf: np.ndarray
    vmf_offset: np.ndarray
    size: np.ndarray
    depth: np.ndarray
    resolution: np.ndarray
    grid: np.ndarray
    directions: np.ndarray
    dir_offset: np.ndarray
    dir_count: np.ndarray


@dataclass
class Shell:
    """P slabs over every BTF-mapped triangle of a scene.

    bottom, top : (P, 3, 3) float64 world corners; tex : (P, 3, 2) float64 tile x, y (metres) of the
    corners; adj : (P, 3) int64 slab across edge e (-1 on a border), adj_edge : (P, 3) its edge
    index there, adj_same : (P, 3) bool whether it runs that edge the same way (windings that
    disagree); diag : (P, 3) bool side-face diagonal (True: from corner e's base to corner
    e + 1's top); btf : (P,) int64 index into `table` and `materials`; material : (P,) int64 scene
    material; normals, tangents, bitangents : (P, 3, 3) float64 per-corner frame (unit normals,
    st derivatives) for directions sampled at a hit.
    faces : (F, 3, 3) float32 the shell's outer faces (base, top, border sides) for embree, with
    face_slab (F,) and face_code (F,).
    """

    bottom: np.ndarray
    top: np.ndarray
    tex: np.ndarray
    adj: np.ndarray
    adj_edge: np.ndarray
    adj_same: np.ndarray
    diag: np.ndarray
    btf: np.ndarray
    material: np.ndarray
    normals: np.ndarray
    tangents: np.ndarray
    bitangents: np.ndarray
    faces: np.ndarray
    face_slab: np.ndarray
    face_code: np.ndarray
    table: BtfTable
    materials: list[SurfaceMaterial]

    def __len__(self) -> int:
        return len(self.bottom)

    def texture_scale(self) -> np.ndarray:
        """(P,) tile metres per world unit of each slab's base triangle (the square root of its
        area's ratio), for the width of a pixel's footprint in the tile."""
        world = np.cross(self.bottom[:, 1] - self.bottom[:, 0], self.bottom[:, 2] - self.bottom[:, 0])
        e1, e2 = self.tex[:, 1] - self.tex[:, 0], self.tex[:, 2] - self.tex[:, 0]
        tex = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        return np.sqrt(tex / np.maximum(np.linalg.norm(world, axis=1), 1e-300))


def weld(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3, 3) triangle corners -> (points (V, 3), triangles (T, 3) int64), corners that coincide
    (to WELD_FRACTION of the extent) merged into one vertex."""
    flat = corners.reshape(-1, 3)
    extent = float(np.ptp(flat, axis=0).max()) or 1.0
    key = np.round((flat - flat.min(axis=0)) / (WELD_FRACTION * extent)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return flat[first], inverse.reshape(-1, 3).astype(np.int64)


def vertex_normals(points: np.ndarray, tri: np.ndarray, corner_normals: np.ndarray) -> np.ndarray:
    """(V, 3) unit normals: each vertex's corner normals averaged, weighted by triangle area, so
    that a mesh with hard edges still extrudes into a closed shell."""
    face = np.cross(points[tri[:, 1]] - points[tri[:, 0]], points[tri[:, 2]] - points[tri[:, 0]])
    area = np.linalg.norm(face, axis=1)
    acc = np.zeros_like(points)
    for k in range(3):
        np.add.at(acc, tri[:, k], corner_normals[:, k] * area[:, None])
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    # A vertex whose normals cancel (a fin) takes its faces' geometric normals.
    geo = np.zeros_like(points)
    for k in range(3):
        np.add.at(geo, tri[:, k], face)
    acc = np.where(length > 1e-12, acc, geo)
    return acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-300)


def adjacency(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, 3) neighbour across edge e = (corner e, corner e + 1), its edge index there (-1 where
    the edge is a border or is shared by more than two triangles: non-manifold), and whether the
    neighbour runs the edge the same way (the two windings disagree)."""
    t = len(tri)
    a = tri
    b = np.roll(tri, -1, axis=1)
    lo = np.minimum(a, b).ravel()
    hi = np.maximum(a, b).ravel()
    owner = np.repeat(np.arange(t), 3)
    edge = np.tile(np.arange(3), t)
    order = np.lexsort((hi, lo))
    lo, hi, owner, edge = lo[order], hi[order], owner[order], edge[order]
    adj = np.full((t, 3), -1, np.int64)
    adj_edge = np.full((t, 3), -1, np.int64)
    same_next = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1])
    # Exactly two triangles on an edge: runs of length 2 (not part of a longer run).
    pair = same_next.copy()
    pair[1:] &= ~same_next[:-1]
    pair[:-1] &= ~same_next[1:]
    k = np.nonzero(pair)[0]
    adj[owner[k], edge[k]] = owner[k + 1]
    adj_edge[owner[k], edge[k]] = edge[k + 1]
    adj[owner[k + 1], edge[k + 1]] = owner[k]
    adj_edge[owner[k + 1], edge[k + 1]] = edge[k]
    start = tri[owner, edge]  # the corner each (owner, edge) runs from
    same = np.zeros((t, 3), bool)
    same[owner[k], edge[k]] = start[k] == start[k + 1]
    same[owner[k + 1], edge[k + 1]] = same[owner[k], edge[k]]
    return adj, adj_edge, same


def corner_tangents(corners: np.ndarray, st: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) dp/ds and dp/dt of each triangle (zero where its st is degenerate)."""
    dp1 = corners[:, 1] - corners[:, 0]
    dp2 = corners[:, 2] - corners[:, 0]
    d1 = st[:, 1] - st[:, 0]
    d2 = st[:, 2] - st[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1e-300
    r = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)[:, None]
    dpds = (dp1 * d2[:, 1:2] - dp2 * d1[:, 1:2]) * r
    dpdt = (dp2 * d1[:, 0:1] - dp1 * d2[:, 0:1]) * r
    return dpds, dpdt


def smooth_tangents(points_key: np.ndarray, st: np.ndarray, face_vectors: np.ndarray) -> np.ndarray:
    """(T, 3, 3) per-corner vectors: the face vectors averaged over the corners that share both a
    vertex and its st (so charts' seams keep their own frames), MikkTSpace-like."""
    key = np.concatenate([points_key.reshape(-1, 1).astype(np.float64), st.reshape(-1, 2)], axis=1)
    _, inverse = np.unique(key, axis=0, return_inverse=True)
    acc = np.zeros((inverse.max() + 1, 3))
    np.add.at(acc, inverse.ravel(), np.repeat(face_vectors, 3, axis=0))
    return acc[inverse.ravel()].reshape(-1, 3, 3)


def _table(materials: list[SurfaceMaterial], vmfs: list[np.ndarray]) -> BtfTable:
    offsets = np.cumsum([0] + [v.size for v in vmfs])[:-1].astype(np.int64)
    dirs = [np.asarray(m.btf.directions, np.float64) for m in materials]
    return BtfTable(
        vmf=np.concatenate([v.ravel() for v in vmfs]).astype(np.float32) if vmfs else np.zeros(0, np.float32),
        vmf_offset=offsets,
        size=np.array([m.btf.tile_size for m in materials], np.float64).reshape(-1, 2),
        depth=np.array(
            [max(_tile_depth(m, v), MIN_DEPTH_FRACTION * max(m.btf.tile_size)) for m, v in zip(materials, vmfs)],
            np.float64,
        ),
        resolution=np.array([m.btf.resolution for m in materials], np.int64).reshape(-1, 2),
        grid=np.array([m.btf.direction_grid or (0, 0) for m in materials], np.int64).reshape(-1, 2),
        directions=np.concatenate(dirs) if dirs else np.zeros((0, 3)),
        dir_offset=np.cumsum([0] + [len(d) for d in dirs])[:-1].astype(np.int64),
        dir_count=np.array([len(d) for d in dirs], np.int64),
    )


def _tile_depth(material: SurfaceMaterial, vmf: np.ndarray) -> float:
    """btf:tileDepth, or for an older bake the deepest finite VMF along the most vertical direction
    projected on the normal (the lowest point the texels see)."""
    rec = material.btf
    if rec.tile_depth is not None:
        return float(rec.tile_depth)
    d = int(np.argmax(rec.directions[:, 2]))
    finite = vmf[d][np.isfinite(vmf[d])]
    return float(finite.max() * rec.directions[d, 2]) if finite.size else 0.0


def build_shell(scene: RenderScene, vmfs: dict[int, np.ndarray]) -> Shell:
    """The shell over every triangle of `scene` whose material is rendered as a BTF.

    vmfs : scene material index -> (D, H, W) float32 VMF of its BTF, for each such material.
    """
    btf_ids = sorted(vmfs)
    slot = {m: k for k, m in enumerate(btf_ids)}
    table = _table([scene.materials[m] for m in btf_ids], [vmfs[m] for m in btf_ids])
    parts = []
    for mesh in scene.meshes:
        st_all = mesh.st
        for m in np.unique(mesh.material):
            if int(m) not in slot:
                continue
            sel = np.nonzero(mesh.material == m)[0]
            if st_all is None:
                raise InputError(f"{mesh.name}: a BTF-mapped mesh has no st")
            parts.append(
                _slabs(
                    mesh.corners[sel],
                    mesh.normals[sel],
                    st_all[sel],
                    scene.materials[int(m)],
                    float(table.depth[slot[int(m)]]),
                    slot[int(m)],
                    int(m),
                    mesh.name,
                )
            )
    if not parts:
        parts = [_no_slabs()]
    # Slab indices of later parts shift by the slabs before them.
    start = np.cumsum([0] + [len(p["bottom"]) for p in parts])[:-1]
    for s, p in zip(start, parts):
        p["adj"] = np.where(p["adj"] >= 0, p["adj"] + s, -1)
        p["face_slab"] = p["face_slab"] + s
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return Shell(table=table, materials=[scene.materials[m] for m in btf_ids], **cat)


@dataclass
class Prisms:
    """A mesh's triangles of one BTF material as the bases of prisms (what the shell and the
    ground truth's instancing share): points (V, 3) and tri (P, 3) welded; normals (V, 3) unit
    vertex normals; tex (P, 3, 2) the corners' tile coordinates in metres (st over the tile scale,
    one repeat = one footprint); height_scale: scene units per tile metre of height."""

    points: np.ndarray
    tri: np.ndarray
    normals: np.ndarray
    tex: np.ndarray
    height_scale: float

    @property
    def bottom(self) -> np.ndarray:
        return self.points[self.tri]


def base_prisms(corners: np.ndarray, normals: np.ndarray, st: np.ndarray, material: SurfaceMaterial) -> Prisms:
    """The prisms over triangles (T, 3, 3) with corner normals and st (T, 3, 2) of a BTF material."""
    points, tri = weld(corners)
    vn = vertex_normals(points, tri, normals.astype(np.float64))
    sx, sy, sz = material.tile_scale
    tex = np.stack([st[..., 0] / sx, st[..., 1] / sy], axis=-1)
    return Prisms(points=points, tri=tri, normals=vn, tex=tex, height_scale=sz)


def faces_inward(points: np.ndarray, tri: np.ndarray, normals: np.ndarray, adj: np.ndarray) -> bool:
    """Whether a closed mesh (every edge shared by two triangles) has its vertex normals pointing
    into the volume it encloses: the flux of the position field through the surface along the
    normals, sum(area * (centroid - centre) . n) = 3 x the enclosed volume, is negative. Open
    meshes have no inside: False."""
    if len(tri) == 0 or (adj < 0).any():
        return False
    corners = points[tri]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    n = normals[tri].mean(axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    centroid = corners.mean(axis=1) - points.mean(axis=0)
    return float(np.sum(area * np.einsum("ij,ij->i", centroid, n))) < 0.0


def _slabs(
    corners, normals, st, material: SurfaceMaterial, depth: float, btf_slot: int, scene_material: int, name: str
) -> dict:
    """One mesh's slabs over its triangles of one BTF material (depth: the tile's, metres)."""
    prisms = base_prisms(corners, normals, st, material)
    points, tri, vn, tex = prisms.points, prisms.tri, prisms.normals, prisms.tex
    thickness = prisms.height_scale * depth
    extent = float(np.ptp(points, axis=0).max())
    if thickness > THICK_SHELL_FRACTION * extent:
        log.warning(
            f"{name}: the BTF shell is {thickness:g} thick on a mesh {extent:g} across "
            f"(tile repeat {material.repeat[0]:g} x {material.repeat[1]:g}): check btf:bake:tileSize"
        )
    bottom = prisms.bottom
    top = bottom + thickness * vn[tri]
    adj, adj_edge, adj_same = adjacency(tri)
    if faces_inward(points, tri, vn, adj):
        log.warning(
            f"{name}: a closed mesh whose normals point inward: its BTF shell grows into it and renders "
            "dark; flip its normals (or its winding and orientation)"
        )
    diag = tri < np.roll(tri, -1, axis=1)
    dpds, dpdt = corner_tangents(corners, st)
    n_slabs = len(tri)
    # Outer faces: every base and top, and the sides over border edges.
    faces = [bottom, top]
    slab_ids = [np.arange(n_slabs), np.arange(n_slabs)]
    codes = [np.full(n_slabs, BOTTOM), np.full(n_slabs, TOP)]
    for e in range(3):
        border = np.nonzero(adj[:, e] < 0)[0]
        a, b = e, (e + 1) % 3
        for j in range(2):
            local = side_triangle(diag[border, e], a, b, j)  # (K, 3) local corner indices 0..5
            six = np.concatenate([bottom[border], top[border]], axis=1)  # (K, 6, 3)
            faces.append(np.take_along_axis(six, local[:, :, None], axis=1))
            slab_ids.append(border)
            codes.append(np.full(len(border), 2 + 2 * e + j))
    return {
        "bottom": bottom,
        "top": top,
        "tex": tex,
        "adj": adj,
        "adj_edge": adj_edge,
        "adj_same": adj_same,
        "diag": diag,
        "btf": np.full(n_slabs, btf_slot, np.int64),
        "material": np.full(n_slabs, scene_material, np.int64),
        "normals": vn[tri],
        "tangents": smooth_tangents(tri, st, dpds),
        "bitangents": smooth_tangents(tri, st, dpdt),
        "faces": np.concatenate(faces).astype(np.float32),
        "face_slab": np.concatenate(slab_ids),
        "face_code": np.concatenate(codes),
    }


def _no_slabs() -> dict:
    """_slabs' arrays for no triangles at all (a scene without BTF-mapped meshes)."""

    def empty(*shape, dtype=np.float64):
        return np.zeros((0,) + shape, dtype)

    return {
        "bottom": empty(3, 3),
        "top": empty(3, 3),
        "tex": empty(3, 2),
        "adj": empty(3, dtype=np.int64),
        "adj_edge": empty(3, dtype=np.int64),
        "adj_same": empty(3, dtype=bool),
        "diag": empty(3, dtype=bool),
        "btf": empty(dtype=np.int64),
        "material": empty(dtype=np.int64),
        "normals": empty(3, 3),
        "tangents": empty(3, 3),
        "bitangents": empty(3, 3),
        "faces": empty(3, 3, dtype=np.float32),
        "face_slab": empty(dtype=np.int64),
        "face_code": empty(dtype=np.int64),
    }


def side_triangle(diag: np.ndarray, a: int, b: int, j: int) -> np.ndarray:
    """(K, 3) local corners (0..2 base, 3..5 top) of triangle j of the side face over edge (a, b)."""
    if j == 0:
        with_diag = np.array([a, b, 3 + b])
        without = np.array([a, b, 3 + a])
    else:
        with_diag = np.array([a, 3 + b, 3 + a])
        without = np.array([b, 3 + b, 3 + a])
    return np.where(diag[:, None], with_diag[None, :], without[None, :])
