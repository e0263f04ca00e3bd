"""Publishing a finished folder in one step: it replaces the earlier one only once complete, and
the earlier one comes back if the layer that points at it cannot be written."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Callable


def replace_dir(src: Path, dst: Path) -> Path | None:
    """Move a finished data folder into place. An older bake's folder is moved aside, not deleted:
    returns where it went (the caller deletes it once the new layer is written), or None."""
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dst, old)
    try:
        os.replace(src, dst)
    except BaseException:
        if old is not None:
            os.replace(old, dst)
        raise
    return old


def publish(src: Path, dst: Path, write_layer: Callable[[], None]) -> None:
    """Move the finished folder src to dst, then write the layer that points at it. If the layer
    cannot be written, the earlier folder is put back: the earlier layer still points at it."""
    old = replace_dir(src, dst)
    try:
        write_layer()
    except BaseException:
        shutil.rmtree(dst, ignore_errors=True)
        if old is not None:
            os.replace(old, dst)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
