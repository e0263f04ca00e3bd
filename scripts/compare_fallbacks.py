"""What the BTF buys over its fallbacks: per sample scene, the ground truth against the BTF, the
fallback with the relief maps, and the albedo-only fallback of bakes before them.

    python scripts/compare_fallbacks.py [--work out/fallback] [--width 256] [--spp 16]
                                        [--truth-spp 64] [--scenes brick_wall cylinder_spheres]

Each scene is baked at its authored settings into --work (the scene form's cache reuses bakes
made with today's bake), rendered with usdbtf's renderer (`ground-truth`, `btf`, `preview`; the
albedo-only fallback is the preview with the maps disconnected in a session layer), and compared
with FLIP over the BTF-mapped pixels. It writes docs/fallback/SCENE.png (ground truth | BTF |
fallback | albedo-only, then the three FLIP maps), docs/fallback/figures.json, and the table in
docs/ECOSYSTEM.md and the README between its markers (--tables-only: from the json alone). The
noise floors are two seeds of each render.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from make_validation_figures import bake, figures, noise_floor, prepare, render  # noqa: E402
from pxr import Sdf, Usd, UsdShade  # noqa: E402

from usdbtf.core.color import linear_to_srgb  # noqa: E402
from usdbtf.core.compare import flip_error  # noqa: E402
from usdbtf.formats.render_image import write_srgb_png  # noqa: E402
from usdbtf.usd.bake_layer import FALLBACK_INPUTS, FALLBACK_ROUGHNESS, btf_materials, btf_shader  # noqa: E402
from usdbtf.usd.render_scene import read_render_scene  # noqa: E402

OUT = ROOT / "docs" / "fallback"
DOC = ROOT / "docs" / "ECOSYSTEM.md"
README = ROOT / "README.md"
TABLE_BEGIN = "<!-- fallback table: written by scripts/compare_fallbacks.py -->"
TABLE_END = "<!-- end of the fallback table -->"
COLUMNS = ("btf", "fallback", "albedo_only")


def albedo_only(layer: Path) -> Usd.Stage:
    """The scene with every BTF material's fallback as bakes wrote it before the maps: the mean
    albedo as the diffuse colour, roughness 0.8, nothing else (edits in the session layer)."""
    stage = Usd.Stage.Open(str(layer))
    stage.SetEditTarget(stage.GetSessionLayer())
    for prim in btf_materials(stage):
        mat = UsdShade.Material(prim)
        surface = UsdShade.Shader(mat.ComputeSurfaceSource()[0])
        for key in FALLBACK_INPUTS:
            if key != "diffuseColor" and surface.GetInput(key):
                surface.GetInput(key).GetAttr().Block()
                surface.GetInput(key).ClearSources()
        surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(FALLBACK_ROUGHNESS)
        surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
        albedo = btf_shader(prim).GetAttribute("btf:albedo").Get()
        texture = UsdShade.Shader(surface.GetInput("diffuseColor").GetConnectedSources()[0][0].source.GetPrim())
        texture.GetInput("file").Set(albedo)
    return stage


def write_table(results: dict) -> None:
    lines = [
        TABLE_BEGIN,
        "| scene | BTF | fallback with the maps | albedo-only fallback | noise floor: ground truth / BTF / fallback |",
        "|---|---|---|---|---|",
    ]
    for name, r in sorted(results.items()):
        cells = [f"{r[c]['flip_mean']:.3f} (p95 {r[c]['flip_p95']:.3f})" for c in COLUMNS]
        floors = " / ".join(f"{r[k]:.3f}" for k in ("truth_floor", "btf_floor", "fallback_floor"))
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {floors} |")
    r = next(iter(results.values()))
    lines.append(
        f"\nMean FLIP against the ground truth over the BTF-mapped pixels, {r['width']} pixels wide, "
        f"BTF and fallbacks {r['spp']} spp, ground truth {r['truth_spp']} spp."
    )
    lines.append(TABLE_END)
    for doc in (DOC, README):
        text = doc.read_text()
        start, end = text.index(TABLE_BEGIN), text.index(TABLE_END) + len(TABLE_END)
        doc.write_text(text[:start] + "\n".join(lines) + text[end:])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "fallback")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--truth-spp", type=int, default=64)
    ap.add_argument("--scenes", nargs="*", default=["brick_wall", "cylinder_spheres"])
    ap.add_argument("--tables-only", action="store_true", help="rewrite the tables from figures.json, render nothing")
    args = ap.parse_args()
    if args.tables_only:
        write_table(json.loads((OUT / "figures.json").read_text()))
        return 0
    args.work.mkdir(parents=True, exist_ok=True)
    OUT.mkdir(parents=True, exist_ok=True)
    scenes = prepare(args.work)
    path = OUT / "figures.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    for name in args.scenes:
        layer, _ = bake(scenes, name)
        scene = read_render_scene(layer, tiles=True)
        plain = read_render_scene(albedo_only(layer))
        truth = render(scene, args.width, args.truth_spp, method="ground-truth")
        tests = {
            "btf": render(scene, args.width, args.spp),
            "fallback": render(scene, args.width, args.spp, method="preview"),
            "albedo_only": render(plain, args.width, args.spp, method="preview"),
        }
        r = {c: figures(truth, tests[c]) for c in COLUMNS}
        r["truth_floor"] = noise_floor(truth, scene, args.width, args.truth_spp, method="ground-truth")
        r["btf_floor"] = noise_floor(tests["btf"], scene, args.width, args.spp)
        r["fallback_floor"] = noise_floor(tests["fallback"], scene, args.width, args.spp, method="preview")
        results[name] = {**r, "width": args.width, "spp": args.spp, "truth_spp": args.truth_spp}
        path.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
        print(name, json.dumps({c: round(r[c]["flip_mean"], 4) for c in COLUMNS}))
        pictures = [linear_to_srgb(truth.image[..., :3])] + [linear_to_srgb(tests[c].image[..., :3]) for c in COLUMNS]
        pictures += [flip_error(truth.image[..., :3], tests[c].image[..., :3], magma=True) for c in COLUMNS]
        gap = np.ones((truth.image.shape[0], 4, 3))
        write_srgb_png(OUT / f"{name}.png", np.concatenate([p for pic in pictures for p in (pic, gap)][:-1], axis=1))
    write_table(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
