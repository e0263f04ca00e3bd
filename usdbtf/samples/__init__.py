"""Procedural, seamlessly periodic meso-geometry tiles (DESIGN section 1), as TileSpec.

Pure numpy: write a result with usdbtf.usd.tile_writer.write_tile_stage.

    plane     flat Lambertian unit square (2 triangles)
    vgroove   periodic V-groove of a given opening angle
    block     a box on a plane
    brick     running-bond brick wall with recessed mortar, two UsdPreviewSurface materials

Every generator takes `triangles`, a target met within about 25 % from ~1k to ~1M triangles (the
analytic tiles give their coarsest exact mesh when it is None); `brick` takes a `seed`.
"""

from __future__ import annotations

import inspect
from typing import Callable

from ..tilespec import TileSpec
from .brick import brick
from .shapes import block, plane, vgroove

SAMPLES: dict[str, Callable[..., TileSpec]] = {
    "plane": plane,
    "vgroove": vgroove,
    "block": block,
    "brick": brick,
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


__all__ = ["SAMPLES", "generate", "plane", "vgroove", "block", "brick"]
