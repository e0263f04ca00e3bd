"""Property-based fuzzing of the tile reader, of a tiny bake and of a tiny render: whatever the
stage, reading it gives finite arrays or one InputError line, baking it a finite BTF or one
InputError line, and rendering it (with a camera of any focal length) a finite image or one
InputError or UsageError line: never another exception, a Python or numpy warning, a multi-line
message or numpy's repr.

Stages are generated from their parts (points with NaN, infinities, denormals and 1e30; indices
out of range; counts that disagree with the indices; normals and st of any count and
interpolation; singular and mirroring transforms; footprint attributes of the wrong type or sign;
points authored only as time samples; the mesh behind an instanceable reference or a PointInstancer
with bad indices, counts and prototypes; materials with odd input values and missing, corrupt or 1-
to 4-channel textures, or broken connections).
The number of examples is USDBTF_FUZZ_EXAMPLES (default 150 for the reader, a fifth of it for the
bake, a third for the render); `USDBTF_FUZZ_EXAMPLES=10000 python -m pytest -q tests/test_fuzz.py
-p no:logging` is the long profile.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

import usdbtf
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.errors import InputError, UsageError
from usdbtf.tools.render import render
from usdbtf.usd.read import read_tile

pytestmark = pytest.mark.fuzz
EXAMPLES = int(os.environ.get("USDBTF_FUZZ_EXAMPLES", "150"))
ODD = [math.nan, math.inf, -math.inf, 1e-40, 5e-324, 1e30, -1e30, 0.0]
coordinate = st.one_of(st.floats(-1.0, 1.0, allow_nan=False), st.sampled_from(ODD))
INTERPOLATIONS = ["constant", "uniform", "vertex", "varying", "faceVarying", "bogus"]


@st.composite
def tile_stages(draw):
    """A recipe for a tile stage (a dict that write_stage turns into a file): a small valid mesh,
    then a few corruptions drawn from the classes the module docstring lists."""
    plain = st.floats(-1.0, 1.0, allow_nan=False)
    if draw(st.booleans()):  # a valid quad of random heights, so that each corruption is met on its own
        points = [[x, y, draw(plain)] for x, y in ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))]
        n_points, counts, indices = 4, [4], [0, 1, 2, 3]
    else:
        n_points = draw(st.integers(3, 8))
        points = [list(p) for p in draw(st.lists(st.tuples(plain, plain, plain), min_size=n_points, max_size=n_points))]
        counts = draw(st.lists(st.sampled_from([3, 3, 4, 5]), min_size=1, max_size=4))
        indices = draw(st.lists(st.integers(0, n_points - 1), min_size=sum(counts), max_size=sum(counts)))
    recipe = {"points": points, "counts": counts, "indices": indices}
    for corruption in draw(st.lists(st.sampled_from(CORRUPTIONS), max_size=2)):
        if corruption == "odd point":
            points[draw(st.integers(0, n_points - 1))][draw(st.integers(0, 2))] = draw(st.sampled_from(ODD))
        elif corruption == "scale all points":
            factor = draw(st.sampled_from([1e-40, 1e-20, 1e20, 1e30, 0.0]))
            recipe["points"] = [[c * factor for c in p] for p in points]
        elif corruption == "flat":
            axis = draw(st.integers(0, 2))
            for p in points:
                p[axis] = 0.0
        elif corruption == "index out of range":
            indices[draw(st.integers(0, len(indices) - 1))] = draw(st.sampled_from([-1, n_points, n_points + 5]))
        elif corruption == "counts disagree":
            counts.append(draw(st.integers(0, 4)))
        elif corruption == "small face":
            counts[0] = draw(st.integers(0, 2))
        elif corruption == "normals":
            n = draw(st.integers(0, 8))
            recipe["normals"] = (
                draw(st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=n, max_size=n)),
                draw(st.sampled_from(INTERPOLATIONS)),
            )
        elif corruption == "st":
            n = draw(st.integers(0, 8))
            recipe["st"] = (
                draw(st.lists(st.tuples(coordinate, coordinate), min_size=n, max_size=n)),
                draw(st.sampled_from(INTERPOLATIONS)),
            )
        elif corruption == "transform":
            recipe["scale"] = draw(st.sampled_from([0.0, -1.0, 1e-30, 1e20, 2.0]))
        elif corruption == "tile size":
            recipe["tile_size"] = draw(st.one_of(st.tuples(coordinate, coordinate), st.just("big")))
        elif corruption == "time samples only":
            recipe["times"] = draw(
                st.lists(st.sampled_from([-1.0, 0.0, 1.0, 24.0, 1e9]), min_size=1, max_size=3, unique=True)
            )
        elif corruption == "instanceable reference":
            recipe["reference"] = (draw(st.sampled_from(["/Proto", "/Proto/Mesh", "/Missing"])), draw(st.booleans()))
        elif corruption == "point instancer":
            n = draw(st.integers(0, 4))
            recipe["instancer"] = {
                "indices": draw(st.lists(st.integers(-1, 2), min_size=n, max_size=n)),
                "positions": draw(
                    st.lists(
                        st.tuples(coordinate, coordinate, coordinate),
                        min_size=draw(st.sampled_from([n, n, max(0, n - 1), n + 1])),
                        max_size=n + 1,
                    )
                ),
                "prototypes": draw(st.lists(st.sampled_from(["mesh", "missing", "empty"]), max_size=3)),
                "orientations": draw(st.sampled_from([None, 0, n, n + 2])),
            }
        elif corruption == "material":
            recipe["material"] = {
                "inputs": draw(
                    st.dictionaries(st.sampled_from(list(MATERIAL_INPUTS)), st.sampled_from(ODD_VALUES), max_size=3)
                ),
                "texture": draw(st.sampled_from([None, "missing", "corrupt", "empty", 1, 2, 3, 4])),
                "output": draw(st.sampled_from(["rgb", "r", "a", "bogus"])),
                "broken connection": draw(st.booleans()),
            }
    return recipe


CORRUPTIONS = [
    "odd point",
    "scale all points",
    "flat",
    "index out of range",
    "counts disagree",
    "small face",
    "normals",
    "st",
    "transform",
    "tile size",
    "time samples only",
    "instanceable reference",
    "point instancer",
    "material",
]
# UsdPreviewSurface inputs (and their widths) with values out of their range, or not numbers at all.
MATERIAL_INPUTS = {
    "diffuseColor": 3,
    "specularColor": 3,
    "roughness": 1,
    "metallic": 1,
    "opacity": 1,
    "opacityThreshold": 1,
    "useSpecularWorkflow": 1,
}
ODD_VALUES = [0.0, -1.0, 2.0, 1e30, math.nan, math.inf]


def write_stage(path: Path, recipe: dict) -> None:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    tile = UsdGeom.Xform.Define(stage, "/Tile")
    stage.SetDefaultPrim(tile.GetPrim())
    mesh_path = "/Tile/Mesh"
    if "reference" in recipe:  # the mesh lives in a class prim that the tile references
        stage.CreateClassPrim("/Proto")
        mesh_path = "/Proto/Mesh"
        target, instanceable = recipe["reference"]
        inst = stage.DefinePrim("/Tile/Inst")
        inst.GetReferences().AddInternalReference(target)
        inst.SetInstanceable(instanceable)
    elif "instancer" in recipe:
        mesh_path = _write_instancer(stage, recipe["instancer"])
    if "scale" in recipe:
        tile.AddScaleOp().Set(Gf.Vec3f(recipe["scale"], 1.0, 1.0))
    if "tile_size" in recipe:
        value = recipe["tile_size"]
        kind = Sdf.ValueTypeNames.String if isinstance(value, str) else Sdf.ValueTypeNames.Float2
        tile.GetPrim().CreateAttribute("usdbtf:tileSize", kind).Set(
            value if isinstance(value, str) else Gf.Vec2f(*value)
        )
    mesh = UsdGeom.Mesh.Define(stage, mesh_path)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    points = Vt.Vec3fArray([Gf.Vec3f(*p) for p in recipe["points"]])
    if "times" in recipe:  # no default value: only samples, one of them with a point fewer
        for k, t in enumerate(recipe["times"]):
            mesh.CreatePointsAttr().Set(points if k % 2 == 0 else points[:-1], t)
    else:
        mesh.CreatePointsAttr(points)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(recipe["counts"]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(recipe["indices"]))
    if "normals" in recipe:
        values, interpolation = recipe["normals"]
        mesh.CreateNormalsAttr(Vt.Vec3fArray([Gf.Vec3f(*n) for n in values]))
        mesh.GetNormalsAttr().SetMetadata("interpolation", interpolation)
    if "st" in recipe:
        values, interpolation = recipe["st"]
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray)
        pv.Set(Vt.Vec2fArray([Gf.Vec2f(*s) for s in values]))
        pv.GetAttr().SetMetadata("interpolation", interpolation)
    if "material" in recipe:
        _write_material(stage, mesh, path.parent, recipe["material"])
    stage.GetRootLayer().Save()


def _write_instancer(stage: Usd.Stage, recipe: dict) -> str:
    """A PointInstancer whose prototypes are the mesh, a missing prim or an empty one; returns
    the path the mesh goes to."""
    inst = UsdGeom.PointInstancer.Define(stage, "/Tile/Instancer")
    targets = {
        "mesh": "/Tile/Instancer/Protos/Mesh",
        "missing": "/Tile/Nowhere",
        "empty": "/Tile/Instancer/Protos/Empty",
    }
    stage.DefinePrim("/Tile/Instancer/Protos/Empty")
    inst.CreatePrototypesRel().SetTargets([targets[k] for k in recipe["prototypes"]])
    inst.CreateProtoIndicesAttr(Vt.IntArray(recipe["indices"]))
    inst.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in recipe["positions"]]))
    if recipe["orientations"] is not None:
        inst.CreateOrientationsAttr(Vt.QuathArray([Gf.Quath(1, 0, 0, 0)] * recipe["orientations"]))
    return targets["mesh"]


def _write_material(stage: Usd.Stage, mesh: UsdGeom.Mesh, folder: Path, recipe: dict) -> None:
    """A UsdPreviewSurface bound to the mesh, with odd input values, and a diffuse texture that may
    be missing, corrupt, empty or have 1 to 4 channels, read through any output, or a connection
    to a node that does not exist."""
    from pxr import UsdShade

    material = UsdShade.Material.Define(stage, "/Tile/Looks/M")
    surface = UsdShade.Shader.Define(stage, "/Tile/Looks/M/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    for name, value in recipe["inputs"].items():
        width = MATERIAL_INPUTS[name]
        kind = Sdf.ValueTypeNames.Color3f if width == 3 else Sdf.ValueTypeNames.Float
        surface.CreateInput(name, kind).Set(Gf.Vec3f(value, value, value) if width == 3 else value)
    texture = recipe["texture"]
    if texture is not None:
        file = folder / "color.png"
        if isinstance(texture, int):
            import OpenImageIO as oiio

            buf = oiio.ImageBuf(oiio.ImageSpec(4, 4, texture, oiio.UINT8))
            oiio.ImageBufAlgo.fill(buf, [0.5] * texture)
            buf.write(str(file))
        elif texture == "corrupt":
            file.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
        elif texture == "empty":
            file.write_bytes(b"")
        node = UsdShade.Shader.Define(stage, "/Tile/Looks/M/Color")
        node.CreateIdAttr("UsdUVTexture")
        node.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./color.png")
        color = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
        if recipe["broken connection"]:
            color.GetAttr().AddConnection(Sdf.Path("/Tile/Looks/M/Nothing.outputs:rgb"))
        else:
            color.ConnectToSource(node.ConnectableAPI(), recipe["output"])
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)


@contextlib.contextmanager
def captured_output():
    """What the block writes: Python's sys.stdout and sys.stderr ("stdout", "stderr"), and what
    reaches file descriptors 1 and 2 beneath them, from C++ (USD, OpenImageIO, libpng): "stdout"
    gets fd 1 too, "c_stderr" is fd 2."""
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as out_fd, tempfile.TemporaryFile() as err_fd:
        saved = os.dup(1), os.dup(2)
        text_out, text_err = io.StringIO(), io.StringIO()
        captured = {}
        try:
            os.dup2(out_fd.fileno(), 1)
            os.dup2(err_fd.fileno(), 2)
            with contextlib.redirect_stdout(text_out), contextlib.redirect_stderr(text_err):
                yield captured
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            out_fd.seek(0)
            err_fd.seek(0)
            captured["stdout"] = text_out.getvalue() + out_fd.read().decode(errors="replace")
            captured["stderr"] = text_err.getvalue()
            captured["c_stderr"] = err_fd.read().decode(errors="replace")


def check_message(exc: InputError | UsageError) -> None:
    text = str(exc)
    assert text and "\n" not in text, repr(text)
    assert "np.float" not in text and "array(" not in text and "Traceback" not in text, text


def _read_or_refuse(path: Path):
    """The TileScene, or None after checking the InputError; any warning fails the property."""
    with warnings.catch_warnings(), captured_output() as captured:
        warnings.simplefilter("error")
        try:
            scene = read_tile(str(path))
        except InputError as exc:
            scene = None
            check_message(exc)
    assert captured["c_stderr"] == "", f"USD or a library printed: {captured['c_stderr']!r}"
    if scene is None:
        return None
    for name in ("corners", "normals", "st", "color"):
        assert np.all(np.isfinite(getattr(scene, name))), name
    assert all(math.isfinite(x) and x > 0 for x in scene.size)
    return scene


FUZZ_SETTINGS = {"deadline": None, "derandomize": True, "suppress_health_check": [HealthCheck.too_slow]}


@settings(max_examples=EXAMPLES, **FUZZ_SETTINGS)
@given(tile_stages())
def test_reading_any_tile_gives_finite_arrays_or_one_input_error(recipe):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "tile.usda"
        write_stage(path, recipe)
        _read_or_refuse(path)


@pytest.mark.slow
@settings(max_examples=max(1, EXAMPLES // 5), **FUZZ_SETTINGS)
@given(tile_stages())
def test_baking_any_tile_gives_a_finite_btf_or_one_input_error(recipe):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "tile.usda"
        write_stage(path, recipe)
        if _read_or_refuse(path) is None:
            return
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                usdbtf.bake(
                    str(path),
                    Path(folder) / "o.usda",
                    BakeSettings(directions=grid_directions(2, 4), resolution=(4, 4), spp=1, bounces=0, keep_raw=True),
                )
            except InputError as exc:
                check_message(exc)
                return
        btf = usdbtf.open_btf(Path(folder) / "o.usda")
        values = np.stack([btf.raw_image(o, i) for o in range(8) for i in range(8)])
        assert np.all(np.isfinite(values)) and np.all(np.isfinite(btf.vmf(0)) | np.isposinf(btf.vmf(0)))


@settings(max_examples=max(1, EXAMPLES // 3), **FUZZ_SETTINGS)
@given(tile_stages(), st.sampled_from([None, 0.0, -1.0, 1e30, 1e-30, math.nan]), st.booleans())
def test_rendering_any_scene_gives_a_finite_image_or_one_input_error(recipe, focal_length, orthographic):
    """The same meshes as a scene to render (`render --method preview`), with a camera whose focal
    length may be zero, negative, huge, tiny or NaN."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "scene.usda"
        write_stage(path, recipe)
        stage = Usd.Stage.Open(str(path))
        camera = UsdGeom.Camera.Define(stage, "/Tile/Camera")
        camera.AddTranslateOp().Set(Gf.Vec3d(0.5, 0.5, 3.0))
        if orthographic:
            camera.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
        if focal_length is not None:
            camera.CreateFocalLengthAttr(focal_length)
        UsdLux.DistantLight.Define(stage, "/Tile/Sun")
        stage.GetRootLayer().Save()
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                image = render(str(path), resolution=(4, 4), spp=1, method="preview")
            except (InputError, UsageError) as exc:
                check_message(exc)
                return
        assert image.shape == (4, 4, 4) and np.all(np.isfinite(image))
