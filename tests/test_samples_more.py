"""The paper's sample tiles as stages: a see-through bake, traced overhangs, the leather texture,
the `usdbtf samples` command and the committed stages in sample_stages/."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

import usdbtf
from usdbtf.core.directions import explicit_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.tools.samples import SAMPLE_DESCRIPTIONS, SAMPLES, braid, generate, leather, spheres
from usdbtf.usd.read import read_tile
from usdbtf.usd.tile_writer import write_tile_stage

REPO = Path(__file__).resolve().parents[1]
PAPER_SAMPLES = ("ceiling", "braid", "colored_bumps", "leather", "spheres")


def run_cli(*args, cwd) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    return subprocess.run(
        [sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=120
    )


def test_braid_is_see_through_at_normal_view(tmp_path):
    stage = write_tile_stage(tmp_path / "braid.usda", braid(triangles=1000))
    settings = BakeSettings(
        directions=explicit_directions([[0.0, 0.0, 1.0]]), resolution=(16, 16), spp=1, keep_raw=True
    )
    usdbtf.bake(str(stage), tmp_path / "braid_btf.usda", settings)
    btf = usdbtf.open_btf(tmp_path / "braid_btf.usda")
    vmf, image = btf.vmf(0), btf.raw_image(0, 0)
    holes = np.isinf(vmf)
    # With 2 strands of 0.72 pitch per direction, the texels in the 4 gap squares (2 x 2 texels
    # each at 16 x 16) are wholly inside the holes.
    assert holes.sum() == 16, holes.sum()
    for iv, iu in [(0, 0), (7, 8), (8, 7), (15, 15), (0, 15), (8, 0)]:
        assert holes[iv, iu]
    assert np.all(image[holes] == 0.0)
    assert np.all(np.isfinite(vmf[~holes])) and np.all(vmf[~holes] >= 0)
    assert np.mean(image[~holes].sum(axis=-1) > 0) > 0.9  # the strands are lit from above


def test_spheres_are_not_a_height_field_when_traced(tmp_path):
    from usdbtf.core.trace import PeriodicTracer

    r = 0.006
    scene = read_tile(str(write_tile_stage(tmp_path / "spheres.usda", spheres(triangles=3000, radius=r))))
    tracer = PeriodicTracer(scene, threads=1)
    # Straight down next to a red (2 r) and a green (3 r) sphere's centre: in, out, then the ground.
    origins = np.array([[0.0103, 0.0101, scene.z_ref + 1e-4], [0.0297, 0.0102, scene.z_ref + 1e-4]])
    down = np.tile([0.0, 0.0, -1.0], (2, 1))
    heights = [[], []]
    for _ in range(5):
        hits = tracer.intersect(origins, down)
        for k in np.nonzero(hits.tri >= 0)[0]:
            heights[k].append(origins[k, 2] - hits.t[k])
        if np.all(hits.tri < 0):
            break
        step = np.where(hits.tri >= 0, hits.t + 1e-7, np.inf)
        origins = origins + down * np.minimum(step, 1.0)[:, None]
    for zs, centre in zip(heights, (2 * r, 3 * r)):
        assert len(zs) == 3, zs
        assert zs[0] == pytest.approx(centre + r, abs=3e-4) and zs[1] == pytest.approx(centre - r, abs=3e-4)
        assert zs[2] == pytest.approx(0.0, abs=1e-6)


def test_leather_stage_references_a_readable_texture(tmp_path):
    from pxr import Usd, UsdShade

    spec = leather(triangles=2000, seed=1)
    path = write_tile_stage(tmp_path / "hide.usda", spec)
    stage = Usd.Stage.Open(str(path))
    textures = [
        UsdShade.Shader(p)
        for p in stage.Traverse()
        if p.IsA(UsdShade.Shader) and UsdShade.Shader(p).GetIdAttr().Get() == "UsdUVTexture"
    ]
    assert len(textures) == 1
    asset = textures[0].GetInput("file").Get()
    assert asset.path == "./hide_color.exr"
    file = Path(asset.resolvedPath)
    assert file.is_file() and file.parent == tmp_path
    inp = oiio.ImageInput.open(str(file))
    assert inp is not None, oiio.geterror()
    try:
        pixels = np.asarray(inp.read_image(0, 0, 0, 3, "float")).reshape(inp.spec().height, inp.spec().width, 3)
    finally:
        inp.close()
    np.testing.assert_allclose(pixels, spec.textures["color.exr"], rtol=2e-3)  # half floats
    # The reader wires it to the diffuse colour, with the mesh's st.
    scene = read_tile(str(path))
    assert not scene.warnings
    assert Path(scene.materials[0].diffuse.path) == file
    assert scene.st is not None and np.isfinite(scene.st).all()


def test_samples_command(tmp_path):
    out = tmp_path / "X.usda"
    ok = run_cli("samples", "brick", "-o", out, "--triangles", 3000, cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert ok.stderr == "" and len(ok.stdout.splitlines()) == 1 and "X.usda" in ok.stdout
    assert abs(read_tile(str(out)).triangle_count - 3000) <= 0.25 * 3000

    default = run_cli("samples", "leather", "--triangles", 1000, "--seed", 2, cwd=tmp_path)
    assert default.returncode == 0, default.stderr
    assert (tmp_path / "leather.usda").is_file() and (tmp_path / "leather_color.exr").is_file()

    for args, needle in (
        (["samples", "teapot"], "teapot"),
        (["samples", "brick", "--triangles", "0"], "triangles"),
        (["samples"], "NAME"),
        (["samples", "brick", "-o", tmp_path / "x.txt"], ".usda"),
    ):
        bad = run_cli(*args, cwd=tmp_path)
        lines = bad.stderr.splitlines()
        assert bad.returncode == 2, (args, bad.stderr)
        assert len(lines) == 1 and lines[0].startswith("usdbtf: error:") and needle in lines[0], bad.stderr
        assert "Traceback" not in bad.stderr and bad.stdout == ""
    assert not (tmp_path / "teapot.usda").exists() and not (tmp_path / "x.txt").exists()

    for listing in (run_cli("samples", "--help", cwd=tmp_path), run_cli("samples", "--list", cwd=tmp_path)):
        assert listing.returncode == 0
        for name, text in SAMPLE_DESCRIPTIONS.items():
            assert any(line.split()[:1] == [name] and text in line for line in listing.stdout.splitlines()), name


def _regenerate_module():
    spec = importlib.util.spec_from_file_location("regenerate", REPO / "sample_stages" / "regenerate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_sample_stages_are_current(tmp_path):
    """Every stage in sample_stages/ is what regenerate.py writes now (geometry and footprint),
    small, and reads without warnings."""
    folder = REPO / "sample_stages"
    stages = _regenerate_module().STAGES
    assert set(PAPER_SAMPLES) <= set(stages) and set(stages) <= set(SAMPLES)
    for stem, (sample, triangles, seed) in stages.items():
        committed = read_tile(str(folder / f"{stem}.usda"))
        assert not committed.warnings, stem
        fresh = read_tile(str(write_tile_stage(tmp_path / f"{stem}.usda", generate(sample, triangles, seed))))
        np.testing.assert_array_equal(committed.corners, fresh.corners, err_msg=f"{stem}.usda is stale")
        assert committed.size == fresh.size and committed.origin == fresh.origin
        if sample in PAPER_SAMPLES:
            assert 3000 <= committed.triangle_count <= 5000, (stem, committed.triangle_count)
    assert (folder / "leather_color.exr").is_file()
    assert sum(f.stat().st_size for f in folder.iterdir()) < 3_000_000
