"""The footprint filter of the renderer's BTF lookups (usdbtf.renderer.footprint): the levels are
the texels' box averages, a lookup reads the level its footprint asks for with the right odds,
and in a render it takes the tile's pattern out of the noise without moving the image."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import render_scenes as rs

import usdbtf
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.renderer.btf_eval import BtfLookups, BtfSampler
from usdbtf.renderer.footprint import half_pyramid, level_count, level_view, pick_levels, pyramid_bytes

SAMPLES = Path(__file__).resolve().parents[1] / "sample_stages"
GRID = grid_directions(8, 16)


@pytest.fixture(scope="module")
def block_bake(tmp_path_factory):
    """The block tile at 8 x 8 texels (direct light): a pattern a few texels wide."""
    out = tmp_path_factory.mktemp("footprint") / "block_btf.usda"
    usdbtf.bake(
        str(SAMPLES / "block.usda"),
        out,
        BakeSettings(directions=GRID, resolution=(8, 8), spp=2, bounces=0, keep_raw=True),
    )
    return out


def _halves(rng, shape) -> np.ndarray:
    return rng.uniform(0.0, 4.0, shape).astype(np.float16).view(np.uint16)


def test_each_level_is_the_box_average_of_the_one_below_until_a_side_is_odd():
    rng = np.random.default_rng(0)
    base = _halves(rng, (8, 4, 5, 3))
    pyramid = half_pyramid(base)
    levels = [level_view(base, pyramid, k) for k in range(pyramid.count)]
    assert [level.shape for level in levels] == [(8, 4, 5, 3), (4, 2, 5, 3), (2, 1, 5, 3)]
    assert level_count(8, 4) == 3 and level_count(6, 4) == 2 and level_count(5, 8) == 1
    for below, above in zip(levels, levels[1:]):
        b = below.view(np.float16).astype(np.float32)
        expected = 0.25 * (b[0::2, 0::2] + b[1::2, 0::2] + b[0::2, 1::2] + b[1::2, 1::2])
        np.testing.assert_allclose(above.view(np.float16).astype(np.float32), expected, rtol=2.0**-10)
    assert pyramid.nbytes == pyramid_bytes(base.nbytes, 8, 4) == levels[1].nbytes + levels[2].nbytes


def test_a_footprint_picks_the_two_levels_around_it_with_the_odds_that_interpolate():
    """log2 of 2^1.25 texels: level 1 three times in four, level 2 once; what is left of each
    random number stays uniform within each level; points and huge footprints clamp."""
    rng = np.random.default_rng(1)
    n = 200_000
    xi = rng.random(n)
    level, rest = pick_levels(np.full(n, 2.0**1.25), xi, 4)
    assert set(np.unique(level)) == {1, 2}
    assert (level == 2).mean() == pytest.approx(0.25, abs=0.005)
    for k in (1, 2):
        counts, _ = np.histogram(rest[level == k], bins=10, range=(0.0, 1.0))
        assert counts.min() > 0.95 * counts.mean() and counts.max() < 1.05 * counts.mean()
    level, rest = pick_levels(np.array([0.0, 0.5, 1.0, 1e9]), np.array([0.1, 0.2, 0.3, 0.4]), 4)
    np.testing.assert_array_equal(level, [0, 0, 0, 3])
    np.testing.assert_allclose(rest, [0.1, 0.2, 0.3, 0.4])


def test_a_footprint_as_wide_as_the_tile_reads_the_mean_of_its_texels(block_bake):
    """At the last level (one texel) every lookup at a grid view and light gives the tile's mean
    value there: the mean of the decoded values over the texels, to half precision; with the
    filter off (or no footprint) the same lookups give the texels' own values."""
    sampler = BtfSampler(usdbtf.open_btf(block_bake))
    assert sampler.form == "values"
    rng = np.random.default_rng(2)
    n = 64
    fu, fv = rng.random(n), rng.random(n)
    view, light = 2 * 16 + 3, 1 * 16 + 7
    wo, wi = np.tile(GRID.vectors[view], (n, 1)), np.tile(GRID.vectors[light], (n, 1))
    xi = rng.random((n, 3))
    size = sampler.btf.record.tile_size[0]
    mean = sampler.values.view(np.float16).astype(np.float32)[:, :, view, light].mean(axis=(0, 1))
    filtered = sampler(fu, fv, wo, wi, xi, footprint=np.full(n, 2.0 * size))
    np.testing.assert_allclose(filtered, np.tile(mean, (n, 1)), rtol=2.0**-10)
    plain = sampler(fu, fv, wo, wi, xi)
    off = sampler(fu, fv, wo, wi, xi, footprint=np.full(n, 2.0 * size), lookups=BtfLookups(footprint_filter="none"))
    np.testing.assert_array_equal(plain, off)
    assert plain.std(axis=0).max() > 10 * filtered.std(axis=0).max()
    assert sampler.nbytes == sampler.value_bytes + sampler._levels["values"].nbytes


def test_without_decoded_values_nothing_is_filtered_the_dome_integral_included(block_bake):
    """A raw sampler (--raw) reads no decoded values, so it has no levels: its lookups and its
    light integrals (the dome's control variate) both stay at level 0 whatever the footprint, or
    the control would subtract values of another level than its integral's."""
    sampler = BtfSampler(usdbtf.open_btf(block_bake), raw=True)
    rng = np.random.default_rng(4)
    n = 32
    fu, fv = rng.random(n), rng.random(n)
    wo = np.tile(GRID.vectors[2 * 16 + 3], (n, 1))
    xi = rng.random((n, 3))
    wide = np.full(n, 2.0 * sampler.btf.record.tile_size[0])
    np.testing.assert_array_equal(sampler.ambient(fu, fv, wo, xi, footprint=wide), sampler.ambient(fu, fv, wo, xi))
    wi = np.tile(GRID.vectors[16 + 7], (n, 1))
    np.testing.assert_array_equal(sampler(fu, fv, wo, wi, xi, footprint=wide), sampler(fu, fv, wo, wi, xi))
    assert not sampler._levels


def _far_quad_renders(bake, path, lookups, seeds):
    """(S, 48, 48, 3) renders of a quad of 120 x 120 block tiles seen from above at a slant, 96
    tiles across the image (a pixel about 16 texels wide), sun and dome, one seed each."""
    from usdbtf.renderer.pipeline import render_scene
    from usdbtf.usd.render_scene import read_render_scene

    size = 120 * usdbtf.open_btf(bake).record.tile_size[0]
    scene = rs.quad_scene(path, bake, size, (0.3, 0.2, 0.9), (-0.4, 0.3, 0.8), dome=0.5, span=0.8 * size)
    read = read_render_scene(str(scene))
    options = dict(resolution=(48, 48), spp=4, bounces=1, lookups=lookups)
    return np.stack([render_scene(read, seed=s, **options).image[..., :3] for s in seeds])


def test_a_far_patterned_surface_renders_the_same_image_with_far_less_noise(block_bake, tmp_path):
    """Many block tiles under each pixel: with the footprint filter the image agrees with the
    unfiltered one (8 x 8-pixel blocks within their noise, the means within 1 %), and two seeds of
    it differ far less, the tile's pattern no longer sampled a texel at a time (measured: RMS 0.012
    against 0.087 a seed; 0.037 against 0.071 with 40 tiles, 5 texels a pixel)."""
    images = {
        name: _far_quad_renders(block_bake, tmp_path / f"{name}.usda", BtfLookups(footprint_filter=name), range(8))
        for name in ("mip", "none")
    }
    noise = rs.agree_blockwise(images)
    assert noise["mip"] < 0.35 * noise["none"], noise
