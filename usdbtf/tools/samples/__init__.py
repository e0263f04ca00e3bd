"""Procedural, seamlessly periodic meso-geometry tiles (docs/DESIGN.md section 1), as TileSpec.

Pure numpy: write a result with usdbtf.usd.tile_writer.write_tile_stage.

    plane          flat Lambertian unit square (2 triangles)
    vgroove        periodic V-groove of a given opening angle
    block          a box on a plane
    brick          running-bond brick wall with recessed mortar, two UsdPreviewSurface materials

and the paper's meso-geometries (section 5):

    ceiling        coffered ceiling: recessed coffers with stepped mouldings between beams
    braid          plain-weave braiding of elliptical strands with see-through gaps (no ground)
    colored_bumps  bell-shaped bumps of four diffuse colours on a ground plane
    leather        pebbled leather grain with creases, a periodic colour texture (UsdUVTexture)
    spheres        red and green spheres floating at 2 and 3 radii over a ground (not a height field)

Every generator takes `triangles`, a target met within about 25 % from ~1k to ~1M triangles (the
analytic tiles give their coarsest exact mesh when it is None); `brick`, `colored_bumps` and
`leather` take a `seed`.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Callable

from usdbtf.core.tilespec import TileSpec
from usdbtf.tools.samples.braid import braid
from usdbtf.tools.samples.brick import brick
from usdbtf.tools.samples.bumps import colored_bumps
from usdbtf.tools.samples.ceiling import ceiling
from usdbtf.tools.samples.leather import leather
from usdbtf.tools.samples.shapes import block, plane, vgroove
from usdbtf.tools.samples.spheres import spheres

SAMPLES: dict[str, Callable[..., TileSpec]] = {
    "plane": plane,
    "vgroove": vgroove,
    "block": block,
    "brick": brick,
    "ceiling": ceiling,
    "braid": braid,
    "colored_bumps": colored_bumps,
    "leather": leather,
    "spheres": spheres,
}

# One line per sample, for help texts.
SAMPLE_DESCRIPTIONS: dict[str, str] = {
    "plane": "flat white Lambertian unit square (2 triangles)",
    "vgroove": "periodic 90 degree V-groove, Lambertian (4 triangles)",
    "block": "a box on a unit ground plane, Lambertian (26 triangles)",
    "brick": "running-bond brick wall with recessed mortar joints (seeded)",
    "ceiling": "coffered ceiling: square coffers with stepped mouldings between beams, plaster",
    "braid": "plain-weave braiding of elliptical strands, see-through gaps, no ground",
    "colored_bumps": "bell-shaped bumps of four diffuse colours on a ground plane (seeded)",
    "leather": "pebbled leather grain with creases and a colour texture (seeded)",
    "spheres": "red and green spheres floating at 2 and 3 radii over a ground; not a height field",
}


def generate(name: str, triangles: int | None = None, seed: int = 0) -> TileSpec:
    """The sample `name` with its default parameters, about `triangles` triangles (None = the
    generator's default), and `seed` for the generators that use randomness."""
    try:
        gen = SAMPLES[name]
    except KeyError:
        raise ValueError(f"unknown sample {name!r}; choose one of {', '.join(SAMPLES)}") from None
    kwargs = {}
    params = inspect.signature(gen).parameters
    if triangles is not None:
        kwargs["triangles"] = triangles
    if "seed" in params:
        kwargs["seed"] = seed
    return gen(**kwargs)


def darkened(spec: TileSpec, factor: float) -> TileSpec:
    """A copy of spec whose diffuse colours, displayColors and colour textures are times factor
    (a dark variant of a material: the compression tests' and benchmarks' dark tiles)."""
    scale = lambda c: None if c is None else tuple(factor * x for x in c)  # noqa: E731
    return dataclasses.replace(
        spec,
        materials=[dataclasses.replace(m, diffuse=scale(m.diffuse)) for m in spec.materials],
        meshes=[dataclasses.replace(m, display_color=scale(m.display_color)) for m in spec.meshes],
        textures={k: factor * v for k, v in spec.textures.items()},
    )


__all__ = [
    "SAMPLES",
    "SAMPLE_DESCRIPTIONS",
    "generate",
    "darkened",
    "plane",
    "vgroove",
    "block",
    "brick",
    "ceiling",
    "braid",
    "colored_bumps",
    "leather",
    "spheres",
]
