"""A bake split into units: farm shards merged, a bake killed and resumed, and one process all give
the same bytes; what cannot be merged or resumed is refused in one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_bad_input import assert_one_line_failure, error_lines, run_cli, tree

from usdbtf.tools.samples import generate
from usdbtf.usd.tile_writer import write_tile_stage

# Small, with interreflections (the network is part of every unit's input), 32 directions: 16
# view groups (usdbtf.formats.store.MIN_VIEW_GROUPS).
SMALL = [
    "--directions",
    "4x8",
    "--resolution",
    "8",
    "--spp",
    "2",
    "--bounces",
    "1",
    "--network-points",
    "512",
    "--alpha-rays",
    "16",
    "--keep-raw",
    "--quiet",
]
# Slow enough per view group to be killed between groups.
SLOWER = [
    "--directions",
    "4x8",
    "--resolution",
    "16",
    "--spp",
    "6",
    "--bounces",
    "1",
    "--network-points",
    "2048",
    "--alpha-rays",
    "32",
    "--keep-raw",
    "--quiet",
]


def published(root: Path, name: str) -> dict[str, str]:
    """The data folder's files (sha256 each)."""
    return tree(root / f"{name}.btf")


def raw_and_vmf(root: Path, name: str) -> dict[str, str]:
    """The units' results: the raw store's chunks (kept with --keep-raw), the VMF and the albedo."""
    return {k: v for k, v in published(root, name).items() if k.startswith("raw/") or k in ("vmf.exr", "albedo.exr")}


def assert_same_compression(root: Path, a: str, b: str) -> None:
    """Two compressions of byte-identical raw stores in different processes. Their float32 BLAS
    rounding can differ in the last bits with what ran before in the process (seen in a full CI
    run, never in isolation), which the NMF carries into the factors: so the decoded BTFs agree to
    well under the error target, and the report figures to 1e-3, rather than byte for byte."""
    import usdbtf

    x, y = usdbtf.open_btf(root / f"{a}.usda"), usdbtf.open_btf(root / f"{b}.usda")
    for o, i in ((0, 0), (5, 17), (31, 30)):
        p, q = x.image(o, i), y.image(o, i)
        assert np.sqrt(np.mean((p - q) ** 2)) <= 1e-3 * np.sqrt(np.mean(x.raw_image(o, i) ** 2)) + 1e-7
    fa, fb = figures(root, a), figures(root, b)
    for key in ("relative_rmse", "normalised_rmse", "ratio"):
        assert abs(fa[key] - fb[key]) <= 1e-3 * abs(fa[key]), (key, fa[key], fb[key])


def usdbtf_textures(root: Path, name: str):
    """The bake's TextureSet (the files its layer names)."""
    import usdbtf

    return usdbtf.open_btf(root / f"{name}.usda").record.textures


def figures(root: Path, name: str) -> dict:
    """The bake's compression report, less its timings."""
    import usdbtf

    report = dict(usdbtf.open_btf(root / f"{name}.usda").record.compression)
    report.pop("seconds")
    return report


