"""The meshes under a prim (instance proxies and PointInstancer prototypes included), fan-triangulated
with their holes and orientation, in world space and stage units, with per-corner normals, st and
colours and each face's material (docs/DESIGN.md section 1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from pxr import Gf, Tf, Usd, UsdGeom

from usdbtf.errors import InputError
from usdbtf.usd.diagnostics import tf_message
from usdbtf.usd.materials import MaterialReader
from usdbtf.usd.stage import attribute_value, renders

GREY = (0.18, 0.18, 0.18)


@dataclass
class MeshTriangles:
    """One mesh (or one instance of it), triangulated."""

    corners: np.ndarray  # (T, 3, 3) stage units, world space
    normals: np.ndarray  # (T, 3, 3)
    st: np.ndarray  # (T, 3, 2)
    color: np.ndarray  # (T, 3, 3)
    material: np.ndarray  # (T,) int32 material index
    source: str
    has_st: bool = True  # False: the mesh has no st primvar (st is zeros)


def mesh_topology(mesh: UsdGeom.Mesh, time: Usd.TimeCode, world: np.ndarray):
    """(points (V, 3), faceVertexCounts, faceVertexIndices, holeIndices) of a mesh at `time`,
    checked, or None when it has no faces. world: its (4, 4) local-to-world matrix, checked too.
    An InputError names the mesh and the problem."""
    name = str(mesh.GetPath())
    points = np.asarray(attribute_value(mesh.GetPointsAttr(), time, []), np.float64).reshape(-1, 3)
    counts = np.asarray(attribute_value(mesh.GetFaceVertexCountsAttr(), time, []), np.int64)
    indices = np.asarray(attribute_value(mesh.GetFaceVertexIndicesAttr(), time, []), np.int64)
    if len(counts) == 0:
        return None
    if not np.all(np.isfinite(points)):
        raise InputError(f"{name}: points contain NaN or infinite values")
    if np.any(counts < 3):
        raise InputError(f"{name}: faceVertexCounts has a face with fewer than 3 vertices")
    if counts.sum() != len(indices):
        raise InputError(
            f"{name}: faceVertexCounts sum to {counts.sum()} but faceVertexIndices has {len(indices)} entries"
        )
    if len(indices) and (indices.min() < 0 or indices.max() >= len(points)):
        raise InputError(f"{name}: faceVertexIndices out of range for {len(points)} points")
    if not np.all(np.isfinite(world)):
        raise InputError(f"{name}: transform contains NaN or infinite values")
    holes = np.asarray(attribute_value(mesh.GetHoleIndicesAttr(), time, []), np.int64)
    if len(holes) and (holes.min() < 0 or holes.max() >= len(counts)):
        raise InputError(f"{name}: holeIndices out of range for {len(counts)} faces")
    return points, counts, indices, holes


def unit_normals(corners: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Shading normals (T, 3, 3) of non-degenerate triangles scaled to unit length; zero-length
    authored normals fall back to the face normal."""
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    length = np.linalg.norm(normals, axis=2, keepdims=True)
    return np.where(length > 1e-12, normals / np.maximum(length, 1e-30), face[:, None, :])


def _normal_matrix(m: np.ndarray) -> np.ndarray:
    """What row-vector normals are multiplied by when points are (p @ m): inv(m)^T up to a positive
    factor, as the cofactor matrix, which a singular m (a scale of 0) has too."""
    cofactor = np.stack([np.cross(m[1], m[2]), np.cross(m[2], m[0]), np.cross(m[0], m[1])])
    return -cofactor if np.linalg.det(m) < 0 else cofactor


