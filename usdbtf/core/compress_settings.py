"""Compression settings: validated once, recorded in the compression report."""

from __future__ import annotations

import os
from dataclasses import dataclass
from numbers import Integral, Real

from usdbtf.errors import UsageError

# The relative RMSE target's default (the NMF method's default target, the default of both methods
# until the visual target, and the visual target's bases): the RMSE of the compressed BTF relative
# to the BTF's own level, measured on the level-normalised square roots of the BTF (each texel,
# view and light scaled to a common level, compress/levels.py), so that a dark tile, a dark texel,
# a shadow and a grazing light are held to the same relative error as a bright one. With the
# Tucker transform, 0.8 % kept the slice FLIP under 0.02 (mean) and 0.05 (p95) on all eight study
# tiles (32x32 texels, 8x16 directions; worst: spheres, 0.018 / 0.039), where 1 % left the spheres
# at 0.021 for 10 % more ratio (docs/COMPRESSION.md).
DEFAULT_MAX_RELATIVE_RMSE = 0.008
# The default target of the Tucker transform: the visual one, the slice FLIP (mean, 95th
# percentile) that its quantisation step is fitted to (compress/visual.py), a margin under the
# 0.02 / 0.05 where differences start to be seen, so that the report's own sample of slices, drawn
# apart from the search's, stays inside those too (docs/COMPRESSION.md).
DEFAULT_MAX_SLICE_FLIP = (0.016, 0.04)
# HALS sweeps per texel: stop earlier once the relative fit improves by less than HALS_TOLERANCE.
DEFAULT_ITERATIONS = 10
HALS_TOLERANCE = 1e-3
# Raw values held per block of texels (all views x lights x RGB of each texel, float32).
DEFAULT_BLOCK_BYTES = 256 * 2**20
# Compression methods (CompressSettings.method).
METHODS = ("tucker", "nmf-pca")


