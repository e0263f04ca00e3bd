"""Bake settings: validated once, recorded in the output, identical on every process."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from numbers import Integral, Real
from typing import Any

import numpy as np

from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.directions import DirectionSet, grid_directions
from usdbtf.errors import InputError, UsageError

SHADOW_MODES = ("vsm", "exact")
# Samples per texel are at most MAX_SPP x MAX_SPP (4096): the direct-light kernel holds the light
# visibility of a block's samples, at least one texel's, in a fixed stack buffer (shade/direct.py).
MAX_SPP = 64
GI_MODES = ("network", "pathtrace")
# How a grid light meets a glossy lobe (docs/DESIGN.md section 4): averaged over the light's cell,
# or at the light's own direction.
LIGHT_FOOTPRINTS = ("cell", "point")
# The raw store's values: float32, or float16 at half the disk (relative rounding 2^-11, values
# up to 65504: docs/FARM.md).
RAW_DTYPES = ("float32", "float16")


@dataclass(frozen=True)
class BakeSettings:
    """What a bake computes. resolution is (W, H) texels; spp is per axis (spp^2 per texel)."""

    directions: DirectionSet = field(default_factory=lambda: grid_directions(16, 32))
    resolution: tuple[int, int] = (64, 64)
    spp: int = 6
    bounces: int = 3
    shadows: str = "vsm"
    light_footprint: str = "cell"
    gi: str = "network"
    links: int = 4
    network_points: int = 65536
    alpha_rays: int = 256
    seed: int = 0
    keep_raw: bool = False
    time: float | None = None
    raw_dtype: str = "float32"

    def __post_init__(self) -> None:
        if not isinstance(self.directions, DirectionSet):
            raise UsageError(
                f"directions must be a DirectionSet (usdbtf.core.directions), got {type(self.directions).__name__}"
            )
        res = self.resolution
        if (
            not isinstance(res, (tuple, list))
            or len(res) != 2
            or not all(isinstance(x, Integral) and not isinstance(x, bool) for x in res)
        ):
            raise UsageError(f"resolution must be (W, H) integers, got {res!r}")
        for name in ("spp", "bounces", "links", "network_points", "alpha_rays", "seed"):
            value = getattr(self, name)
            if not isinstance(value, Integral) or isinstance(value, bool):
                raise UsageError(f"--{name.replace('_', '-')} must be an integer, got {value!r}")
        w, h = res
        if w < 1 or h < 1:
            raise UsageError(f"--resolution must be positive, got {w}x{h}")
        if not 1 <= self.spp <= MAX_SPP:
            raise UsageError(f"--spp must be from 1 to {MAX_SPP}, got {self.spp}")
        if self.bounces < 0:
            raise UsageError(f"--bounces must be 0 or more, got {self.bounces}")
        if self.gi not in GI_MODES:
            raise UsageError(f"--gi must be one of {', '.join(GI_MODES)}, got {self.gi!r}")
        for name in ("links", "network_points", "alpha_rays"):
            if getattr(self, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be positive, got {getattr(self, name)}")
        if self.shadows not in SHADOW_MODES:
            raise UsageError(f"--shadows must be one of {', '.join(SHADOW_MODES)}, got {self.shadows!r}")
        if self.light_footprint not in LIGHT_FOOTPRINTS:
            raise UsageError(
                f"--light-footprint must be one of {', '.join(LIGHT_FOOTPRINTS)}, got {self.light_footprint!r}"
            )
        if self.seed < 0:
            raise UsageError(f"--seed must be 0 or more, got {self.seed}")
        if self.raw_dtype not in RAW_DTYPES:
            raise UsageError(f"--raw-dtype must be one of {', '.join(RAW_DTYPES)}, got {self.raw_dtype!r}")
        if not isinstance(self.keep_raw, bool):
            raise UsageError(f"keep_raw must be True or False, got {self.keep_raw!r}")
        if self.time is not None and (
            not isinstance(self.time, Real) or isinstance(self.time, bool) or not math.isfinite(self.time)
        ):
            raise UsageError(f"--time must be a finite number or None, got {self.time!r}")

    def to_full_json(self) -> dict:
        """Every field, as JSON that from_full_json turns back into these settings exactly (the
        directions as their vectors): a work area's record of its bake."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["directions"] = {
            "vectors": self.directions.vectors.tolist(),
            "grid": list(self.directions.grid) if self.directions.grid else None,
        }
        out["resolution"] = list(self.resolution)
        return out

    @classmethod
    def from_full_json(cls, value: dict) -> "BakeSettings":
        d = value["directions"]
        # records older than the setting were baked with the lobe at the light itself
        value = {"light_footprint": "point", **value}
        directions = DirectionSet(np.asarray(d["vectors"], np.float64), tuple(d["grid"]) if d["grid"] else None)
        return cls(**{**value, "directions": directions, "resolution": tuple(value["resolution"])})

    def to_json(self) -> dict:
        return {
            "directions": self.directions.describe(),
            "resolution": list(self.resolution),
            "spp": self.spp,
            "bounces": self.bounces,
            "shadows": self.shadows,
            "light_footprint": self.light_footprint,
            "gi": self.gi,
            "links": self.links,
            "network_points": self.network_points,
            "alpha_rays": self.alpha_rays,
            "seed": self.seed,
            "time": self.time,
            "raw_dtype": self.raw_dtype,
        }


def parse_resolution(text: str) -> tuple[int, int]:
    """'64' -> (64, 64); '128x64' -> (128, 64) as (W, H)."""
    parts = str(text).lower().split("x")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        raise UsageError(f"--resolution must be N or WxH, got {text!r}") from None
    if len(values) == 1:
        values *= 2
    if len(values) != 2 or min(values) < 1:
        raise UsageError(f"--resolution must be N or WxH with positive sizes, got {text!r}")
    return values[0], values[1]


COMPRESS_FIELDS = ("beta", "max_rmse", "max_relative_rmse")
# Three ways to give the error target: an explicit one of them replaces an authored other.
ERROR_TARGETS = ("max_rmse", "max_relative_rmse", "max_slice_flip")


def settings_for(authored: dict, overrides: dict | None = None) -> tuple[BakeSettings, CompressSettings]:
    """Bake and compression settings from a material's authored values, with overrides (the
    command line's explicit options) winning; the rest are the defaults."""
    overrides = overrides or {}
    explicit_target = bool(set(ERROR_TARGETS) & set(overrides))
    values = {**{k: v for k, v in authored.items() if not (explicit_target and k in ERROR_TARGETS)}, **overrides}
    grid = values.pop("direction_grid", None)
    if grid is not None and "directions" not in values:
        values["directions"] = grid_directions(int(grid[0]), int(grid[1]))
    if "resolution" in values:
        values["resolution"] = tuple(int(x) for x in values["resolution"])
    compress: dict[str, Any] = {k: float(values.pop(k)) for k in COMPRESS_FIELDS if k in values}
    if "max_slice_flip" in values:
        compress["max_slice_flip"] = tuple(float(x) for x in values.pop("max_slice_flip"))
    if "method" in values:
        compress["method"] = str(values.pop("method"))
    try:
        return BakeSettings(**values), CompressSettings(**compress)
    except TypeError as exc:
        raise InputError(f"bad bake settings: {exc}") from None
