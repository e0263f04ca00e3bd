"""Regenerate the sample stages in this folder from usdbtf.tools.samples.

    python sample_stages/regenerate.py

Each stage is Z-up, in metres, with the tile as its default prim. The brick wall and the paper's
meso-geometries (ceiling, braid, colored_bumps, leather, spheres) are kept at 3000-5000 triangles
so the committed files stay small; leather.usda comes with its texture, leather_color.exr.
"""

from __future__ import annotations

from pathlib import Path

from usdbtf.tools.samples import generate
from usdbtf.usd.tile_writer import write_tile_stage

HERE = Path(__file__).resolve().parent

# stage name -> (sample, triangle target or None for the sample's coarsest exact mesh, seed)
STAGES = {
    "plane": ("plane", None, 0),
    "vgroove": ("vgroove", None, 0),
    "block": ("block", None, 0),
    "brick": ("brick", 5000, 0),
    "ceiling": ("ceiling", 4000, 0),
    "braid": ("braid", 4000, 0),
    "colored_bumps": ("colored_bumps", 4000, 0),
    "leather": ("leather", 4000, 0),
    "spheres": ("spheres", 4000, 0),
}


def main() -> None:
    for stem, (sample, triangles, seed) in STAGES.items():
        spec = generate(sample, triangles=triangles, seed=seed)
        path = write_tile_stage(HERE / f"{stem}.usda", spec)
        print(f"{path.name}: {spec.triangle_count} triangles, tile {spec.tile_size} m")


if __name__ == "__main__":
    main()
