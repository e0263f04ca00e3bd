"""The fallback's relief maps (usdbtf.shade.relief) against closed forms: a flat plane, a V-groove,
the lobes of a half-metallic plane, and a tile with a hole."""

from __future__ import annotations

import numpy as np
import render_scenes as rs

import usdbtf
from usdbtf.core.directions import grid_directions
from usdbtf.core.materials import Material, TextureInput, shading_normals
from usdbtf.core.precomputed import sample_grid
from usdbtf.core.settings import BakeSettings
from usdbtf.core.tilespec import MaterialSpec, MeshSpec, TileSpec
from usdbtf.core.trace import PeriodicTracer
from usdbtf.formats.images import read_pixels
from usdbtf.shade.relief import relief_maps
from usdbtf.tools.samples.shapes import plane, vgroove
from usdbtf.usd.read import read_tile
from usdbtf.usd.tile_writer import write_tile_stage


def _maps(tmp_path, spec, size=8, spp=6, seed=3):
    scene = read_tile(str(write_tile_stage(tmp_path / "tile.usda", spec)))
    return relief_maps(PeriodicTracer(scene), sample_grid(scene, size, size, spp), np.random.default_rng(seed))


def test_a_flat_plane_has_a_flat_normal_map_zero_height_and_no_occlusion(tmp_path):
    maps = _maps(tmp_path, plane())
    np.testing.assert_allclose(maps.normal, np.broadcast_to([0, 0, 1], maps.normal.shape), atol=1e-6)
    np.testing.assert_allclose(maps.height, 0.0, atol=1e-6)
    np.testing.assert_allclose(maps.occlusion, 1.0)
    np.testing.assert_allclose(maps.coverage, 1.0)


def groove_occlusion(x: np.ndarray) -> np.ndarray:
    """The 90-degree groove z = -x on its left facet (0 < x < 0.5): a point there sees the sky
    between its own facet (tangent up-left) and the opposite ridge at (1, 0). For an infinitely
    long groove the cosine-weighted share between in-plane angles phi1 and phi2 from the normal is
    (sin phi2 - sin phi1) / 2, with phi1 = -90 degrees."""
    to_ridge = np.stack([1.0 - x, x], axis=-1)  # (dx, dz) from (x, -x) to (1, 0)
    tangent = np.array([1.0, -1.0]) / np.sqrt(2.0)  # down the facet: +90 degrees from the normal
    sin_phi = (to_ridge @ tangent) / np.linalg.norm(to_ridge, axis=-1)
    return (1.0 + sin_phi) / 2.0


def test_a_v_groove_gives_its_slope_depth_and_occlusion_in_closed_form(tmp_path):
    """8 texels across the 90-degree groove, the crease on a texel border: every texel lies on one
    facet, so its normal is the facet's, its height near the facet's height at the texel centre
    (a linear function's mean), and its occlusion the closed form averaged over the texel."""
    maps = _maps(tmp_path, vgroove(90.0))
    x = (np.arange(8) + 0.5) / 8
    left = x < 0.5
    s = 1 / np.sqrt(2)
    expected_normal = np.where(left[:, None], [s, 0, s], [-s, 0, s])
    np.testing.assert_allclose(maps.normal, np.broadcast_to(expected_normal, (8, 8, 3)), atol=1e-5)
    # The samples are jittered within 6 x 6 strata: their mean x is the centre's within about 0.003.
    np.testing.assert_allclose(maps.height, np.broadcast_to(np.abs(2 * x - 1) / 2, (8, 8)), atol=0.01)
    fine = (np.arange(8)[:, None] + (np.arange(200) + 0.5)[None, :] / 200) / 8  # 200 points a texel
    mirrored = np.where(fine < 0.5, fine, 1.0 - fine)  # the right facet is the left one mirrored
    expected = groove_occlusion(mirrored).mean(axis=1)
    # A column of 8 texels holds 8 x 36 x 16 = 4,608 rays: standard error about 0.007.
    np.testing.assert_allclose(maps.occlusion.mean(axis=0), expected, atol=0.025)
    assert expected.min() < 0.6 < 0.8 < expected.max()  # the test can tell the bottom from the ridges


def test_the_lobes_are_the_tiles_own_in_the_specular_workflow(tmp_path):
    """A plane with a half-metallic UsdPreviewSurface: the maps carry (1 - m) kd as the diffuse colour,
    (1 - m) 0.04 + m kd as the specular colour and its roughness; a Lambertian tile has no lobe."""
    kd = np.array([0.6, 0.3, 0.2])
    spec = plane()
    spec.meshes[0].material = "half_metal"
    spec.materials = [MaterialSpec("half_metal", diffuse=tuple(kd), metallic=0.5, roughness=0.4)]
    maps = _maps(tmp_path, spec, size=4, spp=2)
    np.testing.assert_allclose(maps.diffuse, np.broadcast_to(0.5 * kd, (4, 4, 3)), atol=1e-6)
    np.testing.assert_allclose(maps.specular, np.broadcast_to(0.02 + 0.5 * kd, (4, 4, 3)), atol=1e-6)
    np.testing.assert_allclose(maps.roughness, 0.4, atol=1e-6)
    lambert = _maps(tmp_path / "l", plane(kd=0.5), size=4, spp=2)
    np.testing.assert_allclose(lambert.diffuse, 0.5, atol=1e-6)
    np.testing.assert_allclose(lambert.specular, 0.0)
    np.testing.assert_allclose(lambert.roughness, 1.0)


