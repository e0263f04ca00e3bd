"""Run inside Blender's Python (the bpy module) by tests/test_blender.py: load the usdbtf add-on
from its folder as Blender would, then one of

    export WORK TILE   a plane with a tagged material, a camera and a sun, exported through the
                       add-on's operator (and its failure cases)
    import WORK        the baked scene imported back and rendered with Cycles, with the
                       fallback's maps and without them
    install ZIP        the zip `usdbtf blender-addon` writes, installed as Blender installs an
                       extension from disk (run with HOME set to a scratch folder)

and print one JSON line of what happened. Only bpy, numpy (Blender's) and the standard library.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import bpy
import numpy as np

ADDON = Path(__file__).resolve().parent.parent / "usdbtf" / "blender"


def load_addon():
    spec = importlib.util.spec_from_file_location(
        "usdbtf_blender", ADDON / "__init__.py", submodule_search_locations=[str(ADDON)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["usdbtf_blender"] = module
    spec.loader.exec_module(module)
    module.register()
    return module


def camera_and_sun():
    bpy.ops.object.camera_add(location=(0.0, -2.2, 2.2), rotation=(0.78, 0.0, 0.0))
    bpy.context.scene.camera = bpy.context.active_object
    bpy.ops.object.light_add(type="SUN", location=(0.0, 0.0, 5.0), rotation=(0.6, 0.3, 0.0))
    bpy.context.active_object.data.energy = 3.0


def run_export(path: Path) -> list:
    """The operator's result; a reported error (which bpy raises from Python) as ["CANCELLED", message]."""
    try:
        return sorted(bpy.ops.usdbtf.export_usd_btf(filepath=str(path)))
    except RuntimeError as exc:
        return ["CANCELLED", str(exc).strip()]


def export(work: Path, tile: str) -> dict:
    addon = load_addon()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = {}
    # Nothing tagged yet: the operator says so and exports nothing.
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.active_object
    mat = bpy.data.materials.new("Groove Material")
    plane.data.materials.append(mat)
    camera_and_sun()
    out["untagged"] = run_export(work / "untagged.usda")
    settings = mat.usdbtf
    settings.enabled = True
    settings.tile = str(work / "missing_tile.usda")
    out["missing_tile"] = run_export(work / "missing.usda")
    settings.tile = tile
    settings.tile_size = (0.5, 0.5)  # scene units: a 2 m plane whose UVs span 0..1 gets 0.25 st
    settings.directions = (4, 8)
    settings.resolution = 8
    settings.spp = 2
    settings.bounces = 0
    out["tagged"] = [(b.name, list(b.tile_size_st)) for b in addon.tagged_materials()]
    out["export"] = run_export(work / "scene.usda")
    return out


def render(path: str, seed: int) -> np.ndarray:
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 8
    scene.cycles.seed = seed
    scene.render.resolution_x = scene.render.resolution_y = 64
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(path)
    return np.array(image.pixels[:], np.float32).reshape(64, 64, 4)[..., :3]


def import_back(work: Path) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = {"import": sorted(bpy.ops.wm.usd_import(filepath=str(work / "scene_btf.usda")))}
    camera_and_sun()
    mat = next(m for m in bpy.data.materials if m.name.startswith("Groove"))
    nodes = mat.node_tree.nodes
    out["images"] = sorted(
        Path(n.image.filepath).name for n in nodes if n.bl_idname == "ShaderNodeTexImage" and n.image
    )
    with_maps = render(str(work / "cycles_maps.png"), 0)
    again = render(str(work / "cycles_maps_seed1.png"), 1)
    principled = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    for link in list(mat.node_tree.links):
        if link.to_node == principled and link.to_socket.name != "Base Color":
            mat.node_tree.links.remove(link)  # the maps' links: the albedo-only fallback remains
    without = render(str(work / "cycles_no_maps.png"), 0)
    out["mean"] = float(with_maps.mean())
    out["noise"] = float(np.abs(with_maps - again).mean())
    out["maps_difference"] = float(np.abs(with_maps - without).mean())
    return out


def install(zip_path: str) -> dict:
    result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    return {
        "install": sorted(result),
        "enabled": "bl_ext.user_default.usdbtf" in bpy.context.preferences.addons.keys(),
        "panel": hasattr(bpy.types.Material, "usdbtf"),
        "operator": hasattr(bpy.ops.usdbtf, "export_usd_btf"),
    }


if __name__ == "__main__":
    args = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    mode, work = args[0], Path(args[1])
    if mode == "install":
        result = install(args[1])
    else:
        result = export(work, args[2]) if mode == "export" else import_back(work)
    print("RESULT " + json.dumps(result))
