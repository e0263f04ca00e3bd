"""st for BTF-mapped meshes that have none, written as a new layer over the untouched scene.

A BTF is mapped through st in scene units of surface (usdbtf.core.uv); a mesh bound to a BTF
material without an `st` primvar gets charts from usdbtf.core.uv.parameterize, authored as an
indexed face-varying `primvars:st` in an `over` of the mesh, in a layer that sublayers the scene.
The st of each polygon corner is that of the fan triangles usdbtf reads the polygon as (holes
skipped, leftHanded orientation and mirroring transforms reversed), so reading the layer back and
fan-triangulating gives back exactly the st that parameterize made.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdShade, Vt

from usdbtf.core.paths import layer_relative
from usdbtf.core.uv import fan_triangulate, parameterize
from usdbtf.errors import InputError
from usdbtf.usd.bake_layer import btf_shader, export_atomically
from usdbtf.usd.diagnostics import usd_diagnostics
from usdbtf.usd.geometry import mesh_topology
from usdbtf.usd.scene_form import overlay_layer
from usdbtf.usd.stage import open_stage

log = logging.getLogger("usdbtf")


@dataclass(frozen=True)
class TriangulatedMesh:
    """A USD mesh as the fan triangles usdbtf reads it as.

    points : (V, 3) float64, the mesh's points in world space (scene units).
    triangles : (T, 3) int64, point index of each triangle corner, winding = the rendered front.
    corner : (T, 3) int64, face-vertex index of each triangle corner (into faceVertexIndices).
    face : (T,) int64, the polygon of each triangle.
    face_vertex_count : int, len(faceVertexIndices): the length of a face-varying primvar.
    """

    points: np.ndarray
    triangles: np.ndarray
    corner: np.ndarray
    face: np.ndarray
    face_vertex_count: int


def btf_material_of(prim: Usd.Prim, time=None) -> Usd.Prim | None:
    """The BTF material bound to prim, or None.

    The prim's all-purpose binding counts, then its materialBind GeomSubsets that have faces at
    `time` (a float, a Usd.TimeCode, or None for the default): the first bound to a material
    whose BTF shader exists (usdbtf.usd.bake_layer.btf_shader).
    """
    code = time if isinstance(time, Usd.TimeCode) else Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    binding = UsdShade.MaterialBindingAPI(prim)
    material = binding.ComputeBoundMaterial(UsdShade.Tokens.allPurpose)[0]
    if material and btf_shader(material.GetPrim()) is not None:
        return material.GetPrim()
    for subset in binding.GetMaterialBindSubsets():
        if not subset.GetIndicesAttr().Get(code):
            continue
        material = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial(UsdShade.Tokens.allPurpose)[0]
        if material and btf_shader(material.GetPrim()) is not None:
            return material.GetPrim()
    return None


def triangulate_mesh(mesh: UsdGeom.Mesh, time: Usd.TimeCode, world: np.ndarray) -> TriangulatedMesh | None:
    """The mesh's fan triangles at `time` with its points under `world`, or None if it has no faces.

    world : (4, 4) float64 local-to-world matrix, USD's row-vector convention (p @ M).
    Raises InputError for the geometry errors usdbtf.usd.read rejects (non-finite points, faces of
    fewer than 3 corners, counts and indices that disagree, out-of-range indices).
    """
    topology = mesh_topology(mesh, time, world)
    if topology is None:
        return None
    points, counts, indices, holes = topology
    orientation = mesh.GetOrientationAttr().Get(time) if mesh.GetOrientationAttr().HasValue() else None
    left_handed = orientation == UsdGeom.Tokens.leftHanded
    corner, face = fan_triangulate(counts, holes, flip=left_handed != (np.linalg.det(world[:3, :3]) < 0))
    return TriangulatedMesh(points @ world[:3, :3] + world[3, :3], indices[corner], corner, face, len(indices))


def write_uv_layer(scene_path: str, out_path: str, time=None) -> list[str]:
    """Write a layer at out_path that sublayers the scene and adds st to its BTF-mapped meshes.

    Every UsdGeom.Mesh bound to a BTF material (btf_material_of) whose `st` primvar has no value
    gets `primvars:st` (texCoord2f[], faceVarying, indexed) in an `over`, from its points in world
    space at `time` (None: default values, else the first time sample, as usdbtf reads scenes),
    authored as a default value. st are in stage units of surface (metersPerUnit applies), with t
    along the stage's up axis on walls (usdbtf.core.uv.parameterize).
    PointInstancer prototype meshes are authored on the prototype itself, in the space of the
    instancer (an instance's own scale scales its tile, as it would a texture). Meshes inside an
    instance cannot be overridden from outside it: they are skipped with a warning. The layer
    copies the scene's upAxis, metersPerUnit, defaultPrim and timing (a new root layer would
    otherwise read as Y-up centimetres at 24 fps); with nothing to author it only sublayers. The
    scene's files are never modified; the layer is written atomically.

    Returns the paths of the meshes given st, in traversal order.
    """
    scene, out = Path(scene_path), Path(out_path)
    with usd_diagnostics() as usd_warnings:
        stage = open_stage(scene_path)
        used = {Path(layer.realPath).resolve() for layer in stage.GetUsedLayers() if layer.realPath}
        if out.resolve() in used:
            raise InputError(f"{out_path} is a layer of the scene: the st layer must be a new file")
        code = _scene_time(stage, time)
        xforms = UsdGeom.XformCache(code)
        targets, warnings = _meshes_needing_st(stage, code, xforms)

        layer, authoring = overlay_layer(stage, scene, out.suffix or ".usda")
        layer.documentation = "st in scene units for BTF-mapped meshes that had none (usdbtf.usd.uv_layer)."
        up = (0.0, 1.0, 0.0) if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y else (0.0, 0.0, 1.0)
        done = []
        for prim, world in targets:
            mesh = triangulate_mesh(UsdGeom.Mesh(prim), code, world)
            if mesh is None:
                warnings.append(f"{prim.GetPath()}: mesh has no faces, no st authored")
                continue
            _author_st(UsdGeom.Mesh(authoring.GetPrimAtPath(prim.GetPath())), mesh, up)
            done.append(str(prim.GetPath()))
        # The layer as written names the scene relative to itself; a copy, so that the authoring
        # stage does not try to compose that path from the working directory.
        written = Sdf.Layer.CreateAnonymous(out.suffix or ".usda")
        written.TransferContent(layer)
        written.subLayerPaths[0] = layer_relative(scene, out.parent)
    export_atomically(written, out)
    for w in usd_warnings + warnings:
        log.warning(w)
    return done


def _author_st(mesh: UsdGeom.Mesh, tm: TriangulatedMesh, up) -> None:
    """primvars:st on mesh: one value per face-vertex, each polygon corner the st of its corner in
    the fan triangles (face-vertices of hole faces get (0, 0)), indexed by distinct value. up: the
    stage's up axis (t points up on walls)."""
    st = parameterize(tm.points, tm.triangles, tm.face, up)
    per_vertex = np.zeros((tm.face_vertex_count, 2), np.float32)
    per_vertex[tm.corner.reshape(-1)] = st.reshape(-1, 2)
    values, index = np.unique(per_vertex, axis=0, return_inverse=True)
    primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
    )
    primvar.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(values, np.float32)))
    primvar.SetIndices(Vt.IntArray.FromNumpy(index.reshape(-1).astype(np.int32)))


