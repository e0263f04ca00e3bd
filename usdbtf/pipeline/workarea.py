"""A bake's work area: what is done of it, so that a bake can resume, or run as farm shards merged
later, and give the same bytes as one uninterrupted process.

OUT.usda's work area is the hidden folder `.OUT.btf.work/` beside it (the data folder it becomes):

    job.json           what the bake is: its content hash (inputs, settings, usdbtf's version),
                       the stage, prim and settings (so that `usdbtf merge OUT.usda` needs nothing
                       else), and the number of view groups
    raw/               the raw store, one chunk file per texel block and view group
    groups/G.json      view group G is in raw/ (written last, atomically: the unit's marker), with
    groups/G.npy       its texels' BTF sums (float64) and its counters
    precompute.npz     the VMF and the precompute's counters (so that a merge needs no tracing)
    .scratch/          the precompute's hit points (each run recomputes them: deterministic)

A view group's values depend only on (inputs, settings, seed, view), never on which process shaded
it or in what order, and every sum over groups is taken in group order: so 1 process, N shards
merged, or a run killed and resumed give the same textures.

The lock `.OUT.usda.lock` (flock: the kernel releases it when its process dies, even by kill -9)
keeps two bakes of one output apart: a whole bake or a merge holds it alone; shards share it.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from usdbtf.errors import InputError, UsageError
from usdbtf.shade.run import GroupResult

log = logging.getLogger("usdbtf")

JOB = "job.json"
GROUPS = "groups"
PRECOMPUTE = "precompute.npz"
WORK_FILES = (JOB, GROUPS, PRECOMPUTE)  # removed before the area is published as the data folder


def parse_shard(text: str) -> tuple[int, int]:
    """'K/N' (1 <= K <= N) -> (K, N)."""
    try:
        k, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise UsageError(f"--shard must be K/N (for example 2/8), got {text!r}") from None
    if not 1 <= k <= n:
        raise UsageError(f"--shard K/N needs 1 <= K <= N, got {text!r}")
    return k, n


def shard_groups(shard: tuple[int, int] | None, groups: int) -> range:
    """The view groups shard (K, N) shades: the K-th of N contiguous, near-equal slices."""
    if shard is None:
        return range(groups)
    k, n = shard
    return range((k - 1) * groups // n, k * groups // n)


class WorkArea:
    """The work area of the bake into `out` (module docstring)."""

    def __init__(self, out: Path, data_dir: Path):
        self.out = Path(out)
        self.path = data_dir.with_name(f".{data_dir.name}.work")
        self.lock_path = self.out.with_name(f".{self.out.name}.lock")

    @property
    def raw(self) -> Path:
        return self.path / "raw"

    @contextmanager
    def locked(self, shared: bool):
        """Hold the output's lock (shared: a shard's) for the block; InputError if another bake
        holds it in a way that excludes this one."""
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
            except BlockingIOError:
                raise InputError(
                    f"another bake is writing {self.out} (its lock {self.lock_path} is held): wait for "
                    f"it to finish{'' if shared else ', or for its shards'}"
                ) from None
            try:
                yield self
            finally:
                # the last holder removes the file (an exclusive lock taken without waiting says so)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    os.unlink(self.lock_path)
                except (BlockingIOError, FileNotFoundError):
                    pass
        finally:
            os.close(fd)

    # -- the job ---------------------------------------------------------------------------

    def job(self) -> dict | None:
        try:
            return json.loads((self.path / JOB).read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read the work area {self.path}: {exc}") from None

    def discard(self) -> None:
        """Remove an unfinished bake's work area, with a note."""
        log.warning(f"removed the unfinished bake's work area {self.path} (bake with --resume to continue one)")
        shutil.rmtree(self.path)

    def open(self, job: dict, *, resume: bool) -> int:
        """Start the work area for `job`, or continue the one there (resume). Returns the view
        groups already done. Refuses (InputError) to continue a work area of another job."""
        if self.path.exists() and not resume:
            self.discard()
        if self.job() is None:
            (self.path / GROUPS).mkdir(parents=True, exist_ok=True)
            _write_json(self.path / JOB, job, exclusive=True)
        if self.job().get("bake_hash") != job["bake_hash"]:
            raise InputError(
                f"{self.path} holds a bake of other inputs, settings or usdbtf version than this one "
                f"(the tile or the settings changed since it ran): bake without --resume to start again"
            )
        return len(self.done_groups())

    # -- units -----------------------------------------------------------------------------

    def done_groups(self) -> set[int]:
        return {int(p.stem) for p in (self.path / GROUPS).glob("*.json") if p.stem.isdigit()}

    def save_group(self, g: int, result: GroupResult) -> None:
        """Record view group g as done (its raw chunks are written already)."""
        folder = self.path / GROUPS
        tmp = folder / f".{g}.npy.tmp"
        with open(tmp, "wb") as f:
            np.save(f, result.value_sum)
        os.replace(tmp, folder / f"{g}.npy")
        _write_json(
            folder / f"{g}.json",
            {
                "evaluations": result.evaluations,
                "links": result.links,
                "seconds": result.seconds,
                "direct_seconds": result.direct_seconds,
                "kernel_seconds": result.kernel_seconds,
                "indirect_seconds": result.indirect_seconds,
                "shard": list(result.shard) if result.shard else None,
            },
        )

    def load_group(self, g: int) -> GroupResult:
        folder = self.path / GROUPS
        meta = json.loads((folder / f"{g}.json").read_text())
        shard = meta.pop("shard", None)
        return GroupResult(np.load(folder / f"{g}.npy"), shard=tuple(shard) if shard else None, **meta)

    def missing(self, groups: int) -> list[int]:
        done = self.done_groups()
        return [g for g in range(groups) if g not in done]

    def save_precompute(self, vmf: np.ndarray, counters: dict) -> None:
        if (self.path / PRECOMPUTE).exists():
            return  # every run computes the same
        tmp = self.path / f".{PRECOMPUTE}.tmp{os.getpid()}"
        with open(tmp, "wb") as f:
            np.savez(f, vmf=vmf, counters=json.dumps(counters))
        os.replace(tmp, self.path / PRECOMPUTE)

    def load_precompute(self) -> tuple[np.ndarray, dict] | None:
        try:
            with np.load(self.path / PRECOMPUTE) as data:
                return data["vmf"], json.loads(str(data["counters"]))
        except FileNotFoundError:
            return None

    def strip(self) -> None:
        """Remove the bookkeeping, leaving what the data folder publishes."""
        for name in WORK_FILES:
            p = self.path / name
            shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)


def _write_json(path: Path, value: dict, exclusive: bool = False) -> None:
    """Atomically; exclusive: only if absent (concurrent shards: the first one's job stands, and the
    others are checked against it)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(value, indent=1))
    if exclusive:
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass
        tmp.unlink()
    else:
        os.replace(tmp, path)
