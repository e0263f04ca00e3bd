"""Read a meso-geometry tile from a USD stage into a TileScene (DESIGN section 1).

Meshes (any polygon counts, fan-triangulated; holes, orientation), instance proxies and
PointInstancer prototypes are flattened into one triangle list in the tile frame (+Z up) and in
metres. Materials are UsdPreviewSurface networks with constant or UsdUVTexture inputs.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Ar, Gf, Sdf, Tf, Usd, UsdGeom, UsdShade

from usdbtf.errors import InputError
from usdbtf.core.materials import Material, TextureInput
from usdbtf.core.scene import TileScene
from usdbtf.formats.images import read_texture
from usdbtf.usd.diagnostics import tf_message, usd_diagnostics

log = logging.getLogger("usdbtf")

GREY = (0.18, 0.18, 0.18)
# Faces whose area is below this fraction of the squared tile size are dropped with a warning.
ZERO_AREA_FRACTION = 1e-14
# The tracer, the shadow maps and the textures work in float32: a tile must keep its squared
# lengths normal (not denormal) and its coordinates' squares finite there, with room to spare.
MIN_TILE_SIZE_M = 1e-12
MAX_COORDINATE_M = 1e12


@dataclass
class _Part:
    corners: np.ndarray  # (T, 3, 3) stage units, world space
    normals: np.ndarray  # (T, 3, 3)
    st: np.ndarray  # (T, 3, 2)
    color: np.ndarray  # (T, 3, 3)
    material: np.ndarray  # (T,) int32 material index
    source: str
    has_st: bool = True  # False: the mesh has no st primvar (st is zeros)


def split_prim_path(spec: str) -> tuple[str, str | None]:
    """'file.usda:/Path/To/Prim' -> ('file.usda', '/Path/To/Prim'); plain paths -> (path, None)."""
    head, sep, tail = spec.rpartition(":/")
    if sep and head and not head.endswith(":") and Path(head).suffix:
        return head, "/" + tail
    return spec, None


def check_stage_file(path: str) -> Path:
    """The stage file as a Path; an InputError if it is missing or not a file. A layer inside a
    package ('scene.usdz[tiles/ramp.usda]', as a packaged scene's tile is) needs its package."""
    if Ar.IsPackageRelativePath(str(path)):
        if not Path(Ar.SplitPackageRelativePathOuter(str(path))[0]).is_file():
            raise InputError(f"no such file: {path}")
        return Path(path)
    p = Path(path)
    if not p.exists():
        raise InputError(f"no such file: {path}")
    if p.is_dir():
        raise InputError(f"{path} is a directory, not a USD stage")
    return p


def open_stage(path: str) -> Usd.Stage:
    """Open a stage read-only in spirit: usdbtf never saves the layers it reads."""
    p = check_stage_file(path)
    try:
        stage = Usd.Stage.Open(str(p), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise InputError(f"cannot read {path}: {tf_message(exc)}") from None
    if stage is None:
        raise InputError(f"cannot read {path}: not a USD stage")
    return stage


def tile_frame_matrix(stage: Usd.Stage) -> np.ndarray:
    """(3, 3) matrix taking stage row vectors to the tile frame, metres (DESIGN section 1)."""
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    if not np.isfinite(mpu) or mpu <= 0:
        raise InputError(f"metersPerUnit must be positive, got {mpu}")
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y:
        axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # x = X, y = -Z, z = Y
    else:
        axes = np.eye(3)
    return axes * mpu


def read_tile(path: str, prim_path: str | None = None, time: float | None = None) -> TileScene:
    """Read the tile at `prim_path` (default: the stage's default prim, else the whole stage).

    USD's own warnings (a missing sublayer or reference, ...) are logged as usdbtf warnings and
    added to the scene's; they never reach stderr in USD's format.
    """
    with usd_diagnostics() as usd_warnings:
        stage = open_stage(path)
        if prim_path is None:
            tile = stage.GetDefaultPrim() or stage.GetPseudoRoot()
        else:
            tile = stage.GetPrimAtPath(prim_path) if Sdf.Path.IsValidPathString(prim_path) else Usd.Prim()
            if not tile:
                raise InputError(f"{path} has no prim {prim_path}")
        scene = _TileReader(stage, tile, time).read(path)
    for w in usd_warnings:
        log.warning(w)
    scene.warnings.extend(usd_warnings)
    return scene


def renders(prim: Usd.Prim, time: Usd.TimeCode) -> bool:
    """Whether prim is drawn in a final render at `time`: visible, of default or render purpose."""
    img = UsdGeom.Imageable(prim)
    if not img:
        return True
    if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
        return False
    return img.ComputePurpose() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)


def _value(attr, time: Usd.TimeCode, default):
    if not attr or not attr.HasValue():
        return default
    value = attr.Get(time)
    return default if value is None else value


def mesh_topology(mesh: UsdGeom.Mesh, time: Usd.TimeCode, world: np.ndarray):
    """(points (V, 3), faceVertexCounts, faceVertexIndices, holeIndices) of a mesh at `time`,
    checked, or None when it has no faces. world: its (4, 4) local-to-world matrix, checked too.
    An InputError names the mesh and the problem."""
    name = str(mesh.GetPath())
    points = np.asarray(_value(mesh.GetPointsAttr(), time, []), np.float64).reshape(-1, 3)
    counts = np.asarray(_value(mesh.GetFaceVertexCountsAttr(), time, []), np.int64)
    indices = np.asarray(_value(mesh.GetFaceVertexIndicesAttr(), time, []), np.int64)
    if len(counts) == 0:
        return None
    if not np.all(np.isfinite(points)):
        raise InputError(f"{name}: points contain NaN or infinite values")
    if np.any(counts < 3):
        raise InputError(f"{name}: faceVertexCounts has a face with fewer than 3 vertices")
    if counts.sum() != len(indices):
        raise InputError(f"{name}: faceVertexCounts sum to {counts.sum()} but faceVertexIndices has {len(indices)} entries")
    if len(indices) and (indices.min() < 0 or indices.max() >= len(points)):
        raise InputError(f"{name}: faceVertexIndices out of range for {len(points)} points")
    if not np.all(np.isfinite(world)):
        raise InputError(f"{name}: transform contains NaN or infinite values")
    holes = np.asarray(_value(mesh.GetHoleIndicesAttr(), time, []), np.int64)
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


class _TileReader:
    def __init__(self, stage: Usd.Stage, tile: Usd.Prim, time: float | None):
        self.stage = stage
        self.tile = tile
        self.warnings: list[str] = []
        self.time = self._choose_time(time)
        self.xforms = UsdGeom.XformCache(self.time)
        self.materials: list[Material] = []
        self._material_index: dict[str, int] = {}
        self.subdivided: list[str] = []  # meshes with an authored subdivision scheme

    # -- time --------------------------------------------------------------------------------

    def _choose_time(self, time: float | None) -> Usd.TimeCode:
        """--time if given; else default values, or the first time sample where an attribute
        has samples and no default (DESIGN: default time, else the first sample)."""
        if time is not None:
            return Usd.TimeCode(time)
        first, animated = None, []
        for prim in Usd.PrimRange(self.tile, Usd.TraverseInstanceProxies()):
            for attr in prim.GetAttributes():
                samples = attr.GetNumTimeSamples()
                if not samples:
                    continue
                has_default = attr.Get(Usd.TimeCode.Default()) is not None
                if not has_default:
                    t0 = attr.GetTimeSamples()[0]
                    first = t0 if first is None else min(first, t0)
                if samples > 1 or has_default:  # some of its samples will not be read
                    animated.append(str(attr.GetPath()))
        chosen = Usd.TimeCode.Default() if first is None else Usd.TimeCode(first)
        if animated:
            more = f" and {len(animated) - 1} more" if len(animated) > 1 else ""
            at = "the default time" if chosen.IsDefault() else f"time {chosen.GetValue():g}, its first sample"
            self.warnings.append(f"{animated[0]}{more}: animated, read at {at} only (choose another time with --time)")
        return chosen

    # -- traversal ---------------------------------------------------------------------------

    def read(self, path: str) -> TileScene:
        parts = self.parts()
        if not parts:
            raise InputError(f"{path}: the tile {self.tile.GetPath()} contains no meshes")
        return self._assemble(parts, path)

    def parts(self) -> list[_Part]:
        """Every rendered mesh under the tile prim, triangulated, in world space (stage units)."""
        parts: list[_Part] = []
        it = iter(Usd.PrimRange(self.tile, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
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
            self.warnings.append(f"{self.subdivided[0]}{more}: a subdivision surface is read as its control cage, "
                                 "not its limit surface (subdivide it before export, or author "
                                 "subdivisionScheme = \"none\")")
        return parts

    def _renders(self, prim: Usd.Prim) -> bool:
        return renders(prim, self.time)

    @staticmethod
    def _matrix(m: Gf.Matrix4d) -> np.ndarray:
        return np.array(m, dtype=np.float64).reshape(4, 4)

    def _read_instancer(self, inst: UsdGeom.PointInstancer) -> list[_Part]:
        prim = inst.GetPrim()
        protos = inst.GetPrototypesRel().GetTargets()
        try:
            # The mask (invisibleIds, inactiveIds) is applied below, to the transforms and the
            # protoIndices alike: applied by USD it would shorten the transforms only.
            xforms = inst.ComputeInstanceTransformsAtTime(
                self.time, self.time, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask)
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
                        purpose.HasAuthoredValue() and purpose.Get(self.time) not in (UsdGeom.Tokens.default_,
                                                                                      UsdGeom.Tokens.render)):
                    it.PruneChildren()
                    continue
            if p.IsA(UsdGeom.Mesh):
                meshes.append(p)
        return meshes

    # -- meshes ------------------------------------------------------------------------------

    def _get(self, attr, default=None):
        return _value(attr, self.time, default)

    def _read_mesh(self, mesh: UsdGeom.Mesh, world: np.ndarray) -> _Part | None:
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
        material = self._face_materials(mesh, n_faces, color is not None)[tri_face]
        if color is None:
            color = np.broadcast_to(np.asarray(GREY), (len(tri_face), 3, 3))
        return _Part(corners, normals, st, color, material.astype(np.int32), name, has_st)

    def _primvar(self, mesh, name, width, n_faces, n_points, tri_face, corner, vert):
        pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar(name)
        if not pv or not pv.HasValue():
            return None
        values = self._flattened(mesh, pv, width)
        if values is None:
            return None
        return self._by_interpolation(str(mesh.GetPath()), name, values, pv.GetInterpolation(),
                                      n_faces, n_points, tri_face, corner, vert)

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
        expected = {UsdGeom.Tokens.constant: 1, UsdGeom.Tokens.uniform: n_faces,
                    UsdGeom.Tokens.vertex: n_points, UsdGeom.Tokens.varying: n_points,
                    UsdGeom.Tokens.faceVarying: int(corner.max()) + 1 if len(corner) else 0}.get(interp)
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
            n = self._by_interpolation(str(mesh.GetPath()), "normals", values, interp, n_faces, n_points,
                                       tri_face, corner, vert)
            n = n @ _normal_matrix(world[:3, :3])
        return n

    # -- materials ---------------------------------------------------------------------------

    def _face_materials(self, mesh: UsdGeom.Mesh, n_faces: int, has_color: bool) -> np.ndarray:
        # usdbtf evaluates UsdPreviewSurface, so it asks for the `preview` binding, which
        # UsdShade falls back to the all-purpose binding for (as Hydra's preview renderer does).
        binding = UsdShade.MaterialBindingAPI(mesh.GetPrim())
        default = self._material_for(binding.ComputeBoundMaterial(UsdShade.Tokens.preview)[0], mesh)
        per_face = np.full(n_faces, default, np.int64)
        for subset in UsdShade.MaterialBindingAPI(mesh.GetPrim()).GetMaterialBindSubsets():
            faces = np.asarray(subset.GetIndicesAttr().Get(self.time) or [], np.int64)
            if len(faces) and (faces.min() < 0 or faces.max() >= n_faces):
                raise InputError(f"{subset.GetPrim().GetPath()}: GeomSubset indices out of range for {n_faces} faces")
            mat = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial(UsdShade.Tokens.preview)[0]
            if mat:
                per_face[faces] = self._material_for(mat, mesh)
        return per_face

    def _material_for(self, material: UsdShade.Material, mesh: UsdGeom.Mesh) -> int:
        key = str(material.GetPath()) if material else "<displayColor>"
        if key in self._material_index:
            return self._material_index[key]
        if material:
            m = self._read_preview_surface(material)
        else:
            m = Material(name=key, lambertian=True)
        self._material_index[key] = len(self.materials)
        self.materials.append(m)
        return self._material_index[key]

    def _read_preview_surface(self, material: UsdShade.Material) -> Material:
        name = str(material.GetPath())
        shader = material.ComputeSurfaceSource()[0]
        if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
            self.warnings.append(f"{name}: surface is not a UsdPreviewSurface, shaded as 0.18 grey")
            return Material(name=name)
        values = {}
        for key, width in (("diffuseColor", 3), ("specularColor", 3), ("metallic", 1), ("roughness", 1),
                           ("opacity", 1)):
            values[key] = self._input(shader, key, width)
            self._warn_out_of_range(shader, key, values[key])
        use_spec = self._constant(shader, "useSpecularWorkflow")
        threshold = self._constant(shader, "opacityThreshold")
        return Material(
            name=name, diffuse=values["diffuseColor"], specular=values["specularColor"],
            metallic=values["metallic"], roughness=values["roughness"], opacity=values["opacity"],
            use_specular_workflow=bool(use_spec is not None and use_spec[0]),
            opacity_threshold=float(threshold[0]) if threshold is not None else 0.0)

    def _warn_out_of_range(self, shader: UsdShade.Shader, key: str, value) -> None:
        """Constant inputs outside 0..1 are clamped when shading (a colour only below 0: one over 1
        is the user's to choose); say so once, with the value."""
        if not isinstance(value, np.ndarray) or value.size == 0:
            return
        low, high = float(value.min()), float(value.max())
        top = None if key in ("diffuseColor", "specularColor") else 1.0
        if low < 0.0 or (top is not None and high > top):
            shown = low if low < 0.0 else high
            self.warnings.append(f"{shader.GetPath()}.inputs:{key} is {shown:g}, outside 0..1: "
                                 f"shaded as {min(max(shown, 0.0), 1.0):g}")

    def _source(self, inp: UsdShade.Input):
        """What feeds a shader input: ('output', UsdShade.Output) for a node's output, or
        ('value', attribute) for a value authored on the input itself or on the Material or
        NodeGraph interface input it is connected to; None if nothing is authored."""
        if inp.HasConnectedSource():
            attrs = inp.GetValueProducingAttributes(shaderOutputsOnly=False)
            if attrs:
                if UsdShade.Output.IsOutput(attrs[0]):
                    return "output", UsdShade.Output(attrs[0])
                return "value", attrs[0]
        elif inp.GetAttr().HasAuthoredConnections():
            targets = ", ".join(str(t) for t in inp.GetAttr().GetConnections())
            self.warnings.append(f"{inp.GetAttr().GetPath()}: connected to {targets}, which does not exist: "
                                 "using the input's own value or default")
        return ("value", inp.GetAttr()) if inp.GetAttr().HasAuthoredValue() else None

    def _value(self, shader: UsdShade.Shader, key: str, attr) -> np.ndarray | None:
        value = attr.Get(self.time)
        if value is None:
            return None
        value = np.atleast_1d(np.asarray(value, np.float32))
        if not np.all(np.isfinite(value)):
            raise InputError(f"{shader.GetPath()}.inputs:{key} is not finite")
        return value

    def _constant(self, shader: UsdShade.Shader, key: str) -> np.ndarray | None:
        inp = shader.GetInput(key)
        source = self._source(inp) if inp else None
        if source is None:
            return None
        if source[0] == "output":
            self.warnings.append(f"{shader.GetPath()}.{key}: connected to a node, which is not supported here; "
                                 "using its own value")
            return self._value(shader, key, inp.GetAttr())
        return self._value(shader, key, source[1])

    def _input(self, shader: UsdShade.Shader, key: str, width: int):
        inp = shader.GetInput(key)
        source = self._source(inp) if inp else None
        if source is None:
            return None
        kind, what = source
        if kind == "output":
            node = UsdShade.Shader(what.GetPrim())
            if node and node.GetIdAttr().Get() == "UsdUVTexture":
                return self._texture(node, str(what.GetBaseName()), key, width)
            self.warnings.append(f"{shader.GetPath()}.{key}: connected to an unsupported node, using its value")
            what = inp.GetAttr()
        return self._value(shader, key, what)

    def _texture(self, tex: UsdShade.Shader, output: str, key: str, width: int) -> TextureInput:
        file_input = tex.GetInput("file")
        asset = file_input.Get(self.time) if file_input else None
        path = asset.resolvedPath if asset is not None else ""
        if not path:
            raw = asset.path if asset is not None else ""
            raise InputError(f"{tex.GetPath()}: texture file {raw!r} not found")
        channels = {"rgb": (0, 1, 2), "r": (0,), "g": (1,), "b": (2,), "a": (3,)}.get(output)
        if channels is None:
            raise InputError(f"{tex.GetPath()}: unsupported UsdUVTexture output {output!r}")
        color_space = self._token(tex, "sourceColorSpace", "auto")
        image = read_texture(path, color_space=color_space, is_color=(key in ("diffuseColor", "specularColor")))

        def vec4(name, default):
            inp = tex.GetInput(name)
            v = inp.Get(self.time) if inp else None
            return np.asarray(default if v is None else v, np.float32)

        st_matrix, st_offset = self._st_transform(tex)
        return TextureInput(image=image, channels=channels, wrap_s=self._token(tex, "wrapS", "useMetadata"),
                            wrap_t=self._token(tex, "wrapT", "useMetadata"), scale=vec4("scale", (1, 1, 1, 1)),
                            bias=vec4("bias", (0, 0, 0, 0)), fallback=vec4("fallback", (0, 0, 0, 1)), path=path,
                            st_matrix=st_matrix, st_offset=st_offset)

    def _st_transform(self, tex: UsdShade.Shader) -> tuple[np.ndarray, np.ndarray]:
        """The affine map of a UsdTransform2d feeding the texture's st (identity without one):
        scale, then rotate counter-clockwise by `rotation` degrees, then translate, as
        UsdPreviewSurface specifies. Any other node there is read as the st primvar itself."""
        inp = tex.GetInput("st")
        source = self._source(inp) if inp else None
        node = UsdShade.Shader(source[1].GetPrim()) if source and source[0] == "output" else None
        if not node or node.GetIdAttr().Get() != "UsdTransform2d":
            return np.eye(2), np.zeros(2)

        def value(name, default):
            i = node.GetInput(name)
            v = i.Get(self.time) if i else None
            v = np.asarray(default if v is None else v, np.float64)
            if not np.all(np.isfinite(v)):
                raise InputError(f"{node.GetPath()}.inputs:{name} is not finite")
            return v

        scale = value("scale", (1.0, 1.0))
        angle = np.radians(float(value("rotation", 0.0)))
        c, s = np.cos(angle), np.sin(angle)
        # Row vectors: st @ (diag(scale) @ R^T), R the counter-clockwise rotation.
        matrix = np.diag(scale) @ np.array([[c, s], [-s, c]])
        return matrix, value("translation", (0.0, 0.0))

    def _token(self, shader, name, default):
        inp = shader.GetInput(name)
        value = inp.Get(self.time) if inp else None
        return str(value) if value else default

    # -- assembly ----------------------------------------------------------------------------

    def _assemble(self, parts: list[_Part], path: str) -> TileScene:
        to_tile = tile_frame_matrix(self.stage)
        corners = np.concatenate([p.corners for p in parts]) @ to_tile
        normals = np.concatenate([p.normals for p in parts]) @ (to_tile / np.abs(np.linalg.det(to_tile)) ** (1 / 3))
        st = np.concatenate([p.st for p in parts]).astype(np.float32)
        color = np.concatenate([p.color for p in parts]).astype(np.float32)
        material = np.concatenate([p.material for p in parts])
        if not np.all(np.isfinite(corners)):
            raise InputError(f"{path}: transformed points are not finite")
        reach = float(np.abs(corners).max()) if corners.size else 0.0
        if reach > MAX_COORDINATE_M:
            raise InputError(f"{path}: the geometry reaches {reach:.3g} m from the origin, beyond the "
                             f"{MAX_COORDINATE_M:g} m the tracer's float32 arithmetic handles (check metersPerUnit "
                             "and the transforms)")

        origin, size = self._footprint(corners, to_tile)
        if min(size) < MIN_TILE_SIZE_M:
            raise InputError(f"{path}: the tile footprint {size[0]:.3g} x {size[1]:.3g} m is too small for the "
                             f"tracer's float32 arithmetic (at least {MIN_TILE_SIZE_M:g} m; check metersPerUnit)")
        area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
        degenerate = area <= ZERO_AREA_FRACTION * size[0] * size[1]
        if degenerate.any():
            self.warnings.append(f"{degenerate.sum()} zero-area faces skipped")
            keep = ~degenerate
            corners, normals, st, color, material = corners[keep], normals[keep], st[keep], color[keep], material[keep]
        if len(corners) == 0:
            raise InputError(f"{path}: the tile has no faces with non-zero area")

        normals = unit_normals(corners, normals)
        z_ref = self._reference_height(corners, to_tile)
        if corners[..., 2].max() > z_ref + 1e-9 * max(size):
            raise InputError(f"{path}: geometry rises above the reference height {z_ref}")
        for w in self.warnings:
            log.warning(w)
        return TileScene(corners=corners, normals=normals.astype(np.float32), st=st, color=color,
                         material=material.astype(np.int32), materials=self.materials, origin=origin, size=size,
                         z_ref=z_ref, meters_per_unit=UsdGeom.GetStageMetersPerUnit(self.stage), source=path,
                         tile_path=str(self.tile.GetPath()),
                         time=None if self.time.IsDefault() else float(self.time.GetValue()),
                         warnings=list(self.warnings))

    def _attr(self, name):
        attr = self.tile.GetAttribute(name) if self.tile.GetPath() != Sdf.Path.absoluteRootPath else None
        if not attr or not attr.HasValue():
            return None
        value = attr.Get(self.time)
        if value is None:
            return None
        try:
            value = np.asarray(value, np.float64).ravel()
        except (TypeError, ValueError):
            raise InputError(f"{self.tile.GetPath()}.{name} must be a number or numbers, got a "
                             f"{attr.GetTypeName()} ({str(value)[:40]!r})") from None
        if not np.all(np.isfinite(value)):
            raise InputError(f"{self.tile.GetPath()}.{name} is not finite")
        return value

    def _attr_values(self, name, count: int):
        """_attr(name) with at least `count` values, or None when unset."""
        value = self._attr(name)
        if value is not None and len(value) < count:
            raise InputError(f"{self.tile.GetPath()}.{name} needs {count} value{'s' if count > 1 else ''}, "
                             f"got {len(value)}")
        return value

    def _footprint(self, corners, to_tile):
        scale = float(np.abs(np.linalg.det(to_tile)) ** (1 / 3))  # metersPerUnit
        size = self._attr_values("usdbtf:tileSize", 2)
        origin = self._attr_values("usdbtf:tileOrigin", 2)
        lo = corners[..., :2].reshape(-1, 2).min(axis=0)
        hi = corners[..., :2].reshape(-1, 2).max(axis=0)
        size = hi - lo if size is None else size[:2] * scale
        origin = lo if origin is None else origin[:2] * scale
        if np.any(size <= 0):
            raise InputError(f"tile footprint must have a positive size, got {size[0]:g} x {size[1]:g} m "
                             "(author usdbtf:tileSize for a tile that is flat in X or Y)")
        return (float(origin[0]), float(origin[1])), (float(size[0]), float(size[1]))

    def _reference_height(self, corners, to_tile):
        scale = float(np.abs(np.linalg.det(to_tile)) ** (1 / 3))
        h = self._attr_values("usdbtf:referenceHeight", 1)
        return float(corners[..., 2].max()) if h is None else float(h[0]) * scale
