"""usdbtf: simulated bidirectional texture functions with silhouette details, for OpenUSD tiles."""

__version__ = "0.1.0"

from .btf import BTF, open_btf  # noqa: E402
from .errors import InputError, UsageError, UsdbtfError  # noqa: E402


def bake(stage_path, out=None, settings=None, **kwargs):
    """Bake a tile stage into OUT.usda + OUT.btf/ (see usdbtf.pipeline.bake)."""
    from .pipeline import bake as _bake

    return _bake(stage_path, out, settings, **kwargs)


__all__ = ["BTF", "open_btf", "bake", "UsdbtfError", "InputError", "UsageError", "__version__"]
