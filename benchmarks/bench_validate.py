"""Benchmark the BTF render against its ground truth at equal noise, on the paper's Figure 13 scene
(sample_stages/scenes/cylinder_spheres.usda) or on any baked sample scenes, run on purpose:

    python benchmarks/bench_validate.py [--bake OUT_btf.usda ...] [--resolution 512x512] [--spp 16]
                                        [--footprint-filter mip|none] [--pixel-sampling sobol|random]
                                        [--texel-lookups blend|pick] [--write-table]

Bakes the Figure 13 scene with its authored settings (into out/bench/, reused while up to date)
unless --bake names baked layers of sample scenes. Then, for each:
1. the BTF render at --spp, twice (seeds 0 and 1): its time and its noise, the RMSE between the
   two seeds over the BTF-mapped pixels, of the colours clipped to [0, 1] as a display shows them;
2. the ground truth at --spp, twice: its noise there; then, up to 4 times, at the spp that noise
   predicts for the BTF's (noise falling as 1 / sqrt(spp)), until it is reached;
3. at that spp: the ground truth's time, and the comparison with the BTF render: mean and
   95th-percentile FLIP and the coverage IoU over the BTF-mapped pixels, beside the noise floors
   that FLIP holds (the mean FLIP between the two seeds of each render, same pixels): the figure
   is bias and noise together, and the floors say how much of it is noise.
Prints one JSON object per scene; --write-table writes their table into docs/VALIDATION.md
(between its markers). Times are the mean over the two seeds of each render's setup and trace
(the mean, because one render's time on this shared machine varies by 10 to 20 %; the instancing and embree's
build count as the ground truth's setup), after a small render of each method has loaded the
compiled kernels and read and decoded the BTF (btf_read_s: once for all the BTF renders).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "sample_stages" / "scenes" / "cylinder_spheres.usda"
MAX_STEPS = 4  # ground-truth spp steps toward the BTF's noise
NOISE_TOLERANCE = 1.02


def mapped_rmse(a, b) -> float:
    """The noise of two renders (RenderResults) as a display shows it, over the BTF-mapped pixels."""
    from usdbtf.core.compare import display_noise

    return display_noise(a.image, b.image, np.maximum(a.btf_coverage, b.btf_coverage).max(axis=-1) > 0)


TABLE_DOC = ROOT / "docs" / "VALIDATION.md"
TABLE_BEGIN = "<!-- equal-noise table: written by benchmarks/bench_validate.py --write-table -->"
TABLE_END = "<!-- end of the equal-noise table -->"


def main() -> int:
    from usdbtf.renderer.btf_eval import BtfLookups
    from usdbtf.renderer.integrator import PIXEL_SAMPLING

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--bake", type=Path, nargs="+", help="baked layers of sample scenes (default: bake Figure 13's into out/bench/)"
    )
    ap.add_argument("--resolution", default="512x512")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument(
        "--footprint-filter",
        choices=BtfLookups.CHOICES["footprint_filter"],
        default=BtfLookups.footprint_filter,
        help="the BTF lookups' footprint filter (BtfLookups.footprint_filter; none: as before 2026-12-24)",
    )
    ap.add_argument(
        "--texel-lookups",
        choices=BtfLookups.CHOICES["texel_lookups"],
        default=BtfLookups.texel_lookups,
        help="the BTF lookups' texels: four blended, or one picked (BtfLookups.texel_lookups; pick: before 2026-12-25)",
    )
    ap.add_argument(
        "--pixel-sampling",
        choices=PIXEL_SAMPLING,
        default=PIXEL_SAMPLING[0],
        help="where samples lie in their pixels, both renders (render_pixels; random: as before 2026-12-24)",
    )
    ap.add_argument("--write-table", action="store_true", help=f"write the results' table into {TABLE_DOC.name}")
    args = ap.parse_args()
    import usdbtf

    layers, bake_s = args.bake, None
    if not layers:
        out = ROOT / "out" / "bench"
        out.mkdir(parents=True, exist_ok=True)
        layers = [out / "cylinder_spheres_btf.usda"]
        t = time.perf_counter()
        usdbtf.bake_scene(SCENE, layers[0])
        bake_s = time.perf_counter() - t
    lookups = BtfLookups(footprint_filter=args.footprint_filter, texel_lookups=args.texel_lookups)
    results = []
    for layer in layers:
        result = measure(layer, args, lookups)
        result["bake_s"] = bake_s
        print(json.dumps(result, indent=1), flush=True)
        results.append(result)
    if args.write_table:
        write_table(results, args)
    return 0


def measure(layer: Path, args, lookups) -> dict:
    """The benchmark of one baked scene (the module's docstring): a JSON-ready dict."""
    from usdbtf.core.compare import compare_images
    from usdbtf.renderer.pipeline import BtfCache, render_scene
    from usdbtf.usd.render_scene import read_render_scene

    scene = read_render_scene(layer, tiles=True)
    resolution = tuple(int(x) for x in args.resolution.split("x"))
    btfs = BtfCache()  # the BTF read and decoded once, by the warm-up render below

    def render(method, spp, seed):
        options = dict(method=method, cache=btfs, lookups=lookups, pixel_sampling=args.pixel_sampling)
        r = render_scene(scene, resolution=resolution, spp=spp, seed=seed, **options)
        r.stats["total_s"] = r.stats["seconds"]["setup"] + r.stats["seconds"]["trace"]
        return r

    def seconds(renders, part):  # the mean over the two seeds
        return float(np.mean([r.stats[part] if part == "total_s" else r.stats["seconds"][part] for r in renders]))

    t = time.perf_counter()
    render_scene(scene, resolution=(16, 9), spp=1, cache=btfs)  # compiled kernels loaded, the BTF decoded
    btf_read_s = time.perf_counter() - t
    render_scene(scene, resolution=(16, 9), spp=1, method="ground-truth")
    btf = [render("btf", args.spp, s) for s in (0, 1)]
    btf_noise = mapped_rmse(*btf)
    probe = [render("ground-truth", args.spp, s) for s in (0, 1)]
    probe_noise = mapped_rmse(*probe)
    # Noise falls as 1 / sqrt(spp) once the rare bright paths (glossy fireflies) are sampled in
    # every pixel, more slowly before: step toward the BTF's noise until it is reached.
    truth, truth_spp, noise, steps = probe, args.spp, probe_noise, []
    for _ in range(MAX_STEPS):
        if noise <= NOISE_TOLERANCE * btf_noise:
            break
        truth_spp = max(truth_spp + 1, math.ceil(truth_spp * (noise / btf_noise) ** 2))
        truth = [render("ground-truth", truth_spp, s) for s in (0, 1)]
        noise = mapped_rmse(*truth)
        steps.append({"spp": truth_spp, "noise_rmse": noise, "total_s": seconds(truth, "total_s")})
    mask = np.maximum(btf[0].btf_coverage, truth[0].btf_coverage).max(axis=-1) > 0
    c = compare_images(truth[0].image, btf[0].image, mask).mapped
    floors = {
        name: compare_images(a.image, b.image, mask).mapped.flip_mean
        for name, (a, b) in (("btf", btf), ("ground_truth", truth))
    }
    b, g = btf[0].stats, truth[0].stats
    return {
        "scene": str(layer),
        "resolution": list(resolution),
        "btf": {
            "spp": args.spp,
            "footprint_filter": args.footprint_filter,
            "texel_lookups": args.texel_lookups,
            "pixel_sampling": args.pixel_sampling,
            "btf_read_s": btf_read_s,
            "setup_s": seconds(btf, "setup"),
            "lookups": b["btf_lookups"],
            "trace_s": seconds(btf, "trace"),
            "trace_s_each_seed": [r.stats["seconds"]["trace"] for r in btf],
            "total_s": seconds(btf, "total_s"),
            "noise_rmse": btf_noise,
            "peak_memory_mb": b["peak_memory_mb"],
        },
        "ground_truth_probe": {"spp": args.spp, "total_s": seconds(probe, "total_s"), "noise_rmse": probe_noise},
        "ground_truth_steps": steps,
        "ground_truth": {
            "spp": truth_spp,
            "setup_s": seconds(truth, "setup"),
            "trace_s": seconds(truth, "trace"),
            "trace_s_each_seed": [r.stats["seconds"]["trace"] for r in truth],
            "total_s": seconds(truth, "total_s"),
            "noise_rmse": noise,
            "instanced_triangles": g["instanced_triangles"],
            "peak_memory_mb": g["peak_memory_mb"],
        },
        "time_ratio_truth_over_btf": seconds(truth, "total_s") / seconds(btf, "total_s"),
        "trace_ratio_truth_over_btf": seconds(truth, "trace") / seconds(btf, "trace"),
        "btf_vs_truth": {
            "flip_mean": c.flip_mean,
            "flip_p95": c.flip_p95,
            "coverage_iou": c.coverage_iou,
            "rmse": c.rmse,
            "pixels": c.pixels,
            "noise_floor_flip": floors,
        },
    }


def write_table(results: list[dict], args) -> None:
    """The results as docs/VALIDATION.md's equal-noise table, between its markers."""
    from doc_table import write_marked  # benchmarks/, beside this script

    def pair(values):
        return " / ".join(f"{v:.2f}" for v in values)

    when = datetime.date.today().isoformat()
    lines = [
        TABLE_BEGIN,
        f"Measured {when}: `python benchmarks/bench_validate.py --bake LAYER ... --resolution {args.resolution} "
        f"--spp {args.spp} --write-table`, one scene after the other.",
        "",
        f"| baked scene | BTF: noise at {args.spp} spp, trace (two seeds) | ground truth at that noise: spp, trace "
        "(two seeds), instanced triangles | the ground truth's time over the BTF's at equal noise: trace, with setup "
        "| mean FLIP, p95, coverage IoU | noise floors: ground truth, BTF (FLIP of two seeds) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        b, g, c = r["btf"], r["ground_truth"], r["btf_vs_truth"]
        lines.append(
            f"| `{Path(r['scene']).name}` | {b['noise_rmse']:.4f}, {pair(b['trace_s_each_seed'])} s "
            f"| {g['spp']} spp, {pair(g['trace_s_each_seed'])} s, {g['instanced_triangles']:,} "
            f"| **{r['trace_ratio_truth_over_btf']:.2f}x**, {r['time_ratio_truth_over_btf']:.2f}x "
            f"| {c['flip_mean']:.3f}, {c['flip_p95']:.3f}, {c['coverage_iou']:.3f} "
            f"| {c['noise_floor_flip']['ground_truth']:.3f}, {c['noise_floor_flip']['btf']:.3f} |"
        )
    lines.append(TABLE_END)
    write_marked(TABLE_DOC, TABLE_BEGIN, TABLE_END, lines)


if __name__ == "__main__":
    sys.exit(main())
