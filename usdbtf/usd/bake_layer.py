"""BTF materials in USD: authoring a bake onto a Material, reading it back, and the tile-form layer.

A BTF material (schemas/schema.usda, docs/FORMAT.md):

    def Material "Brick_BTF"
        outputs:usdbtf:surface -> usdbtf_BTF.outputs:surface       the BTF, for renderers that know it
        outputs:surface -> usdbtf_PreviewSurface.outputs:surface   the fallback for stock viewers
        def Shader "usdbtf_BTF" (apiSchemas = ["BtfSurfaceAPI"])   btf:* attributes, EXR textures
        def Shader "usdbtf_PreviewSurface"  UsdPreviewSurface: diffuse colour, roughness, normal,
                                            displacement, occlusion (and opacity) from the fallback maps
        def Shader "usdbtf_AlbedoTexture"   UsdUVTexture of btf:fallback:diffuseColor (or btf:albedo)
        def Shader "usdbtf_NormalTexture"   ... one UsdUVTexture per map
        def Shader "usdbtf_TexCoordReader"  UsdPrimvarReader_float2 of st
        def Shader "usdbtf_TileRepeat"      UsdTransform2d: st to tile repeats

The children's prefix keeps them apart from a scene material's own shaders. Asset paths are
layer-relative ('./OUT.btf/...'). The attributes are typed, so plain USD without usdbtf's plugin
still reads them.
"""

from __future__ import annotations

import json
import logging
import os
import re
from os import PathLike
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

from usdbtf.core.record import READS_FORMAT_VERSIONS, BakeRecord, TextureSet
from usdbtf.errors import InputError
from usdbtf.formats.btf import BTF
from usdbtf.usd.diagnostics import tf_message, usd_diagnostics
from usdbtf.usd.materialx import author_materialx, fallback_network
from usdbtf.usd.packages import local_file
from usdbtf.usd.schema import RENDER_CONTEXT, SURFACE_API, has_applied_schema

log = logging.getLogger("usdbtf")

SHADER_PREFIX = "usdbtf_"
BTF_SHADER = SHADER_PREFIX + "BTF"
# btf:encoding, per value encoding of the compressed form (usdbtf.formats.compressed.ENCODINGS): "nmf-pca"
# decodes to the factors' sum, "nmf-pca-sqrt" to its square, "tucker-sqrt" to the square of a sum
# whose view factors are the view basis's columns and whose factors are not clamped.
ENCODING_TOKENS = {"linear": "nmf-pca", "sqrt": "nmf-pca-sqrt", "tucker-sqrt": "tucker-sqrt"}
T = Sdf.ValueTypeNames


def material_name(tile_path: str) -> str:
    base = tile_path.rstrip("/").rsplit("/", 1)[-1] or "Tile"
    return re.sub(r"[^A-Za-z0-9_]", "_", base) + "_BTF"


def _set(prim: Usd.Prim, name: str, type_name, value) -> None:
    attr = prim.CreateAttribute(f"btf:{name}", type_name, False, Sdf.VariabilityUniform)
    attr.Set(value)
    if type_name in (T.Asset, T.AssetArray):
        attr.SetColorSpace("raw")  # data, not colour: like UsdUVTexture's sourceColorSpace = raw


def _asset(prefix: str, name: str) -> Sdf.AssetPath:
    return Sdf.AssetPath(f"{prefix}/{name}" if name and prefix else name)


