"""Regenerate the README's render gallery: bake every scene of sample_stages/scenes/ with its
authored settings and render it with usdbtf render.

    python scripts/make_render_gallery.py [--bakes out/scenes] [--resolution 480x270] [--spp 64]

Bakes and the renders' EXR go to --bakes (bakes are reused when they are up to date: the scene
form's cache), opaque sRGB pictures to docs/gallery/render_NAME.png. Prints one line per scene with
the bake and render times.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from usdbtf.formats.images import read_pixels, write_png

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "sample_stages" / "scenes"


def usdbtf(*args) -> dict:
    r = subprocess.run([sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"usdbtf {args[0]}: {r.stderr.strip()}")
    return json.loads(r.stdout)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bakes", type=Path, default=ROOT / "out" / "scenes")
    ap.add_argument("--resolution", default="480x270")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "gallery")
    ap.add_argument("names", nargs="*", help="scenes to render (default: every .usda in sample_stages/scenes/)")
    args = ap.parse_args()
    args.bakes.mkdir(parents=True, exist_ok=True)
    for scene in sorted(SCENES.glob("*.usda")):
        if args.names and scene.stem not in args.names:
            continue
        layer = args.bakes / f"{scene.stem}_btf.usda"
        t = time.perf_counter()
        usdbtf("bake", scene, "-o", layer, "--json", "--quiet")
        baked = time.perf_counter() - t
        exr = args.bakes / f"{scene.stem}.exr"
        stats = usdbtf(
            "render", layer, "-o", exr, "--resolution", args.resolution, "--spp", args.spp, "--json", "--quiet"
        )
        # Opaque pictures for the README: the dome as rendered behind the silhouettes.
        write_png(str(args.out / f"render_{scene.stem}.png"), read_pixels(exr)[0][..., :3])
        print(f"{scene.stem}: bake {baked:.0f} s, render {stats['seconds']['trace']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
