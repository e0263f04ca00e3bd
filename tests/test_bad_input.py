"""Bad input through the real command line (DESIGN section 6).

Every failure is one clear line on stderr, exit 2 for a bad command line and 1 for a failed job,
never a traceback, and leaves nothing behind: no OUT.usda, no OUT.btf/, no temporary files
beside the output, and the input stage byte for byte as it was.

Each case runs `python -m usdbtf` in a process of its own. To keep the file fast, every case
registers itself in CASES: it writes its input files (in the main thread, with pxr) and returns
a function that only runs the CLI and looks at files; the `results` fixture runs all of those
concurrently once, and each test checks its case's result.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import re
import signal
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from usdbtf.tilespec import TileSpec, grid_mesh
from usdbtf.usd.tile_writer import write_tile_stage

TINY = ["--resolution", "4", "--spp", "1", "--directions", "2x4", "--bounces", "0"]
WORKERS = min(8, max(4, os.cpu_count() or 1))
WARNING = "usdbtf: warning:"
QUAD = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.2), (0.0, 1.0, 0.0)]


# -- helpers -----------------------------------------------------------------------------------


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    return subprocess.run([sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=120)


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def tree(folder: Path) -> dict[str, str]:
    """Every entry under `folder` (hidden ones included) -> sha256 of files, 'dir' for folders."""
    return {str(p.relative_to(folder)): ("dir" if p.is_dir() else sha256(p)) for p in sorted(folder.rglob("*"))}


def error_lines(proc: subprocess.CompletedProcess, *, warnings_allowed: bool = False) -> list[str]:
    """stderr as lines, checked to hold no traceback and (unless allowed) no warnings."""
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.splitlines()
    if warnings_allowed:
        lines = [line for line in lines if not line.startswith(WARNING)]
    return lines


def assert_one_line_failure(proc: subprocess.CompletedProcess, exit_code: int, *needles: str) -> str:
    lines = error_lines(proc)
    assert proc.returncode == exit_code, (proc.returncode, proc.stderr)
    assert len(lines) == 1 and lines[0].strip(), f"expected one stderr line, got {proc.stderr!r}"
    line = lines[0]
    assert line.startswith("usdbtf: error:"), line
    assert "internal error" not in line, line
    assert "np.float" not in line and "array(" not in line, f"numpy's repr in the message: {line}"
    for needle in needles:
        assert needle.lower() in line.lower(), (needle, line)
    assert proc.stdout == "", proc.stdout
    return line


def new_stage(path: Path) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    tile = UsdGeom.Xform.Define(stage, "/Tile")
    stage.SetDefaultPrim(tile.GetPrim())
    return stage


def mesh_stage(path: Path, points, counts, indices) -> Path:
    """A tile with one mesh, authored as given: USD accepts inconsistent counts and indices."""
    stage = new_stage(path)
    mesh = UsdGeom.Mesh.Define(stage, "/Tile/Mesh")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32).reshape(-1, 3)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(list(counts)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(list(indices)))
    stage.GetRootLayer().Save()
    return path


def good_spec() -> TileSpec:
    return TileSpec([grid_mesh("Floor", 2, 2, height=lambda x, y: 0.1 * x)])


# -- broken stages -----------------------------------------------------------------------------


def _no_meshes(path):
    stage = new_stage(path)
    UsdGeom.Xform.Define(stage, "/Tile/Empty")
    stage.GetRootLayer().Save()


def _only_a_cube(path):
    stage = new_stage(path)
    UsdGeom.Cube.Define(stage, "/Tile/Cube")  # a gprim, but not a Mesh
    stage.GetRootLayer().Save()


def _text(content):
    return lambda path: path.write_text(textwrap.dedent(content))


def _with_point(value):
    pts = [list(p) for p in QUAD]
    pts[1][2] = value
    return lambda path: mesh_stage(path, pts, [4], [0, 1, 2, 3])


def _bad_primvar_indices(path):
    stage = new_stage(path)
    mesh = UsdGeom.Mesh.Define(stage, "/Tile/Mesh")
    mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in QUAD])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    pv = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
    pv.Set([Gf.Vec3f(1, 0, 0), Gf.Vec3f(0, 1, 0)])
    pv.SetIndices(Vt.IntArray([0, 1, 5, 0]))  # USD itself only warns about index 5
    stage.GetRootLayer().Save()


def _empty_constant_st(path):
    """Found by tests/test_fuzz.py: a constant primvar with no value (an IndexError before)."""
    mesh_stage(path, QUAD, [4], [0, 1, 2, 3])
    stage = Usd.Stage.Open(str(path))
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Tile/Mesh")).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.constant)
    pv.Set(Vt.Vec2fArray())
    stage.GetRootLayer().Save()


def _scaled(factor):
    """The quad with every coordinate multiplied by factor (float32, as USD stores points)."""
    return lambda path: mesh_stage(path, [tuple(c * factor for c in p) for p in QUAD], [4], [0, 1, 2, 3])


def _tile_attribute(name, type_name, value):
    def write(path):
        mesh_stage(path, QUAD, [4], [0, 1, 2, 3])
        stage = Usd.Stage.Open(str(path))
        stage.GetPrimAtPath("/Tile").CreateAttribute(name, type_name).Set(value)
        stage.GetRootLayer().Save()
    return write


def _corrupt_png_texture(path):
    """A quad whose diffuseColor reads a PNG with a broken header (libpng prints its own line)."""
    import OpenImageIO as oiio
    from pxr import UsdShade

    good = path.with_name("good.png")
    oiio.ImageBuf(oiio.ImageSpec(16, 16, 3, oiio.UINT8)).write(str(good))
    data = good.read_bytes()
    path.with_name("color.png").write_bytes(data[:60] + b"\x00" * 20 + data[80:])
    good.unlink()
    mesh_stage(path, QUAD, [4], [0, 1, 2, 3])
    stage = Usd.Stage.Open(str(path))
    mat = UsdShade.Material.Define(stage, "/Tile/Looks/M")
    surface = UsdShade.Shader.Define(stage, "/Tile/Looks/M/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/Tile/Looks/M/Color")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./color.png")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    mesh = stage.GetPrimAtPath("/Tile/Mesh")
    UsdShade.MaterialBindingAPI.Apply(mesh).Bind(mat)
    stage.GetRootLayer().Save()


BAD_STAGES = {
    # name: (stage file name, writer, words the error line must contain)
    "unparsable-usda": ("tile.usda", _text('#usda 1.0\ndef Xform "Tile" {\n    this is not usda ]]]\n'),
                        ["cannot read", "tile.usda"]),
    "empty-usda": ("tile.usda", _text(""), ["cannot read", "tile.usda"]),
    "binary-junk-usdc": ("tile.usdc", lambda p: p.write_bytes(b"\x00PXR-junk\xff" * 64), ["cannot read"]),
    "unknown-format": ("tile.txt", lambda p: write_tile_stage(p.with_suffix(".usda"), good_spec()).rename(p),
                       ["cannot read", "tile.txt"]),
    "bad-value-syntax": ("tile.usda", _text('#usda 1.0\ndef Mesh "M" {\n    point3f[] points = [(0, 0)]\n}\n'),
                         ["cannot read"]),
    "no-meshes": ("tile.usda", _no_meshes, ["no meshes"]),
    "only-a-cube": ("tile.usda", _only_a_cube, ["no meshes"]),
    "nan-point": ("tile.usda", _with_point(float("nan")), ["NaN"]),
    "inf-point": ("tile.usda", _with_point(float("inf")), ["infinite"]),
    "minus-inf-point": ("tile.usda", _with_point(float("-inf")), ["infinite"]),
    "index-too-large": ("tile.usda", lambda p: mesh_stage(p, QUAD, [4], [0, 1, 2, 4]),
                        ["faceVertexIndices", "out of range"]),
    "index-negative": ("tile.usda", lambda p: mesh_stage(p, QUAD, [4], [0, 1, 2, -1]),
                       ["faceVertexIndices", "out of range"]),
    "counts-exceed-indices": ("tile.usda", lambda p: mesh_stage(p, QUAD, [4, 3], [0, 1, 2, 3]),
                              ["faceVertexCounts", "faceVertexIndices"]),
    "indices-exceed-counts": ("tile.usda", lambda p: mesh_stage(p, QUAD, [3], [0, 1, 2, 3]),
                              ["faceVertexCounts", "faceVertexIndices"]),
    "face-with-two-corners": ("tile.usda", lambda p: mesh_stage(p, QUAD, [4, 2], [0, 1, 2, 3, 0, 1]),
                              ["fewer than 3"]),
    "bad-primvar-indices": ("tile.usda", _bad_primvar_indices, ["displayColor", "out of range"]),
    # Beyond what float32 arithmetic handles: a numpy overflow warning and a black BTF, or a
    # segmentation fault, before these were refused.
    "huge-coordinates": ("tile.usda", _scaled(1e30), ["1e+30 m from the origin", "1e+12 m"]),
    "tiny-tile": ("tile.usda", _scaled(1e-40), ["too small", "1e-12 m"]),
    "flat-in-x": ("tile.usda", lambda p: mesh_stage(p, [(0.0, y, z) for _, y, z in QUAD], [4], [0, 1, 2, 3]),
                  ["positive size", "0 x 1 m"]),
    "tile-size-as-text": ("tile.usda", _tile_attribute("usdbtf:tileSize", Sdf.ValueTypeNames.String, "1 1"),
                          ["/Tile.usdbtf:tileSize", "must be a number", "string"]),
    "empty-constant-st": ("tile.usda", _empty_constant_st, ["/Tile/Mesh", "st has 0 values", "constant"]),
    "corrupt-png-texture": ("tile.usda", _corrupt_png_texture, ["color.png", "bad header"]),
    "tile-size-one-value": ("tile.usda", _tile_attribute("usdbtf:tileSize", Sdf.ValueTypeNames.Float, 1.0),
                            ["/Tile.usdbtf:tileSize", "needs 2 values"]),
}


# -- the batch of CLI runs ---------------------------------------------------------------------

# name -> prepare(root folder) -> run() -> SimpleNamespace of what the test checks
CASES: dict[str, Callable[[Path], Callable[[], SimpleNamespace]]] = {}


def case(name: str):
    def register(prepare):
        assert name not in CASES, name
        CASES[name] = prepare
        return prepare
    return register


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli")
    runs = {}
    for i, (name, prepare) in enumerate(CASES.items()):
        root = base / f"case{i:02d}"
        root.mkdir()
        runs[name] = prepare(root)
    with ThreadPoolExecutor(max_workers=WORKERS) as pool:
        futures = {name: pool.submit(run) for name, run in runs.items()}
        done = {name: (f.exception(), f.result() if f.exception() is None else None) for name, f in futures.items()}

    def result(name: str) -> SimpleNamespace:
        exc, value = done[name]
        if exc is not None:
            raise exc
        return value

    return result


# -- cases that bake (registered first: they take longest) ---------------------------------------

# Run the real CLI entry point with one step of the bake made to fail (as a full disk would).
_FAILING_CLI = """
import sys
import usdbtf.pipeline
import usdbtf.usd.bake_layer
from usdbtf.cli import main

