"""Benchmark the UBO2014 interchange on a bake, run on purpose:

    python benchmarks/bench_interchange.py BAKE.usda[:/Material] ... [--out out/interchange] [--no-table]

Exports the bake with `usdbtf export --format ubo2014`'s defaults, imports the file back with
`usdbtf import`'s, and measures each step's wall time and peak memory (each in a process of its
own), the file's size and components, and the error of the round trip against the bake
(relative RMSE over 64 random (view, light) images). Prints one JSON object and writes the
table in docs/ECOSYSTEM.md between its markers (a row per bake), unless --no-table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from doc_table import write_marked  # benchmarks/, beside this script

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "ECOSYSTEM.md"
BEGIN = "<!-- interchange table: written by benchmarks/bench_interchange.py -->"
END = "<!-- end of the interchange table -->"
PAIRS = 64


def timed(*args: str) -> tuple[float, float, str]:
    """Run `usdbtf ARGS` in a process of its own: (wall seconds, its peak memory in GB, stdout)."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        p = subprocess.Popen([sys.executable, "-m", "usdbtf", *args], stdout=out, stderr=err)
        _, status, usage = os.wait4(p.pid, 0)
        seconds = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0), err.seek(0)
        if p.returncode != 0:
            raise SystemExit(f"usdbtf {' '.join(args)} failed: {err.read().strip()}")
        return seconds, usage.ru_maxrss / 2**20, out.read().strip()  # ru_maxrss in kB


def measure(bake: str, out: Path) -> dict:
    import usdbtf

    out.mkdir(parents=True, exist_ok=True)
    btf_file, imported = out / "export.btf", out / "imported.usda"
    export_s, export_gb, export_line = timed("export", bake, "--format", "ubo2014", "-o", str(btf_file))
    import_s, import_gb, _ = timed("import", str(btf_file), "-o", str(imported))
    original, back = usdbtf.open_btf(bake), usdbtf.open_btf(imported)
    n = len(original.directions)
    pairs = np.random.default_rng(0).integers(0, n, (PAIRS, 2))
    a = np.stack([original.image(int(o), int(i)) for o, i in pairs])
    b = np.stack([back.image(int(o), int(i)) for o, i in pairs])
    w, h = original.resolution
    return {
        "bake": bake,
        "texels": f"{w}x{h}",
        "directions": n,
        "export_s": round(export_s, 1),
        "export_peak_gb": round(export_gb, 2),
        "export": export_line,
        "file_mb": round(btf_file.stat().st_size / 1e6, 1),
        "import_s": round(import_s, 1),
        "import_peak_gb": round(import_gb, 2),
        "round_trip_relative_rmse": float(np.sqrt(((b - a) ** 2).mean() / (a**2).mean())),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bakes", nargs="+")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "interchange")
    ap.add_argument("--no-table", action="store_true")
    args = ap.parse_args()
    load = os.getloadavg()[0]  # another job on the cores shows here
    results = [measure(bake, args.out / str(k)) for k, bake in enumerate(args.bakes)]
    print(json.dumps(results, indent=1))
    if args.no_table:
        return 0
    rows = [
        BEGIN,
        "| BTF | export | components (R/G/B), truncation error | file | import | round trip: relative RMSE |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        line = r["export"]
        detail = line[line.index("components") : line.rindex(",")] if "components" in line else line
        rows.append(
            f"| {Path(r['bake'].split(':')[0]).name}: {r['texels']} texels, {r['directions']}x{r['directions']} "
            f"directions | {r['export_s']} s, {r['export_peak_gb']} GB peak | {detail} | {r['file_mb']} MB | "
            f"{r['import_s']} s, {r['import_peak_gb']} GB peak | {r['round_trip_relative_rmse']:.2%} |"
        )
    rows += [
        "",
        f"`python benchmarks/bench_interchange.py {' '.join(args.bakes)}` ({os.cpu_count()} cores, load average "
        f"{load:.1f} when it started, {os.getloadavg()[0]:.1f} when it ended: above 0.5 another job shared the cores).",
        END,
    ]
    write_marked(DOC, BEGIN, END, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
