"""Render a baked scene's fallback in Blender with Cycles: Blender's own USD import (each BTF
material arrives as its UsdPreviewSurface fallback with the relief maps), the scene's camera and
lights, Cycles on the CPU. Run with a Python that has the bpy module (Blender 4.2 or later):

    BPY_PYTHON scripts/blender_render.py SCENE_btf.usda OUT.png [--width 480] [--samples 32]

docs/BLENDER.md shows what it writes for the sample scenes (scripts/compare_fallbacks.py bakes them).
"""

from __future__ import annotations

import argparse
import sys
import time

import bpy


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("out")
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--samples", type=int, default=32)
    args = ap.parse_args(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # The importer turns a DomeLight into the scene's world: an empty scene needs one to fill.
    bpy.context.scene.world = bpy.data.worlds.new("World")
    started = time.perf_counter()
    if "FINISHED" not in bpy.ops.wm.usd_import(filepath=args.scene, create_world_material=True):
        print(f"cannot import {args.scene}", file=sys.stderr)
        return 1
    scene = bpy.context.scene
    cameras = [o for o in scene.objects if o.type == "CAMERA"]
    if not cameras:
        print(f"{args.scene} has no camera", file=sys.stderr)
        return 1
    scene.camera = cameras[0]
    camera = cameras[0].data
    aspect = camera.sensor_width / camera.sensor_height if camera.sensor_fit != "AUTO" else 16 / 9
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.render.resolution_x = args.width
    scene.render.resolution_y = round(args.width / aspect)
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = args.out
    bpy.ops.render.render(write_still=True)
    print(f"wrote {args.out} in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
