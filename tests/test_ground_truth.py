"""The ground truth (render --method ground-truth), compare and validate-bake: known answers,
watertight instancing, agreement with the BTF render, and the commands' figures and exit codes."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import render_scenes as rs

import usdbtf
from usdbtf.core.compare import compare_images, flip_error
from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.errors import InputError
from usdbtf.formats.render_image import read_image, write_image
from usdbtf.renderer.instancing import instance_tile
from usdbtf.renderer.pipeline import ground_truth_solids
from usdbtf.tools.render import render, render_result
from usdbtf.tools.samples import generate
from usdbtf.usd.render_scene import read_render_scene
from usdbtf.usd.tile_writer import write_tile_stage

SAMPLES = Path(__file__).resolve().parents[1] / "sample_stages"


def _bake(tile, out, res, grid=(8, 16), compress=None):
    usdbtf.bake(
        str(tile),
        out,
        BakeSettings(directions=grid_directions(*grid), resolution=(res, res), spp=2, bounces=0),
        compress=compress or CompressSettings(),
    )
    return out


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    """Small direct-light bakes, and a coarse leather tile (a periodic height field) of its own."""
    root = tmp_path_factory.mktemp("truth_bakes")
    leather = root / "leather.usda"
    write_tile_stage(leather, generate("leather", triangles=400))
    return {
        "plane": _bake(
            SAMPLES / "plane.usda", root / "plane_btf.usda", 4, compress=CompressSettings(beta=1.0, max_rmse=0.0)
        ),
        "vgroove": _bake(SAMPLES / "vgroove.usda", root / "vgroove_btf.usda", 4, grid=(4, 8)),
        "bumps": _bake(SAMPLES / "colored_bumps.usda", root / "bumps_btf.usda", 32),
        "leather": _bake(leather, root / "leather_btf.usda", 4, grid=(4, 8)),
    }


_quad_scene = rs.quad_scene


def _area(corners):
    return 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).sum()


# -- known answers ---------------------------------------------------------------------------


def test_flat_white_plane_ground_truth_is_cos_theta_and_equals_the_btf(bakes, tmp_path):
    light = np.array([0.3, -0.4, 0.8])
    light /= np.linalg.norm(light)
    scene = _quad_scene(tmp_path / "plane.usda", bakes["plane"], 3.0, (0.1, 0.2, 1.0), light, intensity=3.0)
    truth = render(scene, resolution=(16, 16), spp=1, bounces=0, jitter=False, method="ground-truth")
    np.testing.assert_allclose(truth[..., :3], light[2] * 3.0 / np.pi, rtol=1e-5)
    btf = render(scene, resolution=(16, 16), spp=1, bounces=0, jitter=False)
    np.testing.assert_allclose(btf, truth, rtol=0.01)


def test_white_vgroove_under_a_constant_dome_converges_to_the_furnace_value(bakes, tmp_path):
    """A 90-degree white groove: without bounces a wall sees the sky over its view factor
    1 / sqrt(2) (crossed strings), and each bounce brings the mean closer to the dome's 1."""
    scene = _quad_scene(tmp_path / "vgroove.usda", bakes["vgroove"], 8.0, (0.0, 0.0, 1.0), dome=1.0, span=4.0)
    means = [
        render(scene, resolution=(32, 32), spp=16, bounces=b, method="ground-truth")[..., :3].mean()
        for b in (0, 1, 3, 8)
    ]
    assert means[0] == pytest.approx(1 / np.sqrt(2), rel=0.02)
    assert means[0] < means[1] < means[2] < 1.02
    assert means[3] == pytest.approx(1.0, abs=0.02)


# -- the instancing --------------------------------------------------------------------------


