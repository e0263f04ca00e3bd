"""Property-based fuzzing of the commands beside `bake` and of the Python API's public functions.

Commands run in-process through usdbtf.cli.main (file descriptors 1 and 2 captured, so that what
USD, OpenImageIO or libpng print from C++ is seen too). The property is docs/DESIGN.md's: exit 0, or exit 1
(a failed job) or 2 (a bad command line) with exactly one stderr line that starts `usdbtf: error:`,
holds no numpy repr and is no internal error; warnings may come before it, one line each, and
nothing else reaches stderr. The API's functions give their result or a UsageError or InputError.

`compare` gets images of any size and channel count (EXR with NaN, infinities and a btf.coverage
channel; PNG of 1 to 4 channels), truncated, empty or random files, folders and missing paths, and
any --max-flip. `validate`, `package` and `assign` get the tile stages of tests/test_fuzz.py, and
so does the renderer, with a BTF material bound over any tile size (`--method btf` and
`ground-truth`). USDBTF_FUZZ_EXAMPLES scales the counts as there.
"""

from __future__ import annotations

import json
import logging
import math
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fuzz import EXAMPLES, FUZZ_SETTINGS, captured_output, check_message, tile_stages, write_stage

import usdbtf
from usdbtf.cli import main
from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.errors import InputError, UsageError

pytestmark = pytest.mark.fuzz
WARNING = "usdbtf: warning:"


def run_main(*args) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of `usdbtf ARGS` run in this process."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    root.handlers = []  # so that main's logging.basicConfig writes to the captured stderr
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a Python or numpy warning fails the property
            with captured_output() as captured:
                try:
                    code = main([str(a) for a in args])
                except SystemExit as exc:
                    code = exc.code
    finally:
        root.handlers, root.level = handlers, level
    return code, captured["stdout"], captured["stderr"] + captured["c_stderr"]


def check_outcome(code: int, stderr: str) -> None:
    lines = stderr.splitlines()
    others = [line for line in lines if not line.startswith(WARNING)]
    assert "Traceback" not in stderr, stderr
    if code == 0:
        assert others == [], stderr
        return
    assert code in (1, 2), (code, stderr)
    assert len(others) == 1 and others[0] == lines[-1], f"expected one error line, got {stderr!r}"
    line = others[0]
    assert line.startswith("usdbtf: error:") and "internal error" not in line, line
    assert "np.float" not in line and "array(" not in line, line


# -- compare ----------------------------------------------------------------------------------

ODD_PIXELS = [math.nan, math.inf, -math.inf, -1.0, 1e30, 0.0, 0.5, 1.0]


@st.composite
def image_files(draw):
    """(kind, payload) for write_image: an image of any size, channels and values, or a broken file."""
    kind = draw(st.sampled_from(["exr", "exr", "png", "truncated", "random", "empty", "folder", "missing"]))
    if kind in ("exr", "png", "truncated"):
        w, h = draw(st.integers(1, 6)), draw(st.integers(1, 6))
        channels = draw(st.integers(1, 5 if kind != "png" else 4))
        values = draw(
            st.lists(
                st.sampled_from(ODD_PIXELS) if kind == "exr" else st.floats(0, 1),
                min_size=w * h * channels,
                max_size=w * h * channels,
            )
        )
        return kind, (np.asarray(values, np.float32).reshape(h, w, channels), draw(st.booleans()))
    if kind == "random":
        return kind, draw(st.binary(max_size=64))
    return kind, None


