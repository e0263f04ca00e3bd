"""Bad input through the real command line (docs/DESIGN.md section 6).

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
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from usdbtf.core.tilespec import TileSpec, grid_mesh
from usdbtf.usd.tile_writer import write_tile_stage

TINY = ["--resolution", "4", "--spp", "1", "--directions", "2x4", "--bounces", "0"]
WORKERS = min(8, max(4, os.cpu_count() or 1))
WARNING = "usdbtf: warning:"
QUAD = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.2), (0.0, 1.0, 0.0)]


# -- helpers -----------------------------------------------------------------------------------


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    return subprocess.run(
        [sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=120
    )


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


# -- the corpus -------------------------------------------------------------------------------

CORPUS_DIR = Path(__file__).parent / "corpus"
CORPUS = tomllib.loads((CORPUS_DIR / "cases.toml").read_text())


def corpus_args(args: list[str]) -> list[str]:
    return [x for a in args for x in (TINY if a == "@tiny" else [a])]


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
import usdbtf.pipeline.bake
import usdbtf.usd.bake_layer
from usdbtf.cli import main

def boom(*args, **kwargs):
    raise OSError(28, "No space left on device (simulated)")

setattr({module}, {name!r}, boom)
raise SystemExit(main(sys.argv[1:]))
"""
FAILING_STEPS = {
    "shading": ("usdbtf.pipeline.bake", "shade"),
    "layer-write": ("usdbtf.usd.bake_layer", "write_bake_layer"),
}


def run_failing_cli(step: str, *args) -> subprocess.CompletedProcess:
    module, name = FAILING_STEPS[step]
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    return subprocess.run(
        [sys.executable, "-c", _FAILING_CLI.format(module=module, name=name), *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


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
        return SimpleNamespace(
            root=root,
            proc=proc,
            digest=digest,
            after=sha256(stage),
            info=run_cli("info", out),
            info_json=run_cli("info", out, "--json"),
            out=sorted(p.name for p in (root / "out").iterdir()),
            top=sorted(p.name for p in root.iterdir()),
        )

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
        return SimpleNamespace(
            proc=proc, digest=digest, after=sha256(stage), out=sorted(p.name for p in (root / "out").iterdir())
        )

    return run


@case("composition-warnings")
def _prepare(root):
    stage = root / "tile.usda"
    stage.write_text(
        textwrap.dedent("""\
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
        """)
    )
    digest = sha256(stage)
    (root / "out").mkdir()

    def run():
        proc = run_cli("bake", stage, "-o", root / "out" / "o.usda", *TINY)
        return SimpleNamespace(proc=proc, digest=digest, after=sha256(stage))

    return run


# -- the corpus's cases and the help ----------------------------------------------------------

for _name, _case in CORPUS.items():

    @case(f"corpus/{_name}")
    def _prepare(root, spec=_case):
        if "files" in spec:
            shutil.copytree(CORPUS_DIR / spec["files"], root, dirs_exist_ok=True)
        (root / "OUT").mkdir()
        before = tree(root)

        def run():
            proc = run_cli(*corpus_args(spec["args"]), cwd=root)
            return SimpleNamespace(proc=proc, before=before, after=tree(root))

        return run


HELP = {"help": ["--help"], "bake-help": ["bake", "--help"], "info-help": ["info", "--help"]}

for _name, _args in HELP.items():

    @case(f"command/{_name}")
    def _prepare(root, args=_args):
        return lambda: SimpleNamespace(proc=run_cli(*args, cwd=root))


# -- the tests ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CORPUS))
def test_bad_input_fails_cleanly(results, name):
    """One line with the case's fragments, its exit code, and nothing created, changed or left
    behind (no partial output, no temporary folder, the input as it was)."""
    spec = CORPUS[name]
    r = results(f"corpus/{name}")
    assert_one_line_failure(r.proc, spec["exit"], *spec["message"])
    assert r.after == r.before, "files were created or changed"


def test_the_corpus_covers_every_class_and_its_files_exist():
    classes = {spec["class"] for spec in CORPUS.values()}
    assert len(classes) >= 12, classes
    used = {spec["files"] for spec in CORPUS.values() if "files" in spec}
    assert used == {p.name for p in CORPUS_DIR.iterdir() if p.is_dir()}, (
        "a corpus folder no case uses, or a missing one"
    )
    readme = (CORPUS_DIR.parents[1] / "README.md").read_text()
    assert f"a corpus of {len(CORPUS)} bad inputs in {len(classes)} classes" in readme, "the README's count is stale"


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
    assert info["light_importance"].endswith("light_importance.exr") and info["light_importance_bytes"] > 0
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
    # A suite started in the background (`cmd &`) passes SIGINT on ignored, as the shell does for
    # background jobs; the bake must be signalled as from a terminal or a farm manager.
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "usdbtf",
            "bake",
            "tile.usda",
            "-o",
            "o.usda",
            "--resolution",
            "64",
            "--directions",
            "8x16",  # minutes of work, but a raw BTF of 0.8 GB: the free-disk check must not end it first
            "--spp",
            "4",
            "--quiet",
        ],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 60
    while not (tmp_path / ".o.btf.work").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the bake ended before it could be signalled"
    time.sleep(0.5)  # well inside the bake
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()  # not left computing for the rest of the suite
        raise
    assert proc.returncode == code, err
    assert err.strip() == f"usdbtf: {word}" and "Traceback" not in err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_a_signal_that_surfaces_as_another_error_is_still_an_interrupt(monkeypatch, capsys, sig, code, word):
    """A signal whose handler raises while compiled code returns reaches the command as CPython's
    SystemError "returned a result with an exception set", sometimes without the interrupt in its
    chain (seen in CI on a Ctrl-C inside a numba kernel): the user still sees one line and 130 or
    143, and main() leaves the process's signal handlers as it found them."""
    from usdbtf import cli

    def command_interrupted_inside_compiled_code(args):
        try:
            signal.raise_signal(sig)
        except KeyboardInterrupt:
            pass
        raise SystemError("CPUDispatcher(<function _cell_segments>) returned a result with an exception set")

    monkeypatch.setattr(cli, "_cmd_env", command_interrupted_inside_compiled_code)
    # Python's own Ctrl-C handler, as at a terminal: a suite started in the background (`cmd &`)
    # inherits SIGINT ignored, and main() leaves an ignored SIGINT ignored.
    suite_sigint = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
        assert cli.main(["env"]) == code
        assert capsys.readouterr().err.strip() == f"usdbtf: {word}"
        assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers
    finally:
        signal.signal(signal.SIGINT, suite_sigint)


def test_a_write_cut_short_by_a_full_disk_is_one_line_and_publishes_nothing(tmp_path):
    """A file size limit (ulimit -f) stands in for a full disk: the bake's data cannot be written."""
    import resource

    write_tile_stage(tmp_path / "tile.usda", good_spec())
    assert run_cli("bake", "tile.usda", "-o", "o.usda", *TINY, cwd=tmp_path).returncode == 0
    before = tree(tmp_path)

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "usdbtf",
            "bake",
            "tile.usda",
            "-o",
            "o.usda",
            "--resolution",
            "16",
            "--directions",
            "4x8",
            "--spp",
            "1",
            "--bounces",
            "0",
            "--quiet",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=limit,
    )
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