def test_instanced_area_is_the_tile_area_times_the_repeats_on_a_flat_quad(bakes, tmp_path):
    scene = read_render_scene(_quad_scene(tmp_path / "q.usda", bakes["bumps"], 0.07, (0, 0, 1)), tiles=True)
    mesh, surface = scene.meshes[0], scene.materials[scene.btf_materials[0]]
    inst = instance_tile(mesh.corners, mesh.normals, mesh.st, surface, surface.tile)
    sx, sy = surface.tile.size
    assert inst.repeats == pytest.approx(0.07**2 / (sx * sy), rel=1e-6)  # 3.5 x 3.5: cut tiles too
    assert _area(inst.corners) == pytest.approx(_area(surface.tile.corners) * inst.repeats, rel=0.01)
    # The tile's heights, lifted off the quad as they are (the quad is the tile's lowest point).
    assert inst.corners[..., 2].min() == pytest.approx(0.0, abs=1e-12)
    assert inst.corners[..., 2].max() == pytest.approx(surface.tile.z_ref - surface.tile.z_min, rel=1e-6)


def test_instancing_on_a_torus_is_watertight(bakes, tmp_path):
    """A periodic height-field tile on a closed torus (st wrapping after whole repeats): rays
    from all around, aimed inside the tube, never slip between instanced triangles."""
    import embreex.rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    tile = usdbtf.open_btf(bakes["leather"]).record.tile_size[0]
    stage = rs.new_stage(tmp_path / "torus.usda")
    mat = rs.btf_material(stage, bakes["leather"])
    rs.torus(stage, "/World/Torus", 0.1, 0.04, 48, 20, st_size=(30 * tile, 12 * tile), material=mat)
    stage.Save()
    solids = ground_truth_solids(read_render_scene(tmp_path / "torus.usda", tiles=True))
    assert (solids.mapped == 0).all() and len(solids.corners) > 100_000
    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, solids.corners.astype(np.float32))
    rng = np.random.default_rng(5)
    n = 20_000
    d = rng.normal(size=(n, 3))
    origins = 0.5 * d / np.linalg.norm(d, axis=1, keepdims=True)
    u = rng.uniform(0, 2 * np.pi, n)
    targets = np.stack([0.1 * np.cos(u), 0.1 * np.sin(u), np.zeros(n)], axis=1)  # the tube's core
    dirs = targets - origins
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    prim = scene.run(origins.astype(np.float32), dirs.astype(np.float32), output=1)["primID"]
    assert (np.asarray(prim) >= 0).all()


def test_a_ground_truth_over_the_memory_limit_refuses_with_its_estimate(bakes, tmp_path):
    scene = read_render_scene(_quad_scene(tmp_path / "q.usda", bakes["bumps"], 0.07, (0, 0, 1)), tiles=True)
    mesh, surface = scene.meshes[0], scene.materials[scene.btf_materials[0]]
    with pytest.raises(InputError, match=r"instanced triangles, about .* GB, over the"):
        instance_tile(mesh.corners, mesh.normals, mesh.st, surface, surface.tile, "/World/Quad", limit_bytes=1 << 20)


def test_a_surface_of_astronomical_repeats_is_refused_before_the_count(bakes, tmp_path, monkeypatch):
    """Found by tests/test_fuzz_commands.py: a BTF-mapped quad 1e20 m across (1e44 repeats of the
    tile) looped over its repeats for good; the repeats bound the count before it is taken."""
    from usdbtf.renderer import instancing

    scene = read_render_scene(_quad_scene(tmp_path / "q.usda", bakes["bumps"], 0.07, (0, 0, 1)), tiles=True)
    mesh, surface = scene.meshes[0], scene.materials[scene.btf_materials[0]]

    def count_pass(*args):
        raise AssertionError("the count pass ran")

    monkeypatch.setattr(instancing, "_instance_kernel", count_pass)
    with pytest.raises(InputError, match=r"needs [\d.]+e\+\d+ instanced triangles"):
        instance_tile(mesh.corners * 1e21, mesh.normals, mesh.st * 1e21, surface, surface.tile, "/World/Quad")


