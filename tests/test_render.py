"""The renderer (usdbtf render): known answers on flat BTF-mapped quads, VMF silhouettes and holes,
the preview method, xatlas charts, the command line and its bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import render_scenes as rs
from pxr import Usd, UsdGeom

import usdbtf
from usdbtf.core.compare import flip_error
from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.errors import InputError, UsageError
from usdbtf.tools.render import render, render_result

SAMPLES = Path(__file__).resolve().parents[1] / "sample_stages"
GRID = grid_directions(8, 16)


@pytest.fixture(scope="session")
def bakes(tmp_path_factory):
    """Small bakes of the sample tiles the tests render (direct light only)."""
    root = tmp_path_factory.mktemp("render_bakes")
    out = {}
    for name, res in (("plane", 4), ("block", 8), ("spheres", 16), ("braid", 32)):
        out[name] = root / f"{name}_btf.usda"
        # The white plane losslessly (its BTF is exactly rank one), so that it is cos(theta_i);
        # the block keeps its raw BTF for --raw.
        compress = CompressSettings(beta=1.0, max_rmse=0.0) if name == "plane" else CompressSettings()
        usdbtf.bake(
            str(SAMPLES / f"{name}.usda"),
            out[name],
            BakeSettings(directions=GRID, resolution=(res, res), spp=2, bounces=0, keep_raw=name == "block"),
            compress=compress,
        )
    return out


def _direction(k: int, j: int) -> np.ndarray:
    return GRID.vectors[k * 16 + j]


_quad_scene = rs.quad_scene


# -- known answers ---------------------------------------------------------------------------


@pytest.mark.parametrize("raw", [False, True], ids=["compressed", "raw"])
def test_flat_quad_renders_the_btf_slice_of_its_view_and_light(bakes, tmp_path, raw):
    """An orthographic camera along grid view o over a quad that carries one tile repeat, lit by a
    delta light along grid direction i: each pixel centre enters the shell's top (the reference
    plane) at a point t0, and must render BTF(t0, o, i) * E / pi, the decoder's own value there.
    The view's azimuth is 90 degrees, so image columns land on texel centres exactly. The
    renderer reads a compressed BTF's values decoded in half precision (BtfSampler.form
    "values"): to within its rounding, 2^-11 of a value, against the raw store's float32 to 1e-4."""
    btf = usdbtf.open_btf(bakes["block"])
    w, h = btf.resolution
    size = btf.record.tile_size[0]
    depth = btf.record.tile_depth
    o, i = 2 * 16 + 4, 3 * 16 + 1
    view, light = GRID.vectors[o], GRID.vectors[i]
    stage = rs.new_stage(tmp_path / "quad.usda")
    rs.quad(stage, "/World/Quad", size, material=rs.btf_material(stage, bakes["block"]))
    centre = np.array([size / 2, size / 2, depth])  # on the reference plane, one tile depth up
    rs.ortho_camera(stage, "/World/Cam", view, centre, size, size)
    rs.distant_light(stage, "/World/Sun", light, 2.0)
    stage.Save()
    res = 2 * w
    image = render(tmp_path / "quad.usda", resolution=(res, res), spp=1, bounces=0, jitter=False, raw=raw)
    # Where each pixel centre's ray meets the reference plane: camera x is world x; camera y
    # (y = view x X) spreads over 1 / cos(theta) along world y.
    c = (np.arange(res) + 0.5) / res
    fu = np.broadcast_to(c[None, :], (res, res))
    fv = np.broadcast_to(0.5 + (0.5 - c[:, None]) / view[2], (res, res))
    inside = (fv > 0) & (fv < 1)
    expected = (
        btf.eval(
            fu[inside],
            fv[inside],
            np.broadcast_to(view, (inside.sum(), 3)),
            np.broadcast_to(light, (inside.sum(), 3)),
            raw=raw,
        )
        * 2.0
        / np.pi
    )
    hit = image[..., 3][inside] == 1.0
    # Rays entering near the quad's lower edge leave through its side before meeting the
    # geometry; everywhere else every pixel hits.
    assert hit.mean() > 0.6 and hit[: inside.sum() // 2].all()
    rtol = 1e-4 if raw else 2.0**-11
    np.testing.assert_allclose(image[..., :3][inside][hit], expected[hit], rtol=rtol, atol=1e-6)


def test_white_lambertian_btf_under_a_distant_light_gives_the_analytic_radiance(bakes, tmp_path):
    """kd = 1: L = cos(theta_i) E / pi. Between the grid's rings the BTF interpolates cos(theta)
    linearly in theta, which is within 0.5 % of it at 8 rings."""
    light = np.array([0.3, -0.4, 0.8])
    light /= np.linalg.norm(light)
    scene = _quad_scene(tmp_path / "plane.usda", bakes["plane"], 1.0, (0.1, 0.2, 1.0), light, intensity=3.0)
    image = render(scene, resolution=(16, 16), spp=1, bounces=0, jitter=False)
    assert (image[..., 3] == 1).all()
    np.testing.assert_allclose(image[..., :3], light[2] * 3.0 / np.pi, rtol=0.01)
    # Picking one neighbour texel and direction at random (the default) is unbiased.
    image = render(scene, resolution=(16, 16), spp=8, bounces=0)
    assert image[..., :3].mean() == pytest.approx(light[2] * 3.0 / np.pi, rel=0.01)


def test_hits_on_the_face_between_two_slabs_still_see_the_light(bakes, tmp_path):
    """Looking straight down a quad whose diagonal runs through pixel centres: those rays travel
    in the side face shared by its two slabs, and their shadow rays start on it."""
    light = np.array([-1.0, 0.0, 0.3])
    light /= np.linalg.norm(light)
    stage = rs.new_stage(tmp_path / "diagonal.usda")
    rs.quad(stage, "/World/Quad", 1.0, material=rs.btf_material(stage, bakes["plane"]))
    rs.ortho_camera(stage, "/World/Cam", (0.0, 0.0, 1.0), (0.5, 0.5, 0.0), 1.0, 1.0)
    rs.distant_light(stage, "/World/Sun", light, 3.0)
    stage.Save()
    image = render(tmp_path / "diagonal.usda", resolution=(16, 16), spp=1, bounces=0, jitter=False)
    np.testing.assert_allclose(image[..., :3], light[2] * 3.0 / np.pi, rtol=0.02)


def test_light_direction_at_the_hit_slab_equals_the_traced_one_on_a_flat_surface(bakes, tmp_path):
    """--light-at-hit (paper Figure 11, right) skips the traversal; on a flat quad every slab has
    the same light direction, so both give the same image."""
    scene = _quad_scene(tmp_path / "q.usda", bakes["block"], 1.0, (0.2, -0.3, 1.0), (0.5, 0.2, 0.5))
    traced = render(scene, resolution=(24, 24), spp=1, bounces=0, jitter=False)
    at_hit = render(scene, resolution=(24, 24), spp=1, bounces=0, jitter=False, light_at_hit=True)
    assert traced[..., :3].mean() > 0.1
    np.testing.assert_allclose(at_hit, traced, atol=1e-6)


def test_a_solid_roof_shadows_a_btf_floor(bakes, tmp_path):
    """Light the meso-geometry shadows inside the shell must still be tested against the scene."""
    for k, light in enumerate(((0.3, -0.4, 0.8), (0.9, 0.1, 0.2))):
        scene = tmp_path / f"roof{k}.usda"
        stage = rs.new_stage(scene)
        rs.quad(stage, "/World/Floor", 1.0, material=rs.btf_material(stage, bakes["block"]))
        grey = rs.preview_material(stage, "Grey", (0.5, 0.5, 0.5))
        rs.mesh(
            stage,
            "/World/Roof",
            [(-20, -20, 1), (20, -20, 1), (20, 20, 1), (-20, 20, 1)],
            [[0, 1, 2, 3]],
            material=grey,
        )
        rs.ortho_camera(stage, "/World/Cam", (0.0, 0.0, 1.0), (0.5, 0.5, 0.3), 0.6, 0.6, distance=0.5)
        rs.distant_light(stage, "/World/Sun", light, 2.0)
        stage.Save()
        image = render(scene, resolution=(24, 24), spp=2, bounces=0)
        assert image[..., 3].min() == 1.0
        assert image[..., :3].max() == 0.0, light


def test_triangles_of_opposite_winding_map_the_tile_alike(bakes, tmp_path):
    """A quad split into two triangles that run their shared edge the same way (windings that
    disagree) renders as the consistently wound quad does."""
    images = []
    for name, faces in (("same", [[0, 1, 2], [0, 2, 3]]), ("mixed", [[0, 1, 2], [0, 3, 2]])):
        stage = rs.new_stage(tmp_path / f"{name}.usda")
        pts = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
        rs.mesh(
            stage,
            "/World/Quad",
            pts,
            faces,
            normals=[(0, 0, 1)] * 4,
            st=[p[:2] for p in pts],
            material=rs.btf_material(stage, bakes["block"]),
        )
        rs.ortho_camera(stage, "/World/Cam", (0.2, 0.3, 1.0), (0.5, 0.5, 0.0), 0.6, 0.6)
        rs.distant_light(stage, "/World/Sun", (0.4, -0.2, 0.8), 2.0)
        stage.Save()
        images.append(render(tmp_path / f"{name}.usda", resolution=(32, 32), spp=1, bounces=0, jitter=False))
    np.testing.assert_allclose(images[1], images[0], atol=1e-5)


def test_constant_dome_on_a_white_lambertian_btf_gives_the_furnace_value(bakes, tmp_path):
    scene = _quad_scene(tmp_path / "dome.usda", bakes["plane"], 1.0, (0.0, 0.3, 1.0), None, dome=0.5)
    image = render(scene, resolution=(24, 24), spp=16, bounces=0)
    # Each sample is an unbiased estimate of kd * L = L; 9216 of them. The BTF's lowest ring is at
    # 84.4 degrees, so light from nearer the horizon is taken at that ring (clamped): 0.5 % more.
    assert image[..., :3].mean() == pytest.approx(0.5, rel=0.02)


def _axes_scene(path, bake, up: str, scale: float, view, light):
    """The block quad of one tile repeat, in a stage of the given up axis and units."""
    btf = usdbtf.open_btf(bake)
    size = btf.record.tile_size[0]
    stage = rs.new_stage(path, up=up, meters_per_unit=1.0 / scale)
    points, normal, st = rs.quad_points(size, up, scale)
    rs.mesh(
        stage, "/World/Quad", points, [[0, 1, 2, 3]], normals=[normal] * 4, st=st, material=rs.btf_material(stage, bake)
    )
    centre = rs.to_stage((size / 2, size / 2, btf.record.tile_depth), up, scale)
    rs.ortho_camera(
        stage, "/World/Cam", rs.to_stage(view, up), centre, 0.6 * size * scale, 0.6 * size * scale, distance=2.0 * scale
    )
    rs.distant_light(stage, "/World/Sun", rs.to_stage(light, up), 2.0)
    stage.Save()
    return path


def test_up_axis_and_units_do_not_change_the_image(bakes, tmp_path):
    """The same quad authored Z-up in metres and Y-up in centimetres: st, the tile repeat and the
    shell's depth all follow the stage's units, so the images agree."""
    view, light = np.array([0.0, 0.4, 1.0]), np.array([0.5, -0.3, 0.8])
    metres = _axes_scene(tmp_path / "m.usda", bakes["block"], "Z", 1.0, view, light)
    centimetres = _axes_scene(tmp_path / "cm.usda", bakes["block"], "Y", 100.0, view, light)
    a = render(metres, resolution=(24, 24), spp=1, bounces=0, jitter=False)
    b = render(centimetres, resolution=(24, 24), spp=1, bounces=0, jitter=False)
    assert a[..., 3].mean() > 0.9
    np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("tile", ["spheres", "plane"])  # the Tucker transform, the NMF (lossless)
def test_decoded_values_factor_tables_and_the_coefficients_give_the_same_btf(bakes, tile):
    """The sampler's three paths (every value decoded in half precision, the factors decoded at
    every direction, or the factors computed at each lookup) agree with each other and with
    BTF.eval, blended and picked; the default is the values, and the coefficients under no budget."""
    from usdbtf.renderer.btf_eval import BtfSampler

    btf = usdbtf.open_btf(bakes[tile])
    assert btf.compressed.encoding == {"spheres": "tucker-sqrt", "plane": "linear"}[tile]
    values = BtfSampler(usdbtf.open_btf(bakes[tile]))
    tables, factors = BtfSampler(btf, form="tables"), BtfSampler(btf, table_budget=0)
    assert (values.form, tables.form, factors.form) == ("values", "tables", "coefficients")
    assert values.light_coeffs is None and values.nbytes == values.value_bytes
    if tile == "spheres":  # the Tucker slots are about as many as the views: half the tables' bytes
        assert values.value_bytes < tables.table_bytes
    rng = np.random.default_rng(1)
    n = 500
    fu, fv = rng.random(n), rng.random(n)
    wo, wi = (np.abs(rng.normal(size=(n, 3))) for _ in range(2))  # upper hemisphere
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    xi = rng.random((n, 3))
    expected = btf.eval(fu, fv, wo, wi)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(tables(fu, fv, wo, wi), expected, atol=1e-5 * scale)
    np.testing.assert_allclose(factors(fu, fv, wo, wi), expected, atol=1e-5 * scale)
    np.testing.assert_allclose(tables(fu, fv, wo, wi, xi), factors(fu, fv, wo, wi, xi), atol=1e-5 * scale)
    # half precision: 11 significant bits of each grid point's value
    np.testing.assert_allclose(values(fu, fv, wo, wi), expected, rtol=2e-3, atol=1e-5 * scale)
    np.testing.assert_allclose(values(fu, fv, wo, wi, xi), factors(fu, fv, wo, wi, xi), rtol=2e-3, atol=1e-5 * scale)


# -- silhouettes and holes -------------------------------------------------------------------


def _outline_radius(alpha: np.ndarray, pixel: float, threshold: float) -> float:
    """The largest distance from the image centre (scene units) of a pixel whose alpha exceeds
    threshold."""
    h, w = alpha.shape
    y, x = np.mgrid[0:h, 0:w]
    r = np.hypot(x + 0.5 - w / 2, y + 0.5 - h / 2) * pixel
    return float(r[alpha > threshold].max())


def test_vmf_silhouettes_stand_out_beyond_the_base_mesh_by_the_scaled_height(bakes, tmp_path):
    """A sphere under the floating-spheres BTF: its outline in alpha reaches past the base sphere's
    by about the scaled meso height, never further; the preview method's stays on the sphere."""
    btf = usdbtf.open_btf(bakes["spheres"])
    radius = 0.5
    repeat = 0.1  # scene units per tile: the tile's 24 mm depth becomes 60 mm
    height = btf.record.tile_depth * repeat / btf.record.tile_size[0]
    stage = rs.new_stage(tmp_path / "sphere.usda")
    mat = rs.btf_material(stage, bakes["spheres"], repeat=(repeat, repeat))
    rs.uv_sphere(stage, "/World/Ball", radius, material=mat)
    span = 2.6 * radius
    rs.ortho_camera(stage, "/World/Cam", (0.0, -1.0, 0.0), (0, 0, 0), span, span, distance=3.0)
    rs.distant_light(stage, "/World/Sun", (0.2, -1.0, 0.5), 2.0)
    stage.Save()
    res = 130
    pixel = span / res
    btf_image = render(tmp_path / "sphere.usda", resolution=(res, res), spp=8, bounces=0)
    preview = render(tmp_path / "sphere.usda", resolution=(res, res), spp=8, bounces=0, method="preview")
    r_preview = _outline_radius(preview[..., 3], pixel, 0.0)
    r_btf = _outline_radius(btf_image[..., 3], pixel, 0.0)
    assert abs(r_preview - radius) <= pixel
    assert r_btf <= radius + height + pixel
    assert r_btf >= radius + 0.5 * height
    # Seen edge-on, the floating spheres cover most of the band between the base's outline and
    # the reference plane's.
    h, w = btf_image.shape[:2]
    y, x = np.mgrid[0:h, 0:w]
    r = np.hypot(x + 0.5 - w / 2, y + 0.5 - h / 2) * pixel
    band = (r > radius + pixel) & (r < radius + 0.5 * height)
    assert btf_image[..., 3][band].mean() > 0.5


def test_braid_holes_show_what_is_behind_the_surface(bakes, tmp_path):
    btf = usdbtf.open_btf(bakes["braid"])
    size = btf.record.tile_size[0]
    stage = rs.new_stage(tmp_path / "braid.usda")
    mat = rs.btf_material(stage, bakes["braid"])
    rs.quad(stage, "/World/Braid", size, material=mat)
    red = rs.preview_material(stage, "Red", (1.0, 0.0, 0.0))
    rs.mesh(
        stage,
        "/World/Backdrop",
        [(-1, -1, -0.05), (1, -1, -0.05), (1, 1, -0.05), (-1, 1, -0.05)],
        [[0, 1, 2, 3]],
        material=red,
    )
    o = 0 * 16 + 4  # the most vertical view ring
    centre = (size / 2, size / 2, btf.record.tile_depth)  # on the reference plane
    rs.ortho_camera(stage, "/World/Cam", GRID.vectors[o], centre, size, size)
    # Lit along the view: what the holes show is lit through the same holes.
    rs.distant_light(stage, "/World/Sun", GRID.vectors[o], 2.0)
    stage.Save()
    w, h = btf.resolution
    image = render(tmp_path / "braid.usda", resolution=(w, h), spp=1, bounces=0, jitter=False)
    hole = ~np.isfinite(btf.vmf(o))[::-1]
    assert 0.03 < hole.mean() < 0.6  # the braid has holes at this view, and strands
    # The VMF is interpolated between texels: test texels whose 8 neighbours agree with them.
    padded = np.pad(hole, 1, mode="wrap")
    around = [padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    deep_hole = np.logical_and.reduce(around)
    deep_strand = ~np.logical_or.reduce(around)
    red_seen = image[..., 0] > 4 * image[..., 1] + 1e-3
    assert deep_hole.sum() >= 4
    assert red_seen[deep_hole].mean() > 0.9
    assert red_seen[deep_strand].mean() < 0.1
    assert (image[..., 3] == 1).all()  # every ray meets the braid or the backdrop


def test_the_braid_met_from_below_blocks_the_lines_it_blocks_from_above(bakes, tmp_path):
    """A line meets the meso-geometry or not whichever way it is travelled: seen from below (from
    inside a closed mesh, from behind an open one) the braid covers the pixels whose lines it
    covers from above, and between its strands the backdrop beyond shows; what it covers is its
    underside, lit by the sun from below (before, the surface was see-through from below: no pixel
    covered)."""
    btf = usdbtf.open_btf(bakes["braid"])
    size, depth = btf.record.tile_size[0], btf.record.tile_depth
    view = GRID.vectors[0 * 16 + 4]  # the most vertical view ring
    w, h = btf.resolution
    covered = {}
    for side, backdrop_z, camera_view in (("above", -0.05, view), ("below", depth + 0.05, -view)):
        stage = rs.new_stage(tmp_path / f"{side}.usda")
        rs.quad(stage, "/World/Braid", size, material=rs.btf_material(stage, bakes["braid"]))
        grey = rs.preview_material(stage, "Grey", (0.5, 0.5, 0.5))
        z = backdrop_z
        corners = [(-1, -1, z), (1, -1, z), (1, 1, z), (-1, 1, z)]
        rs.mesh(stage, "/World/Backdrop", corners, [[0, 1, 2, 3]], material=grey)
        rs.ortho_camera(stage, "/World/Cam", camera_view, (size / 2, size / 2, depth), size, size)
        rs.distant_light(stage, "/World/Sun", camera_view, 2.0)  # from the camera's side
        stage.Save()
        result = render_result(tmp_path / f"{side}.usda", resolution=(w, h), spp=1, bounces=0, jitter=False)
        assert (result.image[..., 3] == 1).all()  # every ray meets the braid or the backdrop
        covered[side] = result.btf_coverage.max(axis=-1) > 0.5
        if side == "below":
            assert result.image[covered[side], :3].max(axis=-1).min() > 0.02  # the underside, lit
    # The camera below looks the other way along the same lines: its image rows run the other way.
    above, below = covered["above"], covered["below"][::-1]
    assert 0.4 < above.mean() < 0.97  # the braid has holes at this view, and strands
    assert (above == below).mean() > 0.9


# -- the scene: cameras, charts, determinism -------------------------------------------------


def test_a_mesh_without_st_is_parameterised_with_xatlas_and_uv_writes_the_same_charts(bakes, tmp_path):
    stage = rs.new_stage(tmp_path / "nost.usda")
    mat = rs.btf_material(stage, bakes["block"], repeat=(0.25, 0.25))
    rs.uv_sphere(stage, "/World/Ball", 0.5, n_u=24, n_v=12, material=mat, st=False)
    rs.distant_light(stage, "/World/Sun", (0.3, -1.0, 0.6), 2.0)
    stage.Save()
    first = render_result(tmp_path / "nost.usda", resolution=(40, 40), spp=2, bounces=0)
    assert any("no camera" in n for n in first.notes)  # a framing camera, said in one line
    assert any("xatlas" in n for n in first.notes)
    assert first.image[..., 3].mean() > 0.2 and np.isfinite(first.image).all()
    out = tmp_path / "nost_uv.usda"
    r = subprocess.run(
        [sys.executable, "-m", "usdbtf", "uv", str(tmp_path / "nost.usda"), "-o", str(out)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "1 mesh" in r.stdout
    again = render(out, resolution=(40, 40), spp=2, bounces=0)
    np.testing.assert_array_equal(again, first.image)
    r = subprocess.run([sys.executable, "-m", "usdbtf", "validate", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_scene_form_preview_texture_repeats_with_the_btf(tmp_path):
    """The scene form's UsdPreviewSurface fallback scales st by 1 / btf:bake:tileSize
    (UsdTransform2d), and the renderer's preview method reads that transform."""
    from pxr import Gf, Sdf, Usd

    from usdbtf.usd.render_scene import read_render_scene

    stage = rs.new_stage(tmp_path / "scene.usda")
    rs.quad(stage, "/World/Quad", 1.0, material=rs.preview_material(stage, "Block", (0.5, 0.5, 0.5)))
    stage.Save()
    usdbtf.assign(tmp_path / "scene.usda", "/World/Looks/Block", SAMPLES / "block.usda", tile_size=(0.25, 0.5))
    stage = Usd.Stage.Open(str(tmp_path / "scene.usda"))
    material = stage.GetPrimAtPath("/World/Looks/Block")
    material.CreateAttribute("btf:bake:directionGrid", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(2, 4))
    material.CreateAttribute("btf:bake:resolution", Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(4, 4))
    material.CreateAttribute("btf:bake:bounces", Sdf.ValueTypeNames.Int).Set(0)
    stage.Save()
    summary = usdbtf.bake_scene(tmp_path / "scene.usda")
    scene = read_render_scene(summary["output"])
    (material,) = [m for m in scene.materials if m.btf is not None]
    assert material.repeat == pytest.approx((0.25, 0.5))
    np.testing.assert_allclose(material.preview.diffuse.st_matrix, np.diag([4.0, 2.0]), rtol=1e-6)


def test_same_seed_same_image_and_preview_method(bakes, tmp_path):
    scene = _quad_scene(tmp_path / "q.usda", bakes["block"], 1.0, (0.2, -0.3, 1.0), (0.5, 0.2, 0.8), dome=0.2)
    a = render(scene, resolution=(20, 20), spp=2, bounces=1, seed=3)
    b = render(scene, resolution=(20, 20), spp=2, bounces=1, seed=3)
    c = render(scene, resolution=(20, 20), spp=2, bounces=1, seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    p = render(scene, resolution=(20, 20), spp=2, bounces=1, method="preview")
    assert (p[..., 3] == 1).all() and p[..., :3].min() > 0


# -- command line and bad input --------------------------------------------------------------


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True)


def test_render_command_writes_exr_and_png_and_reports_json(bakes, tmp_path):
    scene = _quad_scene(tmp_path / "q.usda", bakes["block"], 1.0, (0.0, 0.0, 1.0), (0.3, 0.3, 0.9))
    r = _cli("render", scene, "-o", tmp_path / "q.exr", "--resolution", "16x12", "--spp", "2", "--json")
    assert r.returncode == 0, r.stderr
    stats = json.loads(r.stdout)
    assert stats["resolution"] == [16, 12] and stats["btf_evaluations"] > 0 and stats["peak_memory_mb"] > 0
    from usdbtf.formats.images import read_pixels

    pixels, _ = read_pixels(tmp_path / "q.exr")
    # RGBA and the BTF coverage, all of it on the quad the camera sees.
    assert pixels.shape == (12, 16, 5) and (pixels[..., 4] == 1).all()
    r = _cli("render", scene, "-o", tmp_path / "q.png", "--resolution", "16x12", "--spp", "1", "--quiet")
    assert r.returncode == 0 and r.stderr == ""
    assert read_pixels(tmp_path / "q.png")[0].shape == (12, 16, 4)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporaries left


def _broken_btf(bakes, tmp_path, how: str):
    """A copy of the block bake whose view basis texture is garbage, whose VMF is cut short (an
    EXR error OpenImageIO reports over several lines), or whose VMF is gone."""
    import shutil

    folder = tmp_path / "broken"
    shutil.copytree(bakes["block"].parent, folder)
    layer = folder / bakes["block"].name
    data = folder / bakes["block"].name.replace(".usda", ".btf")
    if how == "corrupt":
        next(data.rglob("view_basis*")).write_bytes(b"not an image")
    elif how == "truncated":
        vmf = next(data.rglob("vmf*"))
        vmf.write_bytes(vmf.read_bytes()[:100])
    else:
        next(data.rglob("vmf*")).unlink()
    return layer


@pytest.mark.parametrize(
    "case",
    [
        "no mesh",
        "missing",
        "corrupt texture",
        "truncated vmf",
        "missing vmf",
        "nan points",
        "zero aperture",
        "zero spp",
        "bad resolution",
        "unwritable",
        "bad format",
        "no such camera",
    ],
)
def test_bad_render_input_is_one_line_and_no_image(bakes, tmp_path, case):
    scene = tmp_path / "s.usda"
    out = tmp_path / "out.png"
    extra = []
    if case == "no mesh":
        stage = rs.new_stage(scene)
        rs.distant_light(stage, "/World/Sun", (0, 0, 1), 1.0)
        stage.Save()
    elif case == "missing":
        scene = tmp_path / "nothing.usda"
    elif case in ("corrupt texture", "truncated vmf", "missing vmf"):
        _quad_scene(scene, _broken_btf(bakes, tmp_path, case.split()[0]), 1.0, (0, 0, 1.0), (0, 0, 1.0))
    elif case == "nan points":
        stage = rs.new_stage(scene)
        rs.mesh(stage, "/World/M", [(0, 0, 0), (1, 0, 0), (float("nan"), 1, 0)], [[0, 1, 2]])
        stage.Save()
    else:
        _quad_scene(scene, bakes["block"], 1.0, (0, 0, 1.0), (0, 0, 1.0))
        if case == "zero aperture":
            from pxr import Usd, UsdGeom

            stage = Usd.Stage.Open(str(scene))
            UsdGeom.Camera(stage.GetPrimAtPath("/World/Cam")).GetHorizontalApertureAttr().Set(0.0)
            stage.Save()
        extra = {
            "zero spp": ["--spp", "0"],
            "bad resolution": ["--resolution", "0x4"],
            "unwritable": [],
            "bad format": [],
            "no such camera": ["--camera", "/World/Nope"],
            "zero aperture": [],
        }[case]
        if case == "unwritable":
            out = tmp_path / "no_folder" / "out.png"
        if case == "bad format":
            out = tmp_path / "out.jpg"
    r = _cli("render", scene, "-o", out, "--resolution", "8x8", "--spp", "1", *extra)
    expected_code = 2 if case in ("zero spp", "bad resolution", "bad format") else 1
    assert r.returncode == expected_code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("usdbtf: error:"), r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_python_api_refuses_bad_options(bakes, tmp_path):
    scene = _quad_scene(tmp_path / "q.usda", bakes["block"], 1.0, (0, 0, 1.0), (0, 0, 1.0))
    with pytest.raises(UsageError):
        render(scene, spp=0)
    for bad in (
        {"method": "raytrace"},
        {"spp": "x"},
        {"spp": 1.5},
        {"resolution": 16},
        {"resolution": (8, 0)},
        {"seed": -1},
        {"bounces": True},
    ):
        with pytest.raises(UsageError):
            render(scene, **bad)
    plane = _quad_scene(tmp_path / "p.usda", bakes["plane"], 1.0, (0, 0, 1.0), (0, 0, 1.0))
    with pytest.raises(InputError):
        render(plane, resolution=(4, 4), spp=1, raw=True)  # the bake kept no raw BTF


def test_the_renderer_reads_no_baker_internals_and_no_pxr():
    """usdbtf/renderer/ imports neither the baker's stages (precompute, shade) nor pxr: it reads what
    a bake publishes, through usdbtf.usd at the USD boundary."""
    import ast

    paths = sorted((Path(usdbtf.__file__).parent / "renderer").glob("*.py"))
    assert len(paths) >= 8, paths  # the renderer's modules, not an empty folder
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [("." * node.level) + (node.module or "")]
            for name in names:
                assert not name.startswith("pxr"), (path.name, name)
                assert "precompute" not in name and ".shade" not in name, (path.name, name)


@pytest.mark.parametrize(
    "case, warned",
    [("outward", False), ("inward", True), ("wound inward, no normals", True), ("left-handed, no normals", False)],
)
def test_a_closed_mesh_whose_normals_point_inward_is_named_in_a_warning(bakes, tmp_path, caplog, case, warned):
    """A sphere wound and normalled inward grows its shell into itself and renders near-black:
    said in one warning naming the mesh. Facing out says nothing, and so does a sphere wound the
    other way that says so (orientation = leftHanded): its face normals point out."""
    stage = rs.new_stage(tmp_path / "sphere.usda")
    mat = rs.btf_material(stage, bakes["block"], repeat=(0.05, 0.05))
    sphere = rs.uv_sphere(stage, "/World/Sphere", 0.5, n_u=24, n_v=12, material=mat)
    if case != "outward":
        counts = list(sphere.GetFaceVertexCountsAttr().Get())
        indices = list(sphere.GetFaceVertexIndicesAttr().Get())
        starts = np.cumsum([0] + counts)
        sphere.GetFaceVertexIndicesAttr().Set([i for a, b in zip(starts[:-1], starts[1:]) for i in indices[a:b][::-1]])
        if case == "inward":
            sphere.GetNormalsAttr().Set([-n for n in sphere.GetNormalsAttr().Get()])
        else:
            sphere.GetNormalsAttr().Clear()
    if case.startswith("left-handed"):
        sphere.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    rs.distant_light(stage, "/World/Sun", (0.3, -0.4, 0.8), 1.0)
    stage.Save()
    with caplog.at_level("WARNING", logger="usdbtf"):
        render(tmp_path / "sphere.usda", resolution=(4, 4), spp=1, bounces=0)
    said = [r.message for r in caplog.records if "point inward" in r.message]
    assert len(said) == (1 if warned else 0), said
    assert all(m.startswith("/World/Sphere: a closed mesh") for m in said)


def test_an_open_mesh_has_no_inside():
    from usdbtf.renderer.shell import adjacency, faces_inward

    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    tri = np.array([[0, 1, 2], [0, 2, 3]])
    down = np.tile([0.0, 0.0, -1.0], (4, 1))
    assert not faces_inward(points, tri, down, adjacency(tri)[0])


def _plain_render(path, seeds=(0, 1), **options):
    """The preview render (plain surfaces only) of a scene, once per seed: (S, H, W, 4)."""
    from usdbtf.renderer.pipeline import render_scene
    from usdbtf.usd.render_scene import read_render_scene

    scene = read_render_scene(str(path))
    return np.stack([render_scene(scene, method="preview", seed=s, **options).image for s in seeds])


def _ball_on_ground(path, material, sun=True, dome=0.3):
    stage = rs.new_stage(path)
    rs.uv_sphere(stage, "/World/Ball", 0.5, material=material(stage), st=False)
    ground = rs.preview_material(stage, "Ground", (0.5, 0.5, 0.5))
    rs.mesh(
        stage,
        "/World/Ground",
        [(-3, -3, -0.5), (3, -3, -0.5), (3, 3, -0.5), (-3, 3, -0.5)],
        [[0, 1, 2, 3]],
        normals=[(0, 0, 1)] * 4,
        material=ground,
    )
    if sun:
        rs.distant_light(stage, "/World/Sun", (0.3, -0.5, 0.8), 3.0, angle=1.0)
    if dome:
        rs.dome_light(stage, "/World/Dome", dome)
    stage.Save()
    return path


def _glossy_ball(path, roughness, metallic):
    return _ball_on_ground(path, lambda stage: rs.glossy_material(stage, "Ball", (0.8, 0.7, 0.5), roughness, metallic))


@pytest.mark.parametrize("metallic", [1.0, 0.0], ids=["metal", "plastic"])
def test_brdf_sampling_with_mis_converges_to_the_cosine_estimate(tmp_path, metallic):
    """A glossy ball (roughness 0.5) on a ground under a sun (1 degree) and a dome, rendered with
    the BRDF sampled and weighed against the lights (MIS) and with cosine bounces and light
    samples only: 8 x 8-pixel blocks agree within 5 sigma (sigma from four seeds of each). At a
    roughness of 0.1 the cosine estimate is too heavy-tailed to converge in a test's samples (it
    reads 4 % low in places at 256 spp), which is what MIS is for."""
    scene = _glossy_ball(tmp_path / "ball.usda", 0.5, metallic)
    options = dict(resolution=(48, 48), spp=16, bounces=2, seeds=(0, 1, 2, 3))
    means, sigmas = {}, {}
    for mode in ("mis", "cosine"):
        blocks = (
            _plain_render(scene, brdf_sampling=mode, **options)[..., :3].reshape(4, 6, 8, 6, 8, 3).mean(axis=(2, 4))
        )
        means[mode], sigmas[mode] = blocks.mean(axis=0), blocks.std(axis=0, ddof=1) / 2
    z = np.abs(means["mis"] - means["cosine"]) / np.sqrt(sigmas["mis"] ** 2 + sigmas["cosine"] ** 2 + 1e-12)
    assert z.max() < 5.0, z.max()
    assert means["mis"].mean() == pytest.approx(means["cosine"].mean(), rel=0.005)


@pytest.mark.parametrize("roughness, metallic, most", [(0.1, 1.0, 0.5), (0.5, 0.0, 0.75)], ids=["metal", "plastic"])
def test_brdf_sampling_with_mis_is_less_noisy(tmp_path, roughness, metallic, most):
    """Two seeds of the glossy ball differ less with MIS than with cosine bounces at equal samples
    (measured at 16 spp: RMS 0.028 against 0.118 on the rough-0.1 metal, 0.008 against 0.017 on
    the rough-0.5 plastic)."""
    scene = _glossy_ball(tmp_path / "ball.usda", roughness, metallic)

    def noise(mode):
        a, b = _plain_render(scene, brdf_sampling=mode, resolution=(48, 48), spp=16, bounces=2)[..., :3]
        return float(np.sqrt(((a - b) ** 2).mean()))

    assert noise("mis") < most * noise("cosine")


@pytest.mark.parametrize("brdf_sampling", ["mis", "cosine"])
def test_a_white_lambertian_ball_under_a_constant_dome_is_as_bright_as_the_dome(tmp_path, brdf_sampling):
    """The white furnace: a convex white diffuser under a uniform dome of radiance 1 returns
    radiance 1 everywhere, however the light is found (light samples, bounces, both weighed)."""
    stage = rs.new_stage(tmp_path / "furnace.usda")
    rs.uv_sphere(stage, "/World/Ball", 0.5, material=rs.preview_material(stage, "White", (1.0, 1.0, 1.0)), st=False)
    rs.dome_light(stage, "/World/Dome", 1.0)
    stage.Save()
    image = _plain_render(
        tmp_path / "furnace.usda", seeds=(0,), resolution=(32, 32), spp=16, bounces=2, brdf_sampling=brdf_sampling
    )[0]
    ball = image[..., 3] == 1.0
    assert ball.sum() > 100
    assert image[ball, :3].mean() == pytest.approx(1.0, abs=0.01)
    assert np.abs(image[ball, :3] - 1.0).max() < 0.35  # no pixel far off (16 samples each)


def _btf_renders(scene, brdf_sampling, seeds=(0, 1, 2, 3), spp=16, **options):
    """(S, H, W, 3) renders of a BTF scene, one bounce unless options say, once per seed (options:
    render_scene's)."""
    from usdbtf.renderer.pipeline import render_scene
    from usdbtf.usd.render_scene import read_render_scene

    read = read_render_scene(str(scene))
    options = {"bounces": 1, **options, "resolution": (48, 48), "spp": spp, "brdf_sampling": brdf_sampling}
    return np.stack([render_scene(read, seed=s, **options).image[..., :3] for s in seeds])


@pytest.mark.parametrize("brdf_sampling", ["mis", "cosine"])
def test_a_white_lambertian_btf_under_a_constant_dome_is_as_bright_as_the_dome(bakes, tmp_path, brdf_sampling):
    """The white furnace on a BTF: the white plane's BTF under a uniform dome of radiance 1 returns
    its albedo, 1 (within the grid's 0.6 % quadrature over cos theta_i), whether the dome is found by
    light samples alone ("cosine") or by them and bounces drawn from the light importance, weighed
    (MIS)."""
    scene = _quad_scene(tmp_path / "furnace.usda", bakes["plane"], 3.0, (0.5, 0.2, 0.8), dome=1.0)
    image = _btf_renders(scene, brdf_sampling, seeds=(0,))[0]
    assert image.mean() == pytest.approx(1.0, abs=0.01)


def _glossy_quad(bakes, tmp_path):
    """The glossy spheres' BTF on a quad under a constant dome, with a sun."""
    btf = usdbtf.open_btf(bakes["spheres"])
    assert btf.light_importance() is not None
    size = 3 * btf.record.tile_size[0]
    return _quad_scene(tmp_path / "glossy.usda", bakes["spheres"], size, (0.5, 0.2, 0.8), (-0.4, 0.3, 0.8), dome=1.0)


def test_bounces_drawn_from_the_light_importance_converge_to_the_cosine_estimate_with_less_noise(bakes, tmp_path):
    """The glossy spheres' quad, its dome found by light samples and bounces (no control variate):
    the MIS render (bounces drawn from the BTF's light importance, weighed against the lights)
    agrees with the cosine estimator's (cosine bounces, light samples only), and two seeds differ
    less (measured: relative noise a seed 0.21 against 0.45 under the dome alone, 16 spp)."""
    scene = _glossy_quad(bakes, tmp_path)
    images = {mode: _btf_renders(scene, mode, seeds=range(8), spp=8, dome_control=False) for mode in ("mis", "cosine")}
    noise = rs.agree_blockwise(images)
    assert noise["mis"] < 0.75 * noise["cosine"], noise


def test_a_wall_takes_its_constant_dome_by_mis_not_by_the_control_variate(bakes, tmp_path):
    """Where the BTF surface stands upright (its normal 90 degrees from the scene's up axis: here
    the quad read as if the stage were Y-up), a floor would hide half its sky, and the control
    variate would add noise: the dome is all MIS there, the image the same with and without it."""
    import dataclasses

    from usdbtf.renderer.pipeline import render_scene
    from usdbtf.usd.render_scene import read_render_scene

    wall = dataclasses.replace(read_render_scene(str(_glossy_quad(bakes, tmp_path))), up_axis="Y")
    images = [render_scene(wall, resolution=(24, 24), spp=4, dome_control=c).image for c in (True, False)]
    np.testing.assert_array_equal(images[0], images[1])


def test_a_constant_dome_by_its_control_variate_converges_to_the_same_image_with_less_noise(bakes, tmp_path):
    """The glossy spheres' quad: its constant dome taken at the BTF hits by the control variate
    (the BTF's integral over the lights, plus a light sample of what differs from it) agrees with
    the MIS estimator reading the same interpolant (the lights blended), and two seeds differ far
    less: on a flat open surface only the sun's sample and the pixels' jitter are left (measured:
    RMS 0.047 against 0.141 a seed, 8 spp)."""
    from usdbtf.renderer.btf_eval import BtfLookups

    scene = _glossy_quad(bakes, tmp_path)
    blend = BtfLookups(shadow_interpolation="blend")
    images = {
        control: _btf_renders(scene, "mis", seeds=range(8), spp=8, dome_control=control, lookups=blend)
        for control in (True, False)
    }
    noise = rs.agree_blockwise(images)
    assert noise[True] < 0.5 * noise[False], noise


def test_a_dome_half_hidden_by_a_wall_comes_out_the_same_by_the_control_variate_and_by_mis(bakes, tmp_path):
    """A black wall beside the glossy spheres' quad hides part of its constant dome, so the control
    variate's light sample (what differs from the dome's integral) carries light there: whether
    the bounce that follows is that sample (bounces 1) or the sample is a ray of its own (bounces
    0), the image agrees with the dome taken by MIS."""
    from usdbtf.renderer.btf_eval import BtfLookups

    btf = usdbtf.open_btf(bakes["spheres"])
    size = 3 * btf.record.tile_size[0]
    path = _quad_scene(tmp_path / "walled.usda", bakes["spheres"], size, (0.5, 0.2, 0.8), dome=1.0)
    stage = Usd.Stage.Open(str(path))
    x, far, high = 0.15 * size, 2 * size, 0.5 * size  # away from the camera's rays, which head to +x
    black = rs.preview_material(stage, "Black", (0.0, 0.0, 0.0))
    rs.mesh(
        stage,
        "/World/Wall",
        [(x, -far, 0), (x, far, 0), (x, far, high), (x, -far, high)],
        [[0, 1, 2, 3]],
        material=black,
    )
    stage.Save()
    blend = BtfLookups(shadow_interpolation="blend")  # the interpolant the control variate reads
    renders = {
        (control, bounces): _btf_renders(
            path, "mis", seeds=range(8), spp=8, dome_control=control, lookups=blend, bounces=bounces
        )
        for control, bounces in ((True, 1), (False, 1), (True, 0))
    }
    assert renders[True, 1].mean() < 0.95 * renders[True, 1][:, :, -8:].mean()  # the wall's side is darker
    rs.agree_blockwise({"control": renders[True, 1], "mis": renders[False, 1]})
    rs.agree_blockwise({"bounce": renders[True, 1], "own ray": renders[True, 0]})


@pytest.mark.parametrize("option, value", [("brdf_sampling", "uniform"), ("pixel_sampling", "halton")])
def test_an_unknown_sampling_is_a_usage_error(tmp_path, option, value):
    stage = rs.new_stage(tmp_path / "q.usda")
    rs.quad(stage, "/World/Quad", 1.0, material=rs.preview_material(stage, "Grey", (0.5, 0.5, 0.5)))
    stage.Save()
    with pytest.raises(UsageError, match=option):
        _plain_render(tmp_path / "q.usda", seeds=(0,), resolution=(4, 4), spp=1, **{option: value})


def test_a_shell_too_thick_for_its_mesh_is_named_in_a_warning(bakes, tmp_path, caplog):
    """A tile repeat as large as the object (a common tileSize mistake) says so."""
    stage = rs.new_stage(tmp_path / "thick.usda")
    mat = rs.btf_material(stage, bakes["block"], repeat=(2.0, 2.0))  # the block's 0.25 m depth x 2
    rs.quad(stage, "/World/Quad", 1.0, material=mat)
    rs.distant_light(stage, "/World/Sun", (0, 0, 1.0), 1.0)
    stage.Save()
    with caplog.at_level("WARNING", logger="usdbtf"):
        render(tmp_path / "thick.usda", resolution=(4, 4), spp=1, bounces=0)
    assert any("/World/Quad" in r.message and "shell" in r.message for r in caplog.records)


def test_parallax_view_interpolation_sees_what_the_view_sees_on_a_sunken_striped_plane(tmp_path):
    """Stripes 0.25 m below the reference plane: which stripe a texel shows moves with the view
    direction (parallax). Between grid view directions, the lookup that reprojects the point seen
    into each neighbouring grid view (BtfSampler.reproject) returns the stripe the view really
    sees (measured: a mean error below 1e-4 of the red channel's kd cos(theta_i)), picking one
    view a lookup or blending all four; blending the neighbouring grid views at the same texel
    mixes stripes (0.064)."""
    from usdbtf.core.tilespec import MeshSpec, TileSpec
    from usdbtf.renderer.btf_eval import BtfLookups, BtfSampler
    from usdbtf.usd.tile_writer import write_tile_stage

    depth, n_stripes = 0.25, 8
    colors = [(0.8, 0.1, 0.1), (0.1, 0.1, 0.8)]
    meshes = [
        MeshSpec(
            f"stripe{k}",
            np.array(
                [
                    (k / n_stripes, 0, 0),
                    ((k + 1) / n_stripes, 0, 0),
                    ((k + 1) / n_stripes, 1, 0),
                    (k / n_stripes, 1, 0),
                ],
                float,
            ),
            np.array([4]),
            np.arange(4),
            display_color=colors[k % 2],
        )
        for k in range(n_stripes)
    ]
    tile = write_tile_stage(
        tmp_path / "stripes.usda",
        TileSpec(meshes, tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0), reference_height=depth, name="Stripes"),
    )
    out = tmp_path / "stripes_btf.usda"
    grid = grid_directions(8, 16)
    usdbtf.bake(
        str(tile),
        out,
        BakeSettings(directions=grid, resolution=(32, 32), spp=4, bounces=0, keep_raw=True),
        compress=None,
    )
    sampler = BtfSampler(usdbtf.open_btf(out), raw=True)
    rng = np.random.default_rng(5)
    n, draws = 400, 48
    fu, fv = rng.random(n), rng.random(n)
    theta, phi = np.radians(rng.uniform(20, 55, n)), rng.uniform(0, 2 * np.pi, n)
    wo = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    wi = np.tile(grid.vectors[0], (n, 1))  # a grid light: only the view is interpolated
    seen = np.stack([fu - depth * wo[:, 0] / wo[:, 2], fv - depth * wo[:, 1] / wo[:, 2], np.full(n, -depth)], axis=1)
    stripe = np.floor(np.mod(seen[:, 0], 1.0) * n_stripes).astype(int)
    truth = np.array([colors[k % 2][0] for k in stripe]) * grid.vectors[0][2]  # red: kd cos(theta_i)
    # away from stripe edges (1.5 texels), where texel averages mix the stripes anyway
    edge = np.abs(np.mod(seen[:, 0] * n_stripes + 0.5, 1.0) - 0.5) / n_stripes
    keep = edge > 1.5 / 32

    def lookup(hit, **options):  # the mean of the draws, and their spread (per point, averaged)
        values = [sampler(fu, fv, wo, wi, rng.random((n, 3)), hit, BtfLookups(**options))[:, 0] for _ in range(draws)]
        return np.mean(values, axis=0), np.std(values, axis=0)[keep].mean()

    parallax, picked_spread = lookup(seen, view_lookups="pick")
    parallax = np.abs(parallax - truth)[keep].mean()
    blend = np.abs(lookup(None)[0] - truth)[keep].mean()
    assert parallax < 0.03 and parallax < 0.25 * blend, (parallax, blend)
    # all four views blended, each at its own texel: as right, and each draw nearer the mean
    blended, blended_spread = lookup(seen, view_lookups="blend")
    blended = np.abs(blended - truth)[keep].mean()
    assert blended < 0.03 and blended < 0.25 * blend and blended_spread < 0.5 * picked_spread, (
        blended,
        blended_spread,
        picked_spread,
    )


def test_a_floating_spheres_shadow_stays_dark_seen_between_grid_views(bakes, tmp_path):
    """Floating spheres under a sun along a grid light, seen by an orthographic camera between
    grid views: where the ground truth's ground lies deep in a sphere's shadow, the BTF render is
    dark too. The march finds the point seen where every grid view neighbour's VMF has it behind
    a surface, and each neighbour reads the texel where it sees that point; one from which the
    point is hidden takes no part. Read at the view's own texel instead, such a neighbour brought
    the lit ground beside the shadow in, and the point taken at the mean of the neighbours' VMF
    distances at one texel lay in mid-air beside the sphere (measured on a 32x32-texel bake: the
    shadow's core at 0.167 of a lit ground of about 0.4 before, 0.017 since; at a grid view,
    0.003)."""
    from scipy.ndimage import binary_erosion

    size = usdbtf.open_btf(bakes["spheres"]).record.tile_size[0]
    theta, phi = np.radians(56.0), np.radians(259.0)
    view = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    path = rs.quad_scene(tmp_path / "q.usda", bakes["spheres"], 4 * size, view, _direction(4, 9), 3.0, span=1.5 * size)
    truth = render(path, resolution=(96, 96), spp=16, bounces=0, method="ground-truth")[..., :3].mean(-1)
    image = render(path, resolution=(96, 96), spp=16, bounces=0)[..., :3].mean(-1)
    core = binary_erosion(truth < 0.01, iterations=2)
    lit = np.quantile(truth, 0.9)
    assert core.sum() > 300 and lit > 0.2, (core.sum(), lit)
    assert image[core].mean() < 0.1 * lit, (image[core].mean(), lit)


def _random_lookups(layer, n, rng, lift):
    """(fu, fv, wo, wi, hit) of n random lookups of a baked tile: directions of the upper
    hemisphere (z lifted by `lift` before normalising, away from grazing), points seen at random
    depths within the tile."""
    fu, fv = rng.random(n), rng.random(n)
    wo, wi = (np.abs(rng.normal(size=(n, 3))) + [0, 0, lift] for _ in range(2))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    depth = usdbtf.open_btf(layer).record.tile_depth
    hit = np.stack([rng.random(n) * 0.04, rng.random(n) * 0.04, -rng.random(n) * depth], axis=1)
    return fu, fv, wo, wi, hit


def test_the_view_blend_of_the_values_kernel_equals_one_lookup_pass_per_view_neighbour(bakes):
    """view_lookups="blend" from decoded values runs in one kernel (eval_values_blending_views);
    from the factor tables, one lookup pass per view neighbour. The same xi, the same values (to
    half precision), with the shadow-keeping light lookups and without, blended and picked lights."""
    from usdbtf.renderer.btf_eval import BtfLookups, BtfSampler

    values = BtfSampler(usdbtf.open_btf(bakes["spheres"]))
    tables = BtfSampler(usdbtf.open_btf(bakes["spheres"]), form="tables")
    assert values.form == "values"
    rng = np.random.default_rng(4)
    n = 2000
    fu, fv, wo, wi, hit = _random_lookups(bakes["spheres"], n, rng, 0.2)
    xi = rng.random((n, 3))
    for options in ({}, {"shadow_interpolation": "blend"}, {"light_lookups": "pick"}, {"texel_lookups": "pick"}):
        lookups = BtfLookups(view_lookups="blend", **options)
        a, b = values(fu, fv, wo, wi, xi, hit, lookups), tables(fu, fv, wo, wi, xi, hit, lookups)
        assert np.abs(b).max() > 0
        np.testing.assert_allclose(a, b, rtol=2e-3, atol=1e-5 * np.abs(b).max(), err_msg=str(options))


def test_a_lookup_beside_an_outline_reads_only_the_texels_that_see_its_point(bakes):
    """Where a floating sphere's outline runs between the texels around a point of the ground, the
    texels that see the sphere (their VMF far short of the point) take no part in the point's
    value: on a grid view and light, the value is that of the texel that sees the ground alone,
    from the decoded values (one kernel) and from the factor tables (a pass per texel) alike;
    blended by position, a third of the sphere's colour came in."""
    from usdbtf.renderer.btf_eval import PARALLAX_OCCLUSION, BtfLookups, BtfSampler

    btf = usdbtf.open_btf(bakes["spheres"])
    (width, height), (sx, sy) = btf.resolution, btf.record.tile_size
    view, light = 5 * 16 + 4, 3 * 16 + 7
    d = btf.directions[view]
    vmf = btf.vmf(view)
    ground = np.isclose(vmf * d[2], btf.record.tile_depth, rtol=0.02)
    image = btf.image(view, light)
    # texel (row j, column i) sees the ground, its right-hand neighbour a sphere, far in front
    margin = PARALLAX_OCCLUSION * btf.record.tile_depth
    right = np.roll(vmf, -1, axis=1)
    pairs = np.argwhere(ground & (right < vmf - 3 * margin))
    assert len(pairs) >= 4, len(pairs)
    j, i = pairs[:, 0], pairs[:, 1]
    assert (np.abs(image[j, i] - image[j, (i + 1) % width]).max(axis=1) > 0.05).any()  # the two differ
    # a third of the way to the right-hand texel, on the ground's depth along the view
    fu, fv = (i + 0.5 + 1 / 3) / width, (j + 0.5) / height
    up = vmf[j, i].astype(np.float64)
    hit = np.stack([fu * sx - d[0] * up, fv * sy - d[1] * up, -d[2] * up], axis=1)
    n = len(fu)
    wo, wi = np.tile(d, (n, 1)), np.tile(btf.directions[light], (n, 1))
    xi = np.random.default_rng(2).random((n, 3))
    lookups = BtfLookups(shadow_interpolation="blend")
    for form in ("values", "tables"):
        sampler = BtfSampler(usdbtf.open_btf(bakes["spheres"]), form=form)
        got = sampler(fu, fv, wo, wi, xi, hit, lookups)
        np.testing.assert_allclose(got, image[j, i], rtol=2e-3, atol=1e-4, err_msg=form)


def _grazing_case():
    """A view 86 degrees from the normal, 10 degrees off a grid azimuth (its neighbours: two of the
    top ring of an 8x16 grid, 84.4 degrees), a point 5 mm below the reference plane, and a VMF
    (D, 4, 4) in which every direction meets the geometry 1 mm deep (the point hidden from all),
    to be opened per direction."""
    from usdbtf.renderer.lookup import direction_weights

    dirs = np.ascontiguousarray(grid_directions(8, 16).vectors)
    theta, phi = np.radians(86.0), np.radians(10.0)
    wo = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    oi, ow = np.empty(4, np.int64), np.empty(4)
    direction_weights(wo[0], wo[1], wo[2], 8, 16, dirs, oi, ow)
    assert set(oi[ow > 0] // 16) == {7}, oi  # the top ring's two neighbours (84.4 degrees)
    return dirs, wo, oi, ow, np.full((len(dirs), 4, 4), 0.001), np.array([0.013, 0.021, -0.005])


def _up(point, d):
    return -point[2] / d[2]


def test_the_march_counts_space_between_the_view_neighbours_lines_as_open_where_steeper_views_see_it():
    """Near the horizon a point can be behind the surface of both grid view neighbours and yet lie
    in open space (between floating spheres): it is inside the geometry only if the directions of
    the neighbours' azimuths up to 22.5 degrees steeper have it behind their surface too."""
    from usdbtf.renderer.march import _behind_every_view

    dirs, wo, oi, ow, vmf, q = _grazing_case()
    size, tol = 0.04, 0.0005

    def inside(v):
        iu, iv, wt = np.empty(4, np.int64), np.empty(4, np.int64), np.empty(4)
        flat = np.ascontiguousarray(v.reshape(-1))
        return _behind_every_view(flat, 0, 4, 4, 16, dirs, oi, ow, size, size, *q, tol, 0.5, iu, iv, wt)

    assert inside(vmf)
    for a in oi[ow > 0]:
        for ring in (6, 5):  # 73.1 and 61.9 degrees at the neighbour's azimuth: one sees past the point
            opened = vmf.copy()
            opened[ring * 16 + a % 16] = 1.0
            assert not inside(opened), (a, ring)
        opened = vmf.copy()
        opened[4 * 16 + a % 16] = 1.0  # 50.6 degrees: more than 22.5 steeper, not asked
        assert inside(opened)
        opened = vmf.copy()
        opened[a] = 1.0  # the neighbour itself sees past it
        assert not inside(opened)


def test_a_lookup_hidden_from_every_view_neighbour_reads_the_nearest_steeper_view_that_meets_it():
    """A point no grid view neighbour sees is read from the nearest direction up to 22.5 degrees
    steeper at a neighbour's azimuth whose VMF meets it there (not one that looks past it into the
    ground); with none, all four neighbours stay as they were."""
    from usdbtf.renderer.btf_eval import _keep_seeing_views

    dirs, wo, oi, ow, vmf, q = _grazing_case()
    size, margin = 0.04, 0.0005
    seen_u, seen_v = np.empty(4), np.empty(4)

    def keep(v):
        o, w = oi.copy(), ow.copy()
        seeing = _keep_seeing_views(*q, o, w, 16, dirs, v, size, size, margin, 0.3, 0.6, seen_u, seen_v)
        return seeing, o, w

    seeing, o, w = keep(vmf)
    assert not seeing and (o == oi).all() and (w == ow).all()
    a = int(np.argmax(ow))
    steeper = 6 * 16 + oi[a] % 16
    meets = vmf.copy()
    meets[steeper] = _up(q, dirs[steeper])  # its VMF meets the point
    meets[5 * 16 + oi[a] % 16] = _up(q, dirs[5 * 16 + oi[a] % 16])
    seeing, o, w = keep(meets)
    assert seeing and o[a] == steeper and w[a] == pytest.approx(1.0) and w.sum() == pytest.approx(1.0)
    d = dirs[steeper]
    assert (seen_u[a], seen_v[a]) == pytest.approx(((q[0] + d[0] * _up(q, d)) / size, (q[1] + d[1] * _up(q, d)) / size))
    past = vmf.copy()
    past[steeper] = 1.0  # looks past the point into what lies behind it
    seeing, o, w = keep(past)
    assert not seeing and (o == oi).all()


def test_blended_texels_are_the_mean_of_picked_ones_without_their_spread(bakes):
    """texel_lookups "blend" (the default) reads the four texels around each point (per view
    neighbour, at its reprojection) where "pick" reads one by its weight: over many draws the picks
    average to the blend, and the blend gives every draw the same value (nothing else is picked
    with the views and lights blended and no footprint)."""
    from usdbtf.renderer.btf_eval import BtfLookups, BtfSampler

    sampler = BtfSampler(usdbtf.open_btf(bakes["spheres"]))
    assert sampler.form == "values"
    rng = np.random.default_rng(8)
    n, draws = 500, 256
    fu, fv, wo, wi, hit = _random_lookups(bakes["spheres"], n, rng, 0.3)

    def draw(way):
        lookups = BtfLookups(texel_lookups=way)
        return np.stack([sampler(fu, fv, wo, wi, rng.random((n, 3)), hit, lookups) for _ in range(draws)])

    picked, blended = draw("pick"), draw("blend")
    assert np.ptp(blended, axis=0).max() == 0.0
    spread = picked.std(axis=0)
    assert spread.mean() > 0.05 * np.abs(blended[0]).mean()  # the texels differ: the test can fail
    error = np.abs(picked.mean(axis=0) - blended[0])
    assert error.mean() < 4 * spread.mean() / np.sqrt(draws), (error.mean(), spread.mean())


def test_rendering_to_a_noise_target_stops_where_the_estimate_says_and_keeps_the_same_numbers(bakes, tmp_path):
    """--noise E: the samples are the first N of the fixed-count render (bit for bit), N is a power
    of two from 8 on, a looser target takes no more samples than a tighter one, and the estimate
    (two halves of the samples) says what two seeds at N samples measure, within a factor 1.5.
    The sun is 20 degrees wide, so that its light samples leave noise to target (the dome's control
    variate leaves next to none on a flat quad)."""
    scene = _noisy_block_quad(bakes, tmp_path)
    loose = render_result(scene, resolution=(32, 32), spp=256, noise=0.05, method="btf")
    tight = render_result(scene, resolution=(32, 32), spp=256, noise=0.02, method="btf")
    n_loose, n_tight = loose.stats["spp"], tight.stats["spp"]
    assert n_loose in (8, 16, 32, 64, 128, 256) and n_loose <= n_tight <= 256
    assert tight.stats["noise_target"] == 0.02 and tight.stats["spp_limit"] == 256
    fixed = render_result(scene, resolution=(32, 32), spp=n_tight, method="btf")
    np.testing.assert_array_equal(fixed.image, tight.image)
    other = render_result(scene, resolution=(32, 32), spp=n_tight, method="btf", seed=1)
    a, b = tight.image[..., :3], other.image[..., :3]
    measured = np.sqrt(np.mean((a - b) ** 2) / 2) / np.sqrt(np.mean(a**2))  # one image's noise
    assert 0.02 / 1.5 / 2 < measured < 0.02 * 1.5, (measured, n_tight)
    with pytest.raises(UsageError, match="noise"):
        render_result(scene, resolution=(8, 8), noise=0.0)


def _noisy_block_quad(bakes, tmp_path):
    """The block tile's BTF on a quad under a dome and a sun 20 degrees wide."""
    view, sun = (0.3, -0.2, 1.0), (-0.4, 0.3, 0.8)
    return rs.quad_scene(tmp_path / "s.usda", bakes["block"], 0.12, view, sun, dome=0.5, sun_angle=20.0)


def test_a_noise_target_not_reached_is_said(bakes, tmp_path):
    scene = _noisy_block_quad(bakes, tmp_path)
    result = render_result(scene, resolution=(16, 16), spp=8, noise=0.001, method="btf")
    assert result.stats["spp"] == 8 and result.stats["noise"] > 0.001
    assert any("btf render did not reach the noise target 0.001 in 8 samples" in n for n in result.notes), result.notes


def test_rays_through_a_border_wall_do_not_see_the_tiles_beyond_the_edge(bakes, tmp_path):
    """The floating spheres on a quad, seen obliquely across its front edge. A ray that enters the
    shell through the border wall comes from beyond the edge, where the periodic VMF's line still
    meets spheres the surface does not carry: the ground truth shows the bare tile ground along
    the edge (no red or green there), and so must the BTF render. Measured on this scene: the
    strip's mean FLIP against the ground truth 0.587 and its chroma 0.153 when such rays took the
    VMF's first hit wherever it lay; 0.464 and 0.127 now (what is left: the bilinear VMF neighbours
    at the phantoms' outline, and a ground point shaded from above that has a sphere above it)."""
    stage = rs.new_stage(tmp_path / "edge.usda")
    rs.quad(stage, "/World/Quad", 0.12, material=rs.btf_material(stage, bakes["spheres"]))
    rs.ortho_camera(stage, "/World/Cam", np.array([0, -1.0, 0.8]), (0.06, 0.0, 0.0), 0.06, 0.06)
    rs.distant_light(stage, "/World/Sun", (0.3, -0.4, 1.0), 3.0)
    stage.Save()
    common = dict(resolution=(64, 64), spp=16, seed=1, bounces=0)
    truth = render_result(tmp_path / "edge.usda", method="ground-truth", **common).image
    btf = render_result(tmp_path / "edge.usda", method="btf", **common).image
    rows = np.nonzero(truth[:, :, 3].mean(axis=1) > 0.5)[0]
    strip = slice(rows.max() - 8, rows.max() + 1)  # the quad's rows along its front edge
    flip = flip_error(truth[..., :3], btf[..., :3])[strip].mean()
    chroma = np.ptp(btf[strip, :, :3], axis=-1).mean()
    assert np.ptp(truth[strip, :, :3], axis=-1).mean() < 0.01  # the ground truth: grey ground only
    assert flip < 0.5 and chroma < 0.14, (flip, chroma)


def test_the_vmf_hit_test_meets_a_level_surface_at_its_depth_in_every_direction():
    """The VMF of a level surface h below the reference plane is h / cos(theta_a) at grid direction
    a. Read along any direction w between the grid's (and past its last ring, where the lookup is
    clamped to it: 87.2 degrees on 16x32, 84.4 on 8x16) the march's hit test must meet it at
    h / cos(theta_w), the distance at which w is h deep; taking the ring's distance as it is would
    put a ray at 89.5 degrees 11 times too short on 8x16 (5.6 times on 16x32): ground where a
    grazing ray passes over."""
    from usdbtf.renderer.march import _coverage

    h = 0.3
    for n_theta, n_phi in ((8, 16), (16, 32)):
        dirs = grid_directions(n_theta, n_phi).vectors
        width = height = 4
        vmf = np.repeat(h / dirs[:, 2], width * height).astype(np.float32)  # [direction][texel]
        scratch = [np.zeros(4, np.int64), np.zeros(4, np.int64), np.zeros(4), np.zeros(4, np.int64), np.zeros(4)]
        for theta in (10.0, 37.0, 61.0, 80.0, 86.0, 88.0, 89.5):
            t, p = np.radians(theta), np.radians(123.0)
            w = (np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t))
            exact = h / w[2]
            cov, dist = _coverage(
                vmf, 0, width, height, n_theta, n_phi, dirs, 1.0, 1.0, 0.3, 0.6, *w, 0.0, 1.5 * exact, False, *scratch
            )
            assert cov == pytest.approx(1.0) and dist == pytest.approx(exact, rel=1e-5), (n_theta, theta, dist, exact)
            cov, _ = _coverage(
                vmf, 0, width, height, n_theta, n_phi, dirs, 1.0, 1.0, 0.3, 0.6, *w, 0.0, 0.9 * exact, False, *scratch
            )
            assert cov == 0.0, (n_theta, theta)


def test_every_power_of_two_of_a_pixels_first_samples_is_stratified_in_both_axes():
    """pixel_offsets: in each pixel, the first 2^k samples fall one in each of the 2^k cells
    2^-a x 2^-b (a + b = k) of the pixel, whatever its shift; and over pixels, any one sample's
    position is uniform (the shifts are)."""
    from usdbtf.core.sampling import pixel_offsets

    rng = np.random.default_rng(3)
    shifts = rng.integers(0, 1 << 32, (2000, 2), dtype=np.uint64)
    points = np.stack([pixel_offsets(s, shifts) for s in range(64)])  # (samples, pixels, 2)
    assert points.min() >= 0.0 and points.max() < 1.0
    for k in range(7):
        first = points[: 1 << k, :50]
        for a in range(k + 1):
            cells = np.floor(first[..., 0] * 2**a) * 2 ** (k - a) + np.floor(first[..., 1] * 2 ** (k - a))
            assert all(len(np.unique(cells[:, p])) == 1 << k for p in range(50)), (k, a)
    for s in (0, 5):
        counts, _, _ = np.histogram2d(points[s, :, 0], points[s, :, 1], bins=4, range=[[0, 1], [0, 1]])
        assert counts.min() > 0.7 * counts.mean() and counts.max() < 1.3 * counts.mean()


def test_stratified_pixel_samples_render_the_same_image_with_less_noise(tmp_path):
    """A grey ball on a ground under a sun: its outline and its shadow's edge cross pixels. With
    the samples' positions stratified (the default) the image agrees with independent positions
    (8 x 8-pixel blocks within their noise, the means within 1 %), and two seeds differ less
    (measured: RMS 0.0049 against 0.0086 a seed, 16 spp, direct light; 0.0041 with all 16 in one
    sequence, whose even and odd halves would not be independent for the noise estimate)."""

    def grey(stage):
        return rs.preview_material(stage, "Ball", (0.6, 0.6, 0.6))

    scene = _ball_on_ground(tmp_path / "ball.usda", grey, dome=None)
    images = {
        mode: _plain_render(scene, seeds=range(8), resolution=(48, 48), spp=16, bounces=0, pixel_sampling=mode)[..., :3]
        for mode in ("sobol", "random")
    }
    noise = rs.agree_blockwise(images)
    assert noise["sobol"] < 0.7 * noise["random"], noise
