"""A few views of the paper's braid bake, shaded as the bake shades them: the per-view figures of
docs/FARM.md without a 16-minute bake.

    python benchmarks/bench_paper_views.py [--triangles 200000] [--first-group 20] [--groups 3]
                                           [--link-views 5,100,260,400]

The braid sample at `triangles` triangles, 16x32 directions, 64x64 texels, 6x6 samples and 3
bounces (the paper's size). The precompute (every direction's hits and shadow map, the network)
runs once, then:

1. links: `link_view` alone on the views `link-views`, twice (the second timed): seconds and CPU
   seconds a view (its embree queries and compiled kernels use every core);
2. shading: `usdbtf.shade.run.shade` on `groups` view groups from `first-group` (10 views each at this
   size), writing a real raw store: wall seconds a view without the network's radiance (computed
   once per bake, reported apart), and the cores kept busy over the whole call (the network's
   radiance included).

Prints one JSON line. Everything goes to a temporary folder.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, default=200000)
    ap.add_argument("--first-group", type=int, default=20)
    ap.add_argument("--groups", type=int, default=3)
    ap.add_argument("--link-views", default="5,100,260,400")
    args = ap.parse_args()

    from usdbtf.core.settings import BakeSettings
    from usdbtf.core.trace import PeriodicTracer
    from usdbtf.formats.store import RawStoreWriter, plan_layout
    from usdbtf.precompute.hits import direction_rng, trace_direction
    from usdbtf.precompute.run import precompute
    from usdbtf.shade.direct import prepare_view
    from usdbtf.shade.indirect import link_view
    from usdbtf.shade.run import shade, view_rng
    from usdbtf.tools.samples import generate
    from usdbtf.usd.read import read_tile
    from usdbtf.usd.tile_writer import write_tile_stage

    settings = BakeSettings(resolution=(64, 64), spp=6, bounces=3)
    dirs = settings.directions.vectors
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / "braid.usda"
        write_tile_stage(stage, generate("braid", triangles=args.triangles, seed=0))
        scene = read_tile(str(stage))
        tracer = PeriodicTracer(scene)
        t = time.perf_counter()
        pre = precompute(scene, tracer, settings, Path(tmp) / "scratch")
        precompute_seconds = time.perf_counter() - t

        views = [int(v) for v in args.link_views.split(",")]
        prepared = []
        for o in views:
            hits, _ = trace_direction(tracer, pre.grid, dirs[o], direction_rng(settings.seed, o))
            prepared.append((o, prepare_view(scene, scene.face_normals(), hits.tri, hits.b1, hits.b2, dirs[o])))
        for timed in (False, True):  # the first pass compiles and warms up
            t, c = time.perf_counter(), cpu_seconds()
            for o, view in prepared:
                link_view(
                    tracer,
                    pre.network,
                    view,
                    dirs[o],
                    settings.links,
                    view_rng(settings, o),
                    settings.bounces,
                )
            link_wall, link_cpu = (time.perf_counter() - t) / len(views), (cpu_seconds() - c) / len(views)

        layout = plan_layout(64, 64, len(dirs), len(dirs))
        groups = list(range(args.first_group, args.first_group + args.groups))
        writer = RawStoreWriter(Path(tmp) / "raw", layout)
        t, c = time.perf_counter(), cpu_seconds()
        network_seconds = shade(scene, tracer, settings, pre, writer, groups, lambda g, r: None)
        wall, cpu = time.perf_counter() - t, cpu_seconds() - c
        shaded = sum(len(layout.view_range(g)) for g in groups)
    print(
        json.dumps(
            {
                "triangles": scene.triangle_count,
                "precompute_seconds": round(precompute_seconds, 1),
                "link_seconds_per_view": round(link_wall, 3),
                "link_cpu_seconds_per_view": round(link_cpu, 3),
                "views_shaded": shaded,
                "network_radiance_seconds": round(network_seconds, 1),
                "shade_seconds_per_view": round((wall - network_seconds) / shaded, 3),
                "cores_busy_in_shade": round(cpu / wall, 2),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
