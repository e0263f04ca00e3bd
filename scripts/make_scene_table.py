"""Bake every scene of sample_stages/scenes/ with its authored settings and write the table of what
each one is and what its bake gave into sample_stages/scenes/README.md (between its table markers).

    python scripts/make_scene_table.py [--bakes out/scene_table] [NAME ...]

Each scene is baked into an empty folder (no cache hit), timed as a user would see it
(`usdbtf bake SCENE -o OUT --json`); the compression figures are `usdbtf info`'s. Naming scenes
measures only those and keeps the other rows as they are.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from pxr import Usd, UsdGeom, UsdShade

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "sample_stages" / "scenes"
README = SCENES / "README.md"
BEGIN = "<!-- scene table: written by scripts/make_scene_table.py -->"
END = "<!-- end of the scene table -->"
HEADER = (
    "| scene | figure | shape | tile, tileSize (m) | texels, directions, bounces | relative RMSE, slice FLIP "
    "mean / p95, ratio | bake |\n| --- | --- | --- | --- | --- | --- | --- |"
)


def usdbtf(*args) -> dict:
    r = subprocess.run([sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"usdbtf {args[0]}: {r.stderr.strip()}")
    return json.loads(r.stdout)


def describe(scene: Path) -> dict:
    """What the scene file says: its figure, the BTF-mapped meshes, each BTF material's tile."""
    stage = Usd.Stage.Open(str(scene))
    doc = stage.GetDefaultPrim().GetMetadata("documentation") or ""
    figure = re.match(r"Figures? ([\d, and]+)", doc)
    shapes, tiles = [], {}
    for prim in stage.Traverse():
        if prim.IsA(UsdShade.Material) and prim.GetAttribute("btf:bake:tile"):
            size = prim.GetAttribute("btf:bake:tileSize").Get()
            tiles[str(prim.GetPath())] = (Path(prim.GetAttribute("btf:bake:tile").Get().path).name, tuple(size))
        if prim.IsA(UsdGeom.Mesh):
            material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
            if material and material.GetPrim().GetAttribute("btf:bake:tile"):
                counts = UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get()
                has_st = UsdGeom.PrimvarsAPI(prim).HasPrimvar("st")
                shapes.append(
                    f"{prim.GetName().lower()}, {sum(c - 2 for c in counts)} tris" + ("" if has_st else ", **no st**")
                )
    return {
        "figure": figure.group(1).strip().replace(" and ", ", ") if figure else "",
        "shapes": shapes,
        "tiles": tiles,
    }


def measure(scene: Path, bakes: Path) -> str:
    """Bake the scene from nothing; its table row (one line per BTF material)."""
    out = bakes / scene.stem
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    layer = out / f"{scene.stem}_btf.usda"
    started = time.perf_counter()
    summary = usdbtf("bake", scene, "-o", layer, "--json", "--quiet")
    seconds = time.perf_counter() - started
    described = describe(scene)
    rows = []
    for material in summary["materials"]:
        info = usdbtf("info", f"{layer}:{material['material']}", "--json")
        report, settings = info["compression"], info["settings"]
        tile, size = described["tiles"][material["material"]]
        w, h = settings["resolution"]
        flip = report["slice_flip"]
        rows.append(
            f"| `{scene.name}` | {described['figure']} | {'; '.join(described['shapes'])} | `{tile}`, "
            f"{size[0]:g} x {size[1]:g} | {w} x {h}, {settings['directions']}, {settings['bounces']} | "
            f"{report['relative_rmse']:.4f}, {flip['mean']:.3f} / {flip['p95']:.3f}, "
            f"1:{report['ratio']:.0f} | {seconds:.0f} s |"
        )
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bakes", type=Path, default=ROOT / "out" / "scene_table")
    ap.add_argument("names", nargs="*", help="scenes to measure (default: all)")
    args = ap.parse_args()
    text = README.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{README} has no table markers ({BEGIN} ... {END})")
    head, rest = text.split(BEGIN, 1)
    old, tail = rest.split(END, 1)
    kept = {m.group(1): m.group(0) for m in re.finditer(r"^\| `([\w.]+)` \|.*$", old, re.MULTILINE)}
    rows = {}
    for scene in sorted(SCENES.glob("*.usda")):
        if args.names and scene.stem not in args.names:
            if scene.name in kept:
                rows[scene.name] = kept[scene.name]
            continue
        rows[scene.name] = measure(scene, args.bakes)
        print(rows[scene.name], flush=True)
    when = datetime.date.today().isoformat()
    note = (
        f"\nMeasured on {when} with `python scripts/make_scene_table.py` on {os.cpu_count()} cores "
        "(bake: the wall time of `usdbtf bake SCENE -o OUT` into an empty folder).\n\n"
    )
    README.write_text(head + BEGIN + note + HEADER + "\n" + "\n".join(rows.values()) + "\n" + END + tail)
    return 0


if __name__ == "__main__":
    sys.exit(main())
