"""How long-running steps report progress: progress(step, done, total), step a name such as
"precompute", "shade" or "compress"."""

from __future__ import annotations

from typing import Callable

Progress = Callable[[str, int, int], None]


def no_progress(step: str, done: int, total: int) -> None:
    """A Progress that reports nothing."""
