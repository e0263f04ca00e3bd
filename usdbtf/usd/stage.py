"""Opening stages and what every reader of them shares: the prim-path syntax, the tile frame
(docs/DESIGN.md section 1), what renders, and the time read."""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np
from pxr import Ar, Tf, Usd, UsdGeom

from usdbtf.errors import InputError
from usdbtf.usd.diagnostics import tf_message


def split_prim_path(spec: str) -> tuple[str, str | None]:
    """'file.usda:/Path/To/Prim' -> ('file.usda', '/Path/To/Prim'); plain paths -> (path, None)."""
    head, sep, tail = spec.rpartition(":/")
    if sep and head and not head.endswith(":") and Path(head).suffix:
        return head, "/" + tail
    return spec, None


def check_stage_file(path: str) -> Path:
    """The stage file as a Path; an InputError if it is missing or not a file. A layer inside a
    package ('scene.usdz[tiles/ramp.usda]', as a packaged scene's tile is) needs its package."""
    if Ar.IsPackageRelativePath(str(path)):
        if not Path(Ar.SplitPackageRelativePathOuter(str(path))[0]).is_file():
            raise InputError(f"no such file: {path}")
        return Path(path)
    p = Path(path)
    if not p.exists():
        raise InputError(f"no such file: {path}")
    if p.is_dir():
        raise InputError(f"{path} is a directory, not a USD stage")
    return p


@dataclass(frozen=True)
class StageFile:
    """A stage file found to exist, and the prim named after its ':/' (None: its default prim).
    Made once where the command line or the API takes the path (stage_file); what it is handed
    to does not check it again."""

    path: str
    prim: str | None = None


def stage_file(spec: str | PathLike | StageFile, prim: str | None = None) -> StageFile:
    """'file.usda' or 'file.usda:/Prim' (or a path and `prim`), checked; a StageFile as it is."""
    if isinstance(spec, StageFile):
        return spec if prim is None else StageFile(spec.path, prim)
    path, named = (str(spec), prim) if prim is not None else split_prim_path(str(spec))
    check_stage_file(path)
    return StageFile(path, named)


def open_stage(path: str) -> Usd.Stage:
    """Open a stage read-only in spirit: usdbtf never saves the layers it reads."""
    p = check_stage_file(path)
    try:
        stage = Usd.Stage.Open(str(p), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise InputError(f"cannot read {path}: {tf_message(exc)}") from None
    if stage is None:
        raise InputError(f"cannot read {path}: not a USD stage")
    return stage


def tile_frame_matrix(stage: Usd.Stage) -> np.ndarray:
    """(3, 3) matrix taking stage row vectors to the tile frame, metres (docs/DESIGN.md section 1)."""
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    if not np.isfinite(mpu) or mpu <= 0:
        raise InputError(f"metersPerUnit must be positive, got {mpu}")
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y:
        axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # x = X, y = -Z, z = Y
    else:
        axes = np.eye(3)
    return axes * mpu


def renders(prim: Usd.Prim, time: Usd.TimeCode) -> bool:
    """Whether prim is drawn in a final render at `time`: visible, of default or render purpose."""
    img = UsdGeom.Imageable(prim)
    if not img:
        return True
    if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
        return False
    return img.ComputePurpose() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)


def attribute_value(attr, time: Usd.TimeCode, default):
    """The attribute's value at `time`, `default` where it has none."""
    if not attr or not attr.HasValue():
        return default
    value = attr.Get(time)
    return default if value is None else value


def choose_time(root: Usd.Prim, time: float | None, warnings: list[str]) -> Usd.TimeCode:
    """--time if given; else default values, or the first time sample where an attribute
    has samples and no default (docs/DESIGN.md: the default time, else the first sample); a
    warning names what is animated."""
    if time is not None:
        return Usd.TimeCode(time)
    first, animated = None, []
    for prim in Usd.PrimRange(root, Usd.TraverseInstanceProxies()):
        for attr in prim.GetAttributes():
            samples = attr.GetNumTimeSamples()
            if not samples:
                continue
            has_default = attr.Get(Usd.TimeCode.Default()) is not None
            if not has_default:
                t0 = attr.GetTimeSamples()[0]
                first = t0 if first is None else min(first, t0)
            if samples > 1 or has_default:  # some of its samples will not be read
                animated.append(str(attr.GetPath()))
    chosen = Usd.TimeCode.Default() if first is None else Usd.TimeCode(first)
    if animated:
        more = f" and {len(animated) - 1} more" if len(animated) > 1 else ""
        at = "the default time" if chosen.IsDefault() else f"time {chosen.GetValue():g}, its first sample"
        warnings.append(f"{animated[0]}{more}: animated, read at {at} only (choose another time with --time)")
    return chosen
