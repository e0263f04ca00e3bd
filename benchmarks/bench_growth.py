"""How a bake's time, memory and disk grow with its texels and directions, and what that predicts
for sizes this machine cannot hold (docs/FARM.md).

    python benchmarks/bench_growth.py [--tile ceiling] [--triangles 900000]
                                      [--sizes 16x16@16x32,16x16@20x40,32x32@16x32,64x64@16x32]
                                      [--spp 2] [--bounces 0] [--target 128x128@20x40] [--out DIR]

Each size (texels@directions) is one in-process bake at the defaults of compression, run as its
own process: its wall time and the bake's split, its peak resident memory (the child's own
maximum, from wait4) and the peak disk of its output folder and work area (polled every second).
Then each figure is fitted as c * texels^a * pairs^b, pairs = directions^2 (least squares in
logs, over the sizes that vary each), and the fit is evaluated at --target (and at 128x128 texels
at 16x32 directions) beside the raw store's exact size there. Prints one JSON line per bake and
one per prediction.
"""

from __future__ import annotations

import argparse
import json
import os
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


def bake(stage: Path, out: Path, size: str, spp: str, bounces: str) -> dict:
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
    with open(out.with_suffix(".json"), "w") as summary_file:
        proc = subprocess.Popen([sys.executable, "-m", "usdbtf", "bake", stage, "-o", out, "--resolution", f"{w}x{h}",
                                 "--directions", f"{a}x{b}", "--spp", spp, "--bounces", bounces, "--json", "--quiet"],
                                stdout=summary_file, stderr=subprocess.PIPE)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - started
    done.set()
    watcher.join()
    if status != 0:
        raise SystemExit(f"{size}: the bake failed: {proc.stderr.read().decode()}")
    summary = json.loads(out.with_suffix(".json").read_text())
    return {"size": size, "texels": w * h, "directions": a * b, "wall_seconds": round(wall, 1),
            "seconds": summary["seconds"], "peak_rss_gb": round(usage.ru_maxrss * 1024 / 2**30, 2),
            "peak_disk_gb": round(max(peak_disk[0], folder_bytes([out.with_suffix(".btf")])) / 2**30, 2),
            "published_mb": round(folder_bytes([out.with_suffix(".btf")]) / 2**20, 1),
            "ratio": round(summary["compression"]["ratio"], 1)}


def fit(rows: list[dict], key) -> tuple[float, float, float]:
    """(log c, a, b) of key(row) ~ c * texels^a * pairs^b; an exponent that no two rows vary is 1."""
    x = np.array([[1.0, np.log(r["texels"]), np.log(float(r["directions"]) ** 2)] for r in rows])
    y = np.log([max(key(r), 1e-9) for r in rows])
    free = [0] + [j for j in (1, 2) if np.ptp(x[:, j]) > 0]
    fixed = np.ones(3)
    fixed[free] = 0.0
    coef = np.linalg.lstsq(x[:, free], y - x @ fixed, rcond=None)[0]
    out = fixed.copy()
    out[free] = coef
    return float(out[0]), float(out[1]), float(out[2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tile", default="ceiling")
    parser.add_argument("--triangles", type=int, default=900000)
    parser.add_argument("--sizes", default="16x16@16x32,16x16@20x40,32x32@16x32,64x64@16x32")
    parser.add_argument("--spp", default="2")
    parser.add_argument("--bounces", default="0")
    parser.add_argument("--target", default="128x128@20x40")
    parser.add_argument("--out", type=Path, default=Path("/tmp/usdbtf_bench_growth"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    stage = args.out / f"{args.tile}.usda"
    subprocess.run([sys.executable, "-m", "usdbtf", "samples", args.tile, "--triangles", str(args.triangles),
                    "-o", stage], check=True, capture_output=True)
    rows = []
    for size in args.sizes.split(","):
        rows.append(bake(stage, args.out / f"{args.tile}_{size.replace('@', '_')}_btf.usda", size, args.spp,
                         args.bounces))
        print(json.dumps({"tile": args.tile, "spp": args.spp, "bounces": args.bounces, **rows[-1]}), flush=True)
    figures = {"wall_seconds": lambda r: r["wall_seconds"], "peak_rss_gb": lambda r: r["peak_rss_gb"],
               "peak_disk_gb": lambda r: r["peak_disk_gb"],
               "shade_seconds": lambda r: r["seconds"].get("shade", 0.0),
               "compress_seconds": lambda r: r["seconds"].get("compress", 0.0)}
    fits = {name: fit(rows, key) for name, key in figures.items()}
    for target in dict.fromkeys([args.target, "128x128@16x32"]):
        w, h, a, b = parse_size(target)
        texels, pairs = w * h, float(a * b) ** 2
        prediction = {name: round(float(np.exp(c) * texels ** ea * pairs ** eb), 2) for name, (c, ea, eb) in fits.items()}
        print(json.dumps({"predicted": target, **prediction,
                          "raw_store_gb_float32": round(texels * pairs * 3 * 4 / 2**30, 1),
                          "exponents": {name: [round(ea, 2), round(eb, 2)] for name, (_, ea, eb) in fits.items()}}))


if __name__ == "__main__":
    main()
