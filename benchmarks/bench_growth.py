"""How a bake's time, memory and disk grow with its texels and directions, and what that predicts
for sizes this machine cannot hold (docs/FARM.md).

    python benchmarks/bench_growth.py [--tile ceiling] [--triangles 900000]
                                      [--sizes 16x16@16x32,16x16@20x40,32x32@16x32,64x64@16x32]
                                      [--spp 2] [--bounces 0] [--target 128x128@20x40]
                                      [--bake-options "--raw-dtype float16"] [--out DIR]

Each size (texels@directions) is one in-process bake at the defaults of compression, run as its
own process: its wall time and the bake's split, its peak resident memory (the child's own
maximum, from wait4) and the peak disk of its output folder and work area (polled every second).
Then each figure's growth is measured as exponents of texels and of pairs (pairs = directions^2),
each between the two largest sizes that vary only it (where fixed costs weigh least), and the
largest bake is extrapolated with them to --target (and to 128x128 texels at 16x32 directions),
beside the raw store's exact size there. Prints one JSON line per bake and one per prediction.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np


def parse_size(text: str) -> tuple[int, int, int, int]:
    """'64x64@16x32' -> (64, 64, 16, 32)."""
    texels, directions = text.split("@")
    w, h = (int(x) for x in texels.split("x"))
    a, b = (int(x) for x in directions.split("x"))
    return w, h, a, b


def folder_bytes(paths: list[Path]) -> int:
    total = 0
    for root in paths:
        if root.is_file():
            total += root.stat().st_size
        for dirpath, _, files in os.walk(root):
            for f in files:
                try:
                    total += os.lstat(os.path.join(dirpath, f)).st_size
                except OSError:
                    pass  # removed while counted
    return total


def bake(stage: Path, out: Path, size: str, spp: str, bounces: str, options: list[str]) -> dict:
    """One bake in its own process: the bake's summary, wall seconds, peak RSS and peak disk."""
    w, h, a, b = parse_size(size)
    shutil.rmtree(out.with_suffix(".btf"), ignore_errors=True)
    watched = [out.with_suffix(".btf"), out.parent / f".{out.stem}.btf.work"]
    peak_disk, done = [0], threading.Event()

    def watch():
        while not done.wait(1.0):
            peak_disk[0] = max(peak_disk[0], folder_bytes([p for p in watched if p.exists()]))

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    started = time.perf_counter()
    # stdout and stderr to files, not pipes: wait4 does not drain a pipe, and a full one would stall the bake
    with open(out.with_suffix(".json"), "w") as summary_file, open(out.with_suffix(".err"), "w") as errors:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "usdbtf",
                "bake",
                stage,
                "-o",
                out,
                "--resolution",
                f"{w}x{h}",
                "--directions",
                f"{a}x{b}",
                "--spp",
                spp,
                "--bounces",
                bounces,
                "--json",
                "--quiet",
                *options,
            ],
            stdout=summary_file,
            stderr=errors,
        )
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - started
    done.set()
    watcher.join()
    if status != 0:
        raise SystemExit(f"{size}: the bake failed: {out.with_suffix('.err').read_text()}")
    summary = json.loads(out.with_suffix(".json").read_text())
    published = folder_bytes([out.with_suffix(".btf")])
    return {
        "size": size,
        "texels": w * h,
        "directions": a * b,
        "wall_seconds": round(wall, 1),
        "seconds": summary["seconds"],
        "peak_rss_gb": round(usage.ru_maxrss * 1024 / 2**30, 2),
        "peak_disk_gb": round(max(peak_disk[0], published) / 2**30, 2),
        "published_mb": round(published / 2**20, 1),
        "ratio": round(summary["compression"]["ratio"], 1),
    }


