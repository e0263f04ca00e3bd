"""What blending a BTF lookup's neighbours buys against picking one of them per lookup, at equal
samples and at equal time: the four grid views (each at the texel where it sees the point,
BtfLookups.view_lookups), the four texels around the point (texel_lookups) or the light
neighbours (light_lookups), the others at their defaults:

    python benchmarks/study_lookups.py BAKED_SCENE_btf.usda [--option view_lookups]
                                       [--resolution 256x144] [--spp 16]

BAKED_SCENE_btf.usda is a baked scene (`usdbtf bake sample_stages/scenes/cylinder_spheres.usda`).
Each way of the option renders the BTF twice (seeds 0 and 1; the BTF read and decoded once for all, BtfCache)
and prints one JSON line: the trace seconds of each seed, the noise (usdbtf.core.compare.
display_noise over the BTF-mapped pixels) and the two seeds' mean FLIP, and noise^2 x trace
seconds, the figure to compare (lower: less time for the same noise).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from usdbtf.core.compare import display_noise, flip_error
from usdbtf.core.settings import parse_resolution
from usdbtf.renderer.btf_eval import BtfLookups
from usdbtf.renderer.pipeline import BtfCache, render_scene
from usdbtf.usd.render_scene import read_render_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--option", choices=("view_lookups", "texel_lookups", "light_lookups"), default="view_lookups")
    ap.add_argument("--resolution", default="256x144")
    ap.add_argument("--spp", type=int, default=16)
    args = ap.parse_args()
    resolution = parse_resolution(args.resolution)
    scene = read_render_scene(args.scene)
    cache = BtfCache()
    ways = [BtfLookups(**{args.option: way}) for way in BtfLookups.CHOICES[args.option]]
    for lookups in ways:  # the BTF read once, each way's kernels compiled, before anything is timed
        render_scene(scene, resolution=(32, 18), spp=1, cache=cache, lookups=lookups)
    for lookups in ways:
        renders = [
            render_scene(scene, resolution=resolution, spp=args.spp, seed=seed, cache=cache, lookups=lookups)
            for seed in (0, 1)
        ]
        a, b = renders
        mask = np.maximum(a.btf_coverage, b.btf_coverage).max(axis=-1) > 0
        noise = display_noise(a.image, b.image, mask)
        trace = [r.stats["seconds"]["trace"] for r in renders]
        print(
            json.dumps(
                {
                    args.option: getattr(lookups, args.option),
                    "spp": args.spp,
                    "trace_seconds": [round(t, 3) for t in trace],
                    "noise_rmse": round(noise, 4),
                    "two_seed_flip_mean": round(float(flip_error(a.image[..., :3], b.image[..., :3])[mask].mean()), 4),
                    "noise_squared_x_seconds": round(noise**2 * float(np.mean(trace)), 5),
                }
            ),
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
