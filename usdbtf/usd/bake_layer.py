"""The layer OUT.usda that records a bake: settings, direction vectors and where the data is.

Attributes live in the `usdbtf:` namespace on a Material prim (the full BTF material schema
comes with the USD write-back); asset paths are relative to the layer.
"""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

from ..errors import InputError
from ..record import BAKE_FORMAT_VERSION, BakeRecord
from .diagnostics import tf_message, usd_diagnostics

log = logging.getLogger("usdbtf")


def material_name(tile_path: str) -> str:
    base = tile_path.rstrip("/").rsplit("/", 1)[-1] or "Tile"
    return re.sub(r"[^A-Za-z0-9_]", "_", base) + "_BTF"


def write_bake_layer(path: Path, record: BakeRecord) -> None:
    """Write the record to `path` atomically (temporary file beside it, then rename)."""
    path = Path(path)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    prim_path = "/" + material_name(record.source_prim or "/Tile")
    mat = UsdShade.Material.Define(stage, prim_path)
    stage.SetDefaultPrim(mat.GetPrim())
    p = mat.GetPrim()

    def attr(name, type_name, value):
        p.CreateAttribute(f"usdbtf:{name}", type_name, custom=True).Set(value)

    attr("formatVersion", Sdf.ValueTypeNames.Int, record.format_version)
    attr("resolution", Sdf.ValueTypeNames.Int2, Gf.Vec2i(*record.resolution))
    attr("directions", Sdf.ValueTypeNames.Vector3dArray, Vt.Vec3dArray.FromNumpy(np.asarray(record.directions, np.float64)))
    if record.direction_grid is not None:
        attr("directionGrid", Sdf.ValueTypeNames.Int2, Gf.Vec2i(*record.direction_grid))
    attr("tileOrigin", Sdf.ValueTypeNames.Double2, Gf.Vec2d(*record.tile_origin))
    attr("tileSize", Sdf.ValueTypeNames.Double2, Gf.Vec2d(*record.tile_size))
    attr("referenceHeight", Sdf.ValueTypeNames.Double, float(record.reference_height))
    attr("rawStore", Sdf.ValueTypeNames.Asset, Sdf.AssetPath(record.raw_store))
    attr("vmf", Sdf.ValueTypeNames.Asset, Sdf.AssetPath(record.vmf))
    if record.compressed:
        attr("compressed", Sdf.ValueTypeNames.Asset, Sdf.AssetPath(record.compressed))
        attr("compressionReport", Sdf.ValueTypeNames.String, json.dumps(record.compression, sort_keys=True))
    attr("source", Sdf.ValueTypeNames.String, record.source)
    attr("sourcePrim", Sdf.ValueTypeNames.String, record.source_prim)
    attr("bakeSettings", Sdf.ValueTypeNames.String, json.dumps(record.settings, sort_keys=True))
    p.SetDocumentation("BTF baked by usdbtf from the meso-geometry tile named in usdbtf:source. "
                       "Lengths in metres, directions in the tile frame (+Z normal, +X u, +Y v).")
    layer = stage.GetRootLayer()
    layer.customLayerData = {"usdbtf": {"formatVersion": BAKE_FORMAT_VERSION}}
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        with usd_diagnostics() as usd_warnings:
            try:
                exported = layer.Export(str(tmp))
            except Tf.ErrorException as exc:
                raise InputError(f"cannot write {path}: {tf_message(exc)}") from None
        if not exported:
            raise InputError(f"cannot write {path}")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    for w in usd_warnings:
        log.warning(w)


def read_bake_layer(path: str, prim_path: str | None = None) -> BakeRecord:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such file: {path}")
    with usd_diagnostics() as usd_warnings:
        record = _read_bake_layer(p, path, prim_path)
    for w in usd_warnings:
        log.warning(w)
    return record


def _read_bake_layer(p: Path, path: str, prim_path: str | None) -> BakeRecord:
    try:
        stage = Usd.Stage.Open(str(p))
    except Tf.ErrorException as exc:
        raise InputError(f"cannot read {path}: {tf_message(exc)}") from None
    prim = stage.GetPrimAtPath(prim_path) if prim_path else stage.GetDefaultPrim()
    if not prim:
        raise InputError(f"{path}: no BTF material {'at ' + prim_path if prim_path else '(no default prim)'}")

    def get(name, required=True):
        a = prim.GetAttribute(f"usdbtf:{name}")
        v = a.Get() if a else None
        if v is None and required:
            raise InputError(f"{path}: {prim.GetPath()} is not a usdbtf bake (usdbtf:{name} missing)")
        return v

    version = get("formatVersion")
    if version != BAKE_FORMAT_VERSION:
        raise InputError(f"{path}: bake format version {version} is not supported (this usdbtf reads {BAKE_FORMAT_VERSION})")
    grid = get("directionGrid", required=False)

    def rel(asset):
        return asset.path if asset is not None else ""

    return BakeRecord(
        directions=np.asarray(get("directions"), np.float64).reshape(-1, 3),
        direction_grid=tuple(int(x) for x in grid) if grid is not None else None,
        resolution=tuple(int(x) for x in get("resolution")),
        tile_origin=tuple(float(x) for x in get("tileOrigin")),
        tile_size=tuple(float(x) for x in get("tileSize")),
        reference_height=float(get("referenceHeight")),
        raw_store=rel(get("rawStore", required=False)),
        vmf=rel(get("vmf", required=False)),
        settings=json.loads(get("bakeSettings", required=False) or "{}"),
        source=get("source", required=False) or "",
        source_prim=get("sourcePrim", required=False) or "",
        format_version=int(version),
        prim_path=str(prim.GetPath()),
        compressed=rel(get("compressed", required=False)),
        compression=json.loads(get("compressionReport", required=False) or "{}"),
    )
