"""Compression benchmark (issue: compression).

1. Sample tiles: each bundled sample stage baked at 16x32 directions, 64x64 texels (the bake's
   default; --resolution), 3x3 samples, direct light, raw store kept; compressed with the defaults
   and at a high-quality setting. Reports ratio, RMSE, ranks and time per tile.
2. Big: a 64x64-texel raw store at 16x32 = 512 x 512 directions (12.9 GB) made from one of those
   bakes (brick): 2x2 copies, each rolled, mirrored and tinted differently; compressed with the
   defaults in a child process, which reports time and peak memory (RSS).

    python benchmarks/bench_compress.py [--bakes DIR] [--tiles brick,leather,...] [--settings default,high]
                                        [--resolution N] [--no-big] [--out DIR]

--bakes reuses bakes named DIR/NAME_Npx_btf.usda (made with --keep-raw) and bakes the missing ones
there; --out is where bakes and the big store go (default: a temporary folder, removed after). A
tile's bake that the benchmark made is removed once measured (one at 64x64 texels is 12.9 GB); the
big store needs ~30 GB.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
TILES = ["brick", "ceiling", "braid", "colored_bumps", "leather", "spheres"]
SETTINGS = {
    "default": [],
    "old": ["--max-rmse", "0.05", "--beta", "0.75"],
    "high": ["--beta", "0.95", "--max-rmse", "0.02"],
}


def usdbtf(*args, quiet=True) -> dict:
    run = subprocess.run(
        [sys.executable, "-m", "usdbtf", *map(str, args), "--json", *(["--quiet"] if quiet else [])],
        capture_output=True,
        text=True,
    )
    if run.returncode != 0:
        raise SystemExit(run.stderr)
    return json.loads(run.stdout)


def bake(name: str, folder: Path, resolution: int) -> tuple[Path, bool]:
    """(the bake layer, whether it was made now rather than found in folder)."""
    out = folder / f"{name}_{resolution}px_btf.usda"
    if out.exists():
        return out, False
    usdbtf(
        "bake",
        ROOT / "sample_stages" / f"{name}.usda",
        "-o",
        out,
        "--directions",
        "16x32",
        "--resolution",
        resolution,
        "--spp",
        "3",
        "--bounces",
        "0",
        "--keep-raw",
    )
    return out, True


def remove_bake(layer: Path) -> None:
    from usdbtf.pipeline.bake import data_dir_for

    shutil.rmtree(data_dir_for(layer), ignore_errors=True)
    layer.unlink(missing_ok=True)


def tile_rows(names, folder: Path, resolution: int, settings=tuple(SETTINGS)) -> list[dict]:
    rows = []
    for name in names:
        layer, made = bake(name, folder, resolution)
        for label in settings:
            opts = SETTINGS[label]
            if made and not opts:  # the bake has just compressed with the defaults: its report
                r = usdbtf("info", layer, quiet=False)["compression"]
            else:
                r = usdbtf("compress", layer, *opts)
            rows.append(
                {
                    "tile": name,
                    "setting": label,
                    "beta": r["settings"]["beta"],
                    "max_rmse": r["settings"]["max_rmse"],
                    "max_relative_rmse": r["settings"].get("max_relative_rmse"),
                    "ratio": round(r["ratio"]),
                    "payload_ratio": round(r["payload_ratio"]),
                    "rmse": round(r["rmse"], 4),
                    "relative_rmse": round(r["relative_rmse"], 4),
                    "nmf_error": r.get("nmf_error") and round(r["nmf_error"], 4),
                    "slice_flip_mean": round(r["slice_flip"]["mean"], 4),
                    "slice_flip_p95": round(r["slice_flip"]["p95"], 4),
                    "target_met": r["target_met"],
                    "rank_mean": round(r["ranks"]["mean"], 1),
                    "rank_max": r["ranks"]["max"],
                    "compressed_MB": round(r["compressed_bytes"] / 1e6, 2),
                    "seconds": r["seconds"]["total"],
                    "publish_seconds": r["seconds"].get("publish"),
                    "resolution": resolution,
                    "quantisation_step": round(r["quantisation_step"], 4),
                    "coefficients_per_texel": r["coefficients_per_texel"],
                }
            )
            print(json.dumps(rows[-1]), flush=True)
        if made:
            remove_bake(layer)
    return rows


def make_big_store(src: Path, dst: Path, copies: int = 2) -> None:
    """(copies*H, copies*W) texels from the raw store src: copy (qy, qx) rolled by (7 qy, 13 qx)
    texels, mirrored in u when qx is odd, and its RGB scaled by a tint of its own."""
    from usdbtf.formats.store import RawStore, RawStoreWriter, plan_layout

    s = RawStore(src)
    h, w, n, l = s.layout.height, s.layout.width, s.layout.views, s.layout.lights
    b, vpc = s.layout.texel_block, s.layout.views_per_chunk
    layout = plan_layout(copies * h, copies * w, n, l)
    writer = RawStoreWriter(dst, layout)
    tints = np.array([[1.0, 1.0, 1.0], [1.1, 0.9, 0.8], [0.8, 0.95, 1.15], [0.9, 1.1, 0.9]], np.float32)
    for g in range(layout.view_groups):
        views = layout.view_range(g)
        part = np.empty((h, w, len(views), l, 3), np.float32)
        for br in range(s.layout.block_rows):
            for bc in range(s.layout.block_cols):
                for k, o in enumerate(views):
                    chunk = np.load(src / f"c.{br}.{bc}.{o // vpc}.npy", mmap_mode="r")
                    part[br * b : (br + 1) * b, bc * b : (bc + 1) * b, k] = chunk[:, :, o % vpc]
        out = np.empty((copies * h, copies * w) + part.shape[2:], np.float32)
        for qy in range(copies):
            for qx in range(copies):
                q = np.roll(part, (7 * qy, 13 * qx), axis=(0, 1))
                if qx % 2:
                    q = q[:, ::-1]
                out[qy * h : (qy + 1) * h, qx * w : (qx + 1) * w] = q * tints[(qy * copies + qx) % len(tints)]
        writer.write_view_group(g, out)
    writer.finish()


def big_row(folder: Path) -> dict:
    layer, _ = bake("brick", folder, 32)  # 2x2 copies of it make the 64x64-texel store
    big = folder / "big_raw"
    t = time.perf_counter()
    if not (big / "manifest.json").exists():
        make_big_store(folder / f"{layer.stem}.btf" / "raw", big)
    make_seconds = time.perf_counter() - t
    # compressed, then published as a bake publishes it (its textures): the ratio counts those
    code = (
        "import json, sys; from pathlib import Path; from usdbtf.compress import compress_store; "
        "from usdbtf.pipeline.bake import publish_compressed; out = Path(sys.argv[2]); "
        "r = compress_store(Path(sys.argv[1]), out / 'arrays'); "
        "publish_compressed(out / 'arrays', out / 'textures', r); print(json.dumps(r))"
    )
    out = folder / "big_compressed"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    t = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", code, str(big), str(out)], capture_output=True, text=True)
    wall = time.perf_counter() - t
    if run.returncode != 0:
        raise SystemExit(run.stderr)
    r = json.loads(run.stdout)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    return {
        "store": "64x64 texels x 512 x 512 directions",
        "raw_GB": round(r["raw_bytes"] / 1e9, 2),
        "make_store_s": round(make_seconds, 1),
        "compress_s": round(wall, 1),
        "seconds": r["seconds"],
        "peak_memory_GB": round(peak / 1e9, 2),
        "peak_block_MB": round(r["peak_block_bytes"] / 1e6),
        "ratio": round(r["ratio"]),
        "rmse": round(r["rmse"], 4),
        "nmf_rmse": r.get("nmf_rmse") and round(r["nmf_rmse"], 4),
        "rank_mean": round(r["ranks"]["mean"], 1),
        "rank_max": r["ranks"]["max"],
        "threads": len(os.sched_getaffinity(0)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--bakes", help="folder of bakes NAME_Npx_btf.usda (made with --keep-raw); missing ones are baked there"
    )
    ap.add_argument("--tiles", default=",".join(TILES))
    ap.add_argument("--settings", default=",".join(SETTINGS), help=f"of {', '.join(SETTINGS)} (default: all)")
    ap.add_argument("--resolution", type=int, default=64, help="texels per side of the tile bakes (default 64)")
    ap.add_argument("--no-big", action="store_true", help="skip the 64x64 x 512 x 512 store")
    ap.add_argument("--no-tiles", action="store_true", help="skip the sample tiles")
    ap.add_argument("--out", help="folder for bakes and the big store (default: temporary, removed)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.out) as work:
        folder = Path(args.bakes) if args.bakes else Path(work)
        result = {}
        if not args.no_tiles:
            result["tiles"] = tile_rows(
                [t for t in args.tiles.split(",") if t],
                folder,
                args.resolution,
                [c for c in args.settings.split(",") if c],
            )
        if not args.no_big:
            result["big"] = big_row(folder)
            print(json.dumps(result["big"]), flush=True)
            shutil.rmtree(folder / "big_compressed", ignore_errors=True)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