def author_btf_material(stage: Usd.Stage, material_path: str, record: BakeRecord, prefix: str) -> UsdShade.Material:
    """Author the bake `record` on the Material at material_path (defined if it does not exist) in
    the stage's edit target. prefix: the data folder as seen from the edit target's layer
    ('./OUT.btf'), which record's file names are relative to; '' when the names are the asset
    paths to author already."""
    mat = (
        UsdShade.Material(stage.GetPrimAtPath(material_path))
        if stage.GetPrimAtPath(material_path)
        else UsdShade.Material.Define(stage, material_path)
    )
    shader = UsdShade.Shader.Define(stage, f"{material_path}/{BTF_SHADER}")
    p = shader.GetPrim()
    p.ApplyAPI(SURFACE_API)
    _set(p, "formatVersion", T.Int, record.format_version)
    _set(p, "encoding", T.Token, ENCODING_TOKENS[record.textures.encoding if record.textures else "linear"])
    _set(p, "directions", T.Vector3dArray, Vt.Vec3dArray.FromNumpy(np.asarray(record.directions, np.float64)))
    _set(p, "directionGrid", T.Int2, Gf.Vec2i(*(record.direction_grid or (0, 0))))
    _set(p, "resolution", T.Int2, Gf.Vec2i(*record.resolution))
    _set(p, "tileOrigin", T.Double2, Gf.Vec2d(*record.tile_origin))
    _set(p, "tileSize", T.Double2, Gf.Vec2d(*record.tile_size))
    _set(p, "referenceHeight", T.Double, float(record.reference_height))
    if record.tile_depth is not None:
        _set(p, "tileDepth", T.Double, float(record.tile_depth))
    _set(p, "valueUnit", T.Token, "reflectanceFactor")
    _set(p, "colorSpace", T.Token, "lin_rec709")
    tex = record.textures
    texture_lists = (
        {
            "viewCoefficients": tex.view_coeffs,
            "lightCoefficients": tex.light_coeffs,
            "viewExponents": tex.view_exponents,
            "lightExponents": tex.light_exponents,
        }
        if tex is not None
        else {}
    )
    texture_attributes = (
        "viewComponents",
        "lightComponents",
        "viewBasis",
        "lightBasis",
        "viewCoefficients",
        "lightCoefficients",
        "viewExponents",
        "lightExponents",
    )
    if tex is not None:
        _set(p, "viewComponents", T.IntArray, Vt.IntArray(tex.view_components))
        _set(p, "lightComponents", T.IntArray, Vt.IntArray(tex.light_components))
        _set(p, "viewBasis", T.Asset, _asset(prefix, tex.view_basis))
        _set(p, "lightBasis", T.Asset, _asset(prefix, tex.light_basis))
        for name, files in texture_lists.items():
            _set(p, name, T.AssetArray, Sdf.AssetPathArray([_asset(prefix, n) for n in files]))
    _set(p, "albedo", T.Asset, _asset(prefix, record.albedo))
    if record.light_importance:
        _set(p, "lightImportance", T.Asset, _asset(prefix, record.light_importance))
    else:
        p.RemoveProperty("btf:lightImportance")
    for key in FALLBACK_INPUTS:
        if key in record.fallback:
            _set(p, f"fallback:{key}", T.Asset, _asset(prefix, record.fallback[key]))
        else:
            p.RemoveProperty(f"btf:fallback:{key}")
    _set(p, "vmf", T.Asset, _asset(prefix, record.vmf))
    _set(p, "vmfColumns", T.Int, int(record.vmf_columns))
    if record.raw_store:  # a folder of usdbtf's own blocks, not a USD asset (packages leave it out)
        _set(p, "rawStore", T.String, _asset(prefix, record.raw_store).path)
    # A bake authored again over an earlier one (--in-place, the hook) drops what it no longer has.
    dropped = (() if record.raw_store else ("rawStore",)) + (() if record.warnings else ("bakeWarnings",))
    for name in dropped + (texture_attributes if tex is None else ()):
        p.RemoveProperty(f"btf:{name}")
    _set(p, "source", T.String, record.source)
    _set(p, "sourcePrim", T.String, record.source_prim)
    _set(p, "bakeSettings", T.String, json.dumps(record.settings, sort_keys=True))
    _set(p, "compressionReport", T.String, json.dumps(record.compression, sort_keys=True))
    _set(p, "bakeHash", T.String, record.bake_hash)
    if record.warnings:
        _set(p, "bakeWarnings", T.StringArray, Vt.StringArray(list(record.warnings)))
    p.SetDocumentation("BTF baked by usdbtf from the meso-geometry tile named in btf:source (docs/FORMAT.md).")
    mat.CreateSurfaceOutput(RENDER_CONTEXT).ConnectToSource(shader.CreateOutput("surface", T.Token))
    if record.albedo:
        repeat = _repeat(stage, mat, record)
        _author_preview(stage, mat, record, prefix, repeat)
        if record.fallback:
            author_materialx(stage, mat, fallback_network(record, prefix, repeat))
    return mat


def _repeat(stage: Usd.Stage, mat: UsdShade.Material, record: BakeRecord) -> tuple[float, float]:
    """The st units one tile repeat spans (docs/DESIGN.md): the material's btf:bake:tileSize
    when authored (the scene form), else the tile's size in the stage's units (for a tile-form
    layer, whose stage is in metres: right wherever it is used in a metre scene)."""
    attr = mat.GetPrim().GetAttribute("btf:bake:tileSize")
    size = attr.Get() if attr and attr.HasAuthoredValue() else None
    if size is not None and min(float(x) for x in size) > 0:
        return float(size[0]), float(size[1])
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    return record.tile_size[0] / mpu, record.tile_size[1] / mpu