def write_image(path: Path, spec) -> Path:
    import OpenImageIO as oiio

    kind, payload = spec
    if kind in ("exr", "png", "truncated"):
        pixels, coverage_named = payload
        suffix = ".png" if kind == "png" else ".exr"
        path = path.with_suffix(suffix)
        h, w, c = pixels.shape
        image_spec = oiio.ImageSpec(w, h, c, oiio.UINT8 if kind == "png" else oiio.FLOAT)
        if c == 5 and coverage_named:
            image_spec.channelnames = ("R", "G", "B", "A", "btf.coverage")
        out = oiio.ImageOutput.create(str(path))
        out.open(str(path), image_spec)
        out.write_image(pixels)
        out.close()
        if kind == "truncated":
            data = path.read_bytes()
            path.write_bytes(data[: len(data) // 2])
    elif kind == "random":
        path = path.with_suffix(".exr")
        path.write_bytes(payload)
    elif kind == "empty":
        path = path.with_suffix(".png")
        path.write_bytes(b"")
    elif kind == "folder":
        path.mkdir()
    else:
        path = path.with_suffix(".exr")  # missing
    return path


@settings(max_examples=max(1, EXAMPLES // 3), **FUZZ_SETTINGS)
@given(
    image_files(),
    image_files(),
    st.sampled_from([None, None, "same", "other"]),
    st.sampled_from([None, "0.1", "-1", "nan", "inf", "x"]),
    st.booleans(),
)
def test_compare_gives_its_figures_or_one_error_line(a, b, mask, max_flip, heatmap):
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        args = ["compare", write_image(folder / "a", a), write_image(folder / "b", b), "--json"]
        if mask == "same":
            args += ["--mask", write_image(folder / "m", a)]
        elif mask == "other":
            args += ["--mask", write_image(folder / "m", b)]
        if max_flip is not None:
            args += ["--max-flip", max_flip]
        if heatmap:
            args += ["--heatmap", folder / "heat.png"]
        code, stdout, stderr = run_main(*args)
        check_outcome(code, stderr)
        if code == 0 or (code == 1 and "--max-flip" in stderr):
            figures = json.loads(stdout)
            whole = figures["whole"]
            assert all(math.isfinite(whole[k]) for k in ("rmse", "flip_mean", "flip_p95")), whole
        else:
            assert stdout == "", stdout
            assert not (folder / "heat.png").exists(), "a heatmap from a failed compare"


# -- validate, package, assign on any tile stage ------------------------------------------------


@settings(max_examples=max(1, EXAMPLES // 5), **FUZZ_SETTINGS)
@given(tile_stages(), st.sampled_from(["validate", "package", "assign"]))
def test_stage_commands_give_a_result_or_one_error_line(recipe, command):
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        tile = folder / "tile.usda"
        write_stage(tile, recipe)
        before = tile.read_bytes()
        if command == "validate":
            code, _, stderr = run_main("validate", tile)
            assert code in (0, 1), (code, stderr)
            assert [line for line in stderr.splitlines() if not line.startswith(WARNING)] == [], stderr
        elif command == "package":
            code, _, stderr = run_main("package", tile, "-o", folder / "tile.usdz")
            check_outcome(code, stderr)
            assert (folder / "tile.usdz").exists() == (code == 0)
        else:
            scene = folder / "scene.usda"
            scene.write_text('#usda 1.0\ndef Xform "World"\n{\n}\n')
            code, _, stderr = run_main("assign", scene, "/World/Looks/M", tile, "--tile-size", "0.1", "0.1")
            check_outcome(code, stderr)
        assert tile.read_bytes() == before, "the command changed its input stage"


# -- the Python API ----------------------------------------------------------------------------

ODD_ARGUMENTS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.sampled_from(ODD_PIXELS),
    st.text(max_size=3),
    st.lists(st.sampled_from(ODD_PIXELS), max_size=4),
    st.tuples(st.integers(-2, 70), st.integers(-2, 70)),
)


@pytest.fixture(scope="module")
def small_btf(tmp_path_factory):
    from usdbtf.core.tilespec import TileSpec, grid_mesh
    from usdbtf.usd.tile_writer import write_tile_stage

    folder = tmp_path_factory.mktemp("api")
    stage = write_tile_stage(folder / "tile.usda", TileSpec([grid_mesh("Floor", 2, 2, height=lambda x, y: 0.1 * x)]))
    usdbtf.bake(
        str(stage),
        folder / "o.usda",
        BakeSettings(directions=grid_directions(2, 4), resolution=(4, 4), spp=1, bounces=0, keep_raw=True),
    )
    return usdbtf.open_btf(folder / "o.usda")


@settings(max_examples=max(1, EXAMPLES // 5), **FUZZ_SETTINGS)
@given(
    tile_stages(),
    st.sampled_from(["btf", "ground-truth"]),
    st.sampled_from([None, (0.5, 0.5), (0.0, 1.0), (-1.0, 1.0), (1e30, 1e30), (1e-30, 1e-30)]),
)
def test_rendering_any_btf_mapped_mesh_gives_a_finite_image_or_one_error(small_btf, recipe, method, repeat):
    """The generated meshes carrying a BTF material (the module's small bake, repeated over any
    tile size), rendered with the BTF and as the ground truth of its instanced tile."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    from usdbtf.tools.render import render

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "scene.usda"
        write_stage(path, recipe)
        stage = Usd.Stage.Open(str(path))
        look = stage.DefinePrim("/Tile/Looks/BTF")
        look.GetReferences().AddReference(str(small_btf.path))
        if repeat is not None:
            look.CreateAttribute("btf:bake:tileSize", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*repeat))
        for prim in list(stage.Traverse()) + [stage.GetPrimAtPath("/Proto/Mesh")]:
            if prim and prim.IsA(UsdGeom.Mesh):
                UsdShade.MaterialBindingAPI.Apply(prim).Bind(UsdShade.Material(look))
        UsdGeom.Camera.Define(stage, "/Tile/Camera").AddTranslateOp().Set(Gf.Vec3d(0.5, 0.5, 3.0))
        UsdLux.DistantLight.Define(stage, "/Tile/Sun")
        stage.GetRootLayer().Save()
        with warnings.catch_warnings(), captured_output() as captured:
            warnings.simplefilter("error")
            try:
                image = render(str(path), resolution=(4, 4), spp=1, method=method)
            except (InputError, UsageError) as exc:
                image = None
                check_message(exc)
        assert captured["c_stderr"] == "", captured["c_stderr"]
        assert image is None or (image.shape == (4, 4, 4) and np.all(np.isfinite(image)))


def _call_or_refuse(call):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return call()
        except (UsageError, InputError) as exc:
            check_message(exc)
            return None


@settings(max_examples=max(1, EXAMPLES), **FUZZ_SETTINGS)
@given(
    st.sampled_from(["image", "raw_image", "vmf", "eval", "settings", "more settings", "compress settings"]),
    ODD_ARGUMENTS,
    ODD_ARGUMENTS,
    ODD_ARGUMENTS,
    ODD_ARGUMENTS,
)
def test_the_api_gives_a_result_or_a_usage_error(small_btf, function, a, b, c, d):
    if function in ("image", "raw_image"):
        result = _call_or_refuse(lambda: getattr(small_btf, function)(a, b))
        assert result is None or (result.shape == (4, 4, 3) and np.all(np.isfinite(result)))
    elif function == "vmf":
        result = _call_or_refuse(lambda: small_btf.vmf(a))
        assert result is None or result.shape == (4, 4)
    elif function == "eval":
        result = _call_or_refuse(lambda: small_btf.eval(a, b, c, d))
        assert result is None or (result.shape[-1] == 3 and np.all(np.isfinite(result)))
    elif function == "settings":
        _call_or_refuse(lambda: BakeSettings(resolution=a, spp=b, bounces=c, seed=d))
    elif function == "more settings":
        _call_or_refuse(lambda: BakeSettings(time=a, keep_raw=b, shadows=c, gi=d))
    else:
        _call_or_refuse(lambda: CompressSettings(beta=a, max_rmse=b, iterations=c, workers=d))