class GeometryReader:
    """Every rendered mesh under `root` at `time`. on_mesh(triangles, mesh, world), where given, may
    complete what a mesh lacks (the scene reader charts st for BTF-mapped meshes)."""

    def __init__(
        self,
        stage: Usd.Stage,
        root: Usd.Prim,
        time: Usd.TimeCode,
        materials: MaterialReader,
        warnings: list[str],
        on_mesh: Callable[[MeshTriangles, UsdGeom.Mesh, np.ndarray], None] | None = None,
    ):
        self.stage = stage
        self.root = root
        self.time = time
        self.materials = materials
        self.warnings = warnings
        self.on_mesh = on_mesh
        self.xforms = UsdGeom.XformCache(time)
        self.subdivided: list[str] = []  # meshes with an authored subdivision scheme

    def parts(self) -> list[MeshTriangles]:
        """Every rendered mesh under the root, triangulated, in world space (stage units)."""
        parts: list[MeshTriangles] = []
        it = iter(Usd.PrimRange(self.root, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
        for prim in it:
            if not self._renders(prim):
                it.PruneChildren()
                continue
            if prim.IsA(UsdGeom.PointInstancer):
                parts.extend(self._read_instancer(UsdGeom.PointInstancer(prim)))
                it.PruneChildren()
            elif prim.IsA(UsdGeom.Mesh):
                world = self._matrix(self.xforms.GetLocalToWorldTransform(prim))
                part = self._read_mesh(UsdGeom.Mesh(prim), world)
                if part is not None:
                    parts.append(part)
        if self.subdivided:
            more = f" and {len(self.subdivided) - 1} more" if len(self.subdivided) > 1 else ""
            self.warnings.append(
                f"{self.subdivided[0]}{more}: a subdivision surface is read as its control cage, "
                "not its limit surface (subdivide it before export, or author "
                'subdivisionScheme = "none")'
            )
        return parts

    def _renders(self, prim: Usd.Prim) -> bool:
        return renders(prim, self.time)

    @staticmethod
    def _matrix(m: Gf.Matrix4d) -> np.ndarray:
        return np.array(m, dtype=np.float64).reshape(4, 4)

    def _read_instancer(self, inst: UsdGeom.PointInstancer) -> list[MeshTriangles]:
        prim = inst.GetPrim()
        protos = inst.GetPrototypesRel().GetTargets()
        try:
            # The mask (invisibleIds, inactiveIds) is applied below, to the transforms and the
            # protoIndices alike: applied by USD it would shorten the transforms only.
            xforms = inst.ComputeInstanceTransformsAtTime(
                self.time, self.time, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask
            )
            mask = np.asarray(inst.ComputeMaskAtTime(self.time), bool)
        except Tf.ErrorException as exc:
            raise InputError(f"{prim.GetPath()}: {tf_message(exc)}") from None
        indices = np.asarray(inst.GetProtoIndicesAttr().Get(self.time) or [], np.int64)
        if len(xforms) != len(indices):
            raise InputError(f"{prim.GetPath()}: instance transforms and protoIndices disagree in length")
        if len(indices) and (indices.min() < 0 or indices.max() >= len(protos)):
            raise InputError(f"{prim.GetPath()}: protoIndices out of range for {len(protos)} prototypes")
        instancer_world = self._matrix(self.xforms.GetLocalToWorldTransform(prim))
        inst_mats = np.array([self._matrix(m) for m in xforms]).reshape(-1, 4, 4)
        if len(mask) == len(indices):  # an empty mask: every instance is shown
            inst_mats, indices = inst_mats[mask], indices[mask]
        parts = []
        for k, proto_path in enumerate(protos):
            chosen = inst_mats[indices == k]
            if len(chosen) == 0:
                continue
            proto = self.stage.GetPrimAtPath(proto_path)
            if not proto:
                raise InputError(f"{prim.GetPath()}: prototype {proto_path} does not exist")
            for mesh_prim in self._prototype_meshes(proto):
                rel, _ = self.xforms.ComputeRelativeTransform(mesh_prim, proto)
                rel = self._matrix(rel)
                for m in chosen:
                    part = self._read_mesh(UsdGeom.Mesh(mesh_prim), rel @ m @ instancer_world)
                    if part is not None:
                        parts.append(part)
        return parts

    def _prototype_meshes(self, proto: Usd.Prim) -> list[Usd.Prim]:
        """The meshes a PointInstancer prototype draws. Prototypes are often kept under a `class`
        or `over` prim so that ordinary traversals skip them, so abstract and undefined prims are
        traversed here; visibility and purpose count from the prototype root down (what lies
        above it is not part of the instance)."""
        meshes = []
        it = iter(Usd.PrimRange(proto, Usd.TraverseInstanceProxies(Usd.PrimIsActive & Usd.PrimIsLoaded)))
        for p in it:
            img = UsdGeom.Imageable(p)
            if img:
                vis = img.GetVisibilityAttr().Get(self.time)
                purpose = img.GetPurposeAttr()
                if vis == UsdGeom.Tokens.invisible or (
                    purpose.HasAuthoredValue()
                    and purpose.Get(self.time) not in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)
                ):
                    it.PruneChildren()
                    continue
            if p.IsA(UsdGeom.Mesh):
                meshes.append(p)
        return meshes

    def _get(self, attr, default=None):
        return attribute_value(attr, self.time, default)

    def _read_mesh(self, mesh: UsdGeom.Mesh, world: np.ndarray) -> MeshTriangles | None:
        prim = mesh.GetPrim()
        name = str(prim.GetPath())
        topology = mesh_topology(mesh, self.time, world)
        if topology is None:
            self.warnings.append(f"{name}: mesh has no faces, skipped")
            return None
        points, counts, indices, holes = topology
        scheme = mesh.GetSubdivisionSchemeAttr()
        if scheme.HasAuthoredValue() and scheme.Get(self.time) != UsdGeom.Tokens.none:
            self.subdivided.append(name)
        n_faces = len(counts)
        keep_face = np.ones(n_faces, bool)
        keep_face[holes] = False

        # Fan triangulation: face f with c corners -> triangles (0, k, k+1), k = 1 .. c-2.
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        tri_face = np.repeat(np.arange(n_faces), counts - 2)
        k = np.arange(len(tri_face)) - np.repeat(np.cumsum(counts - 2) - (counts - 2), counts - 2)
        corner = np.stack([starts[tri_face], starts[tri_face] + k + 1, starts[tri_face] + k + 2], axis=1)
        keep = keep_face[tri_face]
        tri_face, corner = tri_face[keep], corner[keep]
        left_handed = self._get(mesh.GetOrientationAttr(), UsdGeom.Tokens.rightHanded) == UsdGeom.Tokens.leftHanded
        if left_handed != (np.linalg.det(world[:3, :3]) < 0):
            corner = corner[:, [0, 2, 1]]
        vert = indices[corner]

        pts = points @ world[:3, :3] + world[3, :3]
        corners = pts[vert]
        normals = self._normals(mesh, n_faces, len(points), tri_face, corner, vert, world, corners)
        st = self._primvar(mesh, "st", 2, n_faces, len(points), tri_face, corner, vert)
        has_st = st is not None
        if st is None:
            st = np.zeros((len(tri_face), 3, 2))
        color = self._primvar(mesh, "displayColor", 3, n_faces, len(points), tri_face, corner, vert)
        material = self.materials.face_materials(mesh, n_faces, color is not None)[tri_face]
        if color is None:
            color = np.broadcast_to(np.asarray(GREY), (len(tri_face), 3, 3))
        part = MeshTriangles(corners, normals, st, color, material.astype(np.int32), name, has_st)
        if self.on_mesh is not None:
            self.on_mesh(part, mesh, world)
        return part

    def _primvar(self, mesh, name, width, n_faces, n_points, tri_face, corner, vert):
        pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar(name)
        if not pv or not pv.HasValue():
            return None
        values = self._flattened(mesh, pv, width)
        if values is None:
            return None
        return self._by_interpolation(
            str(mesh.GetPath()), name, values, pv.GetInterpolation(), n_faces, n_points, tri_face, corner, vert
        )

    def _flattened(self, mesh, pv: UsdGeom.Primvar, width: int) -> np.ndarray | None:
        """The primvar's values with its indices applied, (N, width), or None if it has no value
        at this time. Out-of-range indices are an error (USD would print a warning, return None)."""
        where = f"{mesh.GetPath()}: {pv.GetPrimvarName()}"
        raw = pv.Get(self.time)
        if raw is None:
            return None
        if pv.IsIndexed():
            indices = np.asarray(pv.GetIndices(self.time) or [], np.int64)
            elements = len(raw) // max(pv.GetElementSize(), 1)
            if len(indices) and (indices.min() < 0 or indices.max() >= elements):
                raise InputError(f"{where}: indices out of range for {elements} values")
        values = pv.ComputeFlattened(self.time)
        if values is None:
            raise InputError(f"{where}: USD cannot flatten its values")
        return np.asarray(values, np.float64).reshape(-1, width)

    def _by_interpolation(self, mesh_name, name, values, interp, n_faces, n_points, tri_face, corner, vert):
        expected = {
            UsdGeom.Tokens.constant: 1,
            UsdGeom.Tokens.uniform: n_faces,
            UsdGeom.Tokens.vertex: n_points,
            UsdGeom.Tokens.varying: n_points,
            UsdGeom.Tokens.faceVarying: int(corner.max()) + 1 if len(corner) else 0,
        }.get(interp)
        if interp == UsdGeom.Tokens.faceVarying:
            expected = None  # checked below against the number of face-vertex indices
        if not np.all(np.isfinite(values)):
            raise InputError(f"{mesh_name}: {name} contains NaN or infinite values")
        if interp == UsdGeom.Tokens.constant:
            if len(values) == 0:
                raise InputError(f"{mesh_name}: {name} has 0 values, too few for constant interpolation")
            return np.broadcast_to(values[0], (len(tri_face), 3, values.shape[1])).copy()
        if interp == UsdGeom.Tokens.uniform:
            table, index = values, np.repeat(tri_face[:, None], 3, axis=1)
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            table, index = values, vert
        elif interp == UsdGeom.Tokens.faceVarying:
            table, index = values, corner
            expected = self._face_vertex_count
        else:
            raise InputError(f"{mesh_name}: {name} has unknown interpolation {interp!r}")
        if len(table) < (expected if expected is not None else 0) or (len(index) and index.max() >= len(table)):
            raise InputError(f"{mesh_name}: {name} has {len(table)} values, too few for {interp} interpolation")
        return table[index]

    def _normals(self, mesh, n_faces, n_points, tri_face, corner, vert, world, corners):
        self._face_vertex_count = int(np.asarray(self._get(mesh.GetFaceVertexIndicesAttr(), [])).size)
        pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
        face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        if pv and pv.HasValue():
            values = self._flattened(mesh, pv, 3)
            interp = pv.GetInterpolation()
        elif mesh.GetNormalsAttr().HasValue():
            values = np.asarray(self._get(mesh.GetNormalsAttr(), []), np.float64).reshape(-1, 3)
            interp = mesh.GetNormalsInterpolation()
        else:
            values = None
        if values is None or len(values) == 0:
            n = np.repeat(face[:, None, :], 3, axis=1)
        else:
            n = self._by_interpolation(
                str(mesh.GetPath()), "normals", values, interp, n_faces, n_points, tri_face, corner, vert
            )
            n = n @ _normal_matrix(world[:3, :3])
        return n
