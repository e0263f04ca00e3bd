"""How far a BTF render is from its ground truth with each view interpolation: the view lookups that
follow parallax (the default) and the blend of neighbouring grid views at one texel.

    python benchmarks/study_view_interpolation.py BAKED_SCENE_btf.usda [--resolution 256x144]
        [--spp 96] [--truth-spp 128] [--png OUT.png] [--noise-floor]

BAKED_SCENE_btf.usda is a baked scene (`usdbtf bake sample_stages/scenes/cylinder_spheres.usda`).
The ground truth is rendered once (seed 7); each BTF render with seed 0. Prints one JSON line per
interpolation: mean FLIP, its 95th percentile, RMSE and coverage IoU over the BTF-mapped pixels,
and the seconds of tracing. --png writes ground truth | blend | parallax side by side (sRGB).
--noise-floor renders the ground truth and the parallax BTF again with another seed and prints
the FLIP between the two seeds of each: what of the figures above is noise.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from usdbtf.core.compare import compare_images
from usdbtf.core.settings import parse_resolution
from usdbtf.formats.render_image import write_srgb_png
from usdbtf.renderer.btf_eval import BtfLookups
from usdbtf.renderer.pipeline import render_scene
from usdbtf.usd.render_scene import read_render_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--resolution", default="256x144")
    ap.add_argument("--spp", type=int, default=96)
    ap.add_argument("--truth-spp", type=int, default=128)
    ap.add_argument("--png")
    ap.add_argument("--noise-floor", action="store_true")
    ap.add_argument("--light-lookups", default="blend", choices=("blend", "pick"))
    args = ap.parse_args()
    resolution = parse_resolution(args.resolution)
    scene = read_render_scene(args.scene, tiles=True)
    truth = render_scene(scene, method="ground-truth", resolution=resolution, spp=args.truth_spp, seed=7)
    mask = truth.btf_coverage.sum(axis=-1) > 0.5
    images = [truth.image]
    for mode in ("blend", "parallax"):
        btf = render_scene(
            scene,
            method="btf",
            resolution=resolution,
            spp=args.spp,
            seed=0,
            lookups=BtfLookups(view_interpolation=mode, light_lookups=args.light_lookups),
        )
        images.append(btf.image)
        f = compare_images(truth.image, btf.image, mask=mask).mapped
        print(
            json.dumps(
                {
                    "view_interpolation": mode,
                    "light_lookups": args.light_lookups,
                    "spp": args.spp,
                    "truth_spp": args.truth_spp,
                    "flip_mean": round(f.flip_mean, 4),
                    "flip_p95": round(f.flip_p95, 4),
                    "rmse": round(f.rmse, 4),
                    "coverage_iou": round(f.coverage_iou, 4),
                    "trace_seconds": round(btf.stats["seconds"]["trace"], 1),
                }
            ),
            flush=True,
        )
    if args.noise_floor:
        floors = {}
        for name, method, spp, seeds in (
            ("ground_truth", "ground-truth", args.truth_spp, (7, 8)),
            ("btf_parallax", "btf", args.spp, (0, 1)),
        ):
            again = render_scene(
                scene,
                method=method,
                resolution=resolution,
                spp=spp,
                seed=seeds[1],
                lookups=BtfLookups(light_lookups=args.light_lookups),
            )
            first = truth.image if method == "ground-truth" else images[2]
            floors[name] = round(compare_images(first, again.image, mask=mask).mapped.flip_mean, 4)
        print(json.dumps({"two_seed_flip_mean": floors}), flush=True)
    if args.png:
        write_srgb_png(args.png, np.concatenate([im[..., :3] for im in images], axis=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