@pytest.mark.parametrize(
    "writer, needle",
    [(_black_tile, "the BTF is zero everywhere"), (_vertical_tile, "every face of the tile is vertical")],
    ids=["black", "vertical"],
)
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
    assert info.returncode == 0 and f"warning: {warnings[0][len(WARNING) :].strip()}" in info.stdout, info.stdout
    assert any(needle in w for w in json.loads(run_cli("info", "o.usda", "--json", cwd=tmp_path).stdout)["warnings"])


def test_the_python_api_refuses_bad_arguments_as_usage_errors(tmp_path):
    """Argument types and ranges are UsageErrors naming the argument, not a TypeError, ValueError
    or IndexError from inside numpy."""
    import usdbtf
    from usdbtf.core.directions import grid_directions
    from usdbtf.core.settings import BakeSettings
    from usdbtf.errors import UsageError

    write_tile_stage(tmp_path / "tile.usda", good_spec())
    usdbtf.bake(
        str(tmp_path / "tile.usda"),
        tmp_path / "o.usda",
        BakeSettings(directions=grid_directions(2, 4), resolution=(4, 4), spp=1, bounces=0),
    )
    btf = usdbtf.open_btf(tmp_path / "o.usda")
    up = [[0.0, 0.0, 1.0]]
    refusals = {
        "direction index -1 out of range": lambda: btf.image(-1, 0),
        "must be an integer, got 'a'": lambda: btf.vmf("a"),
        "the same length": lambda: btf.eval([0.5, 0.5], [0.5], up, up),
        "u must be numbers": lambda: btf.eval("a", [0.5], up, up),
        "wi must be finite": lambda: btf.eval([0.5], [0.5], up, [[0.0, float("nan"), 1.0]]),
        "(N, 3) unit vectors": lambda: btf.eval([0.5], [0.5], [[0.0, 1.0]], up),
        "settings must be a usdbtf.core.settings.BakeSettings": lambda: usdbtf.bake(
            str(tmp_path / "tile.usda"), tmp_path / "p.usda", "fast"
        ),
        "resolution must be (W, H) integers": lambda: BakeSettings(resolution="64"),
        "--spp must be an integer": lambda: BakeSettings(spp=2.5),
        "--light-footprint must be one of cell, point": lambda: BakeSettings(light_footprint="area"),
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
    """The corpus's quad with a PNG as its diffuseColor, the PNG made readable; returns its path."""
    import OpenImageIO as oiio

    shutil.copytree(CORPUS_DIR / "corrupt-png-texture", path.parent, dirs_exist_ok=True)
    texture = path.with_name("color.png")
    oiio.ImageBuf(oiio.ImageSpec(16, 16, 3, oiio.UINT8)).write(str(texture))
    return texture


def test_a_texture_that_disappears_mid_bake_is_one_line_naming_it(tmp_path):
    texture = _textured_tile(tmp_path / "tile.usda")
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            _VANISHING_TEXTURE_CLI.format(texture=str(texture)),
            "bake",
            "tile.usda",
            "-o",
            "o.usda",
            *TINY,
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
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


def test_an_encoding_this_usdbtf_does_not_decode_is_one_line(tmp_path):
    """btf:encoding says how the factors become values: one the reader does not know is refused
    (by info and validate alike), never decoded as if it were another."""
    write_tile_stage(tmp_path / "tile.usda", good_spec())
    assert run_cli("bake", "tile.usda", "-o", "o.usda", *TINY, cwd=tmp_path).returncode == 0
    layer = tmp_path / "o.usda"
    text = layer.read_text()
    assert 'btf:encoding = "tucker-sqrt"' in text
    layer.write_text(text.replace('btf:encoding = "tucker-sqrt"', 'btf:encoding = "nmf-pca-cube"'))
    assert_one_line_failure(run_cli("info", "o.usda", cwd=tmp_path), 1, "nmf-pca-cube", "btf:encoding")
    proc = run_cli("validate", "o.usda", cwd=tmp_path)
    assert proc.returncode == 1 and "nmf-pca-cube" in proc.stdout, proc.stdout


def test_the_resource_estimate_counts_the_arrays_and_refuses_what_does_not_fit(tmp_path):
    """The shadow maps are D x W x H x spp^2 float32 and grow with the square of --spp; a bake
    refuses in one line when the estimate exceeds the memory it is given, and not otherwise."""
    from usdbtf.core.directions import grid_directions
    from usdbtf.core.settings import BakeSettings
    from usdbtf.errors import UsdbtfError
    from usdbtf.pipeline.budget import bake_footprint, require_resources

    def footprint(spp, bounces=0):
        return bake_footprint(
            BakeSettings(directions=grid_directions(8, 16), resolution=(64, 32), spp=spp, bounces=bounces),
            triangles=5000,
        )

    small, large = footprint(4), footprint(8)
    assert small.phases["shade"]["shadow maps"] == 128 * 64 * 32 * 16 * 4
    assert large.phases["shade"]["shadow maps"] == 4 * small.phases["shade"]["shadow maps"]
    assert small.disk["raw BTF"] == 64 * 32 * 128 * 128 * 12
    # the Tucker transform's cores and the coefficient maps written from them are on disk at once
    from usdbtf.core.compress_settings import CompressSettings

    tucker = bake_footprint(
        BakeSettings(directions=grid_directions(8, 16), resolution=(64, 32), spp=4),
        triangles=5000,
        compress=CompressSettings(),
    )
    assert (
        tucker.disk["Tucker cores (scratch)"] == tucker.disk["stored coefficients (scratch)"] == 64 * 32 * 128 * 128 * 4
    )
    assert tucker.disk["compression checkpoint"] == 2 * (128**2 + (3 * 128) ** 2) * 8  # two saves of the moments
    assert tucker.disk_total == small.disk_total + 2 * 64 * 32 * 128 * 128 * 4 + tucker.disk["compression checkpoint"]
    assert footprint(4, bounces=1).phase_bytes("shade") > small.phase_bytes("shade")
    require_resources(tmp_path, small, memory=small.memory)
    with pytest.raises(UsdbtfError, match="the bake needs about .* of memory .* but the machine has") as caught:
        require_resources(tmp_path, small, memory=small.memory - 1)
    assert "\n" not in str(caught.value)
