"""The BTF material's fallbacks as a bake authors them: the UsdPreviewSurface network with the
relief maps, and the same maps as a MaterialX standard_surface network that MaterialX validates."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdShade

import usdbtf
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.formats.textures import read_fallback_map
from usdbtf.tools.samples.shapes import vgroove
from usdbtf.usd.materialx import NODE_PREFIX, validate_materialx
from usdbtf.usd.tile_writer import write_tile_stage

pytest.importorskip("MaterialX")


@pytest.fixture(scope="module")
def groove(tmp_path_factory):
    root = tmp_path_factory.mktemp("fallback")
    out = root / "groove_btf.usda"
    usdbtf.bake(
        str(write_tile_stage(root / "groove.usda", vgroove(90.0, kd=(0.8, 0.5, 0.2)))),
        out,
        BakeSettings(directions=grid_directions(4, 8), resolution=(8, 8), spp=2, bounces=0),
    )
    stage = Usd.Stage.Open(str(out))
    return out, stage, UsdShade.Material(stage.GetDefaultPrim())


def _texture_file(shader: UsdShade.Shader, name: str) -> str:
    source = shader.GetInput(name).GetConnectedSources()[0][0].source
    return UsdShade.Shader(source.GetPrim()).GetInput("file").Get().resolvedPath


def test_the_materialx_network_validates(groove):
    _, _, mat = groove
    assert validate_materialx(mat) == (True, "")


def test_a_broken_materialx_network_does_not_validate(groove):
    out, _, _ = groove
    stage = Usd.Stage.Open(str(out))
    stage.SetEditTarget(stage.GetSessionLayer())
    mat = UsdShade.Material(stage.GetDefaultPrim())
    surface = UsdShade.Shader(mat.GetPrim().GetChild(NODE_PREFIX + "surface"))
    surface.CreateInput("specular_colour", surface.GetInput("base_color").GetTypeName()).Set((1.0, 0.0, 0.0))
    valid, message = validate_materialx(mat)
    assert not valid and "specular_colour" in message


def test_preview_surface_and_materialx_show_the_same_maps_at_the_same_repeat(groove):
    """Both fallbacks read the same diffuse, roughness and normal files, repeat with the same st
    scale; the diffuse file is the tile's colour, darkened to the BTF's mean albedo where the
    groove shadows itself, so its hue stays the tile's."""
    out, stage, mat = groove
    preview = UsdShade.Shader(mat.ComputeSurfaceSource()[0])
    mtlx = UsdShade.Shader(mat.GetPrim().GetChild(NODE_PREFIX + "surface"))
    assert _texture_file(preview, "diffuseColor") == _texture_file(mtlx, "base_color")
    assert _texture_file(preview, "roughness") == _texture_file(mtlx, "specular_roughness")
    normal_map = UsdShade.Shader(mtlx.GetInput("normal").GetConnectedSources()[0][0].source.GetPrim())
    assert _texture_file(preview, "normal") == _texture_file(normal_map, "in")
    repeat = mat.GetPrim().GetChild("usdbtf_TileRepeat")
    tile_st = mat.GetPrim().GetChild(NODE_PREFIX + "tile_st")
    np.testing.assert_allclose(
        UsdShade.Shader(repeat).GetInput("scale").Get(), UsdShade.Shader(tile_st).GetInput("in2").Get()
    )
    diffuse = read_fallback_map(_texture_file(preview, "diffuseColor"))
    kd = np.array([0.8, 0.5, 0.2])
    assert np.all(diffuse <= kd + 1e-3) and diffuse.mean() < 0.99 * kd.mean()
    np.testing.assert_allclose(diffuse / diffuse[..., :1], np.broadcast_to(kd / kd[0], diffuse.shape), rtol=2e-3)


def test_assign_finds_a_material_by_name_and_authors_its_bake_settings(tmp_path):
    """What the Blender add-on relies on: a DCC names its materials, not their paths."""
    import render_scenes as rs

    from usdbtf.usd.scene_form import assign

    stage = rs.new_stage(tmp_path / "scene.usda")
    rs.quad(stage, "/World/Quad", 1.0, material=rs.preview_material(stage, "Bricks", (0.5, 0.2, 0.1)))
    rs.preview_material(stage, "Twin", (0.5, 0.5, 0.5))
    stage.DefinePrim("/World/Other/Twin", "Material")
    stage.Save()
    del stage
    tile = write_tile_stage(tmp_path / "groove.usda", vgroove(90.0))
    settings = {"direction_grid": (4, 8), "resolution": (16, 16), "spp": 2, "bounces": 0}
    path = assign(str(tmp_path / "scene.usda"), "Bricks", str(tile), (0.5, 0.5), settings)
    assert path == "/World/Looks/Bricks"
    scene = Usd.Stage.Open(str(tmp_path / "scene.usda"))
    mat = scene.GetPrimAtPath(path)
    assert tuple(mat.GetAttribute("btf:bake:directionGrid").Get()) == (4, 8)
    assert tuple(mat.GetAttribute("btf:bake:resolution").Get()) == (16, 16)
    assert mat.GetAttribute("btf:bake:spp").Get() == 2 and mat.GetAttribute("btf:bake:bounces").Get() == 0
    with pytest.raises(usdbtf.InputError, match="2 Materials are named 'Twin'"):
        assign(str(tmp_path / "scene.usda"), "Twin", str(tile))
    with pytest.raises(usdbtf.InputError, match="0 Materials are named 'Nothing'"):
        assign(str(tmp_path / "scene.usda"), "Nothing", str(tile))
