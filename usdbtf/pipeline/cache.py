"""The bake cache's keys: a content hash of everything a bake's numbers depend on, and the
CACHE/NAME-HASH/ entries the scene form keeps its bakes in (usdbtf.pipeline.scenes)."""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path

from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.record import BAKE_FORMAT_VERSION
from usdbtf.core.settings import BakeSettings
from usdbtf.core.version import __version__

CACHE_ENTRY = re.compile(r".+-[0-9a-f]{12}$")


def content_hash(tile: str, tile_prim: str | None, settings: BakeSettings, compress: CompressSettings | None) -> str:
    """sha256 of everything a bake's numbers depend on: usdbtf's version, the tile's layers and
    textures (by name relative to the tile, and content: a layer's unsaved edits included), the
    tile prim and the settings. keep_raw is left out: it changes what is kept, not the numbers."""
    from usdbtf.usd.scene_form import tile_dependencies

    h = hashlib.sha256()
    h.update(
        json.dumps(
            {
                "usdbtf": __version__,
                "format": BAKE_FORMAT_VERSION,
                "prim": tile_prim,
                "settings": settings.to_json(),
                "compress": compress.to_json() if compress else None,
            },
            sort_keys=True,
        ).encode()
    )
    base = Path(tile).resolve().parent
    for path, content in tile_dependencies(tile):
        h.update(os.path.relpath(path, base).encode() + b"\0")
        if content is not None:
            h.update(content)
            continue
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def is_cache_entry(layer: Path) -> bool:
    """Whether a bake layer is a cache entry's CACHE/NAME-HASH/bake.usda."""
    return layer.name == "bake.usda" and bool(CACHE_ENTRY.match(layer.parent.name))
