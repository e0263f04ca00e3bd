"""Direct-light kernel on one view: with shadow-map lookups, and with the lookups replaced by
given visibility (the BRDF loop alone), to show where the kernel's time goes; under each
--light-footprint (the lobe at each sample's stratum of the light's cell, or at the light).

    python benchmarks/bench_kernel.py [--triangles 100000] [--resolution 64] [--spp 6] [--view 300]

Precomputes the benchmark tile's 16x32 directions (about a minute), then times the kernel on one
view (best of 3 runs).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import LIGHT_FOOTPRINTS, BakeSettings
from usdbtf.core.trace import PeriodicTracer
from usdbtf.precompute.run import precompute
from usdbtf.shade.direct import light_strata, prepare_view, shade_view
from usdbtf.shade.run import map_frame
from usdbtf.tools.samples import generate
from usdbtf.usd.read import read_tile
from usdbtf.usd.tile_writer import write_tile_stage


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, default=100_000)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--spp", type=int, default=6)
    ap.add_argument("--view", type=int, default=300)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as work:
        stage = write_tile_stage(Path(work) / "brick.usda", generate("brick", triangles=args.triangles))
        scene = read_tile(str(stage))
        settings = BakeSettings(directions=grid_directions(16, 32), resolution=(args.resolution,) * 2, spp=args.spp)
        pre = precompute(scene, PeriodicTracer(scene), settings, Path(work) / "scratch")
        dirs = settings.directions.vectors
        o = args.view
        view = prepare_view(
            scene,
            scene.face_normals(),
            np.asarray(pre.hit_tri[o]),
            np.asarray(pre.hit_b1[o]),
            np.asarray(pre.hit_b2[o]),
            dirs[o],
        )
        frame = map_frame(pre.grid)
        evaluations = int(view.valid.sum()) * len(dirs)

        spp2 = pre.grid.samples_per_texel
        strata = {fp: light_strata(settings.directions, spp2, fp) for fp in LIGHT_FOOTPRINTS}

        def rate(footprint: str, **visibility_source) -> float:
            best = np.inf
            for _ in range(3):
                t = time.perf_counter()
                shade_view(view, dirs[o], dirs, spp2, frame, **visibility_source, strata=strata[footprint])
                best = min(best, time.perf_counter() - t)
            return round(evaluations / best / 1e6, 1)

        ones = np.ones((len(dirs), len(view.valid)), np.float32)
        result: dict = {"view": o, "evaluations": evaluations}
        for fp in LIGHT_FOOTPRINTS:  # the footprint's cost: the lobe at each sample's own direction
            result[f"{fp}_footprint"] = {
                "with_shadow_map_lookups_M_per_s": rate(fp, shadow_maps=pre.shadow_maps),
                "brdf_loop_alone_M_per_s": rate(fp, visibility=ones),
            }
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
