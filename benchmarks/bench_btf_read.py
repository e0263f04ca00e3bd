"""What a published BTF costs to read through the public API (usdbtf.open_btf), as a user's script
reads it: opening the compressed form (its textures decoded), an image, and BTF.eval per value.

    python benchmarks/bench_btf_read.py OUT.usda [--values 200] [--seed 0]

BTF.eval blends 4 texels x 4 views x 4 lights a value; the points are random tile positions and
random directions of the upper hemisphere (theta under 84 degrees). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def hemisphere(rng: np.random.Generator, n: int) -> np.ndarray:
    z = 0.1 + 0.9 * rng.random(n)
    phi = 2 * np.pi * rng.random(n)
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bake", type=Path)
    parser.add_argument("--values", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import usdbtf

    btf = usdbtf.open_btf(args.bake)
    row = {"bake": str(args.bake), "texels": list(btf.resolution), "directions": len(btf.directions)}
    t = time.perf_counter()
    compressed = btf.compressed
    row["open_seconds"] = round(time.perf_counter() - t, 2)
    row["encoding"] = compressed.encoding
    t = time.perf_counter()
    btf.image(3, 7)
    row["image_seconds"] = round(time.perf_counter() - t, 3)
    rng = np.random.default_rng(args.seed)
    n = args.values
    u, v, wo, wi = rng.random(n), rng.random(n), hemisphere(rng, n), hemisphere(rng, n)
    t = time.perf_counter()
    btf.eval(u[:1], v[:1], wo[:1], wi[:1])  # compiles the kernels (cached after the first run)
    row["first_eval_seconds"] = round(time.perf_counter() - t, 2)
    t = time.perf_counter()
    values = btf.eval(u, v, wo, wi)
    row["eval_ms_a_value"] = round((time.perf_counter() - t) / n * 1e3, 3)
    row["eval_mean"] = float(values.mean())
    print(json.dumps(row))


if __name__ == "__main__":
    main()
