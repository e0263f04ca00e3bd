"""Regenerate the README's validation figures: the paper's comparisons (Figures 13, 11, 10 and 9,
and its pillows and vase), each a row of ground truth, BTF render(s) and FLIP maps, and the
compression table (every sample tile rendered from its raw and its compressed BTF).

    python scripts/make_validation_figures.py [--work out/validation] [--width 384] [--spp 16]
                                              [--truth-spp 64] [--only fig13 fig9 pillows ...]

Bakes go to --work (reused while they are up to date: the scene form's cache); pictures to
docs/validation/NAME.png and every figure to docs/validation/figures.json, from which it writes the
README's validation table (--tables-only: only that, and the compression table, from the json).
Each row is printed as it is done.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "sample_stages" / "scenes"))

import usdbtf  # noqa: E402
from usdbtf.core.color import linear_to_srgb  # noqa: E402
from usdbtf.core.compare import compare_images, flip_error  # noqa: E402
from usdbtf.core.directions import grid_directions  # noqa: E402
from usdbtf.formats.render_image import write_srgb_png  # noqa: E402
from usdbtf.renderer.btf_eval import BtfLookups  # noqa: E402
from usdbtf.renderer.pipeline import render_scene  # noqa: E402
from usdbtf.tools.samples.spheres import spheres  # noqa: E402
from usdbtf.usd.read import read_tile  # noqa: E402
from usdbtf.usd.render_scene import read_render_scene  # noqa: E402
from usdbtf.usd.tile_writer import write_tile_stage  # noqa: E402

OUT = ROOT / "docs" / "validation"
# The paper's pillows and vase (its Figure 1 and video): one BTF each, rendered at its authored bake.
OBJECTS = ("pillow_braid", "pillow_leather", "vase_ceiling")
TILES = ("plane", "vgroove", "block", "brick", "ceiling", "braid", "colored_bumps", "leather", "spheres")
# The compression table's bakes: small enough for all nine tiles in minutes, direct light only
# (compression sees the same kind of data either way).
SWATCH_SETTINGS = {"resolution": (32, 32), "bounces": 0, "keep_raw": True}
SWATCH_REPEATS = 6  # tile repeats along the cylinder's axis


def prepare(work: Path) -> Path:
    """The sample scenes and tiles in work/ (scenes in work/scenes/, tiles beside them), with the
    specular-heavy spheres of Figure 13 and one swatch scene per sample tile."""
    from make_scenes import write_scenes
    from pxr import Gf, Sdf, Usd

    scenes = work / "scenes"
    write_scenes(scenes)
    for p in (ROOT / "sample_stages").glob("*"):
        if p.suffix in (".usda", ".exr"):
            shutil.copy(p, work / p.name)
    write_tile_stage(work / "spheres_specular.usda", spheres(specular_heavy=True))
    text = (scenes / "cylinder_spheres.usda").read_text()
    (scenes / "cylinder_spheres_specular.usda").write_text(
        text.replace("@../spheres.usda@", "@../spheres_specular.usda@")
    )
    for tile in TILES:
        path = scenes / f"swatch_{tile}.usda"
        shutil.copy(scenes / "cylinder_spheres.usda", path)
        stage = Usd.Stage.Open(str(path))
        mat = stage.GetPrimAtPath("/World/Looks/Spheres")
        t = read_tile(str(work / f"{tile}.usda"))
        repeat = 0.6 / SWATCH_REPEATS
        mat.GetAttribute("btf:bake:tile").Set(Sdf.AssetPath(f"../{tile}.usda"))
        mat.GetAttribute("btf:bake:tileSize").Set(Gf.Vec2f(repeat, repeat * t.size[1] / t.size[0]))
        mat.GetAttribute("btf:bake:resolution").Set(Gf.Vec2i(*SWATCH_SETTINGS["resolution"]))
        mat.GetAttribute("btf:bake:bounces").Set(SWATCH_SETTINGS["bounces"])
        mat.GetAttribute("btf:bake:beta").Clear()  # the compressor's default
        stage.GetRootLayer().Save()
    return scenes


def bake(scenes: Path, name: str, keep_raw: bool = False, directions=None) -> tuple[Path, float]:
    """The scene's bake at its authored settings, or at `directions` (n_theta, n_phi) instead."""
    t = time.perf_counter()
    overrides = {"keep_raw": True} if keep_raw else {}
    suffix = ""
    if directions is not None:
        overrides["directions"] = grid_directions(*directions)
        suffix = f"_{directions[0]}x{directions[1]}"
    out = scenes / f"{name}{suffix}_btf.usda"
    usdbtf.bake_scene(scenes / f"{name}.usda", out, overrides=overrides or None)
    return out, time.perf_counter() - t


