"""Bake benchmark (issues: foundation, interreflections).

By default a 100k-triangle brick tile at 16x32 directions, 64x64 texels, 6x6 samples per texel,
direct light with variance shadow maps (--bounces 0); --bounces 3 adds interreflections through
the network (or --gi pathtrace, brute force). Reports total time and its parts, peak memory,
primary rays per second, (hit point x light) evaluations per second, and the compression's
ratio, RMSE and time. Run on purpose:

    python benchmarks/bench_bake.py [--sample brick] [--triangles 100000] [--resolution 64] [--spp 6]
        [--bounces 0] [--gi network] [--network-points 65536] [--links 4] [--out DIR] [--shade-only]

The bake runs in a child process (the CLI) so that its peak memory is measured alone. --shade-only
stops before compression (the bake runs as its own only farm shard, `--shard 1/1`) and reports the
shading's parts (each timed on the thread that did it: they overlap) and the CPU time over the
wall time; with --bounces over 0 it bakes once more without interreflections, and reports the
wall time interreflections add to the shading, the network's construction included, over the
shading without them.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

from usdbtf.tools.samples import generate
from usdbtf.usd.tile_writer import write_tile_stage


def bake(args, stage: Path, out: Path, bounces: str) -> tuple[dict, float, int]:
    """Bake in a child process: (its --json summary, its CPU seconds, the children's peak RSS)."""
    cmd = [
        sys.executable,
        "-m",
        "usdbtf",
        "bake",
        str(stage),
        "-o",
        str(out),
        "--directions",
        args.directions,
        "--resolution",
        args.resolution,
        "--spp",
        str(args.spp),
        "--shadows",
        args.shadows,
        "--bounces",
        bounces,
        "--gi",
        args.gi,
        "--network-points",
        args.network_points,
        "--links",
        args.links,
        "--json",
        "--quiet",
    ]
    if args.shade_only:
        cmd += ["--shard", "1/1"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    run = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    if run.returncode != 0:
        sys.stderr.write(run.stderr)
        raise SystemExit(run.returncode)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return json.loads(run.stdout), cpu, after.ru_maxrss * 1024


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sample", default="brick", help="sample tile (usdbtf samples --list)")
    ap.add_argument("--triangles", type=int, default=100_000)
    ap.add_argument("--directions", default="16x32")
    ap.add_argument("--resolution", default="64")
    ap.add_argument("--spp", type=int, default=6)
    ap.add_argument("--shadows", default="vsm")
    ap.add_argument("--bounces", default="0")
    ap.add_argument("--gi", default="network")
    ap.add_argument("--network-points", default="65536")
    ap.add_argument("--links", default="4")
    ap.add_argument("--out", help="folder for the bake (default: a temporary folder, removed after)")
    ap.add_argument("--shade-only", action="store_true", help="stop before compression (--shard 1/1)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(dir=args.out) as work:
        work = Path(work)
        spec = generate(args.sample, triangles=args.triangles, seed=0)
        stage = write_tile_stage(work / "tile.usda", spec)
        summary, cpu, peak = bake(args, stage, work / "tile_btf.usda", args.bounces)
        direct_only = None
        if args.shade_only and args.bounces != "0":
            direct_only, _, _ = bake(args, stage, work / "direct_btf.usda", "0")
    if args.shade_only:
        seconds = summary["seconds"]
        report = {
            "sample": args.sample,
            "directions": args.directions,
            "resolution": args.resolution,
            "spp": args.spp,
            "shadows": args.shadows,
            "bounces": args.bounces,
            "gi": args.gi,
            "seconds": seconds,
            "cpu_seconds": round(cpu, 1),
            "cores_busy": round(cpu / max(seconds["total"], 1e-9), 2),
            "peak_memory_GB": round(peak / 1e9, 2),
            "cpus": os.cpu_count(),
        }
        if direct_only is not None:
            # What interreflections add to the shading's wall time (the network's construction, in
            # the precompute, counted with them), over the same bake's shading without them.
            shade_direct = direct_only["seconds"]["shade"]
            report["shade_without_interreflections"] = shade_direct
            report["interreflections_over_direct_light"] = round(
                (seconds["shade"] + seconds["network"] - shade_direct) / max(shade_direct, 1e-9), 2
            )
        print(json.dumps(report, indent=1))
        return 0
    result = {
        "sample": args.sample,
        "triangles": summary["triangles"],
        "directions": args.directions,
        "resolution": args.resolution,
        "spp": args.spp,
        "shadows": args.shadows,
        "bounces": args.bounces,
        "gi": args.gi,
        "network_points": summary["network_points"],
        "hit_links": summary["hit_links"],
        "seconds": summary["seconds"],
        "primary_rays": summary["primary_rays"],
        "primary_rays_per_second_M": round(summary["primary_rays_per_second"] / 1e6, 2),
        "evaluations": summary["evaluations"],
        "evaluations_per_second_M": round(summary["evaluations_per_second"] / 1e6, 1),
        "kernel_evaluations_per_second_M": round(summary["kernel_evaluations_per_second"] / 1e6, 1),
        "peak_memory_GB": round(peak / 1e9, 2),
        "raw_GB": round(summary["raw_bytes"] / 1e9, 2),
        "compression": {
            key: summary["compression"].get(key)
            for key in (
                "ratio",
                "payload_ratio",
                "rmse",
                "relative_rmse",
                "nmf_error",
                "target_met",
                "compressed_bytes",
                "seconds",
            )
        },
        "cpus": os.cpu_count(),
    }
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
