"""usdbtf: simulated bidirectional texture functions with silhouette details, for OpenUSD tiles."""

import os

from .version import __version__

# numba's parallel kernels run on OpenMP. Its default spin-waiting costs a whole scheduler time
# slice (~8 ms) per kernel call when the cores are busy with anything else (measured: 8 ms against
# 8 us per call), which made small bakes 10x slower on a loaded machine. Sleeping threads cost a
# few microseconds per call and nothing measurable in large kernels. A user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# USD finds plugins only until it first builds its schema registry: register usdbtf's before any
# other usdbtf code (or the user's next line) can build it.
from .usd.plugin import register as _register_usd_plugin  # noqa: E402

_register_usd_plugin()

from .btf import BTF, open_btf  # noqa: E402
from .errors import InputError, UsageError, UsdbtfError  # noqa: E402


def bake(stage_path, out=None, settings=None, **kwargs):
    """Bake a tile stage into OUT.usda + OUT.btf/ (see usdbtf.pipeline.bake)."""
    from .pipeline import bake as _bake

    return _bake(stage_path, out, settings, **kwargs)


def assign(scene_path, material_path, tile_path, tile_size=None):
    """Give a scene's material bake settings for a tile (see usdbtf.usd.scene_form.assign)."""
    from .usd.scene_form import assign as _assign

    _assign(str(scene_path), str(material_path), str(tile_path), tile_size)


def bake_scene(scene_path, out=None, **kwargs):
    """Bake every material of a scene that carries bake settings (see usdbtf.scenes.bake_scene)."""
    from .scenes import bake_scene as _bake_scene

    return _bake_scene(str(scene_path), out, **kwargs)


from . import render  # noqa: E402  (callable: usdbtf.render(scene, ...) -> (H, W, 4) float32)

__all__ = ["BTF", "open_btf", "bake", "assign", "bake_scene", "render", "UsdbtfError", "InputError", "UsageError", "__version__"]
