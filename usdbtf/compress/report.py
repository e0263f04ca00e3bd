"""What every compression ends with: the manifest beside its arrays, and the report's slice FLIP,
bytes and ratio."""

from __future__ import annotations

import time
from pathlib import Path

from usdbtf.compress.quality import slice_flip
from usdbtf.core.compress_settings import CompressSettings
from usdbtf.formats.compressed import CompressedBTF, write_manifest
from usdbtf.formats.store import RawStore


def finish(
    store: RawStore,
    out_dir: Path,
    report: dict,
    settings: CompressSettings,
    view_components: list,
    light_components: list,
    encoding: str,
) -> dict:
    """Write the manifest beside the arrays; add slice FLIP, the bytes and the ratio to the report."""
    lay = store.layout
    write_manifest(
        out_dir,
        {
            "height": lay.height,
            "width": lay.width,
            "views": lay.views,
            "lights": lay.lights,
            "channels": 3,
            "view_components": view_components,
            "light_components": light_components,
            "encoding": encoding,
            "settings": settings.to_json(),
        },
    )
    t = time.perf_counter()
    report["slice_flip"] = slice_flip(store, CompressedBTF.load(out_dir, mmap=True))
    report["seconds"]["slice_flip"] = round(time.perf_counter() - t, 3)
    report["compressed_bytes"] = sum(f.stat().st_size for f in out_dir.iterdir() if f.is_file())
    report["ratio"] = report["raw_bytes"] / report["compressed_bytes"]
    return report
