"""The raw BTF on disk: a chunked array [iv, iu, o, i, c] laid out for per-texel access.

A chunk holds a block of texels for a group of views and every light, so that reading all
views x lights of a block of texels (what the compressor does) touches few files, while a bake
writes one view group at a time and never holds the whole BTF in memory.

Layout: DIR/manifest.json and DIR/c.{block_row}.{block_col}.{view_group}.npy (float32, or float16
with --raw-dtype float16; C order, shape (block_h, block_w, group_views, D_lights, 3); edge chunks
are smaller). Beside each view group's chunks, DIR/s.{view_group}.npy holds the sums the
compressor's levels need, of the values as stored (float64: per texel, per view of the group and per
(channel, light) the sum of max(value, 0), then the sum of value^2), so that it need not read the
whole store once more for them.
"""

from __future__ import annotations

import json
import mmap
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from usdbtf.errors import InputError

FORMAT_NAME = "usdbtf-raw"
FORMAT_VERSION = 1
DEFAULT_TEXEL_BLOCK = 8
# A bake holds two view groups of the whole texture in memory (one shaded, one being written),
# each sized to this budget, and there are at least MIN_VIEW_GROUPS (when there are that many
# views): they are the units a bake resumes from and a farm's shards divide (usdbtf.pipeline.workarea).
VIEW_GROUP_BYTES = 256 * 2**20
MIN_VIEW_GROUPS = 16
# Chunks a reader keeps memory-mapped (least recently used first out).
OPEN_CHUNKS = 256


