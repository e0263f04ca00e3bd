"""A PNG grid of BTF slices: rows are view directions, columns light directions."""

from __future__ import annotations

import numpy as np

from usdbtf.formats.btf import BTF


def pick_directions(btf: BTF, count: int) -> list[int]:
    """`count` direction indices spread from the pole toward the horizon, at varying azimuths."""
    d = btf.directions
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    targets = np.linspace(theta.min(), theta.max() * 0.85, count)
    phis = np.linspace(0.0, np.pi, count, endpoint=False)
    wanted = np.stack([np.sin(targets) * np.cos(phis), np.sin(targets) * np.sin(phis), np.cos(targets)], axis=1)
    return [int(np.argmax(d @ w)) for w in wanted]


def slice_grid(btf: BTF, views: list[int], lights: list[int], border: int = 2) -> np.ndarray:
    w, h = btf.resolution
    grid = np.ones((len(views) * (h + border) + border, len(lights) * (w + border) + border, 3), np.float32)
    for r, o in enumerate(views):
        for c, i in enumerate(lights):
            y = border + r * (h + border)
            x = border + c * (w + border)
            # Row 0 of a BTF image is v = 0; flip so that +v points up in the picture.
            grid[y : y + h, x : x + w] = btf.image(o, i)[::-1]
    return grid


def write_slice_grid(btf: BTF, path: str, count: int = 4, min_size: int = 512) -> None:
    """Write a count x count grid of slices as a PNG, pixels repeated so that it is at least
    `min_size` wide (a 32-texel BTF is otherwise too small to see)."""
    from usdbtf.formats.images import write_png

    dirs = pick_directions(btf, count)
    grid = slice_grid(btf, dirs, dirs)
    scale = max(1, -(-min_size // grid.shape[1]))
    write_png(path, np.repeat(np.repeat(grid, scale, axis=0), scale, axis=1))
