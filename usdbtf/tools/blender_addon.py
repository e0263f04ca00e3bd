"""`usdbtf blender-addon`: the Blender add-on (usdbtf/blender/) as the .zip that Blender 4.2 and later
install (Edit > Preferences > Get Extensions > Install from Disk), its manifest at the root."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

from usdbtf.errors import InputError

ADDON = Path(__file__).resolve().parent.parent / "blender"
FILES = ("__init__.py", "bake_settings.py", "blender_manifest.toml")


def write_addon_zip(out: str | Path) -> list[str]:
    """Write the add-on's files into the zip `out` (through a temporary file). Returns their names."""
    out = Path(out)
    missing = [f for f in FILES if not (ADDON / f).is_file()]
    if missing:
        raise InputError(f"this usdbtf installation lacks the add-on's {', '.join(missing)} (in {ADDON})")
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for name in FILES:
                z.write(ADDON / name, name)
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write {out}: {exc.strerror or exc}") from None
    return list(FILES)