def test_holes_show_in_the_coverage(tmp_path):
    """A plate covering the left half of the tile: coverage 1 there and 0 beyond, with the hole's
    normal straight up and its occlusion 1."""
    half = MeshSpec(
        "half", np.array([[0, 0, 0], [0.5, 0, 0], [0.5, 1, 0], [0, 1, 0]], float), np.array([4]), np.arange(4)
    )
    maps = _maps(tmp_path, TileSpec([half], tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0)), size=4, spp=4)
    np.testing.assert_allclose(maps.coverage, np.broadcast_to([1, 1, 0, 0], (4, 4)))
    np.testing.assert_allclose(maps.normal[:, 2:], np.broadcast_to([0, 0, 1], (4, 2, 3)))
    np.testing.assert_allclose(maps.occlusion, 1.0)


def test_the_normal_map_bends_the_shading_normal_in_the_st_frame():
    """A flat triangle in z = 0 with a constant normal map (0.6, 0, 0.8): with s along +x the normal
    tips toward +x, with s along +y toward +y, and with st mirrored (s along -x) toward -x."""
    encoded = np.array([[[0.8, 0.5, 0.9]]], np.float32)  # 0.5 + 0.5 (0.6, 0, 0.8)
    normal_map = TextureInput(
        image=encoded, channels=(0, 1, 2), scale=np.array([2, 2, 2, 1.0]), bias=np.array([-1, -1, -1, 0.0])
    )
    material = [Material("mapped", normal=normal_map)]
    corners = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
    normals = np.broadcast_to([0.0, 0.0, 1.0], (1, 3, 3))
    one = (np.zeros(1, int), np.zeros(1, int), np.full(1, 0.3), np.full(1, 0.3))
    for st, expected in (
        ([[0, 0], [1, 0], [0, 1]], [0.6, 0, 0.8]),
        ([[0, 0], [0, 1], [1, 0]], [0, 0.6, 0.8]),
        ([[0, 0], [-1, 0], [0, 1]], [-0.6, 0, 0.8]),
    ):
        st_corners = np.array([st], float)
        ns = shading_normals(material, one[0], corners, normals, st_corners, one[1], one[2], one[3])
        np.testing.assert_allclose(ns[0], expected, atol=1e-6)


def test_the_v_grooves_fallback_renders_its_two_facets(tmp_path):
    """The baked V-groove's fallback on a flat quad, seen straight down under a sun 30 degrees off
    +Z toward +X: the maps' normals light the left facets with cos 15 degrees and the right ones
    with cos 75 degrees (the albedo-only fallback gave one flat shade); radiance kd E cos / pi with
    kd the fallback's diffuse map where the pixel sees it."""
    bake = tmp_path / "groove_btf.usda"
    usdbtf.bake(
        str(write_tile_stage(tmp_path / "groove.usda", vgroove(90.0))),
        bake,
        BakeSettings(directions=grid_directions(4, 8), resolution=(8, 8), spp=2, bounces=0),
    )
    sun = (np.sin(np.radians(30)), 0.0, np.cos(np.radians(30)))
    scene = rs.quad_scene(tmp_path / "scene.usda", bake, 8.0, (0, 0, 1), light=sun, intensity=2.0, span=4.0)
    image = usdbtf.render(scene, resolution=(64, 64), spp=4, bounces=0, method="preview", jitter=False)
    x = 2.0 + (np.arange(64) + 0.5) * 4.0 / 64  # the camera spans 4 tile repeats from x = 2
    u = np.mod(x, 1.0)
    pixels, _ = read_pixels(usdbtf.open_btf(bake).record.fallback["diffuseColor"])
    kd = TextureInput(image=pixels, channels=(0,)).sample(np.stack([u, np.full(64, 0.5)], axis=1))[:, 0]
    left, right = (u > 0.1) & (u < 0.4), (u > 0.6) & (u < 0.9)
    shade = image[8:-8, :, 0]
    assert kd.min() > 0.3  # darkened where the groove shadows itself, not black
    np.testing.assert_allclose(
        shade[:, left], np.broadcast_to(kd[left] * 2 * np.cos(np.radians(15)) / np.pi, (48, 16)), rtol=0.02
    )
    np.testing.assert_allclose(
        shade[:, right], np.broadcast_to(kd[right] * 2 * np.cos(np.radians(75)) / np.pi, (48, 16)), rtol=0.02
    )
