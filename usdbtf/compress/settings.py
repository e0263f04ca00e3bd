"""Compression settings: validated once, recorded in the compression report."""

from __future__ import annotations

import os
from dataclasses import dataclass
from numbers import Integral, Real

from ..errors import UsageError

DEFAULT_BETA = 0.75
# Total RMS error (reflectance units) of the compressed BTF against the raw one: the default
# target (RMSE <= 0.05). The NMF spends what it spends at the chosen beta; the PCA of the factors
# gets the rest, sqrt(max_rmse^2 - nmf_rmse^2) (docs/COMPRESSION.md).
DEFAULT_MAX_RMSE = 0.05
# HALS sweeps per texel: stop earlier once the relative fit improves by less than HALS_TOLERANCE.
DEFAULT_ITERATIONS = 10
HALS_TOLERANCE = 1e-3
# Raw values held per block of texels (all views x lights x RGB of each texel, float32).
DEFAULT_BLOCK_BYTES = 256 * 2**20


@dataclass(frozen=True)
class CompressSettings:
    """How a raw BTF is compressed (paper 3.4).

    beta : the rank rule of eq. 3: a texel's NMF rank is the smallest k whose first k singular values
        sum to at least beta times the sum of all of them (0 < beta <= 1).
    max_rmse : the total RMS error, in reflectance units, that the compressed BTF may have against the
        raw one (>= 0). The NMF's error at this beta is known exactly after the factor pass; the PCA
        truncation may add what is left, sqrt(max_rmse^2 - nmf_rmse^2), and the encoder checks the
        result against the raw values, calibrating the PCA until it is just within. If the NMF
        alone is over the target (beta too low for it), the target cannot be met: the PCA adds at
        most half the NMF's error (in quadrature) and the report says target_met false. 0 keeps
        every component of every factor: with beta = 1 the round trip is exact.
    iterations : at most this many HALS sweeps per texel (0: the NNDSVD initialisation as it is).
    block_bytes : memory budget for the raw values of one block of texels (at least one texel is read).
    workers : threads factoring texels in parallel (default: the CPUs this process may use).
    """

    beta: float = DEFAULT_BETA
    max_rmse: float = DEFAULT_MAX_RMSE
    iterations: int = DEFAULT_ITERATIONS
    block_bytes: int = DEFAULT_BLOCK_BYTES
    workers: int = 0

    def __post_init__(self):
        for name, kind in (("beta", Real), ("max_rmse", Real), ("iterations", Integral), ("block_bytes", Integral),
                           ("workers", Integral)):
            value = getattr(self, name)
            if not isinstance(value, kind) or isinstance(value, bool):
                what = "an integer" if kind is Integral else "a number"
                raise UsageError(f"{name} must be {what}, got {value!r}")
        if not 0.0 < self.beta <= 1.0:
            raise UsageError(f"--beta must be in (0, 1], got {self.beta}")
        if not self.max_rmse >= 0.0 or self.max_rmse == float("inf"):
            raise UsageError(f"--max-rmse must be 0 or more, got {self.max_rmse}")
        if self.iterations < 0:
            raise UsageError(f"NMF iterations must be 0 or more, got {self.iterations}")
        if self.block_bytes < 1:
            raise UsageError(f"the block budget must be positive, got {self.block_bytes}")
        if self.workers < 0:
            raise UsageError(f"workers must be 0 (automatic) or more, got {self.workers}")

    @property
    def threads(self) -> int:
        return self.workers or max(1, len(os.sched_getaffinity(0)))

    def to_json(self) -> dict:
        return {"beta": self.beta, "max_rmse": self.max_rmse, "iterations": self.iterations}
