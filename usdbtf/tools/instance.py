"""usdbtf instance: a baked scene's ground-truth geometry (every BTF material's tile instanced on the
meshes it covers, as `--method ground-truth` traces it) written as plain USD meshes over the scene,
for any USD renderer to check the ground truth against, or to render the real geometry with."""

from __future__ import annotations

from pathlib import Path

from usdbtf.errors import InputError, UsageError
from usdbtf.renderer.pipeline import instanced_tiles
from usdbtf.usd.diagnostics import usd_diagnostics
from usdbtf.usd.instance_writer import InstancedMeshes, refuse_a_scene_layer, write_instanced_layer
from usdbtf.usd.render_scene import read_render_scene
from usdbtf.usd.stage import open_stage

LAYER_SUFFIXES = (".usda", ".usdc", ".usd")


def instance_scene(scene_path: str, out_path: str, *, time: float | None = None) -> dict:
    """Write OUT (.usdc for large tiles: a text layer of a million triangles is hundreds of MB):
    a layer over the scene in which each BTF-mapped mesh gives way to its instanced tile. Returns
    a summary: output, meshes, triangles, area (scene units squared), materials, warnings."""
    out = Path(out_path)
    if out.suffix not in LAYER_SUFFIXES:
        raise UsageError(f"output must be a .usda, .usdc or .usd layer, got {out_path}")
    if not out.parent.is_dir():
        raise InputError(f"output folder {out.parent} does not exist")
    with usd_diagnostics():
        stage = open_stage(scene_path)  # once: checked, read and written over
    refuse_a_scene_layer(stage, out_path)  # before the work, not after
    scene = read_render_scene(stage, time, tiles=True)
    if not scene.btf_materials:
        raise InputError(f"{scene_path}: no mesh carries a BTF material: nothing to instance")
    parts = []
    for part in instanced_tiles(scene):
        tile = scene.materials[part.material].tile
        g = part.geometry
        parts.append(
            InstancedMeshes(
                base_mesh=part.mesh,
                tile_file=tile.source,
                tile_materials=[m.name for m in tile.materials],
                corners=g.corners,
                normals=g.normals,
                st=g.st,
                color=g.color,
                material=g.material,
            )
        )
    summary = write_instanced_layer(stage, scene_path, out_path, parts)
    return {"output": str(out), "source": str(scene_path), **summary}