# The fallback's maps: the UsdPreviewSurface input each drives, its texture shader's name, the
# texture output it reads and that output's type.
FALLBACK_INPUTS = {
    "diffuseColor": ("AlbedoTexture", "rgb", T.Float3, T.Color3f),
    "specularColor": ("SpecularTexture", "rgb", T.Float3, T.Color3f),
    "roughness": ("RoughnessTexture", "r", T.Float, T.Float),
    "normal": ("NormalTexture", "rgb", T.Float3, T.Normal3f),
    "displacement": ("HeightTexture", "r", T.Float, T.Float),
    "occlusion": ("OcclusionTexture", "r", T.Float, T.Float),
    "opacity": ("OpacityTexture", "r", T.Float, T.Float),
}
# Without a fitted roughness map the fallback is matte (a bake from before the maps).
FALLBACK_ROUGHNESS = 0.8
# Where the fallback has an opacity map, texels less than half covered are cut out.
FALLBACK_OPACITY_THRESHOLD = 0.5


def _author_preview(
    stage: Usd.Stage, mat: UsdShade.Material, record: BakeRecord, prefix: str, repeat: tuple[float, float]
) -> None:
    """UsdPreviewSurface fallback on outputs:surface, its st scaled by a UsdTransform2d so that it
    repeats with the BTF (every `repeat` st units): the fitted diffuse and specular colours (the
    mean albedo alone for a bake without maps), roughness, normal, displacement, occlusion and, for a tile with holes,
    opacity (docs/USD.md#the-fallback)."""
    base = str(mat.GetPath())
    reader = UsdShade.Shader.Define(stage, f"{base}/{SHADER_PREFIX}TexCoordReader")
    reader.SetShaderId("UsdPrimvarReader_float2")
    reader.CreateInput("varname", T.String).Set("st")
    to_tile = UsdShade.Shader.Define(stage, f"{base}/{SHADER_PREFIX}TileRepeat")
    to_tile.SetShaderId("UsdTransform2d")
    to_tile.CreateInput("in", T.Float2).ConnectToSource(reader.CreateOutput("result", T.Float2))
    to_tile.CreateInput("scale", T.Float2).Set(Gf.Vec2f(1.0 / repeat[0], 1.0 / repeat[1]))
    tile_st = to_tile.CreateOutput("result", T.Float2)
    surface = UsdShade.Shader.Define(stage, f"{base}/{SHADER_PREFIX}PreviewSurface")
    surface.SetShaderId("UsdPreviewSurface")
    files = {"diffuseColor": record.albedo, **record.fallback}
    # The height map is in metres of tile; on the surface the tile is scaled to one repeat.
    height_scale = repeat[0] / record.tile_size[0]
    scale_bias = {
        "normal": ((2.0, 2.0, 2.0, 1.0), (-1.0, -1.0, -1.0, 0.0)),
        "displacement": ((height_scale,) * 3 + (1.0,), (0.0, 0.0, 0.0, 0.0)),
    }
    for key, (shader_name, output, output_type, input_type) in FALLBACK_INPUTS.items():
        path = f"{base}/{SHADER_PREFIX}{shader_name}"
        if key not in files:  # a map an earlier bake authored here and this one has not
            surface.GetPrim().RemoveProperty(f"inputs:{key}")
            stage.RemovePrim(path)
            continue
        inp = surface.CreateInput(key, input_type)
        tex = UsdShade.Shader.Define(stage, path)
        tex.SetShaderId("UsdUVTexture")
        tex.CreateInput("file", T.Asset).Set(_asset(prefix, files[key]))
        tex.CreateInput("sourceColorSpace", T.Token).Set("raw")
        tex.CreateInput("wrapS", T.Token).Set("repeat")
        tex.CreateInput("wrapT", T.Token).Set("repeat")
        tex.CreateInput("st", T.Float2).ConnectToSource(tile_st)
        if key in scale_bias:
            scale, bias = scale_bias[key]
            tex.CreateInput("scale", T.Float4).Set(Gf.Vec4f(*scale))
            tex.CreateInput("bias", T.Float4).Set(Gf.Vec4f(*bias))
        inp.ConnectToSource(tex.CreateOutput(output, output_type))
    if "roughness" not in files:
        surface.CreateInput("roughness", T.Float).Set(FALLBACK_ROUGHNESS)
    # The fitted lobes are the specular workflow's (a grey specular colour, no metallic).
    if "specularColor" in files:
        surface.CreateInput("useSpecularWorkflow", T.Int).Set(1)
    else:
        surface.GetPrim().RemoveProperty("inputs:useSpecularWorkflow")
    if "opacity" in files:
        surface.CreateInput("opacityThreshold", T.Float).Set(FALLBACK_OPACITY_THRESHOLD)
    else:
        surface.GetPrim().RemoveProperty("inputs:opacityThreshold")
    mat.CreateSurfaceOutput().ConnectToSource(surface.CreateOutput("surface", T.Token))


