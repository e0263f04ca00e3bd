"""The interreflections' gathering kernel on one view's links, on random data.

    python benchmarks/bench_gather.py [--texels 256] [--spp 6] [--links 4] [--points 65536]
                                      [--lights 512] [--specular 0.0]

A view of `texels` texels with spp x spp samples each and `links` links per sample, linked to
random points of a network of `points` points whose radiance table holds `lights` lights (the
16x32 direction set: 512); `specular` is the share of links whose point has a specular lobe.
Reports the best of 5 runs in ms and in (link, light) terms per second. No tile or bake needed:
the kernel's time depends on the sizes only, not on the values.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from usdbtf.shade.indirect import NetworkShading, ViewLinks, shade_indirect


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--texels", type=int, default=256)
    ap.add_argument("--spp", type=int, default=6)
    ap.add_argument("--links", type=int, default=4)
    ap.add_argument("--points", type=int, default=65536)
    ap.add_argument("--lights", type=int, default=512)
    ap.add_argument("--specular", type=float, default=0.0)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    samples = args.spp * args.spp
    n_links = args.texels * samples * args.links
    f32 = lambda *shape: rng.random(shape, dtype=np.float32)  # noqa: E731
    unit = lambda n: (v := rng.normal(size=(n, 3))) / np.linalg.norm(v, axis=1, keepdims=True)  # noqa: E731
    shading = NetworkShading(
        table=f32(args.points, 4, args.lights),
        normal=unit(args.points).astype(np.float32),
        f0=np.full((args.points, 3), 0.04, np.float32),
        alpha2=np.full(args.points, 0.1, np.float32),
        lights=unit(args.lights).astype(np.float32),
    )
    specular = rng.random(n_links) < args.specular
    links = ViewLinks(
        rng.integers(0, args.points, n_links).astype(np.int32),
        f32(n_links, 3),
        f32(n_links, 3),
        f32(n_links, 3),
        unit(n_links).astype(np.float32),
        specular,
        n_links,
    )
    out = np.zeros((args.texels, args.lights, 3), np.float32)
    shade_indirect(links, shading, samples, out)  # compile or load the kernel
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        shade_indirect(links, shading, samples, out)
        best = min(best, time.perf_counter() - t)
    terms = n_links * args.lights
    print(
        json.dumps(
            {
                "links": n_links,
                "lights": args.lights,
                "points": args.points,
                "specular": args.specular,
                "ms": round(best * 1e3, 2),
                "terms_per_second_M": round(terms / best / 1e6, 1),
            },
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
