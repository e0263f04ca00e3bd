"""Write a TileSpec as a USD stage: Z-up or Y-up, in any metersPerUnit, with UsdPreviewSurface."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from usdbtf.core.tilespec import TileSpec
from usdbtf.formats.images import write_texture


def _to_stage(points: np.ndarray, up_axis: str, meters_per_unit: float) -> np.ndarray:
    p = np.asarray(points, np.float64) / meters_per_unit
    if up_axis == "Y":
        return np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1)  # inverse of x = X, y = -Z, z = Y
    return p


def write_tile_stage(
    path, spec: TileSpec, *, up_axis: str = "Z", meters_per_unit: float = 1.0, offset=(0.0, 0.0, 0.0)
) -> Path:
    """Write `spec` to `path` (atomically). `offset` (metres, tile frame) moves all geometry.

    The spec's `textures` are written first, beside the stage, as STEM_NAME.
    """
    path = Path(path)
    texture_files = _write_textures(path, spec.textures)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    stage = Usd.Stage.CreateNew(str(tmp))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    root = UsdGeom.Xform.Define(stage, f"/{spec.name}")
    stage.SetDefaultPrim(root.GetPrim())
    if spec.doc:
        root.GetPrim().SetDocumentation(spec.doc)
    if spec.tile_size is not None:
        root.GetPrim().CreateAttribute("usdbtf:tileSize", Sdf.ValueTypeNames.Float2).Set(
            Gf.Vec2f(*(np.asarray(spec.tile_size) / meters_per_unit))
        )
    if spec.tile_origin is not None:
        origin = (np.asarray(spec.tile_origin) + np.asarray(offset[:2])) / meters_per_unit
        root.GetPrim().CreateAttribute("usdbtf:tileOrigin", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*origin))
    if spec.reference_height is not None:
        root.GetPrim().CreateAttribute("usdbtf:referenceHeight", Sdf.ValueTypeNames.Float).Set(
            float((spec.reference_height + offset[2]) / meters_per_unit)
        )
    materials = {}
    if spec.materials:
        UsdGeom.Scope.Define(stage, f"/{spec.name}/Looks")
    for m in spec.materials:
        materials[m.name] = _write_material(stage, f"/{spec.name}/Looks/{m.name}", m, texture_files)
    for mesh in spec.meshes:
        prim = UsdGeom.Mesh.Define(stage, f"/{spec.name}/{mesh.name}")
        pts = _to_stage(np.asarray(mesh.points) + np.asarray(offset), up_axis, meters_per_unit)
        prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
        prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.face_counts, np.int32)))
        prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.face_indices, np.int32)))
        prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        prim.CreateExtentAttr([Gf.Vec3f(*lo), Gf.Vec3f(*hi)])
        if mesh.normals is not None:
            n = _to_stage(mesh.normals, up_axis, 1.0)
            prim.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(n.astype(np.float32)))
            prim.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        pv = UsdGeom.PrimvarsAPI(prim)
        if mesh.st is not None:
            st = pv.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
            st.Set(Vt.Vec2fArray.FromNumpy(np.asarray(mesh.st, np.float32)))
        if mesh.display_color is not None:
            prim.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set([Gf.Vec3f(*mesh.display_color)])
        if mesh.material is not None:
            UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(materials[mesh.material])
    stage.GetRootLayer().Save()
    os.replace(tmp, path)
    return path


def _write_textures(stage_path: Path, textures: dict) -> dict[str, str]:
    """Save each named image beside the stage as STEM_NAME (atomically); name -> asset path."""
    files = {}
    for name, image in textures.items():
        if not name or Path(name).name != name or name.startswith("."):
            raise ValueError(f"texture name must be a plain file name, got {name!r}")
        target = stage_path.with_name(f"{stage_path.stem}_{name}")
        tmp = target.with_name(f".{target.stem}.tmp{os.getpid()}{target.suffix}")
        try:
            write_texture(str(tmp), image)
            os.replace(tmp, target)
        finally:
            tmp.unlink(missing_ok=True)
        files[name] = f"./{target.name}"
    return files


def _write_material(stage, path: str, m, texture_files: dict[str, str]) -> UsdShade.Material:
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    f = Sdf.ValueTypeNames
    shader.CreateInput("diffuseColor", f.Color3f).Set(Gf.Vec3f(*m.diffuse))
    shader.CreateInput("specularColor", f.Color3f).Set(Gf.Vec3f(*m.specular))
    shader.CreateInput("metallic", f.Float).Set(float(m.metallic))
    shader.CreateInput("roughness", f.Float).Set(float(m.roughness))
    shader.CreateInput("useSpecularWorkflow", f.Int).Set(int(m.use_specular_workflow))
    shader.CreateInput("opacity", f.Float).Set(float(m.opacity))
    shader.CreateInput("opacityThreshold", f.Float).Set(float(m.opacity_threshold))
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    if m.diffuse_texture:
        reader = UsdShade.Shader.Define(stage, f"{path}/StReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", f.String).Set("st")
        tex = UsdShade.Shader.Define(stage, f"{path}/DiffuseTexture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", f.Asset).Set(Sdf.AssetPath(texture_files.get(m.diffuse_texture, m.diffuse_texture)))
        tex.CreateInput("wrapS", f.Token).Set("repeat")
        tex.CreateInput("wrapT", f.Token).Set("repeat")
        tex.CreateInput("sourceColorSpace", f.Token).Set("raw")
        tex.CreateInput("st", f.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        shader.GetInput("diffuseColor").ConnectToSource(tex.ConnectableAPI(), "rgb")
        tex.CreateOutput("rgb", f.Float3)
        reader.CreateOutput("result", f.Float2)
    return mat
