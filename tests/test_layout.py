"""The house: usdbtf's layers point down (import-linter's contracts in pyproject.toml), no module
imports one that imports it back, and docs/DEVELOPING.md's layout names every module."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "usdbtf"


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    """import-linter over the usdbtf package found under `root`, with root's pyproject.toml."""
    code = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
    return subprocess.run(
        [sys.executable, "-c", code, "--no-cache", "--no-logo", "pyproject.toml"],
        cwd=root,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(root), "PATH": ""},
    )


def test_the_layer_contracts_hold():
    proc = lint_imports(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Contracts: 2 kept, 0 broken." in proc.stdout, proc.stdout


@pytest.fixture(scope="module")
def scratch_copy(tmp_path_factory) -> Path:
    """The package and its pyproject.toml copied, to break on purpose."""
    root = tmp_path_factory.mktemp("house")
    shutil.copytree(PACKAGE, root / "usdbtf", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


@pytest.mark.parametrize(
    "module, line, broken",
    [
        ("core/scene.py", "from usdbtf.pipeline import bake", "usdbtf.core is not allowed to import usdbtf.pipeline"),
        (
            "shade/direct.py",
            "from usdbtf.precompute import hits",
            "usdbtf.shade is not allowed to import usdbtf.precompute",
        ),
        ("formats/btf.py", "from usdbtf.usd import bake_layer", "usdbtf.formats is not allowed to import usdbtf.usd"),
        ("renderer/march.py", "import pxr", "usdbtf.renderer is not allowed to import pxr"),
    ],
)
def test_an_import_against_the_layers_breaks_a_contract(scratch_copy, module, line, broken):
    path = scratch_copy / "usdbtf" / module
    kept = path.read_text()
    try:
        path.write_text(kept + f"\n{line}  # an import against the layers\n")
        proc = lint_imports(scratch_copy)
    finally:
        path.write_text(kept)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert broken in proc.stdout, proc.stdout


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("usdbtf", cache_dir=None)


def import_cycles(graph) -> list[tuple[str, str]]:
    """(module, imported) pairs of usdbtf modules where `imported` leads back to `module`."""
    cycles = []
    for module in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(module)):
            if imported.startswith("usdbtf") and graph.chain_exists(importer=imported, imported=module):
                cycles.append((module, imported))
    return cycles


def test_no_module_imports_one_that_imports_it_back(graph):
    """Within a layer too (the contracts see only between layers): no cycles, imports inside
    functions included."""
    assert import_cycles(graph) == []


def test_no_module_imports_the_package_root(graph):
    """usdbtf/__init__.py is the public API and imports most of the package: a module that took
    anything from it would close a circle through it."""
    assert graph.find_modules_that_directly_import("usdbtf") == set()


def test_the_cycle_check_finds_a_cycle():
    graph = grimp.ImportGraph()
    for a, b in [
        ("usdbtf.a", "usdbtf.b"),
        ("usdbtf.b", "usdbtf.c"),
        ("usdbtf.c", "usdbtf.a"),
        ("usdbtf.d", "usdbtf.a"),
    ]:
        graph.add_import(importer=a, imported=b)
    assert import_cycles(graph) == [("usdbtf.a", "usdbtf.b"), ("usdbtf.b", "usdbtf.c"), ("usdbtf.c", "usdbtf.a")]


def test_developing_md_lists_every_module():
    text = (ROOT / "docs" / "DEVELOPING.md").read_text()
    layout = text[text.index("## Layout") :]
    layout = layout[: layout.index("\n## ", 1)]
    listed = set(re.findall(r"^(usdbtf/\S+\.py)", layout, re.MULTILINE))
    modules = {
        str(p.relative_to(ROOT))
        for p in PACKAGE.rglob("*.py")
        if "__pycache__" not in p.parts
        and (
            p.name != "__init__.py"
            or p.parent in (PACKAGE, PACKAGE / "compress", PACKAGE / "tools" / "samples", PACKAGE / "blender")
        )
    }
    assert sorted(modules - listed) == [], "modules missing from docs/DEVELOPING.md's layout"
    assert sorted(listed - modules) == [], "docs/DEVELOPING.md lists modules that do not exist"


def test_the_public_api_keeps_its_names_and_signatures():
    import inspect

    import usdbtf
    import usdbtf.hook

    def params(fn):
        return list(inspect.signature(fn).parameters)

    assert inspect.isfunction(usdbtf.render)  # a function, not a module that swaps its class
    assert params(usdbtf.bake) == ["stage_path", "out", "settings", "options"]
    assert params(usdbtf.bake_scene) == ["scene_path", "out", "options"]
    assert params(usdbtf.assign) == ["scene_path", "material_path", "tile_path", "tile_size"]
    assert params(usdbtf.open_btf) == ["path"]
    assert params(usdbtf.render)[:5] == ["stage_or_path", "camera", "resolution", "spp", "method"]
    assert params(usdbtf.hook.process_stage) == ["stage", "progress", "cancel", "cache_dir", "overrides"]
    assert all(hasattr(usdbtf, name) for name in usdbtf.__all__)