def growth(rows: list[dict], key, along: str, fixed: str) -> float:
    """The exponent of key's growth along `along` ("texels" or "pairs"), measured between the two
    rows largest in it that share `fixed`: the largest sizes, where fixed costs weigh least."""
    best = None
    for i, r in enumerate(rows):
        for q in rows[i + 1 :]:
            if r[fixed] == q[fixed] and r[along] != q[along]:
                lo, hi = sorted((r, q), key=lambda x: x[along])
                if best is None or (hi[along], lo[along]) > (best[1][along], best[0][along]):
                    best = (lo, hi)
    if best is None:
        return 1.0  # no two sizes vary it: assume proportional
    lo, hi = best
    return float(np.log(max(key(hi), 1e-9) / max(key(lo), 1e-9)) / np.log(hi[along] / lo[along]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tile", default="ceiling")
    parser.add_argument("--triangles", type=int, default=900000)
    parser.add_argument("--sizes", default="16x16@16x32,16x16@20x40,32x32@16x32,64x64@16x32")
    parser.add_argument("--spp", default="2")
    parser.add_argument("--bounces", default="0")
    parser.add_argument("--target", default="128x128@20x40")
    parser.add_argument("--bake-options", default="", help='more bake options, e.g. "--raw-dtype float16"')
    parser.add_argument("--out", type=Path, default=Path("/tmp/usdbtf_bench_growth"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    stage = args.out / f"{args.tile}.usda"
    subprocess.run(
        [sys.executable, "-m", "usdbtf", "samples", args.tile, "--triangles", str(args.triangles), "-o", stage],
        check=True,
        capture_output=True,
    )
    rows = []
    for size in args.sizes.split(","):
        rows.append(
            bake(
                stage,
                args.out / f"{args.tile}_{size.replace('@', '_')}_btf.usda",
                size,
                args.spp,
                args.bounces,
                shlex.split(args.bake_options),
            )
        )
        print(
            json.dumps(
                {"tile": args.tile, "spp": args.spp, "bounces": args.bounces, "options": args.bake_options, **rows[-1]}
            ),
            flush=True,
        )
    for line in predictions(rows, [args.target, "128x128@16x32"]):
        print(json.dumps(line))


def predictions(rows: list[dict], targets: list[str]) -> list[dict]:
    """The largest bake of rows extrapolated to each target size with the measured exponents."""
    for r in rows:
        r["pairs"] = r["directions"] ** 2
    figures = {
        "wall_seconds": lambda r: r["wall_seconds"],
        "peak_rss_gb": lambda r: r["peak_rss_gb"],
        "peak_disk_gb": lambda r: r["peak_disk_gb"],
        "shade_seconds": lambda r: r["seconds"].get("shade", 0.0),
        "compress_seconds": lambda r: r["seconds"].get("compress", 0.0),
    }
    # Nothing a bake holds shrinks as it grows: a falling figure (the peak memory, bounded by the
    # compressor's blocks rather than by the texels) is taken as flat, not extrapolated downwards.
    exponents = {
        name: (max(growth(rows, key, "texels", "pairs"), 0.0), max(growth(rows, key, "pairs", "texels"), 0.0))
        for name, key in figures.items()
    }
    reference = max(rows, key=lambda r: (r["texels"] * r["pairs"], r["texels"]))
    out = []
    for target in dict.fromkeys(targets):
        w, h, a, b = parse_size(target)
        texels, pairs = w * h, (a * b) ** 2
        prediction = {
            name: round(
                key(reference)
                * (texels / reference["texels"]) ** exponents[name][0]
                * (pairs / reference["pairs"]) ** exponents[name][1],
                2,
            )
            for name, key in figures.items()
        }
        out.append(
            {
                "predicted": target,
                "from": reference["size"],
                **prediction,
                "raw_store_gb_float32": round(texels * pairs * 3 * 4 / 2**30, 1),
                "exponents_texels_pairs": {n: [round(x, 2) for x in e] for n, e in exponents.items()},
            }
        )
    return out


if __name__ == "__main__":
    main()
