"""Light interpolation that keeps shadows (usdbtf.renderer.light_shadows), against a tile whose
shadows are known in closed form: a thin plate floating over the ground."""

import numpy as np

from usdbtf.core.directions import grid_directions
from usdbtf.renderer.light_shadows import shadowed_light_weights

DEPTH = 0.5  # the ground, below the reference plane (metres; the tile is 1 x 1 m)
PLATE = 0.25  # the plate's depth: a thin strip 0.3 <= x < 0.5, along the whole of y
STRIP = (0.3, 0.5)
SIZE = 128  # VMF texels a side


def _on_strip(x):
    f = np.mod(x, 1.0)
    return (f >= STRIP[0]) & (f < STRIP[1])


def _vmf(dirs):
    """(D, SIZE, SIZE) the plate tile's VMF: the distance along -w from each texel centre on the
    reference plane to the plate, or else to the ground."""
    x = (np.arange(SIZE) + 0.5) / SIZE
    t_plate = PLATE / dirs[:, 2]
    at_plate = x[None, :] - dirs[:, :1] * t_plate[:, None]
    row = np.where(_on_strip(at_plate), t_plate[:, None], DEPTH / dirs[:, 2:3])  # (D, SIZE): constant in y
    return np.ascontiguousarray(np.broadcast_to(row[:, None, :], (len(dirs), SIZE, SIZE)), np.float32)


def _shadowed(x, w):
    """Whether ground points at x are in the plate's shadow for the light from unit vector w."""
    return _on_strip(x + w[0] * (DEPTH - PLATE) / w[2])


def test_the_shadow_moves_with_the_light_between_grid_directions():
    """A light between grid directions (theta 45, phi 10 degrees on the 8 x 16 grid): its four
    neighbours' shadows of the plate lie up to 0.1 m apart (half the strip). Blending them
    cross-fades the shadow over a quarter of the ground (measured 24.7 %: visibility neither 0
    nor 1); the neighbours whose baked shadow agrees with the VMF's test for the light give the
    closed-form shadow but at its two edges, a texel and a march step wide (3.2 % of the points
    wrong; the mean visibility error 0.104 -> 0.030)."""
    directions = grid_directions(8, 16)
    dirs = np.ascontiguousarray(directions.vectors, np.float64)
    vmf = _vmf(dirs)
    theta, phi = np.radians(45.0), np.radians(10.0)
    light = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    rng = np.random.default_rng(3)
    n = 4000
    hit = np.column_stack([rng.random(n), rng.random(n), np.full(n, -DEPTH)])
    wi = np.broadcast_to(light, (n, 3)).copy()
    idx = np.empty((n, 4), np.int64)
    weights = np.empty((n, 4))
    shadowed_light_weights(hit, wi, vmf, dirs, 8, 16, 1.0, 1.0, DEPTH, idx, weights)
    # What the bake saw at each neighbour (in closed form), blended with each set of weights.
    lit_at_grid = ~_shadowed(hit[:, :1], dirs[idx].transpose(2, 0, 1))
    kept = np.sum(weights * lit_at_grid, axis=1)
    grid_idx, grid_weights = directions.interpolation(wi)
    assert np.array_equal(grid_idx, idx)
    blended = np.sum(grid_weights * lit_at_grid, axis=1)
    truth = (~_shadowed(hit[:, 0], light)).astype(float)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    cross_faded = np.mean((blended > 1e-6) & (blended < 1 - 1e-6))
    assert cross_faded > 0.2
    # Two edges of the shadow, a texel and a march step wide each, may miss.
    wrong = np.abs(kept - truth) > 1e-6
    assert wrong.mean() < 4 * 2 / SIZE, wrong.mean()
    assert np.mean(np.abs(blended - truth) > 1e-6) > 5 * wrong.mean()


def test_at_a_grid_direction_the_weights_are_the_interpolations():
    """A light exactly at a grid direction: one neighbour has all the weight, and it is kept
    whatever its shadow (the march along it is its own shadow test)."""
    directions = grid_directions(8, 16)
    dirs = np.ascontiguousarray(directions.vectors, np.float64)
    vmf = _vmf(dirs)
    d = 3 * 16 + 2
    n = 500
    rng = np.random.default_rng(4)
    hit = np.column_stack([rng.random(n), rng.random(n), np.full(n, -DEPTH)])
    wi = np.broadcast_to(dirs[d], (n, 3)).copy()
    idx = np.empty((n, 4), np.int64)
    weights = np.empty((n, 4))
    shadowed_light_weights(hit, wi, vmf, dirs, 8, 16, 1.0, 1.0, DEPTH, idx, weights)
    grid_idx, grid_weights = directions.interpolation(wi)
    np.testing.assert_array_equal(idx, grid_idx)
    np.testing.assert_allclose(weights, grid_weights, atol=1e-12)
