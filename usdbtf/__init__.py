"""usdbtf: simulated bidirectional texture functions with silhouette details, for OpenUSD tiles."""

import os
from os import PathLike
from pathlib import Path
from typing import Any

from usdbtf.core.version import __version__

# numba's parallel kernels run on OpenMP. Its default spin-waiting costs a whole scheduler time
# slice (~8 ms) per kernel call when the cores are busy with anything else (measured: 8 ms against
# 8 us per call), which made small bakes 10x slower on a loaded machine. Sleeping threads cost a
# few microseconds per call and nothing measurable in large kernels. A user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# USD finds plugins only until it first builds its schema registry: register usdbtf's before any
# other usdbtf code (or the user's next line) can build it.
from usdbtf.usd.plugin import register as _register_usd_plugin  # noqa: E402

_register_usd_plugin()

from usdbtf.core.compress_settings import CompressSettings  # noqa: E402
from usdbtf.core.settings import BakeSettings  # noqa: E402
from usdbtf.errors import InputError, UsageError, UsdbtfError  # noqa: E402
from usdbtf.formats.btf import BTF  # noqa: E402
from usdbtf.tools.render import render, render_result  # noqa: E402
from usdbtf.usd.bake_layer import open_btf  # noqa: E402


def bake(
    stage_path: str | PathLike, out: str | PathLike | None = None, settings: BakeSettings | None = None, **options: Any
) -> dict:
    """Bake a tile stage into OUT.usda + OUT.btf/ -> the bake's summary (usdbtf.pipeline.bake.bake
    documents the options)."""
    from usdbtf.pipeline.bake import bake as bake_tile

    return bake_tile(str(stage_path), None if out is None else Path(out), settings, **options)


def assign(
    scene_path: str | PathLike,
    material_path: str,
    tile_path: str | PathLike,
    tile_size: tuple[float, float] | None = None,
) -> None:
    """Give a scene's material bake settings for a tile (see usdbtf.usd.scene_form.assign)."""
    from usdbtf.usd.scene_form import assign as assign_tile

    assign_tile(str(scene_path), str(material_path), str(tile_path), tile_size)


def bake_scene(scene_path: str | PathLike, out: str | PathLike | None = None, **options: Any) -> dict:
    """Bake every material of a scene that carries bake settings -> the summary
    (see usdbtf.pipeline.scenes.bake_scene)."""
    from usdbtf.pipeline.scenes import bake_scene as bake_materials

    return bake_materials(str(scene_path), None if out is None else Path(out), **options)


__all__ = [
    "BTF",
    "open_btf",
    "bake",
    "assign",
    "bake_scene",
    "render",
    "render_result",
    "BakeSettings",
    "CompressSettings",
    "UsdbtfError",
    "InputError",
    "UsageError",
    "__version__",
]
