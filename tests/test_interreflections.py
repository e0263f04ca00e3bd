"""Interreflections (issue 4): the network of points against known answers and against brute force.

Tiles are 1 m x 1 m; bakes are small (8 x 16 directions so that hemisphere sums are meaningful,
8 x 8 texels, 2 x 2 samples) and the network sparse (16k points), so the file runs in about a
minute. Measured figures for these tolerances are in the test docstrings.
"""

from __future__ import annotations

import numpy as np
import pytest

import usdbtf
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.core.tilespec import MaterialSpec, MeshSpec, TileSpec, grid_mesh
from usdbtf.tools.samples.shapes import vgroove
from usdbtf.usd.tile_writer import write_tile_stage

DIRS = grid_directions(8, 16)
GI = dict(directions=DIRS, resolution=(8, 8), spp=2, network_points=16384, keep_raw=True)


def block_tile(glossy: bool = True) -> TileSpec:
    """A red block (open at the bottom) on a grey ground: coloured interreflections, with a glossy
    ground (GGX, specular workflow) or, for Mitsuba, everything Lambertian (displayColor)."""
    lo, hi, top = 0.3, 0.7, 0.3
    p = np.array(
        [
            [lo, lo, 0],
            [hi, lo, 0],
            [hi, hi, 0],
            [lo, hi, 0],
            [lo, lo, top],
            [hi, lo, top],
            [hi, hi, top],
            [lo, hi, top],
        ],
        float,
    )
    quads = [[4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    red, grey = (0.9, 0.2, 0.1), (0.5, 0.5, 0.5)
    if not glossy:
        return TileSpec(
            [
                MeshSpec("block", p, np.full(5, 4), np.array(quads).ravel(), display_color=red),
                grid_mesh("ground", 4, 4, display_color=grey),
            ],
            tile_size=(1.0, 1.0),
            tile_origin=(0.0, 0.0),
        )
    block = MeshSpec("block", p, np.full(5, 4), np.array(quads).ravel(), material="red")
    ground = grid_mesh("ground", 4, 4, material="glossy")
    mats = [
        MaterialSpec("red", diffuse=red, roughness=1.0),
        MaterialSpec("glossy", diffuse=grey, specular=(0.3, 0.3, 0.3), roughness=0.5, use_specular_workflow=True),
    ]
    return TileSpec([block, ground], materials=mats, tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0))


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    """{(tile, name): BTF} for named settings, baked once."""
    root = tmp_path_factory.mktemp("gi")
    tiles = {"groove": lambda: vgroove(90.0, kd=1.0), "block": block_tile, "lambert": lambda: block_tile(False)}
    cache = {}

    def get(tile: str, name: str, **settings):
        key = (tile, name)
        if key not in cache:
            stage = root / f"{tile}.usda"
            if not stage.exists():
                write_tile_stage(stage, tiles[tile]())
            out = root / f"{tile}_{name}_btf.usda"
            usdbtf.bake(str(stage), out, BakeSettings(**{**GI, **settings}))
            cache[key] = usdbtf.open_btf(out)
        return cache[key]

    return get


def solid_angles(btf) -> np.ndarray:
    """Solid angle of each grid direction's cell (theta bands x phi sectors)."""
    n_theta, n_phi = btf.record.direction_grid
    theta = np.arccos(btf.directions[:, 2])
    half = np.pi / 4 / n_theta
    return (np.cos(theta - half) - np.cos(theta + half)) * 2 * np.pi / n_phi


def reflected_fraction(btf, light: int) -> np.ndarray:
    """(1/pi) sum_o BTF(o, light) cos(theta_o) d(omega_o) / cos(theta_i), per channel: 1 when all
    the light a surface receives leaves it."""
    d = btf.directions
    dom = solid_angles(btf)
    total = sum(btf.raw_image(o, light).mean(axis=(0, 1)) * d[o, 2] * dom[o] for o in range(len(d)))
    return total / np.pi / d[light, 2]


LIGHTS = [0, 16 * 4 + 3, 16 * 6 + 9]  # theta 5.6, 50.6 and 73.1 degrees


def test_white_groove_reflects_all_light_it_receives(bakes):
    """White furnace: a periodic 90-degree V-groove with kd = 1 absorbs nothing. Direct light alone
    leaves about 0.71 of it (measured 0.704 at 5.6 deg); 4 bounces through the network bring it
    within 3 % of all (measured 0.985, 0.990, 1.004), as does brute-force path tracing (0.987-1.002;
    `python benchmarks/bench_interreflections.py accuracy`)."""
    direct = bakes("groove", "direct", bounces=0)
    network = bakes("groove", "network4", bounces=4)
    paths = bakes("groove", "paths4", bounces=4, gi="pathtrace", links=16)
    assert reflected_fraction(direct, 0) == pytest.approx(np.full(3, 0.71), abs=0.01)
    for light in LIGHTS:
        assert reflected_fraction(direct, light).max() < 0.85
        np.testing.assert_allclose(reflected_fraction(network, light), 1.0, atol=0.03)
        np.testing.assert_allclose(reflected_fraction(paths, light), 1.0, atol=0.03)


def test_more_bounces_reflect_more(bakes):
    fractions = [reflected_fraction(bakes("groove", f"network{b}", bounces=b), LIGHTS[1])[0] for b in (1, 2, 4)]
    assert fractions[0] < fractions[1] < fractions[2]


def test_interreflections_only_add_light(bakes):
    """The direct part is the same bake (same seed); what interreflections add is never negative."""
    direct = bakes("block", "direct", bounces=0)
    gi = bakes("block", "network3", bounces=3)
    added = 0.0
    for o in range(0, len(DIRS), 7):
        for i in range(0, len(DIRS), 5):
            extra = gi.raw_image(o, i) - direct.raw_image(o, i)
            assert extra.min() >= -1e-6
            added += extra.sum()
    assert added > 0


def block_means(image: np.ndarray, block: int = 4) -> np.ndarray:
    h, w, c = image.shape
    return image.reshape(h // block, block, w // block, block, c).mean(axis=(1, 3))


@pytest.mark.parametrize("tile", ["groove", "block"])
def test_network_agrees_with_path_tracing(bakes, tile):
    """The network against brute-force path tracing (--gi pathtrace, 16 paths per hit point), same
    light visibility, 3 bounces, on the interreflected light alone (the bakes minus direct light).
    Over the pairs checked, the mean of the indirect light agrees within 6 % of its value and the
    4 x 4-texel block means within 0.03 on average (measured: groove -0.7 %, 0.015; glossy block
    -2.1 %, 0.005; the block differences are mostly the path tracer's noise at 16 paths per sample)."""
    direct = bakes(tile, "direct", bounces=0)
    network = bakes(tile, "network3", bounces=3)
    paths = bakes(tile, "paths3", bounces=3, gi="pathtrace", links=16)
    a_sum = b_sum = block_err = 0.0
    pairs = [(o, i) for o in range(0, len(DIRS), 11) for i in range(3, len(DIRS), 13)]
    for o, i in pairs:
        base = direct.raw_image(o, i)
        a = network.raw_image(o, i) - base
        b = paths.raw_image(o, i) - base
        a_sum += a.mean()
        b_sum += b.mean()
        block_err += np.abs(block_means(a) - block_means(b)).mean()
    assert b_sum > 0
    assert abs(a_sum - b_sum) <= 0.06 * b_sum
    assert block_err / len(pairs) <= 0.03


def test_same_seed_same_numbers(bakes, tmp_path):
    first = bakes("block", "network3", bounces=3)
    out = tmp_path / "again_btf.usda"
    usdbtf.bake(first.record.source, out, BakeSettings(**{**GI, "bounces": 3}))
    again = usdbtf.open_btf(out)
    for o, i in [(0, 0), (40, 77), (127, 5)]:
        np.testing.assert_array_equal(first.raw_image(o, i), again.raw_image(o, i))


def test_light_escaping_through_a_hole_stays_dark(tmp_path):
    """A white strip over half the footprint: view rays through the other half escape, and must
    stay exactly 0 with bounces; the flat strip sees no geometry, so it gets no indirect light."""
    strip = grid_mesh("strip", 2, 2, size=(0.5, 1.0), display_color=(1, 1, 1))
    spec = TileSpec([strip], tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0))
    stage = write_tile_stage(tmp_path / "strip.usda", spec)
    out = tmp_path / "strip_btf.usda"
    usdbtf.bake(str(stage), out, BakeSettings(**{**GI, "directions": grid_directions(2, 4), "bounces": 3}))
    btf = usdbtf.open_btf(out)
    for o in range(8):
        for i in range(8):
            img = btf.raw_image(o, i)
            hole = np.isinf(btf.vmf(o))
            assert np.all(img[hole] == 0)
    # Straight down, the strip is lit exactly as without interreflections: a flat strip sees no geometry.
    top = btf.raw_image(0, 0)
    np.testing.assert_allclose(top[:, :4], btf.directions[0, 2], rtol=1e-5)


def test_network_agrees_with_mitsuba(bakes):
    """Against an independent path tracer: Mitsuba 3's `path` integrator (max_depth = bounces + 2,
    no Russian roulette) minus its `direct` integrator at the same sample points, on the Lambertian
    coloured block, 3 bounces, exact shadows in both; mean interreflected light over 24 (view,
    light) pairs. Mitsuba's own noise here is about 1 % (two seeds differed by 0.8 %); measured
    on 50 pairs (benchmarks/bench_interreflections.py accuracy): network -1.6 %, --gi pathtrace
    +0.2 %."""
    mitsuba_scene = pytest.importorskip("mitsuba_scene")
    spec = block_tile(glossy=False)
    exact = dict(shadows="exact", bounces=3)
    direct = bakes("lambert", "direct-exact", shadows="exact", bounces=0)
    network = bakes("lambert", "network3-exact", **exact)
    pairs = [(o, i) for o in range(0, len(DIRS), 17) for i in range(5, len(DIRS), 43)][:24]
    copies = mitsuba_scene.copies_needed(spec, DIRS.vectors) + 1
    plain = mitsuba_scene.MitsubaTile(spec, copies, integrator={"type": "direct"})
    paths = mitsuba_scene.MitsubaTile(spec, copies, integrator={"type": "path", "max_depth": 5, "rr_depth": 100})
    ours = theirs = 0.0
    for o, i in pairs:
        wi, wo = DIRS.vectors[i], DIRS.vectors[o]
        rng = lambda: np.random.default_rng([o, i])  # noqa: E731 - the same points for both integrators
        base = plain.stratum_samples(plain.scene(wi), wo, (8, 8), 2, 16, rng()).mean()
        full = paths.stratum_samples(paths.scene(wi), wo, (8, 8), 2, 16, rng()).mean()
        theirs += full - base
        ours += (network.raw_image(o, i) - direct.raw_image(o, i)).mean()
    assert theirs > 0
    assert abs(ours - theirs) <= 0.05 * theirs
