"""The pipeline hook for DCC exports: bake the BTF materials of a stage that an exporter just wrote.

    import usdbtf.hook
    usdbtf.hook.process_stage(stage, progress=lambda fraction, message: ..., cancel=threading.Event())

Every material carrying bake settings (BtfBakeSettingsAPI, see `usdbtf assign`) gets its BTF,
authored in the stage's current edit target; the exporter saves the stage as usual. Bakes are
cached by a content hash of the tile's files and the settings, so calling it again after an
unchanged export reuses them, and a changed tile or setting bakes again. docs/HOOKS.md shows how a
Maya export chaser, a Houdini Python LOP and a Blender USD hook call it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from usdbtf.pipeline.scenes import bake_assignments, entry_of, prune_cache, relative_record

# Share of a material's bake each pipeline stage reports, for one smooth fraction.
_STAGE_SPAN = {"precompute": (0.0, 0.2), "shade": (0.2, 0.85), "compress": (0.85, 1.0)}


def default_cache(stage: Any) -> Path:
    """STEM_btf.btf/ beside the edit target's layer; ~/.cache/usdbtf for an anonymous layer."""
    from usdbtf.usd.scene_form import layer_folder

    folder = layer_folder(stage)
    if folder is None:
        return Path.home() / ".cache" / "usdbtf"
    stem = Path(stage.GetEditTarget().GetLayer().realPath).stem
    return folder / f"{stem}_btf.btf"


def process_stage(
    stage: Any,
    progress: Callable[[float, str], None] | None = None,
    cancel: Any = None,
    *,
    cache_dir: str | Path | None = None,
    overrides: dict | None = None,
) -> list[dict]:
    """Bake (or reuse) the BTF of every material with bake settings in `stage` (a Usd.Stage) and
    author it in the stage's edit target. progress(fraction in [0, 1], message) is called as work
    proceeds; cancel (a threading.Event, a callable or a flag) stops it at the next progress step
    with usdbtf.errors.Cancelled: the stage gains nothing and the bake in progress leaves nothing
    behind, while materials baked before it stay in the cache (valid bakes, reused next time).
    A given cache_dir (or the shared ~/.cache/usdbtf) is never pruned; the layer's own cache loses
    the entries none of this stage's materials use. Returns one dict per material: material,
    cached, hash, tile."""
    from usdbtf.usd.scene_form import author_results, find_assignments, layer_folder

    assignments = find_assignments(stage)
    cache = Path(cache_dir) if cache_dir is not None else default_cache(stage)
    count = max(len(assignments), 1)
    current: dict[str, Any] = {"index": 0, "name": ""}

    def on_material(k: int, name: str) -> None:
        current.update(index=k, name=name)
        if progress is not None:
            progress(k / count, f"{name}: baking")

    def on_stage(stage_name: str, done: int, total: int) -> None:
        assert progress is not None  # passed on only with a progress callback
        lo, hi = _STAGE_SPAN.get(stage_name, (0.0, 1.0))
        within = lo + (hi - lo) * done / max(total, 1)
        progress((current["index"] + within) / count, f"{current['name']}: {stage_name} {done}/{total}")

    results = bake_assignments(assignments, cache, overrides, on_stage if progress else None, cancel, on_material)
    base = layer_folder(stage)
    author_results(stage, [(r["material"], relative_record(r["record"], base)) for r in results])
    if cache_dir is None and base is not None:  # the layer's own cache; a given or shared one is left alone
        prune_cache(cache, {entry_of(r["record"]) for r in results})
    if progress is not None:
        progress(1.0, f"{len(results)} BTF material(s) done")
    return [{k: v for k, v in r.items() if k != "record"} for r in results]


__all__ = ["process_stage", "default_cache"]
