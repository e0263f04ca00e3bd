"""Scale-out: one bake in-process and with --workers N, its time, peak memory and the serial
fraction that limits the speed-up (docs/FARM.md).

    python benchmarks/bench_scale.py [--tile braid] [--triangles 200000] [--directions 16x32]
                                     [--resolution 64] [--spp 6] [--bounces 3] [--workers 1,2,4]
                                     [--out DIR]

The defaults are the paper's braid (200,000 triangles, 16x32 directions, 64x64 texels, 6x6
samples, 3 bounces), compressed at the defaults. Workers 1 is the in-process bake; N > 1 a Dask
LocalCluster of N processes on this machine (more workers than cores is simulated scaling, and
says so). Prints one JSON line per run: seconds (total, and the bake's own split), the peak
resident memory of the largest process (the bake or a worker), the disk the output took, and
whether its textures are the in-process bake's bytes; then the serial fraction f of Amdahl's law
from each run's speed-up S on N workers, f = (N / S - 1) / (N - 1); and, from the in-process run's
phases, the serial fraction across machines (the phases that do not divide among them: the read,
the precompute every shard repeats, and the merge's step search, stored arrays and slice FLIP) with
Amdahl's bound on 2, 4 and 8 machines. That bound is computed, not measured on several machines.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

# The compression's phases (its report's seconds) that run in the merge only: the rest of it
# (moments, cores, error, the coefficient pages) runs as tasks on the workers (docs/FARM.md).
MERGE_ONLY_COMPRESSION = ("step", "write", "slice_flip")


def digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode() + p.read_bytes())
    return h.hexdigest()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tile", default="braid")
    parser.add_argument("--triangles", type=int, default=200000)
    parser.add_argument("--directions", default="16x32")
    parser.add_argument("--resolution", default="64")
    parser.add_argument("--spp", default="6")
    parser.add_argument("--bounces", default="3")
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--out", type=Path, default=Path("/tmp/usdbtf_bench_scale"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    usdbtf = [sys.executable, "-m", "usdbtf"]
    stage = args.out / f"{args.tile}.usda"
    subprocess.run(
        [*usdbtf, "samples", args.tile, "--triangles", str(args.triangles), "-o", stage],
        check=True,
        capture_output=True,
    )
    options = [
        "--directions",
        args.directions,
        "--resolution",
        args.resolution,
        "--spp",
        args.spp,
        "--bounces",
        args.bounces,
        "--json",
        "--quiet",
    ]
    times, reference = {}, None
    for n in [int(x) for x in args.workers.split(",")]:
        out = args.out / f"{args.tile}_w{n}_btf.usda"
        shutil.rmtree(out.with_suffix(".btf"), ignore_errors=True)
        started = time.perf_counter()
        run = subprocess.run(
            [*usdbtf, "bake", stage, "-o", out, *options, *(["--workers", str(n)] if n > 1 else [])],
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - started
        if run.returncode != 0:
            raise SystemExit(run.stderr)
        summary = json.loads(run.stdout)
        data = out.with_suffix(".btf")
        textures = digest(data)
        reference = reference or textures
        times[n] = wall
        if n == 1:
            serial = (
                summary["seconds"]["read"]
                + summary["seconds"]["precompute"]
                + sum(summary["compression"]["seconds"].get(k, 0.0) for k in MERGE_ONLY_COMPRESSION)
            )
            f = serial / summary["seconds"]["total"]
            across = {
                "serial_seconds": round(serial, 1),
                "serial_fraction": round(f, 3),
                "amdahl_bound": {m: round(1 / (f + (1 - f) / m), 2) for m in (2, 4, 8)},
                "amdahl_limit": round(1 / f, 1) if f > 0 else None,
            }
        # the largest resident set among this script's finished children (the bake, its workers)
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
        print(
            json.dumps(
                {
                    "tile": args.tile,
                    "triangles": summary["triangles"],
                    "directions": args.directions,
                    "resolution": args.resolution,
                    "spp": args.spp,
                    "bounces": args.bounces,
                    "workers": n,
                    "cores": os.cpu_count(),
                    "simulated": n > (os.cpu_count() or 1),
                    "wall_seconds": round(wall, 1),
                    "seconds": summary["seconds"],
                    "peak_rss_gb_so_far": round(peak / 2**30, 2),
                    "disk_mb": round(sum(p.stat().st_size for p in data.rglob("*") if p.is_file()) / 2**20, 1),
                    "ratio": round(summary["compression"]["ratio"], 1),
                    "same_bytes_as_first": textures == reference,
                }
            ),
            flush=True,
        )
    if 1 in times:
        print(json.dumps({"across_machines_from_phases": across}))
        for n, t in times.items():
            if n > 1:
                speedup = times[1] / t
                print(
                    json.dumps(
                        {
                            "workers": n,
                            "speedup": round(speedup, 2),
                            "serial_fraction": round((n / speedup - 1) / (n - 1), 3),
                        }
                    )
                )


if __name__ == "__main__":
    main()