# The lookups of a render compared with the raw BTF's, which has no filtered levels.
UNFILTERED = BtfLookups(footprint_filter="none")


def render(scene, width: int, spp: int, **kw):
    cam = scene.find_camera(None)
    return render_scene(scene, resolution=(width, round(width / cam.aspect)), spp=spp, **kw)


def figures(reference, test) -> dict:
    mask = np.maximum(reference.btf_coverage, test.btf_coverage).max(axis=-1) > 0
    c = compare_images(reference.image, test.image, mask)
    return {
        "flip_mean": c.mapped.flip_mean,
        "flip_p95": c.mapped.flip_p95,
        "coverage_iou": c.mapped.coverage_iou,
        "rmse": c.mapped.rmse,
        "pixels": c.mapped.pixels,
        "whole_flip_mean": c.whole.flip_mean,
    }


VALIDATION = ROOT / "docs" / "VALIDATION.md"
TABLE_BEGIN = "<!-- compression table: written by scripts/make_validation_figures.py -->"
TABLE_END = "<!-- end of the compression table -->"


def write_compression_table(results: dict) -> None:
    """docs/VALIDATION.md's table of the compression seen in renders, between its markers, from
    the figures just measured (sorted by mean FLIP)."""
    rows = [(results[f"compression_{t}"], t) for t in TILES if f"compression_{t}" in results]
    rows.sort(key=lambda r: r[0]["flip_mean"])
    lines = ["| tile | ratio | slice RMSE | mean FLIP, raw vs compressed | p95 |", "| --- | --- | --- | --- | --- |"]
    lines += [
        f"| {t} | 1:{r['ratio']:.0f} | {r['slice_rmse']:.4f} | {r['flip_mean']:.3f} | {r['flip_p95']:.3f} |"
        for r, t in rows
    ]
    _between(VALIDATION, TABLE_BEGIN, TABLE_END, lines)


README = ROOT / "README.md"
README_BEGIN = "<!-- validation table: written by scripts/make_validation_figures.py -->"
README_END = "<!-- end of the validation table -->"
# The README's rows: figures.json key, the row's name, what the ground truth is compared with.
README_ROWS = (
    ("fig13_diffuse", "Figure 13, spheres diffuse 0.7 / specular 0.3, 3 bounces", "BTF, 8x16 directions (authored)"),
    ("fig13_diffuse_16x32", "Figure 13, the same", "BTF, 16x32 directions (the paper's)"),
    ("fig13_specular", "Figure 13, spheres diffuse 0.3 / specular 0.7", "BTF, 8x16 directions"),
    ("fig11_traced", "Figure 11", "BTF, light traced through the slabs"),
    ("fig11_light_at_hit", "Figure 11", "BTF, light direction at the hit's slab"),
    ("fig10_raw_vs_truth", "Figure 10", "uncompressed BTF (`--raw`)"),
    ("fig10_compressed_vs_raw", "Figure 10", "compressed against uncompressed (same seed)"),
    ("fig9_direct", "Figure 9, brick wall", "BTF, direct light only"),
    ("fig9_interreflected", "Figure 9, brick wall", "BTF, 3 bounces"),
    ("pillow_braid", "Pillow, braid", "BTF, 8x16 directions, 2 bounces"),
    ("pillow_leather", "Pillow, leather", "BTF, 8x16 directions, 2 bounces"),
    ("vase_ceiling", "Vase, carved ceiling", "BTF, 8x16 directions, 2 bounces"),
)


