"""The BTF written back into USD: schema, EXR textures, preview fallback, scene form, cache, hook,
validate and package (issue 6)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdUtils

import usdbtf
import usdbtf.hook
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.core.tilespec import TileSpec, grid_mesh
from usdbtf.errors import Cancelled, InputError, UsdbtfError
from usdbtf.formats import textures
from usdbtf.usd.checks import package, validate
from usdbtf.usd.schema import schema_dir
from usdbtf.usd.schema_gen import generate
from usdbtf.usd.tile_writer import write_tile_stage

TINY = BakeSettings(directions=grid_directions(4, 8), resolution=(8, 8), spp=2, bounces=0)
GOLDEN = Path(__file__).parent / "golden" / "tiny_btf.usda"
SCENE = """#usda 1.0
(
    defaultPrim = "World"
    endTimeCode = 48
    metersPerUnit = 0.01
    startTimeCode = 1
    timeCodesPerSecond = 30
    upAxis = "Y"
)

def Xform "World"
{
    def Mesh "Wall" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(0, 0, 0), (100, 0, 0), (100, 100, 0), (0, 100, 0)]
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (interpolation = "vertex")
        rel material:binding = </World/Looks/Bumps>
    }

    def Scope "Looks"
    {
        def Material "Bumps"
        {
        }
    }
}
"""


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def run_cli(*args, cwd=None, env=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=600
    )


def write_tile(path: Path, slope: float = 0.1) -> Path:
    write_tile_stage(
        path,
        TileSpec([grid_mesh("Ramp", 2, 2, height=lambda x, y: slope * x, display_color=(0.7, 0.4, 0.2))], name="Ramp"),
    )
    return path


def errors_of(path) -> list[str]:
    return [f.line() for f in validate(str(path)) if f.severity == "Error"]


@pytest.fixture(scope="module")
def tile_bake(tmp_path_factory):
    root = tmp_path_factory.mktemp("tile")
    tile = write_tile(root / "tile.usda")
    before = sha256(tile)
    summary = usdbtf.bake(str(tile), root / "tiny_btf.usda", TINY)
    return root, tile, before, summary


@pytest.fixture()
def scene(tmp_path):
    (tmp_path / "tiles").mkdir()
    write_tile(tmp_path / "tiles" / "ramp.usda")
    path = tmp_path / "scene.usda"
    path.write_text(SCENE)
    usdbtf.assign(str(path), "/World/Looks/Bumps", str(tmp_path / "tiles" / "ramp.usda"), tile_size=(45, 30))
    return path


# -- the schema ----------------------------------------------------------------------------------


def test_generated_schema_files_match_schema_usda():
    for name, text in generate(schema_dir()).items():
        assert (schema_dir() / name).read_text() == text, f"{name} drifted: run python -m usdbtf.usd.schema_gen"


def test_schema_is_registered_with_docs_on_every_class_and_property():
    reg = Usd.SchemaRegistry()
    for name in ("BtfBakeSettingsAPI", "BtfSurfaceAPI"):
        definition = reg.FindAppliedAPIPrimDefinition(name)
        assert definition is not None, name
        assert definition.GetDocumentation().strip()
        names = definition.GetPropertyNames()
        assert names and all(n.startswith("btf:") for n in names)
        for prop in names:
            assert definition.GetPropertyDefinition(prop).GetDocumentation().strip(), prop
    assert "Material" in reg.GetAPISchemaCanOnlyApplyToTypeNames("BtfBakeSettingsAPI")


def test_every_setting_the_scene_form_reads_is_in_the_schema_and_reaches_the_bake(scene):
    """Each btf:bake: attribute the scene form maps to a setting is declared by BtfBakeSettingsAPI
    (so stock validators know it), and an authored one reaches the material's bake settings."""
    from usdbtf.usd.scene_form import SETTING_ATTRIBUTES, find_assignments

    declared = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("BtfBakeSettingsAPI").GetPropertyNames()
    assert {f"btf:bake:{name}" for name in SETTING_ATTRIBUTES} <= set(declared)
    stage = Usd.Stage.Open(str(scene))
    material = stage.GetPrimAtPath("/World/Looks/Bumps")
    material.GetAttribute("btf:bake:lightFootprint").Set("point")
    material.GetAttribute("btf:bake:maxSliceFlip").Set(Gf.Vec2f(0.01, 0.03))
    (assignment,) = find_assignments(stage)
    assert assignment.authored["light_footprint"] == "point"
    from usdbtf.core.settings import settings_for

    _, compress = settings_for(assignment.authored)
    assert compress.visual and compress.slice_flip_limits == pytest.approx((0.01, 0.03))


def test_env_line_lets_a_plain_usd_process_find_the_schema(tmp_path):
    host = str(tmp_path / "host_plugins")  # a DCC's own plugin path is kept, after ours
    line = run_cli("env", env={**os.environ, "PXR_PLUGINPATH_NAME": host}).stdout.strip()
    key, _, value = line.partition("=")
    ours, *rest = value.split(os.pathsep)
    assert key == "PXR_PLUGINPATH_NAME" and (Path(ours) / "plugInfo.json").is_file() and rest == [host]
    env = {**os.environ, key: value}
    code = "from pxr import Usd; print(Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('BtfSurfaceAPI') is not None)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd="/")
    assert out.stdout.strip() == "True", out.stderr


# -- the tile form -------------------------------------------------------------------------------


def test_tile_bake_has_no_validation_errors_and_leaves_the_source_alone(tile_bake):
    root, tile, before, summary = tile_bake
    assert sha256(tile) == before
    assert errors_of(summary["output"]) == []