@dataclass(frozen=True)
class RawLayout:
    height: int
    width: int
    views: int
    lights: int
    texel_block: int
    views_per_chunk: int
    dtype: str = "float32"  # of the values on disk; readers return float32

    @property
    def shape(self) -> tuple[int, ...]:
        return self.height, self.width, self.views, self.lights, 3

    @property
    def block_rows(self) -> int:
        return -(-self.height // self.texel_block)

    @property
    def block_cols(self) -> int:
        return -(-self.width // self.texel_block)

    @property
    def view_groups(self) -> int:
        return -(-self.views // self.views_per_chunk)

    def view_range(self, group: int) -> range:
        return range(group * self.views_per_chunk, min((group + 1) * self.views_per_chunk, self.views))

    def to_json(self) -> dict:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "dtype": self.dtype,
            "axes": ["iv", "iu", "view", "light", "channel"],
            "shape": list(self.shape),
            "chunk": [self.texel_block, self.texel_block, self.views_per_chunk, self.lights, 3],
        }


def plan_layout(
    height: int,
    width: int,
    views: int,
    lights: int,
    texel_block: int = DEFAULT_TEXEL_BLOCK,
    budget_bytes: int = VIEW_GROUP_BYTES,
    dtype: str = "float32",
) -> RawLayout:
    per_view = height * width * lights * 3 * 4  # a view group is shaded in float32
    group = int(np.clip(budget_bytes // max(per_view, 1), 1, max(1, views // MIN_VIEW_GROUPS)))
    return RawLayout(height, width, views, lights, min(texel_block, max(height, width)), group, dtype)


def _chunk_name(br: int, bc: int, g: int) -> str:
    return f"c.{br}.{bc}.{g}.npy"


def _sums_name(g: int) -> str:
    return f"s.{g}.npy"


@dataclass
class LevelSums:
    """Sums over a raw store's values v (as stored) that the compressor's levels are made of:
    sum of max(v, 0) per texel, per view and per (channel, light); sum of v^2 over all."""

    texel: np.ndarray  # (H, W) float64
    view: np.ndarray  # (views,)
    channel_light: np.ndarray  # (3, lights)
    squares: float


@njit(cache=True, nogil=True)
def _add_chunk_sums(block, texel, view, channel_light):
    """Adds one chunk's (rows, cols, views, lights, 3) float32 values into the sums (float64, in a
    fixed order: the same numbers whichever process writes the group); returns its sum of squares."""
    rows, cols, nv, nl, _ = block.shape
    squares = 0.0
    for r in range(rows):
        for c in range(cols):
            t = 0.0
            for o in range(nv):
                v_sum = 0.0
                for i in range(nl):
                    for ch in range(3):
                        x = np.float64(block[r, c, o, i, ch])
                        squares += x * x
                        if x > 0:
                            v_sum += x
                            channel_light[ch, i] += x
                view[o] += v_sum
                t += v_sum
            texel[r, c] += t
    return squares


def _save(target: Path, array: np.ndarray) -> None:
    tmp = target.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        np.save(f, array)
    os.replace(tmp, target)


class RawStoreWriter:
    """Writes a raw store one view group at a time."""

    def __init__(self, path: Path, layout: RawLayout):
        self.path = Path(path)
        self.layout = layout
        self.path.mkdir(parents=True, exist_ok=True)

    def write_view_group(self, group: int, values: np.ndarray) -> None:
        """values : (H, W, views in group, D_lights, 3) float32, stored as the layout's dtype."""
        lay = self.layout
        b = lay.texel_block
        values = np.asarray(values, np.float32)
        if lay.dtype == "float16" and np.abs(values).max(initial=0) > np.finfo(np.float16).max:
            raise InputError(
                f"BTF values up to {float(np.abs(values).max()):g} do not fit a float16 raw store "
                f"(at most {float(np.finfo(np.float16).max):g}): bake with --raw-dtype float32"
            )
        texel = np.zeros((lay.height, lay.width))
        view, channel_light = np.zeros(values.shape[2]), np.zeros((3, lay.lights))
        squares = 0.0
        for br in range(lay.block_rows):
            for bc in range(lay.block_cols):
                block = np.ascontiguousarray(values[br * b : (br + 1) * b, bc * b : (bc + 1) * b], lay.dtype)
                _save(self.path / _chunk_name(br, bc, group), block)
                squares += _add_chunk_sums(
                    block.astype(np.float32, copy=False),
                    texel[br * b : (br + 1) * b, bc * b : (bc + 1) * b],
                    view,
                    channel_light,
                )
        _save(self.path / _sums_name(group), np.concatenate([texel.ravel(), view, channel_light.ravel(), [squares]]))

    def finish(self) -> None:
        tmp = self.path / "manifest.json.tmp"
        tmp.write_text(json.dumps(self.layout.to_json(), indent=1))
        os.replace(tmp, self.path / "manifest.json")


class RawStore:
    """Read access to a raw store."""

    def __init__(self, path: Path):
        self.path = Path(path)
        try:
            meta = json.loads((self.path / "manifest.json").read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read raw BTF store {self.path}: {exc}") from None
        if meta.get("format") != FORMAT_NAME or meta.get("version") != FORMAT_VERSION:
            raise InputError(f"{self.path}: unsupported raw store format {meta.get('format')} v{meta.get('version')}")
        h, w, views, lights, _ = meta["shape"]
        block, _, group, _, _ = meta["chunk"]
        dtype = meta.get("dtype", "float32")
        if dtype not in ("float32", "float16"):
            raise InputError(f"{self.path}: raw store values of type {dtype!r} are not supported")
        self.layout = RawLayout(h, w, views, lights, block, group, dtype)
        self._cache: OrderedDict[tuple[int, int, int], np.ndarray] = OrderedDict()

    @property
    def shape(self) -> tuple[int, ...]:
        return self.layout.shape

    def _chunk(self, br: int, bc: int, g: int) -> np.ndarray:
        key = (br, bc, g)
        arr = self._cache.get(key)
        if arr is not None:
            self._cache.move_to_end(key)
        else:
            try:
                arr = np.load(self.path / _chunk_name(br, bc, g), mmap_mode="r")
            except (OSError, ValueError) as exc:
                raise InputError(
                    f"raw BTF chunk {_chunk_name(br, bc, g)} in {self.path} is unreadable: {exc}"
                ) from None
            self._cache[key] = arr
            if len(self._cache) > OPEN_CHUNKS:
                self._cache.popitem(last=False)  # each mapping holds a file descriptor
        return arr

    def image(self, o: int, i: int) -> np.ndarray:
        """(H, W, 3) float32 BTF image of view o and light i."""
        lay = self.layout
        g, k = divmod(int(o), lay.views_per_chunk)
        b = lay.texel_block
        out = np.empty((lay.height, lay.width, 3), np.float32)
        for br in range(lay.block_rows):
            for bc in range(lay.block_cols):
                out[br * b : (br + 1) * b, bc * b : (bc + 1) * b] = self._chunk(br, bc, g)[:, :, k, int(i)]
        return out

    def texel_block(self, iv0: int, iv1: int, iu0: int, iu1: int) -> np.ndarray:
        """(iv1-iv0, iu1-iu0, views, lights, 3) float32: every view and light of a block of texels."""
        lay = self.layout
        out = np.empty((iv1 - iv0, iu1 - iu0, lay.views, lay.lights, 3), np.float32)
        for part, (r, c), views in self.chunk_parts(iv0, iv1, iu0, iu1):
            out[r : r + part.shape[0], c : c + part.shape[1], views.start : views.stop] = part
        return out

    def chunk_parts(self, iv0: int, iv1: int, iu0: int, iu1: int):
        """The pieces of the chunks that hold a block of texels, one at a time: (values (rows,
        columns, the chunk's views, lights, 3), a view of the chunk's memory map; (row, column)
        where they start in the block; the range of views they hold)."""
        lay = self.layout
        b = lay.texel_block
        for br in range(iv0 // b, -(-iv1 // b)):
            for bc in range(iu0 // b, -(-iu1 // b)):
                r0, r1 = max(iv0, br * b), min(iv1, (br + 1) * b)
                c0, c1 = max(iu0, bc * b), min(iu1, (bc + 1) * b)
                for g in range(lay.view_groups):
                    part = self._chunk(br, bc, g)[r0 - br * b : r1 - br * b, c0 - bc * b : c1 - bc * b]
                    yield part, (r0 - iv0, c0 - iu0), lay.view_range(g)

    def gather(self, iv: np.ndarray, iu: np.ndarray, o: np.ndarray, i: np.ndarray) -> np.ndarray:
        """(N, 3) float32 values at arbitrary (iv, iu, o, i) index arrays."""
        lay = self.layout
        b = lay.texel_block
        iv, iu, o, i = (np.asarray(a, np.int64).ravel() for a in np.broadcast_arrays(iv, iu, o, i))
        key = (iv // b) * (lay.block_cols * lay.view_groups) + (iu // b) * lay.view_groups + o // lay.views_per_chunk
        out = np.empty((len(iv), 3), np.float32)
        order = np.argsort(key, kind="stable")
        bounds = np.flatnonzero(np.diff(key[order])) + 1
        for part in np.split(order, bounds):
            if len(part) == 0:
                continue
            p0 = part[0]
            chunk = self._chunk(int(iv[p0] // b), int(iu[p0] // b), int(o[p0] // lay.views_per_chunk))
            out[part] = chunk[iv[part] % b, iu[part] % b, o[part] % lay.views_per_chunk, i[part]]
        return out

    def level_sums(self) -> LevelSums | None:
        """The stored values' LevelSums, added up over the view groups in order; None where a
        group has none (a store written before they were kept)."""
        lay = self.layout
        hw, total = (
            lay.height * lay.width,
            LevelSums(np.zeros((lay.height, lay.width)), np.zeros(lay.views), np.zeros((3, lay.lights)), 0.0),
        )
        for g in range(lay.view_groups):
            views = lay.view_range(g)
            try:
                sums = np.load(self.path / _sums_name(g))
            except (OSError, ValueError):
                return None
            if sums.shape != (hw + len(views) + 3 * lay.lights + 1,):
                return None
            total.texel += sums[:hw].reshape(lay.height, lay.width)
            total.view[views.start : views.stop] = sums[hw : hw + len(views)]
            total.channel_light += sums[hw + len(views) : -1].reshape(3, lay.lights)
            total.squares += float(sums[-1])
        return total

    def nbytes_on_disk(self) -> int:
        return sum(f.stat().st_size for f in self.path.iterdir() if f.is_file())


def release_pages(array) -> None:
    """Drop the resident pages of a memory-mapped array (np.memmap, np.load's mmap_mode, or a view
    of one). A mapping keeps every page it touched resident, and counted in the process's memory,
    until it is unmapped: a pass over a map of gigabytes would hold all of it. The data stays in
    the file (and the page cache); a later access reads it again. No-op for other arrays."""
    while array is not None:
        mapping = array if isinstance(array, mmap.mmap) else getattr(array, "_mmap", None)
        if mapping is not None:
            if hasattr(mapping, "madvise"):
                mapping.madvise(mmap.MADV_DONTNEED)
            return
        array = getattr(array, "base", None)
