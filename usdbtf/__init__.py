"""usdbtf: simulated bidirectional texture functions with silhouette details, for OpenUSD tiles."""

import os

__version__ = "0.1.0"

# numba's parallel kernels run on OpenMP. Its default spin-waiting costs a whole scheduler time
# slice (~8 ms) per kernel call when the cores are busy with anything else (measured: 8 ms against
# 8 us per call), which made small bakes 10x slower on a loaded machine. Sleeping threads cost a
# few microseconds per call and nothing measurable in large kernels. A user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .btf import BTF, open_btf  # noqa: E402
from .errors import InputError, UsageError, UsdbtfError  # noqa: E402


def bake(stage_path, out=None, settings=None, **kwargs):
    """Bake a tile stage into OUT.usda + OUT.btf/ (see usdbtf.pipeline.bake)."""
    from .pipeline import bake as _bake

    return _bake(stage_path, out, settings, **kwargs)


__all__ = ["BTF", "open_btf", "bake", "UsdbtfError", "InputError", "UsageError", "__version__"]