def _scene_time(stage: Usd.Stage, time) -> Usd.TimeCode:
    """`time` if given; else default values, or the first time sample where some attribute has
    samples and no default (usdbtf's rule for reading a stage)."""
    if time is not None:
        return Usd.TimeCode(time)
    first = None
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        for attr in prim.GetAttributes():
            if attr.GetNumTimeSamples() and attr.Get(Usd.TimeCode.Default()) is None:
                t0 = attr.GetTimeSamples()[0]
                first = t0 if first is None else min(first, t0)
    return Usd.TimeCode.Default() if first is None else Usd.TimeCode(first)


def _matrix(m) -> np.ndarray:
    return np.array(m, dtype=np.float64).reshape(4, 4)


def _meshes_needing_st(stage: Usd.Stage, time: Usd.TimeCode, xforms: UsdGeom.XformCache):
    """([(mesh prim, (4, 4) world matrix)] to give st, in traversal order, prototypes last;
    warnings)."""
    targets, warnings, seen = [], [], set()

    def consider(prim, world_of):
        if str(prim.GetPath()) in seen:
            return
        seen.add(str(prim.GetPath()))
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
        if primvar and primvar.HasValue():
            return
        if btf_material_of(prim, time) is None:
            return
        if prim.IsInstanceProxy():
            warnings.append(
                f"{prim.GetPath()}: inside an instance, so st cannot be authored over it from "
                f"outside; skipped (give the instanced asset st, or make it not instanceable)"
            )
            return
        targets.append((prim, world_of()))

    instancers = []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        if prim.IsA(UsdGeom.PointInstancer):
            instancers.append(prim)
            it.PruneChildren()  # drawn only through the instancer: its prototypes below
        elif prim.IsA(UsdGeom.Mesh):
            consider(prim, lambda p=prim: _matrix(xforms.GetLocalToWorldTransform(p)))
    for inst in instancers:
        instancer_world = _matrix(xforms.GetLocalToWorldTransform(inst))
        for proto_path in UsdGeom.PointInstancer(inst).GetPrototypesRel().GetTargets():
            proto = stage.GetPrimAtPath(proto_path)
            if not proto:
                continue  # usdbtf's reader reports a missing prototype
            proto_local = (
                _matrix(xforms.GetLocalTransformation(proto)[0]) if proto.IsA(UsdGeom.Xformable) else np.eye(4)
            )
            # Prototypes are often kept under a `class` or `over` prim, which the default
            # traversal skips.
            sub = Usd.PrimRange(proto, Usd.TraverseInstanceProxies(Usd.PrimIsActive & Usd.PrimIsLoaded))
            for prim in sub:
                if prim.IsA(UsdGeom.Mesh):
                    consider(
                        prim,
                        lambda p=prim, pr=proto, pl=proto_local: (
                            _matrix(xforms.ComputeRelativeTransform(p, pr)[0]) @ pl @ instancer_world
                        ),
                    )
    return targets, warnings
