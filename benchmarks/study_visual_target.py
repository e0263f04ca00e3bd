"""The visual target against the RMSE target it replaced as the default (docs/COMPRESSION.md,
"The visual target"): each kept raw store compressed at --max-relative-rmse 0.008 and at the
visual default, published as a bake publishes, and the table written into COMPRESSION.md.

    python benchmarks/study_visual_target.py BAKE.usda [BAKE.usda ...] [--no-write]

Each BAKE must have been made with --keep-raw (for example `usdbtf bake sample_stages/braid.usda
-o B.usda --directions 16x32 --resolution 32 --bounces 0 --keep-raw`); the bakes are left as
they were.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from doc_table import write_marked  # benchmarks/, beside this script

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "COMPRESSION.md"
BEGIN = "<!-- visual target table: written by benchmarks/study_visual_target.py -->"
END = "<!-- end of the visual target table -->"


def measure(bake: str) -> dict:
    from usdbtf.core.compress_settings import DEFAULT_MAX_RELATIVE_RMSE, CompressSettings
    from usdbtf.pipeline.recompress import rate_distortion

    points = [
        ("rmse", CompressSettings(max_relative_rmse=DEFAULT_MAX_RELATIVE_RMSE)),
        ("visual", CompressSettings()),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        rmse, visual = rate_distortion(bake, Path(tmp) / "rd.png", points)
    return {"bake": bake, "rmse": rmse, "visual": visual}


def table(results: list[dict], load: float, argv: list[str]) -> list[str]:
    rows = [
        BEGIN,
        "| bake | RMSE target 0.8 %: ratio, slice FLIP mean / p95 | visual target: ratio, slice FLIP mean / p95 "
        "| its search: FLIP mean / p95, exposure, passes | normalised RMSE | ratio gained | step search (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        a, b = r["rmse"], r["visual"]
        search = b["visual_search"] or {}
        found = (
            f"{search['mean']:.4f} / {search['p95']:.4f}, x{search['exposure']:.2f}, {search['passes']}"
            if search
            else "exact (no step)"
        )
        rows.append(
            f"| {Path(r['bake']).name} | 1:{a['ratio']:.1f}, {a['flip_mean']:.4f} / {a['flip_p95']:.4f} "
            f"| **1:{b['ratio']:.1f}**, {b['flip_mean']:.4f} / {b['flip_p95']:.4f} | {found} "
            f"| {a['normalised_rmse']:.2%} -> {b['normalised_rmse']:.2%} | **{b['ratio'] / a['ratio']:.2f}x** "
            f"| {a['step_seconds']:.1f} -> {b['step_seconds']:.1f} |"
        )
    rows += [
        "",
        f"`python benchmarks/study_visual_target.py {' '.join(argv)}` ({os.cpu_count()} cores, load average "
        f"{load:.1f} when it started, {os.getloadavg()[0]:.1f} when it ended: above 0.5 another job shared the "
        "cores; the step search's seconds are the RMSE target's exact bisection against the visual search).",
        END,
    ]
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bakes", nargs="+", help="bake layers made with --keep-raw")
    ap.add_argument("--no-write", action="store_true", help="print the table, leave COMPRESSION.md")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    results = [measure(b) for b in args.bakes]
    rows = table(results, load, args.bakes)
    print("\n".join(rows))
    if not args.no_write:
        write_marked(DOC, BEGIN, END, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