@pytest.fixture(scope="module")
def tile(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("scale_out")
    write_tile_stage(root / "tile.usda", generate("block"))
    return root


def _bake(root: Path, out: str, *args) -> subprocess.CompletedProcess:
    proc = run_cli("bake", "tile.usda", "-o", out, *args, cwd=root)
    assert proc.returncode == 0, proc.stderr
    return proc


def _one_raw_store(root: Path) -> Path:
    """The raw store of the SMALL bake one.usda (kept: --keep-raw), baked once a module."""
    if not (root / "one.usda").exists():
        _bake(root, "one.usda", *SMALL)
    return root / "one.btf" / "raw"


def _bake_with_numba_env(root: Path, out: str, **numba_env: str) -> None:
    """The SMALL bake into `out` with extra environment variables for numba (NUMBA_...)."""
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    proc = subprocess.run(
        [sys.executable, "-m", "usdbtf", "bake", "tile.usda", "-o", out, *SMALL],
        cwd=root,
        env={**env, **numba_env},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr


def test_kernels_compiled_afresh_shade_the_bytes_of_kernels_from_the_cache(tile, tmp_path):
    """A worker that compiles the numba kernels itself (an empty cache) and one that loads them
    give the same raw BTF: seen in CI, where a first bake compiled them and the next ones loaded."""
    _bake(tile, "cached.usda", *SMALL)
    _bake_with_numba_env(tile, "fresh.usda", NUMBA_CACHE_DIR=str(tmp_path / "empty_cache"))
    assert raw_and_vmf(tile, "fresh") == raw_and_vmf(tile, "cached")


def test_views_prepared_beside_the_kernels_shade_the_bytes_of_views_shaded_in_order(tile):
    """A view's hit points and links are prepared on a thread while the previous view's kernels run
    (omp threading layer); under numba's workqueue layer, which cannot take kernels from two
    threads, a bake runs in order: both give the same raw BTF."""
    _bake(tile, "cached.usda", *SMALL)
    _bake_with_numba_env(tile, "in_order.usda", NUMBA_THREADING_LAYER="workqueue")
    assert raw_and_vmf(tile, "in_order") == raw_and_vmf(tile, "cached")


def test_shards_merged_and_a_killed_bake_resumed_shade_the_bytes_of_one_process(tile):
    """The units (view groups, the precompute) give byte-identical raw stores, VMF and albedo
    however they are run; the merges of the same raw store, byte-identical textures too."""
    _bake(tile, "one.usda", *SMALL)
    # three shards, in any order, then the merge
    for k in (3, 1, 2):
        proc = _bake(tile, "shards.usda", *SMALL, "--shard", f"{k}/3")
        assert not (tile / "shards.usda").exists(), "a shard published"
    assert "all shards done" in proc.stdout
    merged = run_cli("merge", "shards.usda", "--json", cwd=tile)
    assert merged.returncode == 0, merged.stderr
    assert raw_and_vmf(tile, "shards") == raw_and_vmf(tile, "one") and len(raw_and_vmf(tile, "one")) > 16
    assert_same_compression(tile, "shards", "one")
    assert not any(p.name.startswith(".") for p in tile.iterdir()), "work area or lock left behind"
    # the same shards merged again in a fresh process: the same bytes, textures included
    for k in (1, 2, 3):
        _bake(tile, "again.usda", *SMALL, "--shard", f"{k}/3")
    assert run_cli("merge", "again.usda", cwd=tile).returncode == 0
    assert published(tile, "again") == published(tile, "shards")

    # killed (SIGKILL: nothing can clean up) once some view groups are done, then resumed
    _bake(tile, "slow_one.usda", *SLOWER)
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    victim = subprocess.Popen(
        [sys.executable, "-m", "usdbtf", "bake", "tile.usda", "-o", "slow.usda", *SLOWER],
        cwd=tile,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    groups = tile / ".slow.btf.work" / "groups"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(groups.glob("*.json")) if groups.is_dir() else []) < 3:
        time.sleep(0.02)
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    done = len(list(groups.glob("*.json")))
    assert 3 <= done < 16, f"{done} view groups done when killed: the test needs a bake cut short"
    resumed = run_cli("bake", "tile.usda", "-o", "slow.usda", *SLOWER, "--resume", "--json", cwd=tile)
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads(resumed.stdout)["view_groups_resumed"] >= done
    assert raw_and_vmf(tile, "slow") == raw_and_vmf(tile, "slow_one")
    assert_same_compression(tile, "slow", "slow_one")


def test_a_merge_with_a_shard_missing_names_it_and_publishes_nothing(tile):
    for k in (1, 3):
        _bake(tile, "gap.usda", *SMALL, "--shard", f"{k}/3")
    before = tree(tile)
    assert_one_line_failure(run_cli("merge", "gap.usda", cwd=tile), 1, "shard 2/3", "missing")
    assert tree(tile) == before and not (tile / "gap.usda").exists()


def test_a_shard_of_other_settings_is_refused(tile):
    _bake(tile, "mixed.usda", *SMALL, "--shard", "1/2")
    before = tree(tile)
    proc = run_cli("bake", "tile.usda", "-o", "mixed.usda", *SMALL, "--seed", "7", "--shard", "2/2", cwd=tile)
    assert_one_line_failure(proc, 1, "other inputs, settings")
    assert tree(tile) == before


def test_a_resume_after_the_tile_changed_is_refused(tmp_path):
    write_tile_stage(tmp_path / "tile.usda", generate("block"))
    _bake(tmp_path, "o.usda", *SMALL, "--shard", "1/2")  # an unfinished bake
    write_tile_stage(tmp_path / "tile.usda", generate("brick"))
    before = tree(tmp_path)
    proc = run_cli("bake", "tile.usda", "-o", "o.usda", *SMALL, "--resume", cwd=tmp_path)
    assert_one_line_failure(proc, 1, "changed since it ran")
    assert tree(tmp_path) == before
    assert_one_line_failure(run_cli("merge", "o.usda", cwd=tmp_path), 1, "changed since it ran")


def test_a_second_bake_into_a_locked_output_is_refused(tile):
    from usdbtf.pipeline.bake import data_dir_for
    from usdbtf.pipeline.workarea import WorkArea

    out = tile / "locked.usda"
    with WorkArea(out, data_dir_for(out)).locked(shared=False):
        before = tree(tile)
        for args in (SMALL, [*SMALL, "--shard", "1/2"]):
            assert_one_line_failure(
                run_cli("bake", "tile.usda", "-o", "locked.usda", *args, cwd=tile), 1, "another bake is writing"
            )
        assert tree(tile) == before
    assert not (tile / ".locked.usda.lock").exists(), "the lock file outlived its holder"


def test_merge_without_shards_and_bad_shard_specs_are_one_line(tile):
    assert_one_line_failure(run_cli("merge", "nothing.usda", cwd=tile), 1, "no shards to merge")
    for spec in ("0/3", "4/3", "a/b", "3"):
        assert_one_line_failure(
            run_cli("bake", "tile.usda", "-o", "x.usda", *SMALL, "--shard", spec, cwd=tile), 2, "--shard"
        )


def test_a_local_dask_cluster_bakes_the_bytes_of_one_process(tile):
    _one_raw_store(tile)
    proc = run_cli("bake", "tile.usda", "-o", "dask.usda", *SMALL, "--workers", "2", "--json", cwd=tile)
    assert proc.returncode == 0, proc.stderr
    assert error_lines(proc) == [], "dask's own log lines reached stderr"
    summary = json.loads(proc.stdout)
    assert summary["cluster"]["workers"] == 2 and summary["cluster"]["shards"] == 2
    # the compression's three passes over the raw store ran on the cluster, a task a block, and
    # its textures' coefficient pages a task each
    pages = len(usdbtf_textures(tile, "dask").light_coeffs)
    assert summary["cluster"]["compression_tasks"] == 3 * summary["compression"]["blocks"] + pages
    assert raw_and_vmf(tile, "dask") == raw_and_vmf(tile, "one")
    assert_same_compression(tile, "dask", "one")


def test_compression_units_on_a_cluster_write_the_arrays_and_report_of_one_process(tile, tmp_path):
    """The Tucker passes' units (a block each) on two worker processes, each with one thread, give
    the files and figures of the passes run in this process with two: the blocks' results are
    reduced in block order whichever worker ran them."""
    from dask.distributed import Client, LocalCluster

    from usdbtf.compress import compress_store
    from usdbtf.core.compress_settings import CompressSettings
    from usdbtf.pipeline.cluster import ClusterUnits

    raw = _one_raw_store(tile)
    settings = CompressSettings(block_bytes=4 * 32 * 32 * 3 * 4, workers=2)  # 4 texels a block: 16 blocks
    here = compress_store(raw, tmp_path / "here", settings)
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        units = ClusterUnits(client, threads=1)
        there = compress_store(raw, tmp_path / "there", settings, units=units)
    assert here["blocks"] == 16 and units.tasks == 3 * 16
    assert tree(tmp_path / "there") == tree(tmp_path / "here")
    here.pop("seconds"), there.pop("seconds")
    assert there == here


class Killed(Exception):
    """A compression cut short by the test, where a SIGKILL would have stopped it."""


def _dies_after(unit_name: str, blocks: int):
    """A runner of compression units (compress_store's units) that stops the compression once it
    has handed over `blocks` results of the pass whose unit is `unit_name`."""
    from usdbtf.compress import tucker

    def units(unit, store, pool, todo, *shared):
        for b, result in enumerate(tucker.run_here(unit, store, pool, todo, *shared)):
            if unit.__name__ == unit_name and b == blocks:
                raise Killed
            yield result

    return units


def _counted(calls: dict):
    """A runner of compression units that counts, per unit, the blocks it ran (into calls)."""
    from usdbtf.compress import tucker

    def units(unit, store, pool, todo, *shared):
        for result in tucker.run_here(unit, store, pool, todo, *shared):
            calls[unit.__name__] = calls.get(unit.__name__, 0) + 1
            yield result

    return units


@pytest.mark.parametrize(
    "unit_name, blocks", [("block_moments", 5), ("block_cores", 0), ("block_cores", 11), ("block_error", 7)]
)
def test_a_compression_cut_short_continues_from_its_checkpoint_to_the_same_bytes(
    tile, tmp_path, monkeypatch, unit_name, blocks
):
    from usdbtf.compress import checkpoint, compress_store
    from usdbtf.core.compress_settings import CompressSettings

    raw = _one_raw_store(tile)
    settings = CompressSettings(block_bytes=4 * 32 * 32 * 3 * 4)  # 16 blocks
    whole = compress_store(raw, tmp_path / "whole", settings)
    monkeypatch.setattr(checkpoint, "CHECKPOINT_SECONDS", 0.0)  # a save after every block
    with pytest.raises(Killed):
        compress_store(raw, tmp_path / "cut", settings, units=_dies_after(unit_name, blocks), resume=True)
    calls = {}
    resumed = compress_store(raw, tmp_path / "cut", settings, units=_counted(calls), resume=True)
    # continued from the save after the last block handed over: the passes before run no block again
    passes = ["block_moments", "block_cores", "block_error"]
    cut = passes.index(unit_name)
    assert calls == {unit_name: 16 - blocks, **{p: 16 for p in passes[cut + 1 :]}}
    assert resumed["passes"] == whole["passes"]
    files = lambda d: {k: v for k, v in tree(d).items() if not k.startswith(".checkpoint")}  # noqa: E731
    assert files(tmp_path / "cut") == files(tmp_path / "whole")
    whole.pop("seconds"), resumed.pop("seconds")
    assert resumed == whole
    # finished: run again, it is not repeated (publishing it may have been what was cut short)
    again = compress_store(raw, tmp_path / "cut", settings, units=_dies_after("block_moments", 0), resume=True)
    again.pop("seconds")
    assert again == whole


def test_a_compression_checkpoint_of_other_settings_is_not_continued(tile, tmp_path):
    from usdbtf.compress import compress_store
    from usdbtf.core.compress_settings import CompressSettings

    raw = _one_raw_store(tile)
    with pytest.raises(Killed):
        compress_store(
            raw,
            tmp_path / "cut",
            CompressSettings(max_relative_rmse=0.02),
            units=_dies_after("block_error", 0),
            resume=True,
        )
    other = compress_store(raw, tmp_path / "cut", CompressSettings(), resume=True)
    fresh = compress_store(raw, tmp_path / "fresh", CompressSettings())
    other.pop("seconds"), fresh.pop("seconds")
    assert other == fresh


def test_a_merge_after_one_cut_short_in_compression_or_publishing_publishes_the_same_bytes(tile):
    """What a merge killed in its compression or its publishing leaves in the work area (the
    compression's checkpoint, textures half written) does not stop the next merge, which
    publishes the bytes of a merge run through."""
    from usdbtf.pipeline.bake import merge

    for name in ("clean", "cut"):
        for k in (1, 2):
            _bake(tile, f"{name}.usda", *SMALL, "--shard", f"{k}/2")
    with pytest.raises(Killed):
        merge(tile / "cut.usda", compress_units=_dies_after("block_cores", 0))
    work = tile / ".cut.btf.work"
    assert (work / ".compressed" / ".checkpoint" / "checkpoint.json").is_file()
    (work / "textures").mkdir()
    (work / "textures" / "light_coeffs.0.jxl").write_bytes(b"half a file")
    assert run_cli("merge", "cut.usda", cwd=tile).returncode == 0
    assert run_cli("merge", "clean.usda", cwd=tile).returncode == 0
    assert published(tile, "cut") == published(tile, "clean")
    assert not (tile / "cut.btf" / ".compressed").exists()


def test_a_merge_on_a_local_cluster_publishes_the_bytes_of_a_merge_here(tile):
    for k in (1, 2):
        _bake(tile, "farm.usda", *SMALL, "--shard", f"{k}/2")
    merged = run_cli("merge", "farm.usda", "--workers", "2", "--json", cwd=tile)
    assert merged.returncode == 0, merged.stderr
    assert error_lines(merged) == []
    summary = json.loads(merged.stdout)
    pages = len(usdbtf_textures(tile, "farm").light_coeffs)
    assert summary["cluster"]["compression_tasks"] == 3 * summary["compression"]["blocks"] + pages
    for k in (1, 2):
        _bake(tile, "farm_here.usda", *SMALL, "--shard", f"{k}/2")
    assert run_cli("merge", "farm_here.usda", cwd=tile).returncode == 0
    assert published(tile, "farm") == published(tile, "farm_here")


def test_a_scheduler_that_does_not_answer_is_one_line(tile):
    before = tree(tile)
    proc = run_cli("bake", "tile.usda", "-o", "far.usda", *SMALL, "--scheduler", "tcp://127.0.0.1:9", cwd=tile)
    assert_one_line_failure(proc, 1, "cannot reach the Dask scheduler", "tcp://127.0.0.1:9")
    assert tree(tile) == before


def test_an_in_process_bake_does_not_import_dask(tmp_path):
    write_tile_stage(tmp_path / "tile.usda", generate("plane"))
    code = (
        "import sys, usdbtf; from usdbtf.cli import main; main(['bake', 'tile.usda', '-o', 'o.usda', "
        "'--directions', '2x4', '--resolution', '4', '--spp', '1', '--bounces', '0', '--quiet']); "
        "print('dask' in sys.modules or 'distributed' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().splitlines()[-1] == "False", proc.stdout + proc.stderr


def test_a_float16_raw_store_halves_the_disk_and_changes_the_compression_by_its_rounding(tile):
    import usdbtf

    bakes = {}
    for dtype in ("float32", "float16"):
        proc = _bake(tile, f"raw_{dtype}.usda", *SMALL, "--keep-raw", "--raw-dtype", dtype, "--json")
        bakes[dtype] = json.loads(proc.stdout)
    assert bakes["float16"]["raw_bytes"] < 0.52 * bakes["float32"]["raw_bytes"]
    a, b = (usdbtf.open_btf(tile / f"raw_{d}.usda") for d in ("float32", "float16"))
    raw32, raw16 = a.raw.texel_block(0, 8, 0, 8), b.raw.texel_block(0, 8, 0, 8)
    assert np.sqrt(np.mean((raw16 - raw32) ** 2) / np.mean(raw32**2)) < 2.0**-11
    r32, r16 = a.record.compression, b.record.compression
    assert abs(r16["relative_rmse"] - r32["relative_rmse"]) < 0.05 * r32["relative_rmse"]