def test_the_ground_truth_shares_no_btf_or_vmf_code():
    """The instancing and compare modules must stay independent of what they check."""
    root = Path(usdbtf.__file__).parent
    for path in (root / "renderer" / "instancing.py", root / "core" / "compare.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                name = node.module or ""
                assert name.split(".")[-1] not in ("btf", "btf_eval", "march", "lookup", "compress"), (path, name)


# -- agreement with the BTF ------------------------------------------------------------------

# Mean FLIP between the BTF render and the ground truth of the bump tile on a flat quad at 64x64 and
# 64 spp, measured 0.074 (0.071 at 256 spp: texels and directions, not noise); the ground truth's
# two seeds differ by 0.037 (0.022 at 256 spp). docs/VALIDATION.md has the measurement.
BUMPS_FLIP = 0.10
BUMPS_NOISE = 0.05


def test_ground_truth_and_btf_agree_on_a_flat_quad_with_the_bump_tile(bakes, tmp_path):
    view = np.array([0.3, -0.5, 0.8])
    light = np.array([-0.4, 0.2, 0.7])
    scene = _quad_scene(
        tmp_path / "bumps.usda", bakes["bumps"], 0.1, view, light / np.linalg.norm(light), dome=0.2, span=0.05
    )
    opts = dict(resolution=(64, 64), spp=64, bounces=0)
    truth = render_result(scene, method="ground-truth", **opts)
    other = render_result(scene, method="ground-truth", seed=1, **opts)
    btf = render_result(scene, **opts)
    mask = truth.btf_coverage[..., 0] > 0
    assert mask.all()
    noise = compare_images(truth.image, other.image, mask).mapped
    result = compare_images(truth.image, btf.image, mask).mapped
    assert noise.flip_mean < BUMPS_NOISE
    assert result.flip_mean < BUMPS_FLIP
    # The BTF render may lose a ray in a million in the shell (counted in its lost_rays).
    assert result.coverage_iou > 0.999


# -- compare ---------------------------------------------------------------------------------


def test_compare_identical_images_and_known_differences():
    rng = np.random.default_rng(1)
    a = np.concatenate([rng.uniform(0, 1, (32, 48, 3)), np.ones((32, 48, 1))], axis=-1).astype(np.float32)
    same = compare_images(a, a.copy(), np.ones((32, 48), bool))
    for f in (same.whole, same.mapped):
        assert (f.rmse, f.flip_mean, f.flip_p95, f.coverage_iou) == (0.0, 0.0, 0.0, 1.0) and f.psnr == np.inf
    grey = np.full((32, 48, 4), 0.2, np.float32)
    grey[..., 3] = 1.0
    other = grey.copy()
    other[..., :3] = 0.3
    other[:, 24:, 3] = 0.0  # half the alpha coverage
    mask = np.zeros((32, 48), bool)
    mask[:, :24] = True
    c = compare_images(grey, other, mask)
    assert c.whole.rmse == pytest.approx(0.1, rel=1e-5) and c.whole.psnr == pytest.approx(20.0, rel=1e-4)
    assert c.whole.coverage_iou == pytest.approx(0.5) and c.mapped.coverage_iou == pytest.approx(1.0)
    assert c.mapped.pixels == 32 * 24
    # Black against white is FLIP's largest colour difference.
    black, white = np.zeros((16, 16, 3), np.float32), np.ones((16, 16, 3), np.float32)
    assert flip_error(black, white).mean() > 0.9


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True, cwd=cwd)


def test_compare_command_figures_heatmap_and_exit_codes(tmp_path):
    a = np.full((20, 30, 4), 0.5, np.float32)
    b = a.copy()
    b[..., 0] = 0.8
    coverage = np.zeros((20, 30), np.float32)
    coverage[:, :10] = 1.0
    write_image(tmp_path / "a.exr", a, coverage=coverage)
    write_image(tmp_path / "b.exr", b)
    r = _cli("compare", tmp_path / "a.exr", tmp_path / "b.exr", "--json", "--heatmap", tmp_path / "h.png")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["btf_mapped"]["pixels"] == 200 and out["whole"]["pixels"] == 600
    assert out["whole"]["rmse"] == pytest.approx(np.sqrt(0.09 / 3), rel=1e-5)
    heat, _ = read_image(tmp_path / "h.png")
    assert heat.shape == (20, 90, 4)
    r = _cli("compare", tmp_path / "a.exr", tmp_path / "b.exr", "--max-flip", "0.01")
    assert r.returncode == 1 and r.stderr.strip().count("\n") == 0 and "over --max-flip" in r.stderr
    assert "BTF-mapped (200 px)" in r.stdout
    write_image(tmp_path / "small.exr", a[:10])
    r = _cli("compare", tmp_path / "a.exr", tmp_path / "small.exr")
    assert r.returncode == 1 and r.stderr.startswith("usdbtf: error: the images differ in size")
    r = _cli("compare", tmp_path / "a.exr", tmp_path / "missing.exr")
    assert r.returncode == 1 and "not found" in r.stderr and "Traceback" not in r.stderr


