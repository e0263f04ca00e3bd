"""What this machine has, for the budgets of the bake and the ground-truth renderer."""

from __future__ import annotations

import os
from pathlib import Path


def machine_memory() -> int:
    """Physical memory, or the control group's limit where that is lower (a container, a farm
    slot)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 8 << 30
    for limit_file in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(limit_file).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return total
