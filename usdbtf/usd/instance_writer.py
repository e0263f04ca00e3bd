"""The ground truth's geometry as USD: a layer over a baked scene in which each BTF-mapped mesh gives
way to the meso-geometry its tile instances on it (usdbtf.renderer.instancing), as plain meshes
bound to the tile's own materials, so that any USD renderer (Storm, Karma, Cycles) renders the
real geometry usdbtf's ground truth traces."""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from usdbtf.core.paths import layer_relative
from usdbtf.errors import InputError
from usdbtf.usd.bake_layer import export_atomically
from usdbtf.usd.diagnostics import usd_diagnostics
from usdbtf.usd.scene_form import overlay_layer

log = logging.getLogger("usdbtf")

# The scope, under the scene's default prim, that holds the instanced meshes and their materials.
SCOPE = "usdbtf_instanced"


@dataclass
class InstancedMeshes:
    """One base mesh's instanced tile: triangles in the scene's world space and units."""

    base_mesh: str  # the BTF-mapped mesh's prim path, deactivated in the layer
    tile_file: str  # the tile's stage, whose materials the triangles are bound to
    tile_materials: list[str]  # their prim paths there ('<displayColor>': none bound)
    corners: np.ndarray  # (T, 3, 3)
    normals: np.ndarray  # (T, 3, 3)
    st: np.ndarray  # (T, 3, 2) the tile's own st
    color: np.ndarray  # (T, 3, 3) displayColor
    material: np.ndarray  # (T,) index into tile_materials


def write_instanced_layer(stage: Usd.Stage, scene_path: str, out_path: str, parts: list[InstancedMeshes]) -> dict:
    """Write at out_path a layer that sublayers the scene (`stage`, opened from scene_path),
    deactivates every base mesh of `parts` and adds their triangles, one mesh per part and tile
    material, two-sided as usdbtf shades them, with faceVarying normals, st and displayColor.
    Materials are references to the tile's material prims, so their textures resolve as in the
    tile. Written atomically; the scene is not modified. Returns the meshes, triangles and area written."""
    scene, out = Path(scene_path), Path(out_path)
    with usd_diagnostics() as usd_warnings:
        refuse_a_scene_layer(stage, out_path)
        layer, authoring = overlay_layer(stage, scene, out.suffix or ".usda")
        layer.documentation = "The meso-geometry of the scene's BTFs instanced as meshes (usdbtf instance)."
        default = stage.GetDefaultPrim()
        root = default.GetPath() if default else Sdf.Path("/")
        scope = root.AppendChild(SCOPE)
        UsdGeom.Scope.Define(authoring, scope)
        warnings = []
        for base in sorted({p.base_mesh for p in parts}):
            prim = stage.GetPrimAtPath(base)
            if prim and prim.IsInstanceProxy():
                warnings.append(f"{base}: inside an instance, it cannot be deactivated here and renders too")
                continue
            authoring.OverridePrim(base).SetActive(False)
        looks = {}
        meshes = triangles = 0
        area = 0.0
        for i, part in enumerate(parts):
            for m in np.unique(part.material):
                sel = np.nonzero(part.material == m)[0]
                name = part.tile_materials[int(m)]
                mesh = UsdGeom.Mesh.Define(authoring, scope.AppendChild(f"part{i}_m{int(m)}_{_identifier(name)}"))
                _author_triangles(mesh, part, sel)
                if name != "<displayColor>":
                    key = (str(Path(part.tile_file).resolve()), name)
                    if key not in looks:
                        looks[key] = _tile_material(authoring, scope, len(looks), key)
                    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(looks[key])
                c = part.corners[sel]
                area += float(0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1).sum())
                meshes += 1
                triangles += len(sel)
        # As written, the layer names the scene relative to itself (see usdbtf.usd.uv_layer).
        written = Sdf.Layer.CreateAnonymous(out.suffix or ".usda")
        written.TransferContent(layer)
        written.subLayerPaths[0] = layer_relative(scene, out.parent)
        _relative_references(written, scope, out.parent)
    export_atomically(written, out)
    for w in usd_warnings + warnings:
        log.warning(w)
    return {"meshes": meshes, "triangles": triangles, "area": area, "materials": len(looks), "warnings": warnings}


def refuse_a_scene_layer(stage: Usd.Stage, out_path: str) -> None:
    """InputError when out_path is one of the scene's own layers: the layer must be a new file."""
    used = {Path(layer.realPath).resolve() for layer in stage.GetUsedLayers() if layer.realPath}
    if Path(out_path).resolve() in used:
        raise InputError(f"{out_path} is a layer of the scene: the instanced layer must be a new file")


def _identifier(path: str) -> str:
    """A prim name from a material's path: its last element, made a valid identifier."""
    name = re.sub(r"\W", "_", path.rstrip("/").rsplit("/", 1)[-1]) or "material"
    return name if not name[0].isdigit() else f"_{name}"


def _author_triangles(mesh: UsdGeom.Mesh, part: InstancedMeshes, sel: np.ndarray) -> None:
    corners = part.corners[sel].reshape(-1, 3)
    n = len(sel)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(corners.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(n, 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.arange(3 * n, dtype=np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)  # both faces reflect (docs/DESIGN.md section 2)
    mesh.CreateExtentAttr([Gf.Vec3f(*map(float, corners.min(axis=0))), Gf.Vec3f(*map(float, corners.max(axis=0)))])
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(part.normals[sel].reshape(-1, 3).astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    primvars = UsdGeom.PrimvarsAPI(mesh)
    st = primvars.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray.FromNumpy(part.st[sel].reshape(-1, 2).astype(np.float32)))
    color = primvars.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.faceVarying)
    color.Set(Vt.Vec3fArray.FromNumpy(part.color[sel].reshape(-1, 3).astype(np.float32)))


def _tile_material(authoring, scope: Sdf.Path, index: int, key: tuple[str, str]) -> UsdShade.Material:
    """A material under the scope that references the tile's material prim."""
    tile_file, prim_path = key
    material = UsdShade.Material.Define(
        authoring, scope.AppendChild("Looks").AppendChild(f"tile{index}_{_identifier(prim_path)}")
    )
    material.GetPrim().GetReferences().AddReference(tile_file, prim_path)
    return material


def _relative_references(layer: Sdf.Layer, scope: Sdf.Path, folder: Path) -> None:
    """The Looks' references, absolute while authoring, relative to the written layer's folder."""
    looks = layer.GetPrimAtPath(scope.AppendChild("Looks"))
    for spec in looks.nameChildren if looks else []:
        items = spec.referenceList.prependedItems
        spec.referenceList.prependedItems = [
            Sdf.Reference(layer_relative(r.assetPath, folder), r.primPath) for r in items
        ]