def test_validate_bake_prints_one_line_per_material_and_fails_over_the_threshold(bakes, tmp_path):
    view = np.array([0.3, -0.5, 0.8])
    scene = _quad_scene(tmp_path / "bumps.usda", bakes["bumps"], 0.1, view, (-0.4, 0.2, 0.7), dome=0.2, span=0.05)
    args = ("validate-bake", scene, "--resolution", "32x32", "--spp", "4", "--truth-spp", "8", "--quiet")
    # 4 and 8 spp: noise alone is near the default 0.10 (the agreement test above measures it).
    folder = tmp_path / "made" / "here"  # --output-dir makes the folder it is given
    r = _cli(*args, "--output-dir", folder, "--max-flip", "0.3")
    lines = r.stdout.strip().splitlines()
    assert r.returncode == 0, r.stdout + r.stderr
    assert len(lines) == 1 and lines[0].startswith("/World/Looks/BTF: FLIP mean") and lines[0].endswith(": ok")
    for name in ("btf.exr", "ground_truth.exr", "heatmap.png"):
        assert (folder / name).is_file()
    assert read_image(folder / "ground_truth.exr")[1] is not None  # the BTF coverage travels along
    (tmp_path / "a_file").write_text("")
    r = _cli(*args, "--output-dir", tmp_path / "a_file" / "below")
    assert r.returncode == 1 and r.stderr.startswith("usdbtf: error: cannot make the output folder"), r.stderr
    r = _cli(*args, "--max-flip", "0.001", "--json")
    assert r.returncode == 1 and json.loads(r.stdout)["materials"][0]["passed"] is False
    assert r.stderr.strip() == "usdbtf: error: 1 of 1 BTF materials failed validation (/World/Looks/BTF)"


def test_explain_on_a_plane_tile_reports_every_cause_near_zero(tmp_path):
    """A flat white plane under a delta light: its BTF is exact (cos theta_i at every texel and
    direction), so no cause has anything to explain. Every variant's FLIP is the default's within
    0.01, both noise floors are under 0.01, and the text names every cause."""
    bake = tmp_path / "plane_btf.usda"
    usdbtf.bake(
        str(SAMPLES / "plane.usda"),
        bake,
        BakeSettings(directions=grid_directions(8, 16), resolution=(4, 4), spp=2, bounces=0, keep_raw=True),
    )
    scene = _quad_scene(tmp_path / "plane.usda", bake, 3.0, (0.2, -0.3, 1.0), (0.3, 0.4, 0.8), intensity=3.0)
    args = ("validate-bake", scene, "--resolution", "24x24", "--spp", "2", "--truth-spp", "4", "--quiet", "--explain")
    r = _cli(*args, "--json")
    assert r.returncode == 0, r.stderr
    (explained,) = json.loads(r.stdout)["explain"]
    assert explained["btf_noise_flip"] < 0.01 and explained["truth_noise_flip"] < 0.01, explained
    causes = {c["cause"]: c for c in explained["causes"]}
    assert set(causes) == {
        "compression",
        "view interpolation",
        "light interpolation and shadows",
        "light direction",
        "texel resolution and filtering",
        "pixel footprint",
        "interreflection depth",
    }
    for cause in causes.values():
        assert abs(cause["difference"]) < 0.01, cause
    text = _cli(*args).stdout
    assert all(name in text for name in causes) and "Monte Carlo noise" in text


