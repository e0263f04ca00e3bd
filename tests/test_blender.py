"""The Blender add-on in a real Blender (the bpy module, in the virtual environment that
USDBTF_BPY_PYTHON names: .ci/run builds it, since bpy pins numpy below 2): a scene built in
Blender with a tagged material, exported through the add-on's operator headless; the exported
layer validates, binds the mesh to the BTF material with the right tile size and renders; imported
back into Blender the material carries its fallback textures, and Cycles shows what the maps add."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Usd, UsdShade

import usdbtf
from usdbtf.tools.samples.shapes import vgroove
from usdbtf.usd.checks import validate
from usdbtf.usd.tile_writer import write_tile_stage

SESSION = Path(__file__).with_name("blender_session.py")


def _blender(*args, home: Path | None = None) -> dict:
    python = os.environ.get("USDBTF_BPY_PYTHON")
    if not python:
        pytest.skip("USDBTF_BPY_PYTHON is not set (.ci/run builds a bpy environment and sets it)")
    # The add-on runs `usdbtf` from PATH (its default preference): this environment's.
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    if home is not None:
        env["HOME"] = str(home)  # Blender's user folders: extensions install there
    r = subprocess.run([python, str(SESSION), *map(str, args)], capture_output=True, text=True, env=env, timeout=900)
    lines = [line for line in r.stdout.splitlines() if line.startswith("RESULT ")]
    assert r.returncode == 0 and lines, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(lines[-1][len("RESULT ") :])


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    work = tmp_path_factory.mktemp("blender")
    tile = write_tile_stage(work / "groove.usda", vgroove(90.0, kd=(0.8, 0.6, 0.3)))
    return work, _blender("export", work, tile)


def test_the_operator_refuses_what_it_cannot_bake(exported):
    work, result = exported
    assert result["untagged"][0] == "CANCELLED" and "no material has 'Bake a BTF' on" in result["untagged"][1]
    assert result["missing_tile"][0] == "CANCELLED" and "no such tile" in result["missing_tile"][1]
    assert all("Traceback" not in r[1] for r in (result["untagged"], result["missing_tile"]))
    assert not (work / "untagged.usda").exists() and not (work / "missing.usda").exists()


def test_an_exported_scene_binds_its_mesh_to_the_btf_and_renders(exported):
    work, result = exported
    assert result["export"] == ["FINISHED"]
    assert result["tagged"] == [["Groove Material", [0.25, 0.25]]]
    layer = work / "scene_btf.usda"
    assert [f.line() for f in validate(str(layer)) if f.severity == "Error"] == []
    stage = Usd.Stage.Open(str(layer))
    mesh = next(p for p in stage.Traverse() if p.GetTypeName() == "Mesh")
    material = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()[0]
    assert material.GetPrim().GetName() == "Groove_Material"
    assert tuple(material.GetPrim().GetAttribute("btf:bake:tileSize").Get()) == pytest.approx((0.25, 0.25))
    assert material.GetOutput("usdbtf:surface").GetConnectedSources()[0]
    image = usdbtf.render(layer, resolution=(48, 48), spp=2)
    assert image[..., 3].max() == 1.0 and image[..., :3].mean() > 0.02


def test_imported_back_the_fallback_has_its_maps_and_cycles_shows_them(exported):
    work, _ = exported
    result = _blender("import", work)
    assert result["import"] == ["FINISHED"]
    assert {"fallback_diffuse.exr", "fallback_normal.exr", "fallback_roughness.exr"} <= set(result["images"])
    assert result["mean"] > 0.05  # lit, not black
    # Without the maps (the albedo-only fallback) the grooves' shading is gone: far beyond Cycles' noise.
    assert result["maps_difference"] > 5 * result["noise"]


def test_the_addon_zip_installs_as_a_blender_extension(tmp_path):
    """`usdbtf blender-addon` writes what Blender installs from disk: enabled, its panel's
    settings on every material and its operator registered."""
    r = subprocess.run(
        [sys.executable, "-m", "usdbtf", "blender-addon", "-o", str(tmp_path / "usdbtf_blender.zip")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    result = _blender("install", tmp_path / "usdbtf_blender.zip", home=tmp_path / "home")
    assert result == {"install": ["FINISHED"], "enabled": True, "panel": True, "operator": True}


def _bake_settings_module():
    """usdbtf/blender/bake_settings.py loaded by path, as Blender loads the add-on's files: the
    package's __init__ imports bpy."""
    import importlib.util

    path = Path(usdbtf.__file__).parent / "blender" / "bake_settings.py"
    spec = importlib.util.spec_from_file_location("usdbtf_blender_bake_settings", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is made
    spec.loader.exec_module(module)
    return module


def test_the_export_hook_writes_bake_settings_that_usdbtf_bakes(tmp_path):
    """What the USD export hook does where Blender's Python has pxr, on a stage laid out like
    Blender's export (materials under /root/_materials, named with USD's identifiers): the tagged
    material gets BtfBakeSettingsAPI and its settings, and `usdbtf bake` bakes it."""
    import render_scenes as rs

    settings = _bake_settings_module()
    assert settings.usd_name("Groove Material.001") == "Groove_Material_001"
    assert settings.usd_name("1st") == "_1st"
    stage = rs.new_stage(tmp_path / "scene.usda")
    rs.quad(stage, "/root/Plane", 1.0, material=UsdShade.Material.Define(stage, "/root/_materials/Groove_Material"))
    tile = write_tile_stage(tmp_path / "tiles" / "groove.usda", vgroove(90.0))
    bake = settings.MaterialBake("Groove Material", str(tile), (0.25, 0.25), (4, 8), 8, 2, 0)
    written = settings.author_bake_settings(stage, [bake], str(tmp_path))
    stage.Save()
    assert written == ["/root/_materials/Groove_Material"]
    mat = stage.GetPrimAtPath(written[0])
    assert mat.GetAttribute("btf:bake:tile").Get().path == "tiles/groove.usda"
    assert tuple(mat.GetAttribute("btf:bake:directionGrid").Get()) == (4, 8)
    summary = usdbtf.bake_scene(tmp_path / "scene.usda", tmp_path / "scene_btf.usda")
    assert [m["material"] for m in summary["materials"]] == ["/root/_materials/Groove_Material"]
    baked = usdbtf.open_btf(f"{tmp_path / 'scene_btf.usda'}:/root/_materials/Groove_Material")
    assert baked.resolution == (8, 8) and len(baked.directions) == 32