def boom(*args, **kwargs):
    raise OSError(28, "No space left on device (simulated)")

setattr({module}, {name!r}, boom)
raise SystemExit(main(sys.argv[1:]))
"""
FAILING_STEPS = {"shading": ("usdbtf.pipeline", "shade"),
                 "layer-write": ("usdbtf.usd.bake_layer", "write_bake_layer")}


def run_failing_cli(step: str, *args) -> subprocess.CompletedProcess:
    module, name = FAILING_STEPS[step]
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    return subprocess.run([sys.executable, "-c", _FAILING_CLI.format(module=module, name=name), *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=120)


@case("rebake-fails")
def _prepare(root):
    """One good bake, then a failing bake over it for each failing step."""
    stage = write_tile_stage(root / "tile.usda", good_spec())
    (root / "out").mkdir()
    out = root / "out" / "o.usda"

    def run():
        r = SimpleNamespace(first=run_cli("bake", stage, "-o", out, *TINY), steps={})
        for step in FAILING_STEPS:
            before = tree(root)
            proc = run_failing_cli(step, "bake", stage, "-o", out, *TINY)
            r.steps[step] = SimpleNamespace(before=before, proc=proc, after=tree(root), info=run_cli("info", out))
        return r
    return run


for _step in FAILING_STEPS:
    @case(f"bake-fails/{_step}")
    def _prepare(root, step=_step):
        stage = write_tile_stage(root / "tile.usda", good_spec())
        (root / "out").mkdir()
        before = tree(root)

        def run():
            proc = run_failing_cli(step, "bake", stage, "-o", root / "out" / "o.usda", *TINY)
            return SimpleNamespace(proc=proc, before=before, after=tree(root))
        return run


@case("good-bake")
def _prepare(root):
    stage = write_tile_stage(root / "tile.usda", good_spec())
    (root / "out").mkdir()
    digest = sha256(stage)

    def run():
        out = root / "out" / "o.usda"
        proc = run_cli("bake", stage, "-o", out, *TINY, "--json")
        return SimpleNamespace(root=root, proc=proc, digest=digest, after=sha256(stage),
                               info=run_cli("info", out), info_json=run_cli("info", out, "--json"),
                               out=sorted(p.name for p in (root / "out").iterdir()),
                               top=sorted(p.name for p in root.iterdir()))
    return run


def _zero_area_stage(path):
    """A quad plus two zero-area triangles: a repeated corner and three collinear corners."""
    points = QUAD + [(0.5, 0.5, 0.0), (0.2, 0.0, 0.0), (0.4, 0.0, 0.0), (0.6, 0.0, 0.0)]
    return mesh_stage(path, points, [4, 3, 3], [0, 1, 2, 3, 4, 4, 1, 5, 6, 7])


@case("zero-area")
def _prepare(root):
    stage = _zero_area_stage(root / "tile.usda")
    (root / "out").mkdir()
    digest = sha256(stage)

    def run():
        proc = run_cli("bake", stage, "-o", root / "out" / "o.usda", *TINY, "--json")
        return SimpleNamespace(proc=proc, digest=digest, after=sha256(stage),
                               out=sorted(p.name for p in (root / "out").iterdir()))
    return run


@case("composition-warnings")
def _prepare(root):
    stage = root / "tile.usda"
    stage.write_text(textwrap.dedent("""\
        #usda 1.0
        (
            defaultPrim = "Tile"
            subLayers = [@./missing_sublayer.usda@]
        )
        def Xform "Tile"
        {
            def Mesh "Mesh" (prepend references = @./missing_reference.usda@)
            {
                int[] faceVertexCounts = [4]
                int[] faceVertexIndices = [0, 1, 2, 3]
                point3f[] points = [(0, 0, 0), (1, 0, 0), (1, 1, 0.2), (0, 1, 0)]
            }
        }
        """))
    digest = sha256(stage)
    (root / "out").mkdir()

    def run():
        proc = run_cli("bake", stage, "-o", root / "out" / "o.usda", *TINY)
        return SimpleNamespace(proc=proc, digest=digest, after=sha256(stage))
    return run


# -- cases that fail on their input ------------------------------------------------------------

for _name, (_file, _write, _) in BAD_STAGES.items():
    @case(f"stage/{_name}")
    def _prepare(root, file=_file, write=_write):
        src, out = root / "in", root / "out"
        src.mkdir()
        out.mkdir()
        stage = src / file
        write(stage)
        before = tree(src)

        def run():
            proc = run_cli("bake", stage, "-o", out / "o.usda", *TINY, cwd=root)
            return SimpleNamespace(proc=proc, before=before, after=tree(src), out=tree(out))
        return run


def _simple(name: str, setup: Callable[[Path], list]):
    """A case that runs one CLI command (setup returns its arguments) and compares the root
    folder before and after."""
    @case(name)
    def _prepare(root):
        args = setup(root)
        before = tree(root)

        def run():
            proc = run_cli(*args, cwd=root)
            return SimpleNamespace(root=root, proc=proc, before=before, after=tree(root))
        return run


def _missing_stage(root):
    (root / "out").mkdir()
    return ["bake", root / "nope.usda", "-o", root / "out" / "o.usda", *TINY]


def _stage_is_a_folder(root):
    (root / "tile.usda").mkdir()
    return ["bake", root / "tile.usda", *TINY]


def _stage_is_the_current_folder(root):
    return ["bake", ".", *TINY]  # there is no file name to derive the default output from


def _missing_prim(root):
    stage = write_tile_stage(root / "tile.usda", good_spec())
    return ["bake", f"{stage}:/NoSuchPrim", *TINY]


def _default_output(root):
    """Without -o the output goes beside the stage: a failed bake must add nothing there."""
    return ["bake", mesh_stage(root / "tile.usda", QUAD, [4], [0, 1, 2, 9]), *TINY]


def _no_output_folder(root):
    stage = write_tile_stage(root / "tile.usda", good_spec())
    return ["bake", stage, "-o", root / "no" / "such" / "o.usda", *TINY]


def _raw_store_too_big(root):
    """8192x8192 texels at 16x32 directions: a 211 TB raw BTF, refused before any work."""
    stage = write_tile_stage(root / "tile.usda", good_spec())
    (root / "out").mkdir()
    return ["bake", stage, "-o", root / "out" / "o.usda", "--directions", "16x32", "--resolution", "8192",
            "--spp", "1", "--bounces", "0"]


def _info_missing(root):
    return ["info", root / "nope.usda"]


def _info_not_a_bake(root):
    return ["info", write_tile_stage(root / "tile.usda", good_spec()), "--json"]


def _info_unparsable(root):
    (root / "o.usda").write_text("#usda 1.0\n(((\n")
    return ["info", root / "o.usda"]


for _name, _setup in {"missing-stage": _missing_stage, "stage-is-a-folder": _stage_is_a_folder,
                      "stage-is-the-current-folder": _stage_is_the_current_folder,
                      "missing-prim": _missing_prim, "default-output": _default_output,
                      "no-output-folder": _no_output_folder, "raw-store-too-big": _raw_store_too_big,
                      "info-missing": _info_missing,
                      "info-not-a-bake": _info_not_a_bake, "info-unparsable": _info_unparsable}.items():
    _simple(_name, _setup)


# -- bad command lines -------------------------------------------------------------------------

BAD_OPTIONS = {
    # name: (options replacing the tiny defaults, words the error line must contain)
    "resolution-0": (["--resolution", "0"], ["--resolution"]),
    "resolution-0x4": (["--resolution", "0x4"], ["--resolution"]),
    "resolution-negative": (["--resolution", "-4"], ["--resolution"]),
    "resolution-text": (["--resolution", "big"], ["--resolution"]),
    "spp-0": (["--spp", "0"], ["--spp"]),
    "spp-negative": (["--spp", "-1"], ["--spp"]),
    "spp-fraction": (["--spp", "1.5"], ["--spp"]),
    "spp-too-many": (["--spp", "65"], ["--spp", "64"]),
    "directions-0x32": (["--directions", "0x32"], ["--directions"]),
    "directions-16x0": (["--directions", "16x0"], ["--directions"]),
    "directions-text": (["--directions", "many"], ["--directions"]),
    "seed-negative": (["--seed", "-1"], ["--seed"]),
    "bounces-negative": (["--bounces", "-1"], ["--bounces"]),
    "links-0": (["--bounces", "1", "--links", "0"], ["--links"]),
    "network-points-0": (["--bounces", "1", "--network-points", "0"], ["--network-points"]),
    "alpha-rays-0": (["--bounces", "1", "--alpha-rays", "0"], ["--alpha-rays"]),
    "gi-unknown": (["--bounces", "1", "--gi", "photons"], ["--gi"]),
    "shadows-unknown": (["--shadows", "raytraced"], ["--shadows"]),
    "time-nan": (["--time", "nan"], ["--time"]),
    "unknown-option": (["--frobnicate"], ["--frobnicate"]),
    "output-not-a-layer": (["-o", "OUT/o.png"], [".usda"]),
}

for _name, (_options, _) in BAD_OPTIONS.items():
    @case(f"option/{_name}")
    def _prepare(root, options=_options):
        write_tile_stage(root / "tile.usda", good_spec())
        (root / "OUT").mkdir()
        before = tree(root)
        defaults = dict(zip(TINY[::2], TINY[1::2]))
        for key in options[::2]:
            defaults.pop(key, None)
        args = ["bake", "tile.usda", *[x for kv in defaults.items() for x in kv]]
        if "-o" not in options:
            args += ["-o", "OUT/o.usda"]

        def run():
            proc = run_cli(*args, *options, cwd=root)
            return SimpleNamespace(proc=proc, before=before, after=tree(root))
        return run

COMMANDS = {"no-command": [], "unknown-command": ["frobnicate"], "bake-without-stage": ["bake"],
            "info-without-bake": ["info"]}
HELP = {"help": ["--help"], "bake-help": ["bake", "--help"], "info-help": ["info", "--help"]}

for _name, _args in {**COMMANDS, **HELP}.items():
    _simple(f"command/{_name}", lambda root, args=_args: list(args))


# -- the tests ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(BAD_STAGES))
def test_bad_stage_fails_cleanly(results, name):
    r = results(f"stage/{name}")
    assert_one_line_failure(r.proc, 1, *BAD_STAGES[name][2])
    assert r.out == {}, "partial output left behind"
    assert r.after == r.before, "the input folder changed"


@pytest.mark.parametrize("name, needles", [
    ("missing-stage", ["no such file", "nope.usda"]),
    ("stage-is-a-folder", ["directory"]),
    ("stage-is-the-current-folder", ["directory"]),
    ("missing-prim", ["/NoSuchPrim"]),
    ("default-output", ["out of range"]),
    ("no-output-folder", ["does not exist"]),
    ("raw-store-too-big", ["raw BTF needs", "GB are free"]),
    ("info-missing", ["no such file"]),
    ("info-not-a-bake", ["not a usdbtf bake"]),
    ("info-unparsable", ["cannot read"]),
])
def test_failed_job(results, name, needles):
    r = results(name)
    assert_one_line_failure(r.proc, 1, *needles)
    assert r.after == r.before, "files were created or changed"


@pytest.mark.parametrize("name", list(BAD_OPTIONS))
def test_bad_option_is_usage_error(results, name):
    r = results(f"option/{name}")
    assert_one_line_failure(r.proc, 2, *BAD_OPTIONS[name][1])
    assert r.after == r.before, "files were created or changed"


@pytest.mark.parametrize("name", list(COMMANDS))
def test_missing_or_unknown_command_is_usage_error(results, name):
    r = results(f"command/{name}")
    assert_one_line_failure(r.proc, 2)
    assert r.after == r.before


@pytest.mark.parametrize("name", list(HELP))
def test_help(results, name):
    proc = results(f"command/{name}").proc
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage:"), proc.stdout
    assert proc.stderr == ""


def test_good_bake(results):
    r = results("good-bake")
    assert r.proc.returncode == 0, r.proc.stderr
    assert error_lines(r.proc) == []
    summary = json.loads(r.proc.stdout)
    assert summary["output"] == str(r.root / "out" / "o.usda")
    assert summary["triangles"] == 8 and summary["directions"] == 8
    assert r.after == r.digest, "the bake modified its input"
    assert r.out == ["o.btf", "o.usda"]
    assert r.top == ["out", "tile.usda"]


def test_info_human(results):
    r = results("good-bake")
    proc = r.info
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    fields = dict(line.split(": ", 1) for line in proc.stdout.splitlines())
    assert fields["resolution"] == "[4, 4]"
    assert fields["directions"] == "8"
    assert fields["direction_grid"] == "[2, 4]"
    assert fields["source"] == str((r.root / "tile.usda").resolve())
    assert int(fields["raw_bytes"]) > 0 and int(fields["vmf_bytes"]) > 0
    assert fields["warnings"] == "none"


def test_info_json(results):
    proc = results("good-bake").info_json
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    info = json.loads(proc.stdout)
    assert info["resolution"] == [4, 4]
    assert info["directions"] == 8
    assert info["settings"]["spp"] == 1 and info["settings"]["bounces"] == 0
    assert info["raw_bytes"] > 0 and info["vmf_bytes"] > 0
    assert info["warnings"] == []


def test_zero_area_faces_are_skipped_with_a_warning(results):
    r = results("zero-area")
    assert r.proc.returncode == 0, r.proc.stderr
    assert error_lines(r.proc, warnings_allowed=True) == []
    warnings = r.proc.stderr.splitlines()
    assert len(warnings) == 1 and "zero-area" in warnings[0], warnings
    summary = json.loads(r.proc.stdout)
    assert summary["triangles"] == 2
    assert any("zero-area" in w for w in summary["warnings"])
    assert r.out == ["o.btf", "o.usda"]
    assert r.after == r.digest, "the bake modified its input"


def test_usd_composition_warnings_become_usdbtf_warnings(results):
    """A missing sublayer or reference is a USD warning: it must reach the user as a usdbtf
    warning line, not as USD's own 'Warning: in _ReportErrors at line N of stage.cpp -- ...'."""
    r = results("composition-warnings")
    assert r.proc.returncode == 0, r.proc.stderr
    assert error_lines(r.proc, warnings_allowed=True) == []
    lines = r.proc.stderr.splitlines()
    assert len(lines) == 2, lines
    assert any("missing_sublayer.usda" in line for line in lines)
    assert any("missing_reference.usda" in line for line in lines)
    assert r.after == r.digest


