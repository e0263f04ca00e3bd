"""A BTF's light importance (usdbtf.core.light_cells), from the raw store in one pass over blocks of
texels: what the renderer samples bounces off BTF surfaces from (docs/FORMAT.md section 5). It
comes from the raw values, not the compressed ones: the renderer's estimate stays unbiased with any
density it can both draw from and evaluate, and this one is what the BTF reflects."""

from __future__ import annotations

import numpy as np

from usdbtf.compress.blocks import texel_blocks
from usdbtf.core.compress_settings import DEFAULT_BLOCK_BYTES
from usdbtf.core.light_cells import cell_shape, texel_importance
from usdbtf.formats.store import RawStore


def light_importance(store: RawStore, grid: tuple[int, int], block_bytes: int = DEFAULT_BLOCK_BYTES) -> np.ndarray:
    """(H, W, C, C) float32: per texel and view cell, the albedo through each light cell."""
    lay = store.layout
    if lay.views != grid[0] * grid[1] or lay.lights != lay.views:
        raise ValueError(f"a raw store of {lay.views}x{lay.lights} directions is not of a {grid[0]}x{grid[1]} grid")
    rings, sectors = cell_shape(grid)
    out = np.zeros((lay.height, lay.width, rings * sectors, rings * sectors), np.float32)
    # the float64 grey values of a block take two thirds of its float32 RGB: the same budget
    per_texel = lay.views * lay.lights * 3 * 4
    for iv0, iv1, iu0, iu1 in texel_blocks(lay.height, lay.width, lay.texel_block, max(1, block_bytes // per_texel)):
        block = store.texel_block(iv0, iv1, iu0, iu1)
        m = (iv1 - iv0) * (iu1 - iu0)
        out[iv0:iv1, iu0:iu1] = texel_importance(block.reshape(m, lay.views, lay.lights, 3), grid).reshape(
            iv1 - iv0, iu1 - iu0, rings * sectors, rings * sectors
        )
    return out
