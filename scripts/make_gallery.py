"""Regenerate the README gallery: bake every bundled sample tile and save a PNG of BTF slices.

    python scripts/make_gallery.py [--resolution 32] [--spp 3] [--directions 16x32] [--out docs/gallery]

Each PNG is a 4 x 4 grid: rows are view directions, columns light directions, from near the pole
toward the horizon at varying azimuths (usdbtf.tools.preview.pick_directions).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import usdbtf
from usdbtf.core.directions import parse_directions
from usdbtf.core.settings import BakeSettings, parse_resolution
from usdbtf.tools.preview import write_slice_grid

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="32")
    ap.add_argument("--spp", type=int, default=3)
    ap.add_argument("--directions", default="16x32")
    ap.add_argument("--out", default=str(ROOT / "docs" / "gallery"))
    ap.add_argument("names", nargs="*", help="sample stages to bake (default: all in sample_stages/)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = sorted((ROOT / "sample_stages").glob("*.usda"))
    if args.names:
        stages = [s for s in stages if s.stem in args.names]
    settings = BakeSettings(
        directions=parse_directions(args.directions), resolution=parse_resolution(args.resolution), spp=args.spp
    )
    for stage in stages:
        t = time.perf_counter()
        with tempfile.TemporaryDirectory() as work:
            bake_path = Path(work) / f"{stage.stem}_btf.usda"
            usdbtf.bake(str(stage), bake_path, settings)
            write_slice_grid(usdbtf.open_btf(bake_path), str(out / f"{stage.stem}.png"))
        print(f"{stage.stem}: {time.perf_counter() - t:.0f} s -> {out / (stage.stem + '.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
