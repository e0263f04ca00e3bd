"""The scene form at the USD boundary: materials that carry bake settings (BtfBakeSettingsAPI),
authoring them (`usdbtf assign`), and the layer that adds the baked BTFs to a scene.

The orchestration (what to bake, the cache) is usdbtf.pipeline.scenes; this module only reads and writes USD.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdUtils

from usdbtf.core.paths import layer_relative
from usdbtf.core.record import BakeRecord
from usdbtf.errors import InputError
from usdbtf.usd.bake_layer import author_btf_material, export_atomically
from usdbtf.usd.diagnostics import tf_message, usd_diagnostics
from usdbtf.usd.read import read_tile
from usdbtf.usd.schema import BAKE_API, has_applied_schema
from usdbtf.usd.stage import open_stage

TIMING_FIELDS = ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode")

# BakeSettings / CompressSettings field <- btf:bake: attribute
SETTING_ATTRIBUTES = {
    "directionGrid": "direction_grid",
    "resolution": "resolution",
    "spp": "spp",
    "bounces": "bounces",
    "gi": "gi",
    "links": "links",
    "networkPoints": "network_points",
    "alphaRays": "alpha_rays",
    "shadows": "shadows",
    "lightFootprint": "light_footprint",
    "seed": "seed",
    "beta": "beta",
    "maxRmse": "max_rmse",
    "maxRelativeRmse": "max_relative_rmse",
    "maxSliceFlip": "max_slice_flip",
    "compressionMethod": "method",
}


@dataclass
class Assignment:
    """One material to bake: its tile and the settings authored on it."""

    material: str  # prim path in the scene
    tile: str  # the tile stage, resolved
    tile_prim: str | None  # None: the tile stage's default prim
    authored: dict = field(default_factory=dict)  # setting field -> value, only those authored

    def check_tile(self) -> None:
        """InputError unless the tile stage reads as a bakeable tile."""
        read_tile(self.tile, self.tile_prim)


def find_assignments(stage: Usd.Stage) -> list[Assignment]:
    return [
        read_assignment(p) for p in stage.Traverse() if p.IsA(UsdShade.Material) and has_applied_schema(p, BAKE_API)
    ]


def read_assignment(prim: Usd.Prim) -> Assignment:
    def authored(name):
        a = prim.GetAttribute(f"btf:bake:{name}")
        return a.Get() if a and a.HasAuthoredValue() else None

    tile = authored("tile")
    if tile is None or not tile.path:
        raise InputError(f"material {prim.GetPath()} has bake settings but no btf:bake:tile")
    if not tile.resolvedPath:
        raise InputError(f"material {prim.GetPath()}: tile stage {tile.path} not found")
    values = {}
    for name, key in SETTING_ATTRIBUTES.items():
        v = authored(name)
        if v is not None:
            values[key] = tuple(int(x) for x in v) if isinstance(v, Gf.Vec2i) else v
    # btf:bake:tileSize is the renderer's (world-space charts to tile repeats): the bake ignores it.
    return Assignment(str(prim.GetPath()), tile.resolvedPath, authored("tilePrim") or None, values)


def open_scene(path: str) -> Usd.Stage:
    with usd_diagnostics():
        return open_stage(path)


def is_scene(stage: Usd.Stage) -> bool:
    """A stage is a scene (not a bare tile) when some material carries bake settings."""
    return any(p.IsA(UsdShade.Material) and has_applied_schema(p, BAKE_API) for p in stage.Traverse())


def tile_dependencies(tile: str) -> list[tuple[str, bytes | None]]:
    """What a bake of the tile stage reads, sorted by path: (path, content) for each layer and
    texture. content is a layer's text when it is open with unsaved edits (the bake reads those,
    not the file), else None (read the file); an unresolved dependency has content b''."""
    with usd_diagnostics():  # the tile's warnings are the bake's to report, when it reads the tile
        layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(tile))
    found = {str(a): None for a in assets}
    for layer in layers:
        if layer.realPath:
            found[layer.realPath] = layer.ExportToString().encode() if layer.dirty else None
    found.update({str(u): b"" for u in unresolved})
    return sorted(found.items())


@contextmanager
def locked(stage: Usd.Stage) -> Iterator[None]:
    """The stage's layers cannot be edited or saved in the block (the bake only reads them)."""
    layers = [layer for layer in stage.GetUsedLayers() if not layer.anonymous]
    before = [(layer.permissionToEdit, layer.permissionToSave) for layer in layers]
    for layer in layers:
        layer.SetPermissionToEdit(False)
        layer.SetPermissionToSave(False)
    try:
        yield
    finally:
        for layer, (edit, save) in zip(layers, before):
            layer.SetPermissionToEdit(edit)
            layer.SetPermissionToSave(save)


def layer_folder(stage: Usd.Stage) -> Path | None:
    """The folder of the stage's edit target layer, None for an anonymous layer."""
    real = stage.GetEditTarget().GetLayer().realPath
    return Path(real).parent if real else None


def author_results(stage: Usd.Stage, results: list[tuple[str, BakeRecord]]) -> None:
    """Author each (material path, record with names relative to the edit target's folder)."""
    for material, record in results:
        author_btf_material(stage, material, record, "")


