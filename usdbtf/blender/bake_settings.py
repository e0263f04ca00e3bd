"""What the add-on needs without Blender: the usdbtf commands an export runs, USD's names for
Blender's materials, and (where Blender's Python has pxr) the bake settings written into the
exported stage by the USD export hook. Only the standard library here (pxr lazily): this file
runs inside Blender's own Python, which has neither usdbtf's dependencies nor, as a module, pxr.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

# btf:bake:* attributes of usdbtf's BtfBakeSettingsAPI (schemas/schema.usda) that the add-on sets.
BAKE_API = "BtfBakeSettingsAPI"


@dataclass
class MaterialBake:
    """One Blender material's BTF: its name, the tile stage, the size of one repeat in st units,
    and its bake settings."""

    name: str
    tile: str
    tile_size_st: tuple[float, float]
    directions: tuple[int, int] = (16, 32)
    resolution: int = 64
    spp: int = 6
    bounces: int = 3


def usd_name(name: str) -> str:
    """The prim name Blender's USD exporter gives a datablock called `name` (TfMakeValidIdentifier:
    every character outside [A-Za-z0-9_] becomes '_', and a leading digit gets one before it)."""
    valid = re.sub(r"[^A-Za-z0-9_]", "_", name) or "_"
    return f"_{valid}" if valid[0].isdigit() else valid


def assign_command(usdbtf: list[str], scene: str, bake: MaterialBake) -> list[str]:
    """`usdbtf assign` for one material of the exported scene."""
    return [
        *usdbtf,
        "assign",
        scene,
        usd_name(bake.name),
        bake.tile,
        "--tile-size",
        f"{bake.tile_size_st[0]:.9g}",
        f"{bake.tile_size_st[1]:.9g}",
        "--directions",
        f"{bake.directions[0]}x{bake.directions[1]}",
        "--resolution",
        str(bake.resolution),
        "--spp",
        str(bake.spp),
        "--bounces",
        str(bake.bounces),
    ]


def bake_command(usdbtf: list[str], scene: str, out: str) -> list[str]:
    """`usdbtf bake` of the exported scene's tagged materials into `out`."""
    return [*usdbtf, "bake", scene, "-o", out]


def btf_output(scene: str) -> str:
    """Where the BTF scene goes: SCENE_btf.usda beside the exported SCENE.usda."""
    stem, dot, ext = scene.rpartition(".")
    return f"{stem}_btf.{ext}" if dot else f"{scene}_btf.usda"


def author_bake_settings(stage, bakes: list[MaterialBake], scene_folder: str) -> list[str]:
    """The USD export hook's work, where Blender's Python has pxr: apply BtfBakeSettingsAPI to each
    material prim named after a tagged Blender material and write its btf:bake:* attributes, so that
    `usdbtf bake` can run on the file later. Returns the prim paths written."""
    import os

    from pxr import Gf, Sdf, UsdShade

    by_name = {usd_name(b.name): b for b in bakes}
    written = []
    for prim in stage.Traverse():
        bake = by_name.get(prim.GetName())
        if bake is None or not prim.IsA(UsdShade.Material):
            continue
        prim.AddAppliedSchema(BAKE_API)

        def uniform(name, kind, prim=prim):
            return prim.CreateAttribute(f"btf:bake:{name}", kind, False, Sdf.VariabilityUniform)

        tile = os.path.relpath(bake.tile, scene_folder) if scene_folder else bake.tile
        uniform("tile", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(tile.replace(os.sep, "/")))
        uniform("tileSize", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*bake.tile_size_st))
        uniform("directionGrid", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(*bake.directions))
        uniform("resolution", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(bake.resolution, bake.resolution))
        uniform("spp", Sdf.ValueTypeNames.Int).Set(bake.spp)
        uniform("bounces", Sdf.ValueTypeNames.Int).Set(bake.bounces)
        written.append(str(prim.GetPath()))
    return written
