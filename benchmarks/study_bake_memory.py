"""Peak memory of each phase of a bake, measured against usdbtf.pipeline.budget's estimate.

    python benchmarks/study_bake_memory.py [--stage sample_stages/brick.usda] [--configs RES:DIRS:SPP:BOUNCES ...]

Runs each bake in a fresh process with a thread sampling the resident set every 20 ms, and prints
per phase (precompute, shade, compress) the measured peak above the process's size once the tile
is read (usdbtf, USD and numpy loaded), beside the estimate's figure for that phase.
docs/BAKING.md#memory-and-disk quotes its output.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def resident_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def measure(stage: str, res: int, dirs: str, spp: int, bounces: int) -> dict:
    import usdbtf
    from usdbtf.core.compress_settings import CompressSettings
    from usdbtf.core.directions import parse_directions
    from usdbtf.core.settings import BakeSettings
    from usdbtf.pipeline.budget import bake_footprint
    from usdbtf.usd.read import read_tile

    settings = BakeSettings(directions=parse_directions(dirs), resolution=(res, res), spp=spp, bounces=bounces)
    scene = read_tile(stage)
    estimate = bake_footprint(settings, scene.triangle_count, compress=CompressSettings())
    phase, peaks, stop = ["setup"], {}, threading.Event()
    base = resident_bytes()

    def sample():
        while not stop.is_set():
            peaks[phase[0]] = max(peaks.get(phase[0], 0), resident_bytes() - base)
            time.sleep(0.02)

    def progress(stage_name, done, total):
        phase[0] = stage_name

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    with tempfile.TemporaryDirectory() as folder:
        t = time.perf_counter()
        usdbtf.bake(stage, Path(folder) / "o.usda", settings, progress=progress)
        seconds = time.perf_counter() - t
    stop.set()
    thread.join()
    return {
        "config": f"{res}:{dirs}:{spp}:{bounces}",
        "seconds": round(seconds, 1),
        "measured_gb": {k: round(v / 1e9, 3) for k, v in peaks.items()},
        "estimate_gb": {k: round(estimate.phase_bytes(k) / 1e9, 3) for k in estimate.phases},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stage", default=str(ROOT / "sample_stages" / "brick.usda"))
    parser.add_argument(
        "--configs", nargs="+", default=["32:8x16:4:0", "64:8x16:6:0", "32:16x32:4:0", "64:8x16:12:0", "32:8x16:4:1"]
    )
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # run one config here
    args = parser.parse_args()
    if args.one:
        res, dirs, spp, bounces = args.configs[0].split(":")
        print(json.dumps(measure(args.stage, int(res), dirs, int(spp), int(bounces))), flush=True)
        return
    for config in args.configs:
        subprocess.run([sys.executable, __file__, "--stage", args.stage, "--configs", config, "--one"], check=True)


if __name__ == "__main__":
    main()