def export_atomically(layer: Sdf.Layer, path: Path) -> None:
    """Export `layer` to path through a temporary file beside it, then rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        with usd_diagnostics() as usd_warnings:
            try:
                exported = layer.Export(str(tmp))
            except Tf.ErrorException as exc:
                raise InputError(f"cannot write {path}: {tf_message(exc)}") from None
        if not exported:
            raise InputError(f"cannot write {path}")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    for w in usd_warnings:
        log.warning(w)


def write_bake_layer(path: Path, record: BakeRecord) -> None:
    """The tile form's output: a layer holding one BTF material (its default prim), written
    atomically. record.data_dir is the data folder's name beside the layer."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    mat = author_btf_material(stage, "/" + material_name(record.source_prim or "/Tile"), record, f"./{record.data_dir}")
    stage.SetDefaultPrim(mat.GetPrim())
    export_atomically(stage.GetRootLayer(), path)


def read_bake_layer(path: str, prim_path: str | None = None) -> BakeRecord:
    """The bake recorded in a layer: the material at prim_path, else the default prim if it is a
    BTF material, else the layer's only BTF material."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such file: {path}")
    with usd_diagnostics() as usd_warnings:
        try:
            stage = Usd.Stage.Open(str(p))
        except Tf.ErrorException as exc:
            raise InputError(f"cannot read {path}: {tf_message(exc)}") from None
        record = read_btf_prim(_find_btf(stage, path, prim_path), path)
    for w in usd_warnings:
        log.warning(w)
    return record


def btf_shader(prim: Usd.Prim) -> Usd.Prim | None:
    """The BTF shader of a material (the source of outputs:usdbtf:surface), or the prim itself if
    it is one; None otherwise."""
    if has_applied_schema(prim, SURFACE_API):
        return prim
    if not prim.IsA(UsdShade.Material):
        return None
    out = UsdShade.Material(prim).GetSurfaceOutput(RENDER_CONTEXT)
    sources = out.GetConnectedSources()[0] if out else []
    return sources[0].source.GetPrim() if sources else None


def btf_materials(stage: Usd.Stage) -> list[Usd.Prim]:
    return [p for p in stage.Traverse() if p.IsA(UsdShade.Material) and btf_shader(p) is not None]


def _find_btf(stage: Usd.Stage, path: str, prim_path: str | None) -> Usd.Prim:
    if prim_path:
        prim = stage.GetPrimAtPath(prim_path)
        if not prim:
            raise InputError(f"{path}: no prim at {prim_path}")
        shader = btf_shader(prim)
        if shader is None:
            raise InputError(f"{path}: {prim_path} is not a BTF material")
        return shader
    default = stage.GetDefaultPrim()
    if default and btf_shader(default) is not None:
        return btf_shader(default)
    found = btf_materials(stage)
    if len(found) == 1:
        return btf_shader(found[0])
    if not found:
        raise InputError(f"{path} is not a usdbtf bake: it holds no BTF material")
    names = ", ".join(str(p.GetPath()) for p in found[:4])
    raise InputError(f"{path} holds {len(found)} BTF materials ({names}...): name one as {path}:/Path")


def _authoring_folder(attr: Usd.Attribute, path: str) -> Path:
    """The folder of the strongest layer that authors attr (relative paths are relative to it)."""
    stack = attr.GetPropertyStack(Usd.TimeCode.Default())
    real = stack[0].layer.realPath if stack else ""
    return Path(real).parent if real else Path(path).parent


def _resolved(attr: Usd.Attribute, path: str, value: Sdf.AssetPath | None = None) -> str:
    """The resolved path of attr's asset (or of `value`, one of its elements), as a local file (a
    package's member is extracted first); the authored path beside its layer when it does not
    resolve, so that the error names the file."""
    if value is None:
        value = attr.Get() if attr else None
    if value is None or not value.path:
        return ""
    if value.resolvedPath:
        return local_file(value.resolvedPath)
    return str((_authoring_folder(attr, path) / value.path).resolve())


def _json(shader: Usd.Prim, name: str, text: str | None, path: str) -> dict:
    try:
        value = json.loads(text or "{}")
    except ValueError as exc:
        raise InputError(f"{path}: {shader.GetPath()}.btf:{name} is not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise InputError(f"{path}: {shader.GetPath()}.btf:{name} is not a JSON object")
    return value


def read_btf_prim(shader: Usd.Prim, path: str) -> BakeRecord:
    def attr(name):
        return shader.GetAttribute(f"btf:{name}")

    def get(name, required=True):
        a = attr(name)
        v = a.Get() if a and a.HasAuthoredValue() else None
        if v is None and required:
            raise InputError(f"{path}: {shader.GetPath()} is not a usdbtf bake (btf:{name} missing)")
        return v

    version = get("formatVersion")
    if version not in READS_FORMAT_VERSIONS:
        raise InputError(
            f"{path}: BTF format version {version} is not supported (this usdbtf reads "
            f"{', '.join(map(str, READS_FORMAT_VERSIONS))}); bake it again"
        )
    grid = tuple(int(x) for x in (get("directionGrid", False) or (0, 0)))
    columns = int(get("vmfColumns", False) or 0)
    if get("vmf", False) is not None and columns < 1:
        raise InputError(f"{path}: {shader.GetPath()}.btf:vmfColumns must be at least 1, got {columns}")
    token = get("encoding", False) or "nmf-pca"
    encoding = {t: e for e, t in ENCODING_TOKENS.items()}.get(str(token))
    if encoding is None:
        raise InputError(
            f"{path}: {shader.GetPath()}.btf:encoding {token!r} is not one this usdbtf decodes "
            f"({', '.join(ENCODING_TOKENS.values())})"
        )
    textures = None
    if get("viewComponents", False) is not None:  # compressed (FORMAT.md: the components say so)
        coeffs = lambda name: [_resolved(attr(name), path, a) for a in (get(name, False) or [])]  # noqa: E731
        textures = TextureSet(
            view_basis=_resolved(attr("viewBasis"), path),
            light_basis=_resolved(attr("lightBasis"), path),
            view_coeffs=coeffs("viewCoefficients"),
            light_coeffs=coeffs("lightCoefficients"),
            view_exponents=coeffs("viewExponents"),
            light_exponents=coeffs("lightExponents"),
            view_components=[int(x) for x in get("viewComponents")],
            light_components=[int(x) for x in get("lightComponents", False) or []],
            encoding=encoding,
        )
    raw = get("rawStore", False)
    raw = raw.path if isinstance(raw, Sdf.AssetPath) else raw  # authored as an asset by hand
    material = shader.GetParent() if shader.GetParent().IsA(UsdShade.Material) else shader
    return BakeRecord(
        directions=np.asarray(get("directions"), np.float64).reshape(-1, 3),
        direction_grid=grid if grid != (0, 0) else None,
        resolution=tuple(int(x) for x in get("resolution")),
        tile_origin=tuple(float(x) for x in get("tileOrigin")),
        tile_size=tuple(float(x) for x in get("tileSize")),
        reference_height=float(get("referenceHeight")),
        data_dir="",
        raw_store=str((_authoring_folder(attr("rawStore"), path) / raw).resolve()) if raw else "",
        vmf=_resolved(attr("vmf"), path),
        vmf_columns=max(columns, 1),
        albedo=_resolved(attr("albedo"), path),
        light_importance=_resolved(attr("lightImportance"), path),
        fallback={k: f for k in FALLBACK_INPUTS if (f := _resolved(attr(f"fallback:{k}"), path))},
        textures=textures,
        settings=_json(shader, "bakeSettings", get("bakeSettings", False), path),
        source=get("source", False) or "",
        source_prim=get("sourcePrim", False) or "",
        format_version=int(version),
        prim_path=str(material.GetPath()),
        compression=_json(shader, "compressionReport", get("compressionReport", False), path),
        bake_hash=get("bakeHash", False) or "",
        tile_depth=_optional_float(get("tileDepth", False)),
        warnings=[str(w) for w in get("bakeWarnings", False) or []],
    )


def _optional_float(value) -> float | None:
    return None if value is None else float(value)


def open_btf(path: str | PathLike) -> BTF:
    """Open a bake: its output layer, or 'file.usda:/Path/To/Material' (docs/DESIGN.md section 6)."""
    from usdbtf.usd.stage import split_prim_path

    file, prim = split_prim_path(str(path))
    return BTF(Path(file), read_bake_layer(file, prim))