def test_explain_finds_the_light_a_direct_light_bake_of_a_groove_misses(tmp_path):
    """A white V-groove baked with direct light only (--bounces 0) against a ground truth whose
    light bounces 3 times in the grooves: the interreflection depth cause renders the ground truth
    at the bake's 0 bounces, which the BTF matches, and so accounts for most of the figure
    (measured: FLIP 0.399 against the 3-bounce ground truth, 0.089 against the 0-bounce one)."""
    bake = tmp_path / "groove_btf.usda"
    usdbtf.bake(
        str(SAMPLES / "vgroove.usda"),
        bake,
        BakeSettings(directions=grid_directions(8, 16), resolution=(8, 8), spp=2, bounces=0),
    )
    scene = _quad_scene(tmp_path / "groove.usda", bake, 3.0, (0.2, -0.3, 1.0), (0.3, 0.4, 0.8), intensity=3.0)
    args = ("validate-bake", scene, "--resolution", "32x32", "--spp", "4", "--truth-spp", "16", "--quiet", "--explain")
    r = _cli(*args, "--json")
    (explained,) = json.loads(r.stdout)["explain"]
    depth = {c["cause"]: c for c in explained["causes"]}["interreflection depth"]
    assert depth["variant"] == "the ground truth at the bake's --bounces (0, not 3)"
    assert depth["difference"] < -0.5 * explained["flip_mean"], depth


def test_ground_truth_of_a_bake_whose_tile_is_gone_is_one_line(bakes, tmp_path):
    import shutil

    tile = tmp_path / "block.usda"
    shutil.copy(SAMPLES / "block.usda", tile)
    bake = _bake(tile, tmp_path / "gone_btf.usda", 4, grid=(4, 8))
    tile.unlink()
    scene = _quad_scene(tmp_path / "s.usda", bake, 0.1, (0, 0, 1), (0, 0, 1))
    r = _cli("render", scene, "-o", tmp_path / "x.exr", "--method", "ground-truth", "--resolution", "8x8")
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "baked from" in r.stderr and "not found" in r.stderr
    assert not (tmp_path / "x.exr").exists()


def _bumps_quad(path, bake, up="Z", scale=1.0, mirror=False, light=(0.5, -0.3, 0.8)):
    """The bump tile on a quad of 3 x 3 repeats, seen straight down by an orthographic camera, in
    a stage of the given up axis and units; mirror runs st's s backwards (a mirroring map)."""
    size = 3 * usdbtf.open_btf(bake).record.tile_size[0]
    stage = rs.new_stage(path, up=up, meters_per_unit=1.0 / scale)
    points, normal, st = rs.quad_points(size, up, scale)
    if mirror:
        st = [(size * scale - s, t) for s, t in st]
    rs.mesh(
        stage,
        "/World/Quad",
        points,
        [[0, 1, 2, 3]],
        normals=[normal] * 4,
        st=st,
        material=rs.btf_material(stage, bake, repeat=(size * scale / 3, size * scale / 3)),
    )
    centre = rs.to_stage((size / 2, size / 2, 0.0), up, scale)
    rs.ortho_camera(
        stage,
        "/World/Cam",
        rs.to_stage((0.0, 0.0, 1.0), up),
        centre,
        0.5 * size * scale,
        0.5 * size * scale,
        distance=2.0 * scale,
    )
    rs.distant_light(stage, "/World/Sun", rs.to_stage(light, up), 2.0)
    stage.Save()
    return path


def test_up_axis_and_units_do_not_change_the_ground_truth(bakes, tmp_path):
    metres = _bumps_quad(tmp_path / "m.usda", bakes["bumps"])
    centimetres = _bumps_quad(tmp_path / "cm.usda", bakes["bumps"], up="Y", scale=100.0)
    opts = dict(resolution=(32, 32), spp=1, bounces=0, jitter=False, method="ground-truth")
    a, b = render(metres, **opts), render(centimetres, **opts)
    assert a[..., 3].min() == 1.0 and a[..., :3].std() > 0.02  # the bumps show
    np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4)


