"""How noisy the ground truth is: two seeds of `--method ground-truth` compared with FLIP over the
BTF-mapped pixels, with the BRDF sampled and weighed against the lights (MIS, the default) and
with the earlier cosine bounces, at the same samples per pixel.

    python benchmarks/study_ground_truth_noise.py BAKED_SCENE_btf.usda [--resolution 256x144] [--spp 64]

BAKED_SCENE_btf.usda is a baked scene (`usdbtf bake sample_stages/scenes/cylinder_spheres.usda`).
Prints one JSON line per sampling: the two-seed FLIP (mean, p95), the RMSE and the seconds of
tracing per render.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from usdbtf.core.compare import compare_images
from usdbtf.core.settings import parse_resolution
from usdbtf.renderer.pipeline import render_scene
from usdbtf.usd.render_scene import read_render_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--resolution", default="256x144")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--bounces", type=int, default=None)
    args = ap.parse_args()
    scene = read_render_scene(args.scene, tiles=True)
    for sampling in ("mis", "cosine"):
        renders = [
            render_scene(
                scene,
                method="ground-truth",
                resolution=parse_resolution(args.resolution),
                spp=args.spp,
                seed=seed,
                bounces=args.bounces,
                brdf_sampling=sampling,
            )
            for seed in (0, 1)
        ]
        mask = renders[0].btf_coverage.sum(axis=-1) > 0.5
        figures = compare_images(renders[0].image, renders[1].image, mask=mask).mapped
        print(
            json.dumps(
                {
                    "sampling": sampling,
                    "spp": args.spp,
                    "resolution": args.resolution,
                    "two_seed_flip_mean": round(figures.flip_mean, 4),
                    "two_seed_flip_p95": round(figures.flip_p95, 4),
                    "two_seed_rmse": round(figures.rmse, 5),
                    "mean": round(float(np.mean([r.image[mask, :3].mean() for r in renders])), 5),
                    "trace_seconds": [round(r.stats["seconds"]["trace"], 1) for r in renders],
                }
            ),
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