def test_tile_bake_layer_matches_the_golden_file(tile_bake):
    """The layer's structure and every value that does not depend on the machine; the source
    path, the content hash and the compression report's numbers are masked."""
    text = Path(tile_bake[3]["output"]).read_text()
    text = re.sub(r"(btf:source = )\"[^\"]*\"", r'\1"<source>"', text)
    text = re.sub(r"(btf:bakeHash = )\"[0-9a-f]*\"", r'\1"<hash>"', text)
    text = re.sub(r"(btf:compressionReport = )'[^']*'", r"\1'<report>'", text)
    if os.environ.get("USDBTF_UPDATE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(text)
    assert text == GOLDEN.read_text()


def test_quantised_maps_split_into_integers_and_one_exponent_per_texel_and_slot():
    """Every value of slot j at a texel is a multiple of a power of two: the split finds the largest
    one, and codes * 2^exponent gives the values back exactly; values off any coarse grid (an
    unquantised map) do not split."""
    rng = np.random.default_rng(5)
    counts = [3, 2, 0, 4]
    grid = 2.0 ** rng.integers(-9, 0, (6, 5, 4))  # per texel and slot
    grid[0, 0, 1] = 2.0**-3
    slot = np.repeat(np.arange(4), counts)
    maps = (np.round(rng.standard_normal((6, 5, 9)) * 40) * grid[:, :, slot]).astype(np.float16)
    maps[0, 0, 3:5] = [2 * 2.0**-3, 6 * 2.0**-3]  # both even multiples: the exponent is -2
    maps[1, 1, :3] = 0  # a slot of zeros
    codes, exponents = textures.integer_split(maps, counts)
    np.testing.assert_array_equal(codes * np.exp2(exponents[:, :, slot]), maps.astype(np.float64))
    assert exponents[0, 0, 1] == -2 and list(codes[0, 0, 3:5]) == [1, 3]
    assert exponents[1, 1, 0] == 0 and not codes[1, 1, :3].any()
    odd = (codes % 2 != 0) | (codes == 0)
    assert all(odd[:, :, slot == j].any(axis=2).all() for j in (0, 1, 3))  # no larger power divides all
    assert textures.integer_split(rng.standard_normal((6, 5, 9)).astype(np.float16), counts) is None
    assert textures.integer_split(rng.standard_normal((6, 5, 9)).astype(np.float32), counts) is None


def test_an_integer_atlas_page_holds_its_channels_codes_as_the_atlas_places_them():
    """The compiled page of JPEG XL pixels is the codes (integer_codes) of its channels in
    4-channel cells, placed by to_atlas, rows from the top, offset; padding channels and unused
    cells are 0 codes."""
    rng = np.random.default_rng(7)
    counts = [5, 0, 9, 9]
    slot = np.repeat(np.arange(4), counts)
    maps = np.round(rng.standard_normal((7, 5, 23)) * 40) * 2.0 ** rng.integers(-9, 0, (7, 5, 4))[:, :, slot]
    maps = maps.astype(np.float32)
    exponents = textures.slot_exponents(maps, counts)
    for c0, c1, columns in [(0, 23, 3), (4, 20, 2), (8, 9, 1), (20, 23, 1)]:
        codes = textures.integer_codes(maps, exponents, counts, c0, c1)
        want = textures.flip_rows(textures.to_atlas(textures._channel_cells(codes), columns)) + textures.INTEGER_OFFSET
        got = textures.integer_atlas(maps, exponents, counts, c0, c1, columns)
        assert got.dtype == np.uint16
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("shape", [(1, 1), (2, 3), (17, 9)])
def test_integer_textures_give_back_the_codes_of_any_size_and_channel_count(tmp_path, shape):
    """JPEG XL round trip, down to 1 x 1 texels and constant maps (OpenImageIO's reader fails on
    files under about 128 bytes: the description keeps them over), with 1 to 4 channels."""
    rng = np.random.default_rng(6)
    for c in (1, 2, 3, 4):
        for codes in (
            rng.integers(-textures.INTEGER_LIMIT, textures.INTEGER_LIMIT + 1, (*shape, c)),
            np.zeros((*shape, c), np.int64),
        ):
            textures.write_integer_image(tmp_path / "x.jxl", codes)
            back = textures.read_integer_image(tmp_path / "x.jxl")
            np.testing.assert_array_equal(back[:, :, :c], codes)
            assert not back[:, :, c:].any()


def test_textures_are_exr_and_integer_jpeg_xl_of_at_most_four_channels(tile_bake):
    """Bases, VMF and albedo: tiled zip MIP-mapped EXR. Quantised coefficients (a side with
    exponent textures): lossless JPEG XL integers (4 uint16 channels), one atlas per side and kind;
    coefficients off any coarse grid: EXR values."""
    btf = usdbtf.open_btf(tile_bake[3]["output"])
    tex = btf.record.textures
    assert tex.view_exponents or tex.light_exponents, "the fixture's bake quantises at least one side"
    integer = set()
    for side in ("view", "light"):
        coeffs, exponents = getattr(tex, f"{side}_coeffs"), getattr(tex, f"{side}_exponents")
        # (a side without coefficients has no files: the view side of tucker-sqrt)
        files = 1 if sum(getattr(tex, f"{side}_components")) else 0
        assert len(coeffs) == files and len(exponents) <= files, "a small BTF has one atlas per side and kind"
        if exponents:
            integer |= {Path(n).name for n in coeffs + exponents}
    paths = btf.texture_paths() + [Path(btf.record.vmf), Path(btf.record.albedo)]
    for p in paths:
        inp = oiio.ImageInput.open(str(p))
        spec = inp.spec()
        if p.name in integer:
            assert p.suffix == ".jxl" and spec.nchannels == 4 and spec.format == "uint16", p
        else:
            assert p.suffix == ".exr" and spec.nchannels <= 4 and spec.tile_width > 0, p
            assert spec.get_string_attribute("compression") == "zip", p
            assert inp.seek_subimage(0, 1), f"{p} has no MIP levels"
        inp.close()
    # the report's payload is the compressor's arrays (of the dtypes it reports): bases and coefficients
    rep = btf.record.compression
    size = lambda name: np.dtype(name).itemsize  # noqa: E731
    bases = [oiio.ImageInput.open(str(p)).spec() for p in btf.texture_paths() if "basis" in p.name]
    w, h = btf.resolution
    view_dtype, light_dtype = rep["coefficient_dtypes"]
    payload = sum(b.width * b.height * b.nchannels * size(rep["basis_dtype"]) for b in bases) + w * h * (
        sum(tex.view_components) * size(view_dtype) + sum(tex.light_components) * size(light_dtype)
    )
    assert rep["payload_bytes"] == payload
    assert rep["compressed_bytes"] == sum(p.stat().st_size for p in btf.texture_paths())
    layer = Sdf.Layer.FindOrOpen(tile_bake[3]["output"])
    text = layer.ExportToString()
    assert "@./tiny_btf.btf/" in text and str(tile_bake[0]) not in text.replace(str(tile_bake[1]), "")


def test_preview_fallback_is_a_preview_surface_with_the_mean_albedo(tile_bake):
    stage = Usd.Stage.Open(tile_bake[3]["output"])
    mat = UsdShade.Material(stage.GetDefaultPrim())
    surface = mat.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    btf = mat.ComputeSurfaceSource("usdbtf")[0]
    assert btf.GetPrim().HasAPI("BtfSurfaceAPI")
    tex = UsdShade.Shader(surface.GetInput("diffuseColor").GetConnectedSources()[0][0].source.GetPrim())
    assert tex.GetInput("sourceColorSpace").Get() == "raw"
    albedo = oiio.ImageBuf(tex.GetInput("file").Get().resolvedPath).get_pixels(oiio.FLOAT)
    # a Lambertian ramp of diffuse (0.7, 0.4, 0.2), seen and lit from every direction: its mean
    # albedo is the diffuse colour scaled by how much of the ramp the views see and the lights hit
    mean = albedo.reshape(-1, 3).mean(0)
    assert mean[0] > mean[1] > mean[2] > 0
    np.testing.assert_allclose(mean / mean[0], [1, 0.4 / 0.7, 0.2 / 0.7], rtol=0.02)


def test_tile_textures_are_oriented_like_usd_uv_textures(tmp_path):
    """st = (0, 0) is the bottom-left of a UsdUVTexture image: the half of the tile at low v (red
    here) must be the bottom half of the albedo file, and of every tile-space texture."""
    red, blue = (0.8, 0.05, 0.05), (0.05, 0.05, 0.8)
    tile = tmp_path / "halves.usda"
    write_tile_stage(
        tile,
        TileSpec(
            [
                grid_mesh("Low", 2, 1, size=(1.0, 0.5), display_color=red),
                grid_mesh("High", 2, 1, origin=(0.0, 0.5), size=(1.0, 0.5), display_color=blue),
            ],
            name="Halves",
        ),
    )
    summary = usdbtf.bake(str(tile), tmp_path / "halves_btf.usda", TINY)
    btf = usdbtf.open_btf(summary["output"])
    top_rows = oiio.ImageBuf(btf.record.albedo).get_pixels(oiio.FLOAT)[:4].reshape(-1, 3).mean(0)
    assert top_rows[2] > 5 * top_rows[0]  # the top of the image is high v: blue
    img = btf.image(0, 0)
    assert img[:4, :, 0].mean() > 5 * img[:4, :, 2].mean()  # BTF rows iv < H/2: red
    vmf_file = oiio.ImageBuf(btf.record.vmf).get_pixels(oiio.FLOAT)[:, :, 0]
    np.testing.assert_array_equal(vmf_file[-8:, :8], btf.vmf(0)[::-1])  # direction 0: bottom-left cell


def test_textures_give_back_the_compressors_arrays_and_the_vmf_exactly(tmp_path):
    from usdbtf.formats.textures import read_compressed, read_vmf, write_compressed, write_vmf

    rng = np.random.default_rng(5)
    quantised = (np.round(rng.standard_normal((5, 7, 6)) * 50) / 64).astype(np.float16)
    arrays = {
        "view_basis": rng.standard_normal((12, 3)).astype(np.float32),
        "light_basis": rng.standard_normal((12, 2, 3)).astype(np.float32),
        "view_coeffs": quantised,  # one integer atlas of 2 cells: 4 + 2 channels (padded to 4)
        "light_coeffs": rng.standard_normal((5, 7, 3)).astype(np.float16),
    }  # off any grid: EXR values
    tex = write_compressed(tmp_path, arrays, [3, 2, 1], [2, 1, 0])
    assert [Path(n).suffix for n in tex.view_coeffs] == [".jxl"] and len(tex.view_exponents) == 1
    assert oiio.ImageInput.open(str(tmp_path / tex.view_coeffs[0])).spec().width == 2 * 7  # 2 cells side by side
    assert [Path(n).suffix for n in tex.light_coeffs] == [".exr"] and tex.light_exponents == []
    back = read_compressed(tmp_path, tex, (5, 7), 12)
    for key, value in arrays.items():
        np.testing.assert_array_equal(back[key], value.astype(np.float32), err_msg=key)
    vmf = rng.uniform(0.001, 0.01, (10, 5, 7)).astype(np.float32)
    vmf[3, 1, 2] = np.inf  # an escaping ray stays +inf
    write_vmf(tmp_path / "vmf.exr", vmf, 4)
    np.testing.assert_array_equal(read_vmf(tmp_path / "vmf.exr", 10, (5, 7), 4), vmf)


def test_without_jpeg_xl_quantised_maps_are_published_as_exr_values(tmp_path, monkeypatch):
    """An OpenImageIO built without JPEG XL still publishes (and reads back) the same BTF."""
    from usdbtf.formats.textures import read_compressed, write_compressed

    formats = textures.oiio.get_string_attribute("format_list").split(",")
    monkeypatch.setattr(
        textures.oiio, "get_string_attribute", lambda name: ",".join(f for f in formats if f != "jpegxl")
    )
    rng = np.random.default_rng(7)
    arrays = {
        "view_basis": rng.standard_normal((12, 3)).astype(np.float16),
        "light_basis": rng.standard_normal((12, 2, 3)).astype(np.float16),
        "view_coeffs": (np.round(rng.standard_normal((5, 7, 6)) * 50) / 64).astype(np.float16),
        "light_coeffs": (np.round(rng.standard_normal((5, 7, 3)) * 50) / 64).astype(np.float16),
    }
    tex = write_compressed(tmp_path, arrays, [3, 2, 1], [2, 1, 0])
    assert tex.view_exponents == tex.light_exponents == []
    assert all(n.endswith(".exr") for n in tex.files())
    back = read_compressed(tmp_path, tex, (5, 7), 12)
    for key, value in arrays.items():
        np.testing.assert_array_equal(back[key], value.astype(np.float32), err_msg=key)


def test_thousands_of_channels_are_a_handful_of_files_and_version_2_files_still_read(tmp_path, monkeypatch):
    """Coefficient maps of any rank are one atlas per side and kind (pages only past
    ATLAS_MAX_PIXELS); the single-cell files of format version 2 read the same."""
    from usdbtf.core.record import TextureSet
    from usdbtf.formats.textures import read_compressed, write_compressed, write_exr

    rng = np.random.default_rng(9)
    counts = [40] * 25  # 1000 channels: 250 files in format version 2
    arrays = {
        "view_basis": rng.standard_normal((12, 40)).astype(np.float16),
        "light_basis": rng.standard_normal((12, 40, 3)).astype(np.float16),
        "view_coeffs": (np.round(rng.standard_normal((5, 7, 1000)) * 50) / 64).astype(np.float16),
        "light_coeffs": rng.standard_normal((5, 7, 1000)).astype(np.float16),
    }
    (tmp_path / "one").mkdir()
    tex = write_compressed(tmp_path / "one", arrays, counts, counts)
    assert len(tex.files()) == 5  # 2 bases, 2 coefficient atlases, 1 exponent atlas
    monkeypatch.setattr(textures, "ATLAS_MAX_PIXELS", 5 * 7 * 100)  # 100 cells a page
    (tmp_path / "paged").mkdir()
    paged = write_compressed(tmp_path / "paged", arrays, counts, counts)
    assert len(paged.view_coeffs) == len(paged.light_coeffs) == 3
    for folder, t in ((tmp_path / "one", tex), (tmp_path / "paged", paged)):
        back = read_compressed(folder, t, (5, 7), 12)
        for key, value in arrays.items():
            np.testing.assert_array_equal(back[key], value.astype(np.float32), err_msg=key)
    # format version 2: one file per 4 channels (the last EXR one with fewer), rows flipped, no atlas
    old = tmp_path / "v2"
    old.mkdir()
    small = {k: v[..., :6] if "coeffs" in k else v[:, :3] for k, v in arrays.items()}
    write_exr(old / "vb.exr", small["view_basis"].T[:, :, None], half=True, periodic=False)
    write_exr(old / "lb.exr", small["light_basis"].transpose(1, 0, 2), half=True, periodic=False)
    write_exr(old / "v0.exr", small["view_coeffs"][::-1, :, :4], half=True, periodic=True)
    write_exr(old / "v1.exr", small["view_coeffs"][::-1, :, 4:], half=True, periodic=True)
    write_exr(old / "l0.exr", small["light_coeffs"][::-1, :, :4], half=True, periodic=True)
    write_exr(old / "l1.exr", small["light_coeffs"][::-1, :, 4:], half=True, periodic=True)
    v2 = TextureSet("vb.exr", "lb.exr", ["v0.exr", "v1.exr"], ["l0.exr", "l1.exr"], [3, 2, 1], [3, 2, 1])
    back = read_compressed(old, v2, (5, 7), 12)
    for key, value in small.items():
        np.testing.assert_array_equal(back[key], value.astype(np.float32), err_msg=key)


def _btf_shader(layer):
    """(stage, the BTF shader prim) of a bake layer."""
    stage = Usd.Stage.Open(str(layer))
    mat = UsdShade.Material(stage.GetDefaultPrim())
    return stage, mat.GetSurfaceOutput("usdbtf").GetConnectedSources()[0][0].source.GetPrim()


def test_docs_format_md_alone_decodes_the_stage(tile_bake):
    """A third party's decoder, written from docs/FORMAT.md with plain pxr and OpenImageIO only,
    gives what usdbtf's reader gives."""
    _, shader = _btf_shader(tile_bake[3]["output"])
    get = lambda name: shader.GetAttribute(f"btf:{name}").Get()  # noqa: E731
    assert get("formatVersion") == 6 and get("encoding") in ("nmf-pca", "nmf-pca-sqrt", "tucker-sqrt")
    tucker = get("encoding") == "tucker-sqrt"
    w, h = get("resolution")
    d = len(get("directions"))

    def pixels(asset, fmt=oiio.FLOAT):  # level 0, rows top first
        return oiio.ImageBuf(asset.resolvedPath).get_pixels(fmt)

    def channels(assets, fmt=oiio.FLOAT):  # atlas cells (rows bottom first) file after file, 4 channels a cell
        cells = []
        for a in assets:
            atlas = pixels(a, fmt)[::-1]
            columns = atlas.shape[1] // w
            for k in range(atlas.shape[0] // h * columns):
                r, c = divmod(k, columns)
                cells.append(atlas[r * h : (r + 1) * h, c * w : (c + 1) * w])
        return np.concatenate(cells, axis=2).astype(np.float64)

    def coefficients(side, counts):
        if not get(f"{side}Exponents"):
            return channels(get(f"{side}Coefficients"))
        n = channels(get(f"{side}Coefficients"), oiio.UINT16)[:, :, : sum(counts)] - 32768
        e = channels(get(f"{side}Exponents"), oiio.UINT16)[:, :, : len(counts)] - 32768
        return n * np.exp2(np.repeat(e, counts, axis=2))

    P, Q = list(get("viewComponents")), list(get("lightComponents"))
    vc, lc = None if tucker else coefficients("view", P), coefficients("light", Q)
    bv, bl = pixels(get("viewBasis"))[:, :, 0], pixels(get("lightBasis"))  # (P or K, D), (Q, D, 3)
    assert bv.shape[1] == bl.shape[1] == d
    ours = usdbtf.open_btf(tile_bake[3]["output"])
    clamp = (lambda x: x) if tucker else (lambda x: np.maximum(x, 0))  # noqa: E731
    for o, i in [(0, 0), (5, 17), (31, 2)]:
        out = np.zeros((h, w, 3))
        for j in range(len(Q)):
            f = bv[j, o] if tucker else np.maximum(vc[:, :, sum(P[:j]) : sum(P[: j + 1])] @ bv[: P[j], o], 0)
            g = clamp(np.einsum("hwq,qc->hwc", lc[:, :, sum(Q[:j]) : sum(Q[: j + 1])], bl[: Q[j], i]))
            out += (f if tucker else f[:, :, None]) * g
        if get("encoding") in ("nmf-pca-sqrt", "tucker-sqrt"):
            out = out**2
        np.testing.assert_allclose(out, ours.image(o, i), rtol=1e-5, atol=1e-6)
    cols = get("vmfColumns")
    atlas = pixels(get("vmf"))[::-1, :, 0]  # rows bottom first
    for k in (0, 9, 31):
        r, c = divmod(k, cols)
        np.testing.assert_array_equal(atlas[r * h : (r + 1) * h, c * w : (c + 1) * w], ours.vmf(k))
    # the light importance: C x C pixels a texel, view cells in rows, light cells in columns
    n_theta, n_phi = get("directionGrid")
    rings, sectors = math.gcd(n_theta, 4), math.gcd(n_phi, 8)
    cells = rings * sectors
    blocks = pixels(get("lightImportance"))[::-1, :, 0].reshape(h, cells, w, cells)
    cell = [(k // (n_theta // rings)) * sectors + j // (n_phi // sectors) for k in range(n_theta) for j in range(n_phi)]
    ring_edges = np.cos(np.arange(n_theta + 1) * np.pi / 2 / n_theta)
    omega = np.repeat((ring_edges[:-1] - ring_edges[1:]) * 2 * np.pi / n_phi, n_phi)
    for iv, iu in ((0, 0), (3, 5)):
        grey = np.mean([ours.image(o, i)[iv, iu] for o in range(d) for i in range(d)], axis=1).reshape(d, d)
        want = np.zeros((cells, cells))
        for o in range(d):
            for i in range(d):
                want[cell[o], cell[i]] += grey[o, i] * omega[i] / np.pi / cell.count(cell[o])
        np.testing.assert_allclose(blocks[iv, :, iu], want, rtol=0.02, atol=2e-3)


def test_plain_usd_without_the_plugin_keeps_the_data(tile_bake):
    code = (
        "import sys; from pxr import Usd; s = Usd.Stage.Open(sys.argv[1]); "
        "p = s.GetPrimAtPath(s.GetDefaultPrim().GetPath().AppendChild('usdbtf_BTF')); "
        "print(Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('BtfSurfaceAPI') is None, "
        "tuple(p.GetAttribute('btf:resolution').Get()), len(p.GetAttribute('btf:directions').Get()), "
        "p.GetAttribute('btf:viewBasis').Get().resolvedPath != '')"
    )
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    out = subprocess.run(
        [sys.executable, "-c", code, tile_bake[3]["output"]], capture_output=True, text=True, env=env, cwd="/"
    )
    assert out.stdout.split() == ["True", "(8,", "8)", "32", "True"], out.stderr


def test_textures_resolve_when_the_bake_is_referenced_from_another_folder(tile_bake, tmp_path):
    other = tmp_path / "elsewhere" / "shot"
    other.mkdir(parents=True)
    ref = other / "shot.usda"
    stage = Usd.Stage.CreateNew(str(ref))
    prim = stage.DefinePrim("/Looks/Ramp")
    prim.GetReferences().AddReference(os.path.relpath(tile_bake[3]["output"], other))
    stage.GetRootLayer().Save()
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(ref)))
    assert unresolved == []
    names = {Path(a).name for a in assets}
    assert {"vmf.exr", "albedo.exr", "view_basis.exr", "light_basis.exr"} <= names
    btf = usdbtf.open_btf(f"{ref}:/Looks/Ramp")
    np.testing.assert_array_equal(btf.image(2, 7), usdbtf.open_btf(tile_bake[3]["output"]).image(2, 7))


def test_the_light_importance_texture_round_trips_to_six_bits_and_has_no_time_in_it(tmp_path):
    """Written twice a second apart, the same bytes (no creation time: bakes are reproducible);
    read back, the values to 6 significant bits and the layout of FORMAT.md section 5."""
    import time

    table = np.random.default_rng(5).random((3, 5, 32, 32)).astype(np.float32)
    textures.write_light_importance(tmp_path / "a.exr", table)
    time.sleep(1.1)
    textures.write_light_importance(tmp_path / "b.exr", table)
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()
    back = textures.read_light_importance(tmp_path / "a.exr", (3, 5), 32)
    np.testing.assert_allclose(back, table, rtol=2.0**-6)
    pixels = textures.read_exr(tmp_path / "a.exr")[::-1, :, 0]  # rows from the bottom
    assert pixels.shape == (3 * 32, 5 * 32)
    assert pixels[2 * 32 + 7, 4 * 32 + 9] == back[2, 4, 7, 9]


def test_a_nan_fails_the_texture_write(tmp_path):
    from usdbtf.formats.textures import write_exr

    pixels = np.ones((4, 4, 3), np.float32)
    pixels[1, 2, 0] = np.nan
    with pytest.raises(UsdbtfError, match="NaN"):
        write_exr(tmp_path / "x.exr", pixels, half=True, periodic=True)
    assert not (tmp_path / "x.exr").exists()


# -- validate and package ------------------------------------------------------------------------


def test_validate_reports_a_deleted_texture_by_name(tile_bake, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tile_bake[0], copy)
    ok = run_cli("validate", copy / "tiny_btf.usda")
    assert ok.returncode == 0 and ok.stdout.strip().endswith("Success!"), ok.stdout + ok.stderr
    (copy / "tiny_btf.btf" / "textures" / "light_coeffs_0.jxl").unlink()
    bad = run_cli("validate", copy / "tiny_btf.usda")
    assert bad.returncode == 1 and bad.stdout.strip().endswith("Failed!")
    assert "light_coeffs_0.jxl" in bad.stdout and "MissingTexture" in bad.stdout


def test_validate_reports_a_light_importance_of_the_wrong_shape(tile_bake, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tile_bake[0], copy)
    textures.write_exr(copy / "tiny_btf.btf" / "light_importance.exr", np.zeros((8, 8)), half=True, periodic=False)
    bad = run_cli("validate", copy / "tiny_btf.usda")
    assert bad.returncode == 1 and "BadTextureShape" in bad.stdout and "lightImportance is 8x8" in bad.stdout


def test_older_format_versions_open_without_a_light_importance_and_newer_ones_are_refused(tile_bake, tmp_path):
    """A version-5 bake (before btf:lightImportance) opens and its renderer bounces by the cosine;
    a version this usdbtf does not know is refused in one line that says what to do."""
    import shutil

    from usdbtf.renderer.btf_eval import BtfSampler

    copy = tmp_path / "copy"
    shutil.copytree(tile_bake[0], copy)
    layer = copy / "tiny_btf.usda"
    assert usdbtf.open_btf(layer).light_importance() is not None
    stage, shader = _btf_shader(layer)
    shader.RemoveProperty("btf:lightImportance")
    shader.GetAttribute("btf:formatVersion").Set(5)
    stage.GetRootLayer().Save()
    old = usdbtf.open_btf(layer)
    assert old.record.format_version == 5 and old.light_importance() is None
    assert BtfSampler(old).importance is None
    assert old.image(3, 5).shape == (8, 8, 3)
    shader.GetAttribute("btf:formatVersion").Set(7)
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="format version 7 is not supported .* bake it again"):
        usdbtf.open_btf(layer)


def test_validators_work_when_usd_built_its_registries_before_usdbtf_was_imported(tile_bake, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tile_bake[0], copy)
    (copy / "tiny_btf.btf" / "vmf.exr").unlink()
    code = (
        "import sys; from pxr import Usd, UsdValidation; UsdValidation.ValidationRegistry().GetOrLoadAllValidators(); "
        "Usd.SchemaRegistry(); import usdbtf; from usdbtf.usd.checks import validate; "
        "print([f.identifier for f in validate(sys.argv[1])])"
    )
    out = subprocess.run([sys.executable, "-c", code, str(copy / "tiny_btf.usda")], capture_output=True, text=True)
    assert "usdBtf:BtfTexturesValidator.MissingTexture" in out.stdout, out.stdout + out.stderr


def test_validate_reports_ranks_inconsistent_with_the_textures(tile_bake, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tile_bake[0], copy)
    layer = Sdf.Layer.FindOrOpen(str(copy / "tiny_btf.usda"))
    stage = Usd.Stage.Open(layer)
    attr = stage.GetDefaultPrim().GetChild("usdbtf_BTF").GetAttribute("btf:viewComponents")
    attr.Set(list(attr.Get()) + [3])
    layer.Save()
    errors = errors_of(copy / "tiny_btf.usda")
    assert any("RanksInconsistent" in e for e in errors), errors


def test_validate_reports_bad_bake_settings_of_a_scene_material(scene):
    _set_spp_zero(scene)
    errors = errors_of(scene)
    assert any("BadBakeSettings" in e and "spp" in e for e in errors), errors


def test_validate_reports_bad_meso_geometry_of_a_scene_material(scene):
    tile = scene.parent / "tiles" / "ramp.usda"
    tile.write_text('#usda 1.0\n(\n    defaultPrim = "Empty"\n)\n\ndef Xform "Empty"\n{\n}\n')
    errors = errors_of(scene)
    assert any("BadMesoGeometry" in e and "/World/Looks/Bumps" in e for e in errors), errors


def test_package_holds_the_textures_and_opens(tile_bake, tmp_path):
    out = tmp_path / "tiny.usdz"
    proc = run_cli("package", tile_bake[3]["output"], "-o", out)
    assert proc.returncode == 0, proc.stderr
    names = Sdf.ZipFile.Open(str(out)).GetFileNames()
    assert {"tiny_btf.btf/vmf.exr", "tiny_btf.btf/albedo.exr", "tiny_btf.btf/textures/view_basis.exr"} <= set(names)
    stage = Usd.Stage.Open(str(out))
    shader = stage.GetDefaultPrim().GetChild("usdbtf_BTF")
    assert shader.GetAttribute("btf:viewBasis").Get().resolvedPath.endswith("view_basis.exr]")
    # a .usdz holds no JPEG XL: the coefficients are in their EXR value form there
    assert not any(n.endswith(".jxl") for n in names)
    assert list(shader.GetAttribute("btf:viewExponents").Get()) == []
    tex = usdbtf.open_btf(tile_bake[3]["output"]).record.textures
    sides = [side for side in ("view", "light") if sum(getattr(tex, f"{side}_components"))]
    assert {f"tiny_btf.btf/textures/{side}_coeffs_0.exr" for side in sides} <= set(names) and "light" in sides
    # the bake itself keeps its integer textures
    integer = [n for n in tex.view_coeffs + tex.light_coeffs if n.endswith(".jxl")]
    assert integer and all(Path(n).is_file() for n in integer)


def test_a_packaged_bake_validates_and_opens_with_open_btf(tile_bake, tmp_path):
    out = tmp_path / "tiny.usdz"
    package(tile_bake[3]["output"], str(out))
    assert errors_of(out) == []
    np.testing.assert_array_equal(usdbtf.open_btf(out).image(4, 6), usdbtf.open_btf(tile_bake[3]["output"]).image(4, 6))


def test_a_packaged_baked_scene_validates_and_decodes_like_the_scene(scene, tmp_path):
    """The scene form: the bake layers the scene references are rewritten in the package too."""
    from usdbtf.pipeline.scenes import bake_scene

    out = bake_scene(
        str(scene), overrides={"directions": grid_directions(4, 8), "resolution": (8, 8), "spp": 2, "bounces": 0}
    )["output"]
    package(out, str(tmp_path / "scene.usdz"))
    assert errors_of(tmp_path / "scene.usdz") == []
    material = "/World/Looks/Bumps"
    np.testing.assert_array_equal(
        usdbtf.open_btf(f"{tmp_path / 'scene.usdz'}:{material}").image(3, 5),
        usdbtf.open_btf(f"{out}:{material}").image(3, 5),
    )


def test_package_of_a_bake_that_kept_its_raw_store_leaves_the_store_out(tmp_path):
    tile = write_tile(tmp_path / "tile.usda")
    summary = usdbtf.bake(str(tile), tmp_path / "kept_btf.usda", dataclasses.replace(TINY, keep_raw=True))
    assert usdbtf.open_btf(summary["output"]).raw_image(0, 0).shape == (8, 8, 3)
    names = package(summary["output"], str(tmp_path / "kept.usdz"))
    assert names and not any("/raw" in n for n in names)
    # compressed again with other settings, it no longer claims the hash of the first settings
    from usdbtf.core.compress_settings import CompressSettings
    from usdbtf.pipeline.recompress import compress_bake

    assert usdbtf.open_btf(summary["output"]).record.bake_hash
    compress_bake(summary["output"], CompressSettings(beta=0.9))
    assert usdbtf.open_btf(summary["output"]).record.bake_hash == ""


def test_package_failure_leaves_no_partial_file(tile_bake, tmp_path, monkeypatch):
    from pxr import UsdUtils as U

    def partial(asset, path):
        Path(path).write_bytes(b"PK partial")
        return False

    monkeypatch.setattr(U, "CreateNewUsdzPackage", partial)
    out = tmp_path / "broken.usdz"
    with pytest.raises(UsdbtfError, match="cannot package"):
        package(tile_bake[3]["output"], str(out))
    assert list(tmp_path.iterdir()) == []


# -- the scene form ------------------------------------------------------------------------------


def test_assign_authors_bake_settings_on_the_material(scene):
    stage = Usd.Stage.Open(str(scene))
    prim = stage.GetPrimAtPath("/World/Looks/Bumps")
    assert prim.HasAPI("BtfBakeSettingsAPI")
    assert prim.GetAttribute("btf:bake:tile").Get().path == "./tiles/ramp.usda"
    assert tuple(prim.GetAttribute("btf:bake:tileSize").Get()) == (45, 30)
    assert tuple(prim.GetAttribute("btf:bake:resolution").Get()) == (64, 64)  # the schema's fallback
    assert errors_of(scene) == []


def test_scene_bake_writes_a_layer_over_the_untouched_scene(scene):
    before = sha256(scene)
    proc = run_cli("bake", scene, "--directions", "4x8", "--resolution", "8", "--spp", "2", "--bounces", "0", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    out = scene.parent / "scene_btf.usda"
    assert summary["output"] == str(out) and sha256(scene) == before
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["./scene.usda"]
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert layer.defaultPrim == "World"
    assert (stage.GetTimeCodesPerSecond(), stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (30, 1, 48)
    assert errors_of(out) == []
    btf = usdbtf.open_btf(f"{out}:/World/Looks/Bumps")
    assert btf.resolution == (8, 8) and len(btf.directions) == 32
    assert btf.record.settings["resolution"] == [8, 8]  # the command line over the schema's fallback


def test_a_second_unchanged_bake_is_a_cache_hit_and_a_change_rebakes(scene):
    args = ("--directions", "4x8", "--resolution", "8", "--spp", "2", "--bounces", "0", "--json")
    first = json.loads(run_cli("bake", scene, *args).stdout)["materials"][0]
    second = json.loads(run_cli("bake", scene, *args).stdout)["materials"][0]
    assert not first["cached"] and second["cached"] and second["hash"] == first["hash"]
    seed = json.loads(run_cli("bake", scene, *args, "--seed", "1").stdout)["materials"][0]
    assert not seed["cached"] and seed["hash"] != first["hash"]
    write_tile(scene.parent / "tiles" / "ramp.usda", slope=0.2)
    changed = json.loads(run_cli("bake", scene, *args, "--seed", "1").stdout)["materials"][0]
    assert not changed["cached"] and changed["hash"] != seed["hash"]
    entries = [p.name for p in (scene.parent / "scene_btf.btf").iterdir()]
    assert entries == [f"Bumps-{changed['hash'][:12]}"]  # stale bakes are pruned


def test_compress_refuses_a_scene_cache_entry(scene):
    from usdbtf.pipeline.recompress import compress_bake

    run_cli("bake", scene, "--directions", "4x8", "--resolution", "8", "--spp", "2", "--bounces", "0", "--keep-raw")
    entry = next((scene.parent / "scene_btf.btf").iterdir()) / "bake.usda"
    with pytest.raises(UsdbtfError, match="bake the scene again"):
        compress_bake(entry)


def test_in_place_only_when_asked(scene):
    proc = run_cli(
        "bake", scene, "--in-place", "--directions", "4x8", "--resolution", "8", "--spp", "2", "--bounces", "0"
    )
    assert proc.returncode == 0, proc.stderr
    stage = Usd.Stage.Open(str(scene))
    assert stage.GetPrimAtPath("/World/Looks/Bumps/usdbtf_BTF").HasAPI("BtfSurfaceAPI")
    assert not (scene.parent / "scene_btf.usda").exists() and (scene.parent / "scene.btf").is_dir()
    assert errors_of(scene) == []


def test_source_layers_are_locked_while_baking(scene, monkeypatch):
    import usdbtf.pipeline.bake as tile_bake

    seen = []
    real = tile_bake.bake

    def spy(*args, **kwargs):
        layer = Sdf.Layer.Find(str(scene))
        seen.append((layer.permissionToEdit, layer.permissionToSave))
        return real(*args, **kwargs)

    monkeypatch.setattr(tile_bake, "bake", spy)
    from usdbtf.pipeline.scenes import bake_scene

    held = Sdf.Layer.FindOrOpen(str(scene))  # kept open: the bake's stage shares this layer
    bake_scene(
        str(scene), overrides={"directions": grid_directions(4, 8), "resolution": (8, 8), "spp": 2, "bounces": 0}
    )
    assert seen == [(False, False)]
    assert held.permissionToEdit and held.permissionToSave  # unlocked again


# -- the hook ------------------------------------------------------------------------------------


def test_hook_bakes_into_the_exported_stage_reports_progress_and_is_idempotent(scene):
    exported = scene.parent / "export.usda"  # what a DCC exporter just wrote
    exported.write_text(scene.read_text())
    stage = Usd.Stage.Open(str(exported))
    calls = []
    overrides = {"directions": grid_directions(4, 8), "resolution": (8, 8), "spp": 2, "bounces": 0}
    first = usdbtf.hook.process_stage(stage, progress=lambda f, m: calls.append((f, m)), overrides=overrides)
    assert [r["cached"] for r in first] == [False]
    fractions = [f for f, _ in calls]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and 0 <= fractions[0]
    assert stage.GetPrimAtPath("/World/Looks/Bumps/usdbtf_BTF").HasAPI("BtfSurfaceAPI")
    stage.GetRootLayer().Save()  # the exporter saves as usual
    assert (scene.parent / "export_btf.btf").is_dir() and errors_of(exported) == []
    assert "@./export_btf.btf/" in exported.read_text()
    saved = sha256(exported)
    again = usdbtf.hook.process_stage(Usd.Stage.Open(str(exported)), overrides=overrides)
    assert [r["cached"] for r in again] == [True]
    Usd.Stage.Open(str(exported)).GetRootLayer().Save()
    assert sha256(exported) == saved


def test_hook_into_a_session_layer_authors_absolute_paths(scene):
    stage = Usd.Stage.Open(str(scene))
    stage.SetEditTarget(stage.GetSessionLayer())
    before = sha256(scene)
    overrides = {"directions": grid_directions(4, 8), "resolution": (8, 8), "spp": 2, "bounces": 0}
    usdbtf.hook.process_stage(stage, cache_dir=scene.parent / "cache", overrides=overrides)
    shader = stage.GetPrimAtPath("/World/Looks/Bumps/usdbtf_BTF")
    path = shader.GetAttribute("btf:vmf").Get().path
    assert Path(path).is_absolute() and Path(path).is_file()
    assert sha256(scene) == before


def test_hook_never_prunes_a_cache_it_was_given(scene):
    cache = scene.parent / "shared_cache"
    other = cache / "Other-0123456789ab"  # another stage's bake in the same cache
    other.mkdir(parents=True)
    stage = Usd.Stage.Open(str(scene))
    stage.SetEditTarget(stage.GetSessionLayer())
    usdbtf.hook.process_stage(
        stage,
        cache_dir=cache,
        overrides={"directions": grid_directions(4, 8), "resolution": (8, 8), "spp": 2, "bounces": 0},
    )
    assert other.is_dir()


def test_cancel_tokens():
    from concurrent.futures import Future

    from usdbtf.pipeline.scenes import is_cancelled

    future = Future()
    assert not is_cancelled(future) and not is_cancelled(None) and not is_cancelled(lambda: False)
    future.cancel()
    assert is_cancelled(future) and is_cancelled(lambda: True) and is_cancelled(True)


def test_hook_cancel_stops_before_anything_is_written(scene):
    stage = Usd.Stage.Open(str(scene))
    stage.SetEditTarget(stage.GetSessionLayer())
    token = threading.Event()
    token.set()
    with pytest.raises(Cancelled):
        usdbtf.hook.process_stage(stage, cancel=token, cache_dir=scene.parent / "cache")
    assert not stage.GetPrimAtPath("/World/Looks/Bumps/usdbtf_BTF")
    assert not (scene.parent / "cache").exists() or not any((scene.parent / "cache").iterdir())


def test_hook_cancel_during_a_bake_leaves_no_partial_cache_entry(scene):
    stage = Usd.Stage.Open(str(scene))
    stage.SetEditTarget(stage.GetSessionLayer())
    token = threading.Event()

    def progress(fraction, message):
        if "shade" in message:
            token.set()

    overrides = {"directions": grid_directions(4, 8), "resolution": (8, 8), "spp": 2, "bounces": 0}
    with pytest.raises(Cancelled):
        usdbtf.hook.process_stage(
            stage, progress=progress, cancel=token, cache_dir=scene.parent / "cache", overrides=overrides
        )
    assert not stage.GetPrimAtPath("/World/Looks/Bumps/usdbtf_BTF")
    assert list((scene.parent / "cache").iterdir()) == []


# -- bad input to the new commands -----------------------------------------------------------------


def _set_spp_zero(scene):
    stage = Usd.Stage.Open(str(scene))
    stage.GetPrimAtPath("/World/Looks/Bumps").CreateAttribute("btf:bake:spp", Sdf.ValueTypeNames.Int).Set(0)
    stage.GetRootLayer().Save()


def _point_at_missing_tile(scene):
    (scene.parent / "tiles" / "ramp.usda").unlink()


BAD_COMMANDS = {
    # name: (arguments with {scene} and {tile}, prepare(scene) or None, exit code, words of the error line)
    "assign-missing-scene": (["assign", "{dir}/nope.usda", "/World/Looks/Bumps", "{tile}"], None, 1, ["no such file"]),
    "assign-missing-tile": (["assign", "{scene}", "/World/Looks/Bumps", "{dir}/nope.usda"], None, 1, ["no such file"]),
    "assign-not-a-material": (["assign", "{scene}", "/World/Wall", "{tile}"], None, 1, ["not a Material"]),
    "assign-relative-path": (["assign", "{scene}", "Looks/Bumps", "{tile}"], None, 1, ["absolute prim path"]),
    "assign-zero-tile-size": (
        ["assign", "{scene}", "/World/Looks/Bumps", "{tile}", "--tile-size", "0", "3"],
        None,
        2,
        ["--tile-size"],
    ),
    "validate-missing": (["validate", "{dir}/nope.usda"], None, 1, ["no such file"]),
    "package-not-usdz": (["package", "{scene}", "-o", "{dir}/out.zip"], None, 2, [".usdz"]),
    "package-missing": (["package", "{dir}/nope.usda", "-o", "{dir}/out.usdz"], None, 1, ["no such file"]),
    "bake-tile-in-place": (["bake", "{tile}", "--in-place"], None, 2, ["--in-place"]),
    "bake-scene-missing-tile": (["bake", "{scene}"], _point_at_missing_tile, 1, ["/World/Looks/Bumps", "not found"]),
    "bake-scene-bad-setting": (
        ["bake", "{scene}", "--directions", "4x8"],
        _set_spp_zero,
        1,
        ["/World/Looks/Bumps", "spp"],
    ),
}


@pytest.mark.parametrize("name", list(BAD_COMMANDS))
def test_bad_input_to_the_scene_commands_fails_cleanly(scene, name):
    args, prepare, code, needles = BAD_COMMANDS[name]
    tile = scene.parent / "tiles" / "ramp.usda"
    if prepare is not None:
        prepare(scene)
    before = {p: sha256(p) for p in scene.parent.rglob("*") if p.is_file()}
    proc = run_cli(*[a.format(scene=scene, tile=tile, dir=scene.parent) for a in args])
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == code and len(lines) == 1 and lines[0].startswith("usdbtf: error:"), proc.stderr
    assert "internal error" not in lines[0] and all(n in lines[0] for n in needles), lines[0]
    assert {p: sha256(p) for p in scene.parent.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize("command", ["assign", "validate", "package", "env"])
def test_new_commands_have_help(command):
    proc = run_cli(command, "--help")
    assert proc.returncode == 0 and "usage:" in proc.stdout