@pytest.mark.parametrize("step", list(FAILING_STEPS))
def test_failed_bake_leaves_nothing(results, step):
    r = results(f"bake-fails/{step}")
    assert_one_line_failure(r.proc, 1, "No space left on device")
    assert r.after == r.before


@pytest.mark.parametrize("step", list(FAILING_STEPS))
def test_failed_rebake_keeps_the_previous_bake(results, step):
    """Baking over an earlier result and failing leaves the earlier OUT.usda and OUT.btf/ intact
    (and no temporary folders beside them)."""
    r = results("rebake-fails")
    assert r.first.returncode == 0, r.first.stderr
    r = r.steps[step]
    assert_one_line_failure(r.proc, 1, "No space left on device")
    assert r.after == r.before
    assert r.info.returncode == 0, r.info.stderr


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_a_signal_mid_bake_leaves_no_temporary_and_the_earlier_output(tmp_path, sig, code, word):
    """How a farm manager (SIGTERM) or a user (Ctrl-C) cancels a bake: exit 143 or 130 with one
    line, no temporary folder, and the earlier bake in the output and the input as they were."""
    write_tile_stage(tmp_path / "tile.usda", good_spec())
    assert run_cli("bake", "tile.usda", "-o", "o.usda", *TINY, cwd=tmp_path).returncode == 0
    before = tree(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    proc = subprocess.Popen([sys.executable, "-m", "usdbtf", "bake", "tile.usda", "-o", "o.usda", "--resolution",
                             "64", "--directions", "16x32", "--spp", "4", "--quiet"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(".o.btf.tmp*")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the bake ended before it could be signalled"
    time.sleep(0.5)  # well inside the bake
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert err.strip() == f"usdbtf: {word}" and "Traceback" not in err
    assert tree(tmp_path) == before


def test_a_write_cut_short_by_a_full_disk_is_one_line_and_publishes_nothing(tmp_path):
    """A file size limit (ulimit -f) stands in for a full disk: the bake's data cannot be written."""
    import resource

    write_tile_stage(tmp_path / "tile.usda", good_spec())
    assert run_cli("bake", "tile.usda", "-o", "o.usda", *TINY, cwd=tmp_path).returncode == 0
    before = tree(tmp_path)

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    proc = subprocess.run([sys.executable, "-m", "usdbtf", "bake", "tile.usda", "-o", "o.usda", "--resolution", "16",
                           "--directions", "4x8", "--spp", "1", "--bounces", "0", "--quiet"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120, preexec_fn=limit)
    assert_one_line_failure(proc, 1, "write was cut short", "disk full")
    assert tree(tmp_path) == before


def _black_tile(path):
    mesh_stage(path, QUAD, [4], [0, 1, 2, 3])
    stage = Usd.Stage.Open(str(path))
    UsdGeom.Mesh(stage.GetPrimAtPath("/Tile/Mesh")).CreateDisplayColorPrimvar().Set([Gf.Vec3f(0, 0, 0)])
    stage.GetRootLayer().Save()


def _vertical_tile(path):
    mesh_stage(path, [(0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 1.0, 1.0), (0.0, 0.0, 1.0)], [4], [0, 1, 2, 3])
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Tile").CreateAttribute("usdbtf:tileSize", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(1, 1))
    stage.GetRootLayer().Save()


@pytest.mark.parametrize("writer, needle", [(_black_tile, "the BTF is zero everywhere"),
                                            (_vertical_tile, "every face of the tile is vertical")],
                         ids=["black", "vertical"])
def test_a_degenerate_result_bakes_with_one_warning_in_stderr_and_json(tmp_path, writer, needle):
    writer(tmp_path / "tile.usda")
    proc = run_cli("bake", "tile.usda", "-o", "o.usda", *TINY, "--json", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = error_lines(proc, warnings_allowed=True)
    warnings = [line for line in proc.stderr.splitlines() if line.startswith(WARNING)]
    assert lines == [] and len(warnings) == 1 and needle in warnings[0], proc.stderr
    assert any(needle in w for w in json.loads(proc.stdout)["warnings"])
    # ... and whoever opens the bake later sees it too.
    info = run_cli("info", "o.usda", cwd=tmp_path)
    assert info.returncode == 0 and f"warning: {warnings[0][len(WARNING):].strip()}" in info.stdout, info.stdout
    assert any(needle in w for w in json.loads(run_cli("info", "o.usda", "--json", cwd=tmp_path).stdout)["warnings"])


def test_the_python_api_refuses_bad_arguments_as_usage_errors(tmp_path):
    """Argument types and ranges are UsageErrors naming the argument, not a TypeError, ValueError
    or IndexError from inside numpy."""
    import usdbtf
    from usdbtf.directions import grid_directions
    from usdbtf.errors import UsageError
    from usdbtf.settings import BakeSettings

    write_tile_stage(tmp_path / "tile.usda", good_spec())
    usdbtf.bake(str(tmp_path / "tile.usda"), tmp_path / "o.usda",
                BakeSettings(directions=grid_directions(2, 4), resolution=(4, 4), spp=1, bounces=0))
    btf = usdbtf.open_btf(tmp_path / "o.usda")
    up = [[0.0, 0.0, 1.0]]
    refusals = {
        "direction index -1 out of range": lambda: btf.image(-1, 0),
        "must be an integer, got 'a'": lambda: btf.vmf("a"),
        "the same length": lambda: btf.eval([0.5, 0.5], [0.5], up, up),
        "u must be numbers": lambda: btf.eval("a", [0.5], up, up),
        "wi must be finite": lambda: btf.eval([0.5], [0.5], up, [[0.0, float("nan"), 1.0]]),
        "(N, 3) unit vectors": lambda: btf.eval([0.5], [0.5], [[0.0, 1.0]], up),
        "settings must be a usdbtf.settings.BakeSettings": lambda: usdbtf.bake(str(tmp_path / "tile.usda"),
                                                                              tmp_path / "p.usda", "fast"),
        "resolution must be (W, H) integers": lambda: BakeSettings(resolution="64"),
        "--spp must be an integer": lambda: BakeSettings(spp=2.5),
    }
    for needle, call in refusals.items():
        with pytest.raises(UsageError, match=re.escape(needle)):
            call()
    assert btf.eval([0.5], [0.5], up, up).shape == (1, 3) and btf.image(np.int64(1), 0).shape == (4, 4, 3)


# Run the CLI with the tile's texture deleted right after the tile was read (a network share
# dropping a file mid-bake): the bake still reads it to hash the inputs.
_VANISHING_TEXTURE_CLI = """
import sys
from pathlib import Path
import usdbtf.usd.read
from usdbtf.cli import main

real_read_tile = usdbtf.usd.read.read_tile

def read_then_lose_the_texture(*args, **kwargs):
    scene = real_read_tile(*args, **kwargs)
    Path({texture!r}).unlink()
    return scene

usdbtf.usd.read.read_tile = read_then_lose_the_texture
raise SystemExit(main(sys.argv[1:]))
"""


def _textured_tile(path: Path) -> Path:
    """The quad with a readable 16x16 PNG as its diffuseColor; returns the texture's path."""
    _corrupt_png_texture(path)
    import OpenImageIO as oiio

    texture = path.with_name("color.png")
    oiio.ImageBuf(oiio.ImageSpec(16, 16, 3, oiio.UINT8)).write(str(texture))
    return texture


def test_a_texture_that_disappears_mid_bake_is_one_line_naming_it(tmp_path):
    texture = _textured_tile(tmp_path / "tile.usda")
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    proc = subprocess.run([sys.executable, "-c", _VANISHING_TEXTURE_CLI.format(texture=str(texture)), "bake",
                           "tile.usda", "-o", "o.usda", *TINY], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    assert_one_line_failure(proc, 1, "color.png", "disappeared during the bake")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tile.usda"], "output or temporary files left behind"


def test_a_corrupt_compressed_texture_is_one_input_error_naming_it(tmp_path):
    """open_btf reads the layer only; the first decode meets the broken texture and says which."""
    import usdbtf
    from usdbtf.errors import InputError

    write_tile_stage(tmp_path / "tile.usda", good_spec())
    assert run_cli("bake", "tile.usda", "-o", "o.usda", *TINY, cwd=tmp_path).returncode == 0
    broken = next((tmp_path / "o.btf").rglob("view_basis*"))
    broken.write_bytes(broken.read_bytes()[:64])
    btf = usdbtf.open_btf(tmp_path / "o.usda")
    with pytest.raises(InputError, match=re.escape(str(broken))) as caught:
        btf.image(0, 0)
    assert "\n" not in str(caught.value)
    proc = run_cli("validate", "o.usda", cwd=tmp_path)
    assert proc.returncode == 1 and broken.name in proc.stdout, proc.stdout
