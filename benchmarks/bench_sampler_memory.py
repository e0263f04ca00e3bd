"""What the renderer's BTF sampler costs on one bake: its peak memory, the time to build it, and
its lookups from the coefficients (docs/RENDERING.md).

    python benchmarks/bench_sampler_memory.py LAYER [--lookups 100000] [--save OUT.npy]

LAYER is a bake's output layer (a paper-size one: `python benchmarks/bench_scale.py --workers 1`
leaves /tmp/usdbtf_bench_scale/braid_w1_btf.usda). Peak memory is the process's ru_maxrss, so run
it on its own. --save writes the looked-up values, to compare two versions of the sampler.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
from bench_render import random_lookups  # the same lookups as its lookup costs

from usdbtf.renderer.btf_eval import BtfSampler
from usdbtf.usd.bake_layer import open_btf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("layer")
    ap.add_argument("--lookups", type=int, default=100_000)
    ap.add_argument("--save", help="write the looked-up values (N, 3) to this .npy")
    args = ap.parse_args()
    btf = open_btf(args.layer)
    started = time.perf_counter()
    sampler = BtfSampler(btf, table_budget=0)  # from the coefficients, as at the paper's size
    built = time.perf_counter() - started
    n = args.lookups
    fu, fv, wo, wi, xi = random_lookups(n)
    sampler(fu[:10], fv[:10], wo[:10], wi[:10], xi[:10])  # compile
    started = time.perf_counter()
    values = sampler(fu, fv, wo, wi, xi)
    looked = time.perf_counter() - started
    if args.save:
        np.save(args.save, values)
    print(
        json.dumps(
            {
                "held_gib": round(sampler.nbytes / 2**30, 2),
                "build_seconds": round(built, 1),
                "lookup_us": round(looked / n * 1e6, 2),
                "peak_rss_gib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2),
            }
        )
    )


if __name__ == "__main__":
    main()