@dataclass(frozen=True)
class CompressSettings:
    """How a raw BTF is compressed (paper 3.4).

    max_slice_flip : the visual target (the Tucker transform's default, with no other target
        given): (mean, p95), the slice FLIP of the compressed BTF against the raw one that its
        quantisation step is coarsened to (compress/visual.py; None: DEFAULT_MAX_SLICE_FLIP). The
        bases are those of the default relative RMSE target.
    max_relative_rmse : an RMSE target instead (the NMF method's default, DEFAULT_MAX_RELATIVE_RMSE
        when None): the RMS error of the compressed BTF against the
        raw one, relative to the raw one's RMS value, both measured on the level-normalised square
        roots of the BTF (every texel, view and light scaled by a power of two to a common level; a
        decoder squares: docs/COMPRESSION.md). It means the same on a white and on a dark tile, and
        in a dark corner of one. 0: lossless.
    max_rmse : an absolute error target instead (None: use max_relative_rmse): the total RMS error,
        in reflectance units, that the compressed BTF may have against the raw one (>= 0).
    Either RMSE target is total. The Tucker transform (the default method) knows its error exactly on
        its cores and spends the target on one quantisation step. For the NMF method, the NMF's
        error is known exactly after the factor pass; the PCA truncation may add what is left,
        sqrt(max_rmse^2 - nmf_rmse^2), and the encoder checks the
        result against the raw values, calibrating the PCA until it is just within. If the NMF
        alone is over the target (beta too low for it), the target cannot be met: the PCA adds at
        most half the NMF's error (in quadrature) and the report says target_met false. 0 keeps
        every component of every factor, and the round trip is exact.
    beta : None (the default): each texel's NMF rank is the smallest whose SVD tail fits its share
        of the error target. A number: the paper's rank rule (eq. 3) instead, the smallest k whose
        first k singular values sum to at least beta times the sum of all of them (0 < beta <= 1).
    iterations : at most this many HALS sweeps per texel (0: the NNDSVD initialisation as it is).
    block_bytes : memory budget for the raw values of one block of texels (at least one texel is read).
    workers : threads factoring texels in parallel (default: the CPUs this process may use).
    method : "tucker" (the default): a relative, lossy target without beta is compressed by the
        Tucker transform (tucker.py: shared view and light bases, a quantised core per texel);
        "nmf-pca": the paper's per-texel NMF and PCA across texels, which an absolute or lossless
        target or a beta always use.
    """

    beta: float | None = None
    max_rmse: float | None = None
    max_relative_rmse: float | None = None
    max_slice_flip: tuple[float, float] | None = None
    iterations: int = DEFAULT_ITERATIONS
    block_bytes: int = DEFAULT_BLOCK_BYTES
    workers: int = 0
    method: str = "tucker"

    def __post_init__(self) -> None:
        for name, kind in (
            ("beta", Real),
            ("max_rmse", Real),
            ("max_relative_rmse", Real),
            ("iterations", Integral),
            ("block_bytes", Integral),
            ("workers", Integral),
        ):
            value = getattr(self, name)
            if value is None and name in ("beta", "max_rmse", "max_relative_rmse"):
                continue
            if not isinstance(value, kind) or isinstance(value, bool):
                what = "an integer" if kind is Integral else "a number"
                raise UsageError(f"{name} must be {what}, got {value!r}")
        if self.beta is not None and not 0.0 < self.beta <= 1.0:
            raise UsageError(f"--beta must be in (0, 1], got {self.beta}")
        for name, value in (("--max-rmse", self.max_rmse), ("--max-relative-rmse", self.max_relative_rmse)):
            if value is not None and (not value >= 0.0 or value == float("inf")):
                raise UsageError(f"{name} must be 0 or more, got {value}")
        if self.iterations < 0:
            raise UsageError(f"NMF iterations must be 0 or more, got {self.iterations}")
        if self.block_bytes < 1:
            raise UsageError(f"the block budget must be positive, got {self.block_bytes}")
        if self.workers < 0:
            raise UsageError(f"workers must be 0 (automatic) or more, got {self.workers}")
        if self.method not in METHODS:
            raise UsageError(f"the compression method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.max_slice_flip is not None:
            self._check_visual_target()

    def _check_visual_target(self) -> None:
        limits = self.max_slice_flip
        if (
            not isinstance(limits, tuple)
            or len(limits) != 2
            or not all(isinstance(x, Real) and not isinstance(x, bool) and 0.0 < x <= 1.0 for x in limits)
        ):
            raise UsageError(f"--max-slice-flip must be two numbers MEAN,P95 in (0, 1], got {limits!r}")
        if self.max_rmse is not None or self.max_relative_rmse is not None:
            raise UsageError("--max-slice-flip is a target of its own: give it or an RMSE target, not both")
        if self.method != "tucker" or self.beta is not None:
            raise UsageError(
                "--max-slice-flip is the Tucker transform's target: not with "
                + ("--beta" if self.beta is not None else "--compression-method nmf-pca")
            )

    @property
    def threads(self) -> int:
        return self.workers or max(1, len(os.sched_getaffinity(0)))

    @property
    def relative(self) -> bool:
        """Whether the error target is relative (no absolute max_rmse given)."""
        return self.max_rmse is None

    @property
    def relative_rmse(self) -> float:
        """The relative RMSE target, given or the default (a visual target's bases are its)."""
        return DEFAULT_MAX_RELATIVE_RMSE if self.max_relative_rmse is None else self.max_relative_rmse

    @property
    def target(self) -> float:
        """The RMSE target in its own units: relative RMSE, or RMSE in reflectance units."""
        return self.relative_rmse if self.max_rmse is None else self.max_rmse

    @property
    def visual(self) -> bool:
        """Whether the target is visual: the Tucker transform with no RMSE target (nor beta) given."""
        return (
            self.method == "tucker" and self.beta is None and self.max_rmse is None and self.max_relative_rmse is None
        )

    @property
    def slice_flip_limits(self) -> tuple[float, float]:
        """The visual target's (mean, p95) slice FLIP."""
        return self.max_slice_flip or DEFAULT_MAX_SLICE_FLIP

    @property
    def lossless(self) -> bool:
        return self.target == 0

    @property
    def tucker(self) -> bool:
        """Whether the Tucker transform compresses (method "tucker" with a relative, lossy target
        and no beta); otherwise the NMF and PCA do."""
        return self.method == "tucker" and self.relative and not self.lossless and self.beta is None

    @classmethod
    def from_json(cls, value: dict) -> "CompressSettings":
        """The settings to_json recorded (the ones the numbers depend on)."""
        visual = value.get("max_slice_flip")  # records before the visual target have RMSE targets
        return cls(
            beta=value.get("beta"),
            max_rmse=value.get("max_rmse"),
            iterations=value["iterations"],
            max_relative_rmse=value.get("max_relative_rmse"),
            max_slice_flip=None if visual is None else (float(visual[0]), float(visual[1])),
            method=value.get("method", "nmf-pca"),
        )  # recorded before the Tucker method: the NMF's

    def to_json(self) -> dict:
        return {
            "beta": self.beta,
            "max_rmse": self.max_rmse,
            "max_relative_rmse": self.relative_rmse if self.relative and not self.visual else None,
            "max_slice_flip": list(self.slice_flip_limits) if self.visual else None,
            "iterations": self.iterations,
            "method": self.method,
        }
