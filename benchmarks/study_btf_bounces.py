"""How much the light importance buys the bounces off BTF surfaces (docs/RENDERING.md, "Bounces off
BTF surfaces", "Constant domes by a control variate"): a sample tile's BTF on a quad under a dome
of radiance 1, rendered by four estimators with the same seeds.

    python benchmarks/study_btf_bounces.py [--tiles plane,spheres] [--spp 16] [--seeds 4]

- "earlier": cosine bounces, light samples only (brdf_sampling="cosine");
- "mis-cosine": cosine bounces weighed against the dome's light samples (MIS), the table unused;
- "mis-importance": bounces drawn from the BTF's light importance, MIS;
- "control-variate": the dome by its control variate, bounces from the light importance (the
  default; it reads the BTF with the lights blended, the others keep shadows, so on a tile with
  shadows their means differ by what the two interpolants do).
The first three take the dome by light samples and bounces (dome_control=False).

Each tile is baked once (16x16 texels, 8x16 directions, 2x2 samples, direct light) into
out/study_btf_bounces/; 48x48 pixels, 1 bounce. Prints one JSON line per tile and estimator: the
image mean with its standard error over the seeds, and the relative noise of one seed (the RMS
difference of seeds 0 and 1 over sqrt 2, over the image's RMS).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

ESTIMATORS = ("earlier", "mis-cosine", "mis-importance", "control-variate")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", default="plane,spheres")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "study_btf_bounces")
    args = ap.parse_args()

    import render_scenes as rs

    import usdbtf
    from usdbtf.core.compress_settings import CompressSettings
    from usdbtf.core.directions import grid_directions
    from usdbtf.core.settings import BakeSettings
    from usdbtf.renderer import btf_eval
    from usdbtf.renderer.pipeline import render_scene
    from usdbtf.usd.render_scene import read_render_scene

    args.work.mkdir(parents=True, exist_ok=True)
    with_table = btf_eval.BtfSampler.__init__

    def without_table(self, *a, **k):  # "mis-cosine": the same renderer with the table dropped
        with_table(self, *a, **k)
        self.importance = None

    for tile in args.tiles.split(","):
        bake = args.work / f"{tile}_btf.usda"
        if not bake.exists():
            # the white plane losslessly, so that its BTF is cos theta_i and its furnace value 1
            compress = CompressSettings(beta=1.0, max_rmse=0.0) if tile == "plane" else CompressSettings()
            settings = BakeSettings(directions=grid_directions(8, 16), resolution=(16, 16), spp=2, bounces=0)
            usdbtf.bake(str(ROOT / "sample_stages" / f"{tile}.usda"), bake, settings, compress=compress)
        size = 3 * usdbtf.open_btf(bake).record.tile_size[0]
        view = np.array([0.5, 0.2, 0.8])
        scene = read_render_scene(str(rs.quad_scene(args.work / f"{tile}_dome.usda", str(bake), size, view, dome=1.0)))
        for estimator in ESTIMATORS:
            btf_eval.BtfSampler.__init__ = without_table if estimator == "mis-cosine" else with_table
            sampling = "cosine" if estimator == "earlier" else "mis"
            images = np.stack(
                [
                    render_scene(
                        scene,
                        resolution=(48, 48),
                        spp=args.spp,
                        seed=s,
                        bounces=1,
                        brdf_sampling=sampling,
                        dome_control=estimator == "control-variate",
                    ).image[..., :3]
                    for s in range(args.seeds)
                ]
            )
            means = images.mean(axis=(1, 2, 3))
            mean = images.mean(axis=0)
            noise = np.sqrt(((images[0] - images[1]) ** 2).mean() / 2) / np.sqrt((mean**2).mean())
            row = {
                "tile": tile,
                "estimator": estimator,
                "spp": args.spp,
                "mean": round(float(means.mean()), 5),
                "standard_error": round(float(means.std(ddof=1) / np.sqrt(len(means))), 5),
                "relative_noise_a_seed": round(float(noise), 4),
            }
            print(json.dumps(row), flush=True)
        btf_eval.BtfSampler.__init__ = with_table


if __name__ == "__main__":
    main()
