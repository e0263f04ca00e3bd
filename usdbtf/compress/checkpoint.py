"""A compression's progress on disk, so that one killed part-way (a SIGKILL, a lost machine) is
continued by `usdbtf bake --resume` or by running `usdbtf merge` again, and gives the bytes of a
compression run through at once.

A pass over the blocks of texels folds each block's result into its running state (sums, in
block order); the state and the number of blocks folded are saved every CHECKPOINT_SECONDS and at
the pass's end, so a resumed pass folds the same results in the same order from the last save.
The state's arrays are saved as .npy files named by a serial number and the numbers in one JSON
file replaced atomically after them: a kill between the two leaves the previous save whole.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

# Seconds between a pass's saves: a resumed compression repeats at most this much of a pass (a
# save of the moments is two float64 matrices: 20 MB at 16x32 directions).
CHECKPOINT_SECONDS = 30.0
STATE_FILE = "checkpoint.json"


class Checkpoint:
    """The saved passes of one compression in `folder` (created if absent). `key` says what is
    compressed how (the settings, the raw store's shape, the blocks); what a folder holds for
    another key is ignored, and overwritten by the first save. enabled=False: a compression that
    will not be resumed (its folder is temporary) reads and saves nothing; the folder still holds
    the passes' scratch files (the cores)."""

    def __init__(self, folder: Path, key: dict, enabled: bool = True):
        self.folder, self.key = Path(folder), json.loads(json.dumps(key))  # as it reads back
        self.enabled = enabled
        self.folder.mkdir(parents=True, exist_ok=True)
        try:
            state = json.loads((self.folder / STATE_FILE).read_text()) if enabled else {}
        except (OSError, ValueError):
            state = {}
        self.passes: dict = state.get("passes", {}) if state.get("key") == self.key else {}
        self.serial = int(state.get("serial", 0))
        self._saved = time.monotonic()

    def get(self, name: str) -> dict | None:
        """A pass's saved numbers (its arrays: array(name, k)), or None."""
        return self.passes.get(name)

    def array(self, name: str, k: str) -> np.ndarray:
        return np.load(self.folder / self.passes[name]["arrays"][k])

    def due(self) -> bool:
        return self.enabled and time.monotonic() - self._saved >= CHECKPOINT_SECONDS

    def save(self, name: str, arrays: dict[str, np.ndarray] | None = None, **values) -> None:
        """Replace pass `name`'s save with these numbers (JSON values) and arrays."""
        if not self.enabled:
            return
        self.serial += 1
        old = self.passes.get(name, {}).get("arrays", {})
        files = {}
        for k, a in (arrays or {}).items():
            files[k] = f"{name}.{k}.{self.serial}.npy"
            with open(self.folder / files[k], "wb") as f:
                np.save(f, a)
                f.flush()
                os.fsync(f.fileno())
        self.passes[name] = {**values, "arrays": files}
        tmp = self.folder / f".{STATE_FILE}.tmp"
        tmp.write_text(json.dumps({"key": self.key, "serial": self.serial, "passes": self.passes}))
        os.replace(tmp, self.folder / STATE_FILE)
        for stale in old.values():
            (self.folder / stale).unlink(missing_ok=True)
        self._saved = time.monotonic()


def texels(rect) -> int:
    return (rect[1] - rect[0]) * (rect[3] - rect[2])


def fold_blocks(
    checkpoint: Checkpoint,
    name: str,
    blocks: list,
    results: Callable[[list], Iterable],
    fold: Callable[[dict, int, object], None],
    state: dict,
    texels_done: Callable[[int], None],
    before_save: Callable[[], None] = lambda: None,
) -> dict:
    """Pass `name`: fold(state, b, result) for every block b from the first one its save had not
    folded (results(blocks) gives the results of those blocks, in order), saving state (a dict of
    arrays and floats) every CHECKPOINT_SECONDS and at the end (before_save first: flush what
    fold wrote elsewhere). Returns the state."""
    saved = checkpoint.get(name)
    first = 0
    if saved is not None:
        first = saved["blocks"]
        state = {k: checkpoint.array(name, k) if k in saved["arrays"] else saved["values"][k] for k in state}
        texels_done(sum(texels(r) for r in blocks[:first]))

    def save(done: int) -> None:
        before_save()
        checkpoint.save(
            name,
            {k: v for k, v in state.items() if isinstance(v, np.ndarray)},
            blocks=done,
            values={k: v for k, v in state.items() if not isinstance(v, np.ndarray)},
        )

    if first < len(blocks):
        for b, result in enumerate(results(blocks[first:]), first):
            fold(state, b, result)
            texels_done(texels(blocks[b]))
            if b + 1 < len(blocks) and checkpoint.due():
                save(b + 1)
        save(len(blocks))
    return state
