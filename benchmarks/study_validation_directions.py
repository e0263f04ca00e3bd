"""How much of a BTF's disagreement with its ground truth is the direction set: the floating
spheres tile on a flat quad, baked at 8x16 and at 16x32 directions (16x16 texels, direct light,
the raw BTF so that compression plays no part), lit by a sun on a grid direction of the 8x16 set
and by one between its directions. Prints one JSON line per (grid, light):

    python benchmarks/study_validation_directions.py [--work out/study_directions]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "study_directions")
    ap.add_argument("--spp", type=int, default=64)
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    import render_scenes as rs

    import usdbtf
    from usdbtf.core.compare import compare_images
    from usdbtf.core.directions import grid_directions
    from usdbtf.core.settings import BakeSettings
    from usdbtf.tools.render import render_result

    coarse = grid_directions(8, 16)
    view = coarse.vectors[2 * 16 + 4]  # 28 degrees from the normal
    lights = {
        "on the 8x16 grid": coarse.vectors[4 * 16 + 10],
        "between 8x16 directions": np.array([-0.5, -0.35, 0.57]) / np.linalg.norm([-0.5, -0.35, 0.57]),
    }
    for grid in ((8, 16), (16, 32)):
        bake = args.work / f"spheres_{grid[0]}x{grid[1]}_btf.usda"
        t = time.perf_counter()
        if not bake.exists():
            usdbtf.bake(
                str(ROOT / "sample_stages" / "spheres.usda"),
                bake,
                BakeSettings(directions=grid_directions(*grid), resolution=(16, 16), spp=2, bounces=0, keep_raw=True),
            )
        baked = time.perf_counter() - t
        size = usdbtf.open_btf(bake).record.tile_size[0]
        for name, light in lights.items():
            scene = rs.quad_scene(
                args.work / f"quad_{grid[0]}x{grid[1]}.usda", bake, 4 * size, view, light, span=2 * size
            )
            opts = {"resolution": (64, 64), "spp": args.spp, "bounces": 0}
            truth = render_result(scene, method="ground-truth", **opts)
            btf = render_result(scene, raw=True, **opts)
            c = compare_images(truth.image, btf.image, truth.btf_coverage[..., 0] > 0).mapped
            print(
                json.dumps(
                    {
                        "directions": f"{grid[0]}x{grid[1]}",
                        "light": name,
                        "bake_s": round(baked, 1),
                        "flip_mean": round(c.flip_mean, 4),
                        "flip_p95": round(c.flip_p95, 4),
                        "rmse": round(c.rmse, 4),
                    }
                ),
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