def test_mirrored_st_instances_the_tile_mirrored_and_keeps_its_shading(bakes, tmp_path):
    """st running backwards along s mirrors the tile: with the light mirrored too (from +X for one,
    -X for the other) and a camera straight down, the image is the unmirrored one flipped left to
    right. Normals that did not follow the mirroring would face the wrong light and shade the
    bumps' flanks differently."""
    opts = dict(resolution=(32, 32), spp=1, bounces=0, jitter=False, method="ground-truth")
    plain = render(_bumps_quad(tmp_path / "a.usda", bakes["bumps"], light=(0.6, 0, 0.8)), **opts)
    mirrored = render(_bumps_quad(tmp_path / "b.usda", bakes["bumps"], mirror=True, light=(-0.6, 0, 0.8)), **opts)
    assert plain[..., :3].std() > 0.02
    np.testing.assert_allclose(mirrored[:, ::-1], plain, rtol=1e-3, atol=1e-4)


# -- usdbtf instance -------------------------------------------------------------------------


def test_instance_writes_the_ground_truths_geometry_as_usd_that_renders_like_it(bakes, tmp_path):
    """`usdbtf instance` over a scene with the bumps BTF (colored, textured by displayColor) and the
    leather one: the layer validates, holds the ground truth's instanced triangles (count and
    area), deactivates the base meshes, and renders (as plain geometry) like the ground truth."""
    view = np.array([0.3, -0.5, 0.8])
    scene = _quad_scene(tmp_path / "bumps.usda", bakes["bumps"], 0.1, view, (-0.4, 0.2, 0.7), dome=0.2, span=0.05)
    out = tmp_path / "instanced.usda"
    r = _cli("instance", scene, "-o", out, "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    solids = ground_truth_solids(read_render_scene(str(scene), tiles=True))
    instanced = solids.mapped >= 0
    assert summary["triangles"] == int(instanced.sum())
    assert summary["area"] == pytest.approx(_area(solids.corners[instanced]), rel=1e-5)
    from usdbtf.usd.checks import validate

    assert validate(str(out)) == []
    from pxr import Usd

    stage = Usd.Stage.Open(str(out))
    assert not stage.GetPrimAtPath("/World/Quad").IsActive()
    scope = stage.GetPrimAtPath("/World/usdbtf_instanced")
    assert scope.IsValid()
    written = [p for p in scope.GetChildren() if p.GetTypeName() == "Mesh"]
    assert len(written) == summary["meshes"] > 1  # one prim each: no two share a name
    options = dict(resolution=(40, 40), spp=8, bounces=2)
    truth = render(scene, method="ground-truth", **options)
    plain = render(out, method="preview", **options)
    figures = compare_images(truth, plain).whole
    assert figures.rmse < 3e-3 and figures.flip_mean < 0.01, figures  # the same triangles, the same paths


@pytest.mark.parametrize(
    "args, code, words",
    [
        (["-o", "x.txt"], 2, [".usda"]),
        (["-o", "missing/x.usda"], 1, ["does not exist"]),
        (["-o", "plain.usda"], 1, ["layer of the scene"]),
    ],
)
def test_instance_refuses_in_one_line(tmp_path, args, code, words):
    stage = rs.new_stage(tmp_path / "plain.usda")
    rs.quad(stage, "/World/Quad", 1.0, material=rs.preview_material(stage, "Grey", (0.5, 0.5, 0.5)))
    stage.Save()
    r = _cli("instance", "plain.usda", *args, cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == code and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert all(w in lines[0] for w in words), lines[0]


def test_instance_of_a_scene_without_btf_says_so(tmp_path):
    stage = rs.new_stage(tmp_path / "plain.usda")
    rs.quad(stage, "/World/Quad", 1.0, material=rs.preview_material(stage, "Grey", (0.5, 0.5, 0.5)))
    stage.Save()
    r = _cli("instance", "plain.usda", "-o", "out.usda", cwd=tmp_path)
    assert r.returncode == 1 and "no mesh carries a BTF material" in r.stderr
    assert not (tmp_path / "out.usda").exists()
