"""Files inside USD packages (.usdz) as local files, for readers that need a path (OpenImageIO)."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

from pxr import Ar

_extracted: dict[str, str] = {}
_folder: Path | None = None


def _scratch() -> Path:
    global _folder
    if _folder is None:
        _folder = Path(tempfile.mkdtemp(prefix="usdbtf-usdz-"))
        atexit.register(shutil.rmtree, _folder, True)
    return _folder


def local_file(resolved: str) -> str:
    """resolved itself for a plain file; for a package member ('a.usdz[b/c.exr]'), a copy of it
    extracted once per process into a temporary folder (removed at exit). A member that cannot
    be read gives a path that does not exist, so the reader reports the file as missing."""
    if not Ar.IsPackageRelativePath(resolved):
        return resolved
    if resolved not in _extracted:
        asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
        inner = Ar.SplitPackageRelativePathOuter(resolved)[1]
        target = _scratch() / str(len(_extracted)) / inner
        if asset is not None:
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(asset.GetBuffer())
        _extracted[resolved] = str(target)
    return _extracted[resolved]