def overlay_layer(src_stage: Usd.Stage, source: Path, suffix: str) -> tuple[Sdf.Layer, Usd.Stage]:
    """An anonymous layer that sublayers `source` (by its absolute path, so that it composes while
    being authored), and a stage on it. It copies the source's upAxis, metersPerUnit, defaultPrim
    and timing: a new root layer would otherwise read as Y-up centimetres at 24 fps."""
    layer = Sdf.Layer.CreateAnonymous(suffix)
    layer.subLayerPaths.append(str(source.resolve()))
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(src_stage))
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(src_stage))
    root = src_stage.GetRootLayer()
    if root.defaultPrim:
        layer.defaultPrim = root.defaultPrim
    for key in TIMING_FIELDS:
        if root.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, root.pseudoRoot.GetInfo(key))
    return layer, stage


def write_scene_layer(out: Path, source: Path, results: list[tuple[str, BakeRecord]]) -> None:
    """A new layer beside the source that sublayers it (overlay_layer) and adds the BTFs."""
    with usd_diagnostics():
        layer, stage = overlay_layer(open_stage(str(source)), source, out.suffix)
        author_results(stage, results)
        layer.subLayerPaths[0] = layer_relative(source, out.parent)
    export_atomically(layer, out)


def _edit_layer(path: Path, edit) -> None:
    """Apply edit(stage) to the root layer of the stage at path and write it back atomically; on
    failure the file and the in-memory layer stay as they were."""
    with usd_diagnostics():
        try:
            layer = Sdf.Layer.FindOrOpen(str(path))
        except Tf.ErrorException as exc:
            raise InputError(f"cannot read {path}: {tf_message(exc)}") from None
        if layer is None:
            raise InputError(f"cannot read {path}: not a USD layer")
    try:
        with usd_diagnostics():
            stage = Usd.Stage.Open(layer)
            stage.SetEditTarget(stage.GetRootLayer())
            edit(stage)
        export_atomically(layer, path)
    finally:
        with usd_diagnostics():
            layer.Reload(True)  # drops unsaved edits on failure; re-reads the new file on success


def write_in_place(source: Path, results: list[tuple[str, BakeRecord]]) -> None:
    """--in-place: author the BTFs into the source's root layer itself."""
    _edit_layer(source, lambda stage: author_results(stage, results))


# Bake settings `assign` may author on the material (its keyword, the btf:bake: attribute, its type).
ASSIGNABLE = {
    "direction_grid": ("directionGrid", Sdf.ValueTypeNames.Int2),
    "resolution": ("resolution", Sdf.ValueTypeNames.Int2),
    "spp": ("spp", Sdf.ValueTypeNames.Int),
    "bounces": ("bounces", Sdf.ValueTypeNames.Int),
}


def assign(
    scene_path: str,
    material: str,
    tile_path: str,
    tile_size: tuple[float, float] | None = None,
    settings: dict | None = None,
) -> str:
    """Give a material bake settings for tile_path: applies BtfBakeSettingsAPI and authors
    btf:bake:tile (relative to the scene), btf:bake:tileSize and the `settings` given (keys of
    ASSIGNABLE: direction_grid and resolution (a, b), spp, bounces) in the scene's root layer, which
    is rewritten atomically. The user asked for this edit.

    material : an absolute prim path (a Material, defined if absent), or the name of exactly one
    Material prim in the scene (what a DCC's exporter called it). Returns the material's path."""
    scene = Path(scene_path)
    if not scene.is_file():
        raise InputError(f"no such file: {scene_path}")
    tile = Path(tile_path)
    if not tile.is_file():
        raise InputError(f"no such file: {tile_path}")
    by_name = "/" not in material and Sdf.Path.IsValidIdentifier(material)
    if not by_name and (not Sdf.Path.IsValidPathString(material) or not Sdf.Path(material).IsAbsolutePath()):
        raise InputError(f"not an absolute prim path: {material}")
    if tile_size is not None and not all(s > 0 for s in tile_size):
        raise InputError(f"--tile-size must be positive, got {tile_size[0]:g} {tile_size[1]:g}")
    settings = dict(settings or {})
    unknown = set(settings) - set(ASSIGNABLE)
    if unknown:
        raise ValueError(f"assign cannot author {', '.join(sorted(unknown))}")
    rel = layer_relative(tile, scene.parent)
    found = []

    def edit(stage: Usd.Stage) -> None:
        path = _material_named(stage, material, scene_path) if by_name else material
        prim = stage.GetPrimAtPath(path)
        if prim and not prim.IsA(UsdShade.Material):
            raise InputError(f"{scene_path}: {path} is a {prim.GetTypeName() or 'typeless prim'}, not a Material")
        p = (UsdShade.Material(prim) if prim else UsdShade.Material.Define(stage, path)).GetPrim()
        p.ApplyAPI(BAKE_API)
        uniform = lambda name, kind: p.CreateAttribute(f"btf:bake:{name}", kind, False, Sdf.VariabilityUniform)  # noqa: E731
        uniform("tile", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(rel))
        if tile_size is not None:
            uniform("tileSize", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*tile_size))
        for key, value in settings.items():
            name, kind = ASSIGNABLE[key]
            uniform(name, kind).Set(Gf.Vec2i(*value) if kind == Sdf.ValueTypeNames.Int2 else int(value))
        found.append(path)

    _edit_layer(scene, edit)
    return found[0]


def _material_named(stage: Usd.Stage, name: str, scene_path: str) -> str:
    """The path of the one Material prim called `name`; an InputError for none or several."""
    matches = [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdShade.Material) and p.GetName() == name]
    if len(matches) != 1:
        where = f": {', '.join(matches)}" if matches else ""
        raise InputError(f"{scene_path}: {len(matches)} Materials are named {name!r}{where} (give its path)")
    return matches[0]