def _between(path: Path, begin: str, end: str, lines: list[str]) -> None:
    """Replace what lies between the markers begin and end in path with lines."""
    text = path.read_text()
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    path.write_text(head + begin + "\n" + "\n".join(lines) + "\n" + end + tail)


def write_readme_table(results: dict) -> None:
    """README.md's validation table, between its markers, from figures.json."""
    lines = [
        "| row | ground truth vs | mean FLIP | FLIP p95 | coverage IoU | noise floor: ground truth, BTF |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for key, name, versus in README_ROWS:
        r = results.get(key)
        if r is None:
            continue
        floors = ", ".join(f"{r[k]:.3f}" if k in r else "-" for k in ("truth_two_seed_flip", "btf_two_seed_flip"))
        floors = "" if floors == "-, -" else floors
        lines.append(
            f"| {name} | {versus} | {r['flip_mean']:.3f} | {r['flip_p95']:.3f} | {r['coverage_iou']:.3f} | {floors} |"
        )
    _between(README, README_BEGIN, README_END, lines)


def noise_floor(first, scene, width: int, spp: int, **kw) -> float:
    """Mean FLIP between a render and the same render with seed 1 (first is seed 0's), over the
    BTF-mapped pixels: the part of a figure that is Monte Carlo noise."""
    return figures(first, render(scene, width, spp, seed=1, **kw))["flip_mean"]


def row(name: str, reference, tests: list) -> None:
    """docs/validation/NAME.png: the reference, each test image, then each test's FLIP map."""
    pictures = [linear_to_srgb(reference.image[..., :3])] + [linear_to_srgb(t.image[..., :3]) for t in tests]
    pictures += [flip_error(reference.image[..., :3], t.image[..., :3], magma=True) for t in tests]
    gap = np.ones((reference.image.shape[0], 4, 3))
    strip = [p for pic in pictures for p in (pic, gap)][:-1]
    write_srgb_png(OUT / f"{name}.png", np.concatenate(strip, axis=1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "validation")
    ap.add_argument("--width", type=int, default=384)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--truth-spp", type=int, default=64)
    ap.add_argument("--only", nargs="*", default=None, help="fig13 fig11 fig10 fig9 pillows compression")
    ap.add_argument("--tables-only", action="store_true", help="rewrite the tables from figures.json, render nothing")
    args = ap.parse_args()
    if args.tables_only:
        results = json.loads((OUT / "figures.json").read_text())
        write_readme_table(results)
        write_compression_table(results)
        return 0
    args.work.mkdir(parents=True, exist_ok=True)
    OUT.mkdir(parents=True, exist_ok=True)
    scenes = prepare(args.work)
    results_path = OUT / "figures.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    wanted = set(args.only or ("fig13", "fig11", "fig10", "fig9", "pillows", "compression"))
    settings = {"width": args.width, "spp": args.spp, "truth_spp": args.truth_spp}

    def record(key, value):
        results[key] = {**value, **settings}
        results_path.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
        print(key, json.dumps(value))

    def timed(scene, spp, **kw):
        t = time.perf_counter()
        r = render(scene, args.width, spp, **kw)
        r.stats["wall"] = time.perf_counter() - t
        return r

    if wanted & {"fig13", "fig11", "fig10"}:
        layer, baked = bake(scenes, "cylinder_spheres", keep_raw=True)
        scene = read_render_scene(layer, tiles=True)
        truth = timed(scene, args.truth_spp, method="ground-truth")
        btf = timed(scene, args.spp)
        if "fig13" in wanted:
            # The paper's direction set beside the scene's authored 8 x 16.
            fine_layer, fine_baked = bake(scenes, "cylinder_spheres", directions=(16, 32))
            fine_scene = read_render_scene(fine_layer)
            fine = timed(fine_scene, args.spp)
            row("fig13_diffuse", truth, [btf, fine])
            truth_floor = noise_floor(truth, scene, args.width, args.truth_spp, method="ground-truth")
            record(
                "fig13_diffuse_16x32",
                {
                    **figures(truth, fine),
                    "bake_s": fine_baked,
                    "btf_s": fine.stats["wall"],
                    "truth_two_seed_flip": truth_floor,  # the same ground truth as the 8x16 row's
                    "btf_two_seed_flip": noise_floor(fine, fine_scene, args.width, args.spp),
                },
            )
            record(
                "fig13_diffuse",
                {
                    **figures(truth, btf),
                    "bake_s": baked,
                    "btf_s": btf.stats["wall"],
                    "truth_s": truth.stats["wall"],
                    "instanced_triangles": truth.stats["instanced_triangles"],
                    "truth_two_seed_flip": truth_floor,
                    "btf_two_seed_flip": noise_floor(btf, scene, args.width, args.spp),
                },
            )
        if "fig11" in wanted:
            at_hit = timed(scene, args.spp, light_at_hit=True)
            row("fig11", truth, [btf, at_hit])
            record("fig11_traced", figures(truth, btf))
            record("fig11_light_at_hit", figures(truth, at_hit))
        if "fig10" in wanted:
            raw = timed(scene, args.spp, raw=True)
            # The raw BTF has no decoded values to filter: the compressed one is compared with it
            # unfiltered too, so that the figure is the compression's alone.
            unfiltered = timed(scene, args.spp, lookups=UNFILTERED)
            row("fig10", raw, [unfiltered])
            record("fig10_compressed_vs_raw", figures(raw, unfiltered))
            record("fig10_raw_vs_truth", figures(truth, raw))
            record("fig10_compressed_vs_truth", figures(truth, btf))
        if "fig13" in wanted:
            layer, baked = bake(scenes, "cylinder_spheres_specular")
            scene = read_render_scene(layer, tiles=True)
            truth = timed(scene, args.truth_spp, method="ground-truth")
            btf = timed(scene, args.spp)
            row("fig13_specular", truth, [btf])
            record(
                "fig13_specular",
                {**figures(truth, btf), "bake_s": baked, "btf_s": btf.stats["wall"], "truth_s": truth.stats["wall"]},
            )
    if "fig9" in wanted:
        direct_layer, _ = bake(scenes, "brick_wall_direct")
        gi_layer, _ = bake(scenes, "brick_wall")
        gi_scene = read_render_scene(gi_layer, tiles=True)
        truth = timed(gi_scene, args.truth_spp, method="ground-truth")
        direct = timed(read_render_scene(direct_layer), args.spp)
        gi = timed(gi_scene, args.spp)
        row("fig9", truth, [direct, gi])
        record("fig9_direct", figures(truth, direct))
        record(
            "fig9_interreflected",
            {
                **figures(truth, gi),
                "truth_two_seed_flip": noise_floor(truth, gi_scene, args.width, args.truth_spp, method="ground-truth"),
                "btf_two_seed_flip": noise_floor(gi, gi_scene, args.width, args.spp),
            },
        )
    if "pillows" in wanted:
        for name in OBJECTS:
            layer, baked = bake(scenes, name)
            scene = read_render_scene(layer, tiles=True)
            truth = timed(scene, args.truth_spp, method="ground-truth")
            btf = timed(scene, args.spp)
            row(name, truth, [btf])
            record(
                name,
                {
                    **figures(truth, btf),
                    "bake_s": baked,
                    "btf_s": btf.stats["wall"],
                    "truth_s": truth.stats["wall"],
                    "truth_two_seed_flip": noise_floor(truth, scene, args.width, args.truth_spp, method="ground-truth"),
                    "btf_two_seed_flip": noise_floor(btf, scene, args.width, args.spp),
                },
            )
    if "compression" in wanted:
        for tile in TILES:
            layer, baked = bake(scenes, f"swatch_{tile}", keep_raw=True)
            scene = read_render_scene(layer)
            raw = timed(scene, args.spp, raw=True)
            compressed = timed(scene, args.spp, lookups=UNFILTERED)  # as fig10's
            info = usdbtf.open_btf(f"{layer}:/World/Looks/Spheres").record.compression
            record(
                f"compression_{tile}",
                {
                    **figures(raw, compressed),
                    "ratio": info.get("ratio"),
                    "slice_rmse": info.get("rmse"),
                    "bake_s": baked,
                },
            )
            row(f"compression_{tile}", raw, [compressed])
        write_compression_table(results)
    write_readme_table(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
