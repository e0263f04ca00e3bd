"""How the compression looks at its settings: ratio, RMSE, RMSE relative to the BTF's RMS, and slice
FLIP (usdbtf.compress.quality) on small bakes, including a dark copy of a tile.

    python benchmarks/study_compression_quality.py [--tiles plane,colored_bumps,...]
                                                   [--settings "" "--beta 1 --max-rmse 0"]
                                                   [--resolution 32] [--directions 8x16] [--spp 6]
                                                   [--out DIR [--reuse]]
    python benchmarks/study_compression_quality.py --resolution 64 --directions 16x32 --bake-only [--out DIR]

Each tile is baked once (direct light, --spp N x N samples, by default the bake's own 6x6, raw
kept) and compressed again with each setting (`usdbtf compress`); --reuse takes the bakes already
in --out as they are. --bake-only reports each bake's own compression (the defaults) and keeps no
raw store, for sizes whose raw stores would not all fit on disk (64x64 texels at 16x32
directions: 12.9 GB each); its lines add the bake's time and peak memory. A tile named dark_NAME
is NAME with every material's diffuse colour, displayColor and colour texture times 0.1;
glossy_spheres is spheres with the paper's 0.3/0.7 diffuse/specular split. Prints one JSON line
per (tile, setting); docs/COMPRESSION.md quotes them. Until 2026-12-24 the bakes took 2x2
samples, whose aliasing the compressor stored as detail: the braid at 32x32 texels and 16x32
directions compresses to 1:25 at 2x2 and 1:42 at 6x6, at the same target and slice FLIP
(docs/COMPRESSION.md, "What limits the ratio").
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def write_tile(name: str, path: Path) -> Path:
    """The sample `name`, or a variant: dark_NAME (albedo x 0.1), glossy_spheres (the paper's 0.3
    diffuse / 0.7 specular spheres, Figure 13)."""
    from usdbtf.tools.samples import darkened, generate, spheres
    from usdbtf.usd.tile_writer import write_tile_stage

    if name == "glossy_spheres":
        spec = spheres(specular_heavy=True)
    elif name.startswith("dark_"):
        spec = darkened(generate(name[len("dark_") :]), 0.1)
    else:
        spec = generate(name)
    return write_tile_stage(path, spec)


def usdbtf(*args) -> dict:
    run = subprocess.run(
        [sys.executable, "-m", "usdbtf", *map(str, args), "--json", "--quiet"], capture_output=True, text=True
    )
    if run.returncode != 0:
        raise SystemExit(run.stderr)
    return json.loads(run.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiles", default="plane,dark_block,block,colored_bumps,spheres")
    parser.add_argument("--settings", nargs="+", default=[""], help="compress options, one string per setting")
    parser.add_argument("--resolution", type=int, default=32)
    parser.add_argument("--directions", default="8x16")
    parser.add_argument("--spp", type=int, default=6, help="N x N samples a texel (the bake's default)")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--reuse", action="store_true", help="compress the bakes already in --out again")
    parser.add_argument(
        "--bake-only", action="store_true", help="report the bakes' own compression at the defaults; keep no raw store"
    )
    args = parser.parse_args()
    if args.reuse and args.out is None:
        parser.error("--reuse needs --out")
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.out or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for name in args.tiles.split(","):
            out = folder / f"{name}_btf.usda"
            bake = ["--directions", args.directions, "--resolution", args.resolution, "--spp", args.spp]
            bake += ["--bounces", "0"]
            if args.bake_only:
                baked = usdbtf("bake", write_tile(name, folder / f"{name}.usda"), "-o", out, *bake)
                print(
                    json.dumps(
                        {
                            **figures(name, "defaults", baked["compression"]),
                            "bake_seconds": baked["seconds"],
                            "peak_memory_gb": round(baked["peak_memory_bytes"] / 1e9, 2),
                        }
                    ),
                    flush=True,
                )
                continue
            if not (args.reuse and out.exists()):
                usdbtf("bake", write_tile(name, folder / f"{name}.usda"), "-o", out, *bake, "--keep-raw")
            for options in args.settings:
                print(
                    json.dumps(figures(name, options or "defaults", usdbtf("compress", out, *shlex.split(options)))),
                    flush=True,
                )


def figures(name: str, setting: str, r: dict) -> dict:
    """One line of the study: a compression report's figures."""
    return {
        "tile": name,
        "settings": setting,
        "ratio": round(r["ratio"], 1),
        "rmse": round(r["rmse"], 4),
        "relative_rmse": round(r["relative_rmse"], 4),
        "slice_flip_mean": round(r["slice_flip"]["mean"], 4),
        "slice_flip_p95": round(r["slice_flip"]["p95"], 4),
        "target_met": r["target_met"],
        "rank_mean": round(r["ranks"]["mean"], 1),
        "seconds": r["seconds"],
    }


if __name__ == "__main__":
    main()
