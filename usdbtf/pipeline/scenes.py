"""The scene form: bake every material of a scene that carries bake settings (BtfBakeSettingsAPI).

Each material's tile is baked as a tile-form bake into a cache folder named by a content hash of
the tile's files and the settings: CACHE/NAME-HASH/bake.usda + bake.btf/. An unchanged tile with
unchanged settings is found there and reused; a change gives a new hash and a new bake. The
results are then authored onto the materials: in a new layer that sublayers the scene
(`usdbtf bake scene.usda`), in the scene itself (`--in-place`), or in a stage a DCC exporter
hands over (usdbtf.hook.process_stage).
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
from pathlib import Path
from typing import Any, Callable

from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.paths import layer_relative
from usdbtf.core.progress import Progress
from usdbtf.core.record import BakeRecord
from usdbtf.core.settings import BakeSettings, settings_for
from usdbtf.errors import Cancelled, InputError, UsdbtfError
from usdbtf.pipeline.cache import CACHE_ENTRY, content_hash
from usdbtf.pipeline.publish import replace_dir


def _entry_name(material: str, key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", material.rsplit("/", 1)[-1]) + "-" + key[:12]


def bake_cached(
    tile: str,
    tile_prim: str | None,
    settings: BakeSettings,
    compress: CompressSettings,
    cache: Path,
    name: str,
    progress: Progress | None = None,
) -> tuple[BakeRecord, bool]:
    """The bake of (tile, settings) from the cache folder, baked into it first if absent.
    Returns (record read back from the cached layer, whether it was a cache hit)."""
    from usdbtf.pipeline.bake import bake
    from usdbtf.usd.bake_layer import read_bake_layer

    key = content_hash(tile, tile_prim, settings, compress)
    entry = cache / _entry_name(name, key)
    layer = entry / "bake.usda"
    if layer.is_file():
        try:
            record = read_bake_layer(str(layer))
            if record.bake_hash == key and (record.raw_store or not settings.keep_raw):
                return record, True
        except UsdbtfError:
            pass  # a damaged entry is baked again
    cache.mkdir(parents=True, exist_ok=True)
    work = cache / f".{entry.name}.tmp{os.getpid()}"
    shutil.rmtree(work, ignore_errors=True)
    try:
        work.mkdir()
        bake(
            tile, work / "bake.usda", settings, prim_path=tile_prim, progress=progress, compress=compress, bake_hash=key
        )
        old = replace_dir(work, entry)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return read_bake_layer(str(layer)), False


def relative_record(record: BakeRecord, base: Path | None) -> BakeRecord:
    """record (absolute file names, as read back) with names relative to base ('./...'), or kept
    absolute when base is None (an anonymous layer)."""

    def rel(name: str) -> str:
        return layer_relative(name, base) if name and base is not None else name

    return dataclasses.replace(record.renamed(rel), data_dir="")


def is_cancelled(token: Any) -> bool:
    """A cancel token: a threading.Event (or anything with is_set()), a callable, or a flag."""
    if token is None:
        return False
    if hasattr(token, "is_set"):
        return bool(token.is_set())
    if callable(token):
        return bool(token())
    flag = getattr(token, "cancelled", token)
    return bool(flag() if callable(flag) else flag)  # a Future's cancelled is a method


def bake_assignments(
    assignments,
    cache: Path,
    overrides: dict | None = None,
    progress: Progress | None = None,
    cancel: Any = None,
    on_material: Callable[[int, str], None] | None = None,
) -> list[dict]:
    """Bake (or find in the cache) every assignment. Returns one dict per material: material,
    record (absolute names), cached, hash."""
    results = []
    for k, a in enumerate(assignments):
        if is_cancelled(cancel):
            raise Cancelled("cancelled")
        if on_material is not None:
            on_material(k, a.material)

        def checked(stage: str, done: int, total: int) -> None:
            if is_cancelled(cancel):
                raise Cancelled("cancelled")
            if progress is not None:
                progress(stage, done, total)

        try:
            settings, compress = settings_for(a.authored, overrides)
        except UsdbtfError as exc:  # authored values are input, not command-line usage
            raise InputError(f"material {a.material}: {exc}") from None
        record, cached = bake_cached(a.tile, a.tile_prim, settings, compress, cache, a.material, checked)
        results.append(
            {"material": a.material, "record": record, "cached": cached, "hash": record.bake_hash, "tile": a.tile}
        )
    return results


def entry_of(record: BakeRecord) -> str:
    """The cache entry (NAME-HASH folder) a record read from the cache lives in."""
    return Path(record.vmf).parent.parent.name


def prune_cache(cache: Path, keep: set[str]) -> None:
    """Delete cache entries (NAME-HASH folders) that no material uses any more. Only for a cache
    that belongs to one output layer: a shared cache's other entries may be another stage's."""
    if not cache.is_dir():
        return
    for entry in cache.iterdir():
        if entry.is_dir() and CACHE_ENTRY.match(entry.name) and entry.name not in keep:
            shutil.rmtree(entry, ignore_errors=True)


def bake_scene(
    scene_path: str,
    out: str | Path | None = None,
    *,
    overrides: dict | None = None,
    in_place: bool = False,
    progress: Progress | None = None,
    cancel: Any = None,
) -> dict:
    """Bake every material of the scene that carries bake settings.

    Writes OUT (default SCENE_btf.usda beside the scene): a layer that sublayers the scene and
    adds the BTFs, with the bakes in OUT.btf/ (the cache). With in_place the scene's root layer
    itself is rewritten and the bakes go to SCENE.btf/. The scene's layers are locked while
    baking and are never written otherwise.
    """
    from usdbtf.pipeline.bake import data_dir_for, default_output
    from usdbtf.usd.scene_form import find_assignments, locked, open_scene, write_in_place, write_scene_layer

    scene = Path(scene_path)
    stage = open_scene(str(scene))
    assignments = find_assignments(stage)
    if not assignments:
        raise InputError(f"{scene_path}: no material carries bake settings (see usdbtf assign)")
    if in_place:
        if out is not None:
            raise InputError("--in-place writes the scene itself; leave out -o")
        out = scene
    out = Path(out) if out is not None else default_output(str(scene))
    if out.suffix not in (".usda", ".usd", ".usdc"):
        raise InputError(f"output must be a .usda, .usdc or .usd layer, got {out}")
    if not in_place and out.exists() and out.resolve() == scene.resolve():
        raise InputError("the output would overwrite the scene; choose another -o, or ask for --in-place")
    if not out.parent.is_dir():
        raise InputError(f"output folder {out.parent} does not exist")
    cache = data_dir_for(out)
    with locked(stage):
        results = bake_assignments(assignments, cache, overrides, progress, cancel)
    authored = [(r["material"], relative_record(r["record"], out.resolve().parent)) for r in results]
    if in_place:
        write_in_place(scene, authored)
    else:
        write_scene_layer(out, scene, authored)
    prune_cache(cache, {entry_of(r["record"]) for r in results})
    return {
        "output": str(out),
        "data": str(cache),
        "source": str(scene),
        "in_place": in_place,
        "materials": [{k: v for k, v in r.items() if k != "record"} for r in results],
    }
