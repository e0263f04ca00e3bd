"""Paths as USD layers want them written."""

from __future__ import annotations

import os
from pathlib import Path


def layer_relative(path, folder) -> str:
    """path relative to folder, in the './x' or '../x' form USD resolves against a layer."""
    rel = Path(os.path.relpath(Path(path).resolve(), Path(folder).resolve())).as_posix()
    return rel if rel.startswith("../") else f"./{rel}"
