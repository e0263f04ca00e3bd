"""Compression (paper 3.4): NMF rank rule, round trips, streaming, decoder, colour, CLI."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import usdbtf
from usdbtf.compress import CompressedBTF, CompressSettings, compress_store, nmf
from usdbtf.compress.nmf_pca import LIGHT_STEP, quantise
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.core.tilespec import TileSpec, grid_mesh
from usdbtf.formats.compressed import SQUARED
from usdbtf.formats.store import RawStore, RawStoreWriter, plan_layout
from usdbtf.usd.tile_writer import write_tile_stage

TINY = dict(directions=grid_directions(4, 8), resolution=(8, 8), spp=2, bounces=0)


def write_store(path, btf, budget=None):
    h, w, views, lights, _ = btf.shape
    layout = plan_layout(h, w, views, lights, budget_bytes=budget or 2**28)
    writer = RawStoreWriter(path, layout)
    for g in range(layout.view_groups):
        r = layout.view_range(g)
        writer.write_view_group(g, btf[:, :, r.start : r.stop])
    writer.finish()
    return path


def smooth_btf(h=6, w=5, n_theta=3, n_phi=6, seed=0):
    """A plausible low-rank BTF on a direction grid: per-texel albedo x cos_i x a lobe, plus a
    little noise (non-negative)."""
    rng = np.random.default_rng(seed)
    dirs = grid_directions(n_theta, n_phi).vectors
    cos_o, cos_i = dirs[:, 2], dirs[:, 2]
    albedo = rng.uniform(0.1, 0.9, (h, w, 1, 1, 3))
    gloss = rng.uniform(0, 0.5, (h, w, 1, 1, 1))
    lobe = np.maximum(dirs @ (dirs * [-1, -1, 1]).T, 0) ** 8  # mirror lobe (views x lights)
    base = cos_i[None, :] * (1 + 0 * cos_o[:, None])
    btf = (
        albedo * base[None, None, :, :, None] + gloss * lobe[None, None, :, :, None] * cos_i[None, None, None, :, None]
    )
    btf += rng.uniform(0, 0.01, btf.shape)
    return btf.astype(np.float32), grid_directions(n_theta, n_phi)


def decode_all(c: CompressedBTF) -> np.ndarray:
    h, w, n, l, _ = c.shape
    return np.stack([np.stack([c.image(o, i) for i in range(l)], axis=2) for o in range(n)], axis=2)


# -- the rank rule -------------------------------------------------------------------------------


def test_rank_rule_is_eq3_on_singular_values():
    sigma = np.array([[4.0, 3.0, 2.0, 1.0, 0.0], [0, 0, 0, 0, 0], [1, 1, 1, 1, 1]])
    # cumulative fractions 0.4, 0.7, 0.9, 1.0
    assert nmf.rank_for_beta(sigma, 0.4).tolist() == [1, 0, 2]
    assert nmf.rank_for_beta(sigma, 0.75).tolist() == [3, 0, 4]
    assert nmf.rank_for_beta(sigma, 1.0).tolist() == [4, 0, 5]


def test_gram_singular_values_match_svd():
    a = np.random.default_rng(3).random((3, 12, 30), dtype=np.float32) ** 4
    got = nmf.singular_values(nmf.gram(a))
    ref = np.linalg.svd(a.astype(np.float64), compute_uv=False)
    np.testing.assert_allclose(got, ref, atol=1e-9 * ref.max())


# -- round trips ---------------------------------------------------------------------------------


def test_full_rank_round_trip_is_exact(tmp_path):
    btf = np.random.default_rng(1).random((5, 7, 6, 6, 3), dtype=np.float32)
    raw = write_store(tmp_path / "raw", btf)
    report = compress_store(raw, tmp_path / "c", CompressSettings(beta=1.0, max_rmse=0.0))
    assert report["ranks"]["max"] == 6
    got = decode_all(CompressedBTF.load(tmp_path / "c"))
    np.testing.assert_allclose(got, btf, atol=2e-5)
    assert report["rmse"] < 1e-5 and report["nmf_rmse"] < 1e-5
    assert report["slice_flip"]["mean"] < 1e-3 and report["slice_flip"]["pairs"] == 32
    assert report["target_met"], "an exact round trip meets the lossless target"


def test_relative_rmse_and_slice_flip_say_what_the_rmse_means_on_a_dark_btf(tmp_path):
    """The same factorisation of a BTF and of a copy ten times darker: the RMSE falls tenfold, the
    relative RMSE stays; slice FLIP covers the sampled slices and orders mean below p95."""
    from usdbtf.compress.quality import slice_pairs
    from usdbtf.core.compare import flip_error

    btf, _ = smooth_btf(h=8, w=8)
    reports = {}
    for name, scale in (("bright", 1.0), ("dark", 0.1)):
        raw = write_store(tmp_path / f"raw_{name}", btf * scale)
        reports[name] = compress_store(raw, tmp_path / f"c_{name}", CompressSettings(beta=0.5, max_rmse=0.0))
        decoded = CompressedBTF.load(tmp_path / f"c_{name}")
        rms = float(np.sqrt(np.mean((btf * scale).astype(np.float64) ** 2)))
        assert reports[name]["relative_rmse"] == pytest.approx(reports[name]["rmse"] / rms, rel=1e-4)
        o, i = slice_pairs(btf.shape[2], btf.shape[3])[0]
        first = flip_error(btf[:, :, o, i] * scale, decoded.image(o, i))
        assert reports[name]["slice_flip"]["worst_slice_mean"] >= first.mean() - 1e-6
    assert reports["dark"]["rmse"] == pytest.approx(0.1 * reports["bright"]["rmse"], rel=0.05)
    assert reports["dark"]["relative_rmse"] == pytest.approx(reports["bright"]["relative_rmse"], rel=0.05)
    assert 0 < reports["bright"]["slice_flip"]["mean"] <= reports["bright"]["slice_flip"]["p95"]


def test_error_falls_as_beta_rises(tmp_path):
    btf, _ = smooth_btf()
    raw = write_store(tmp_path / "raw", btf)
    errors, ranks = [], []
    for k, beta in enumerate([0.3, 0.6, 0.9, 0.99]):
        r = compress_store(raw, tmp_path / f"c{k}", CompressSettings(beta=beta, max_rmse=0.0, iterations=50))
        errors.append(r["rmse"])
        ranks.append(r["ranks"]["mean"])
        # the report's RMSE is the decoded result against the raw values
        got = decode_all(CompressedBTF.load(tmp_path / f"c{k}"))
        assert np.sqrt(np.mean((got - btf) ** 2)) == pytest.approx(r["rmse"], rel=1e-3, abs=1e-7)
    assert ranks == sorted(ranks) and ranks[0] < ranks[-1]
    assert all(b < a for a, b in zip(errors, errors[1:])), errors


def test_max_rmse_is_the_total_error(tmp_path):
    """The PCA spends only what the NMF left: the reported RMSE (decoded against the raw values)
    stays within max_rmse, and a looser target never makes the result larger."""
    btf, _ = smooth_btf(h=8, w=8)
    raw = write_store(tmp_path / "raw", btf)
    nmf_rmse = compress_store(raw, tmp_path / "full", CompressSettings(beta=0.9, max_rmse=0.0))["nmf_rmse"]
    sizes = []
    for k, target in enumerate([1.2 * nmf_rmse, 1.6 * nmf_rmse, 2.5 * nmf_rmse, 4 * nmf_rmse]):
        r = compress_store(raw, tmp_path / f"c{k}", CompressSettings(beta=0.9, max_rmse=target))
        assert r["nmf_rmse"] == pytest.approx(nmf_rmse)  # the same NMF, whatever the target
        assert r["rmse"] <= target and r["target_met"]
        assert r["pca_rmse_budget"] == pytest.approx(np.sqrt(target**2 - nmf_rmse**2), rel=0.2)
        got = decode_all(CompressedBTF.load(tmp_path / f"c{k}"))
        assert np.sqrt(np.mean((got - btf) ** 2)) == pytest.approx(r["rmse"], rel=1e-3)
        sizes.append(r["compressed_bytes"])
    assert sizes == sorted(sizes, reverse=True) and sizes[-1] < sizes[0], sizes


def test_unreachable_target_is_reported(tmp_path):
    """A target below the NMF's own error cannot be met: the report says so (no faked figure), and
    the PCA adds at most half the NMF's error in quadrature instead of keeping every component."""
    btf, _ = smooth_btf(h=4, w=4)
    raw = write_store(tmp_path / "raw", btf)
    r = compress_store(raw, tmp_path / "c", CompressSettings(beta=0.5, max_rmse=1e-4))
    assert r["nmf_rmse"] > 1e-4 and not r["target_met"]
    assert r["nmf_rmse"] <= r["rmse"] <= np.sqrt(1.25) * r["nmf_rmse"]
    full = compress_store(raw, tmp_path / "f", CompressSettings(beta=0.5, max_rmse=0.0))
    assert r["compressed_bytes"] < full["compressed_bytes"]


def test_coefficients_are_float16(tmp_path):
    btf, _ = smooth_btf(h=4, w=4)
    raw = write_store(tmp_path / "raw", btf)
    r = compress_store(raw, tmp_path / "c", CompressSettings(beta=0.9))
    assert r["coefficient_dtypes"] == ["float16", "float16"] and r["basis_dtype"] == "float16"
    for name in ("view_coeffs", "light_coeffs", "view_basis", "light_basis"):
        assert np.load(tmp_path / "c" / f"{name}.npy").dtype == np.float16
    lossless = compress_store(raw, tmp_path / "f", CompressSettings(beta=0.9, max_rmse=0.0))
    assert lossless["basis_dtype"] == "float32" and lossless["quantisation_step"] == 0


def test_quantise_rounds_to_power_of_two_steps():
    c = np.random.default_rng(3).standard_normal((50, 20)).astype(np.float32)
    q = quantise(c, 0.3)  # the step rounds to 0.25
    assert np.array_equal(q / 0.25, np.round(q / 0.25)) and np.abs(q - c).max() <= 0.125
    assert np.array_equal(q.astype(np.float16).astype(np.float32), q)  # exact in float16
    steps = np.array([0.0, 0.1, 3.0] * 10 + [1.0] * 20)[:, None]  # a step per row, 0: left alone
    rows = quantise(c, steps)
    assert np.array_equal(rows[0], c[0]) and np.array_equal(rows[2] / 4, np.round(rows[2] / 4))


def test_light_coefficients_lie_on_the_quantisation_grid(tmp_path):
    """With an error budget every light coefficient is a multiple of one power of two
    (docs/COMPRESSION.md), and the error is still within the target."""
    btf, _ = smooth_btf(h=8, w=8)
    raw = write_store(tmp_path / "raw", btf)
    r = compress_store(raw, tmp_path / "c", CompressSettings(beta=0.9, max_rmse=0.05))
    assert r["quantisation_step"] > 0 and r["rmse"] <= 0.05
    grid = 2.0 ** np.round(np.log2(LIGHT_STEP * r["quantisation_step"]))
    light = np.load(tmp_path / "c" / "light_coeffs.npy").astype(np.float64) / grid
    assert np.array_equal(light, np.round(light)) and (light == 0).any()


def test_factors_are_non_negative(tmp_path):
    btf, _ = smooth_btf()
    a = np.ascontiguousarray(btf.transpose(0, 1, 2, 4, 3)).reshape(-1, btf.shape[2], 3 * btf.shape[3])
    f, g = nmf.factor(a, nmf.gram(a), 3, 20)
    assert f.min() >= 0 and g.min() >= 0
    np.testing.assert_allclose(np.linalg.norm(f, axis=2), 1, rtol=1e-5)  # unit view factors
    raw = write_store(tmp_path / "raw", btf)
    compress_store(raw, tmp_path / "c", CompressSettings(beta=0.8, max_rmse=0.05))
    c = CompressedBTF.load(tmp_path / "c")
    for o in range(0, 18, 5):
        assert c.view_factors(o).min() >= 0 and c.light_factors(o).min() >= 0


def test_texel_block_decodes_like_image(tmp_path):
    """A block decoded at every direction at once holds what image(o, i) gives texel by texel."""
    btf, _ = smooth_btf()
    raw = write_store(tmp_path / "raw", btf)
    compress_store(raw, tmp_path / "c", CompressSettings(beta=0.8, max_rmse=0.05))
    c = CompressedBTF.load(tmp_path / "c")
    block = c.texel_block(1, 4, 2, 5)
    assert block.shape == (3, 3) + btf.shape[2:]
    np.testing.assert_allclose(block, decode_all(c)[1:4, 2:5], rtol=1e-5, atol=1e-7)


def test_tucker_interpolation_blends_the_decoded_values(tmp_path):
    """BTF.eval's blend of a Tucker BTF (compiled, from the stored coefficients) is the weighted sum
    of the values texel_block decodes, and makes no zero-padded copy of the maps."""
    btf, _ = smooth_btf()
    raw = write_store(tmp_path / "raw", btf)
    compress_store(raw, tmp_path / "c", CompressSettings())
    c = CompressedBTF.load(tmp_path / "c")
    assert c.encoding == "tucker-sqrt"
    h, w, views, lights, _ = c.shape
    full = c.texel_block(0, h, 0, w)
    rng = np.random.default_rng(3)
    n = 40
    iv, iu = rng.integers(0, h, (n, 4)), rng.integers(0, w, (n, 4))
    oi, ii = rng.integers(0, views, (n, 4)), rng.integers(0, lights, (n, 4))
    wt, ow, iw = (rng.random((n, 4)) * (rng.random((n, 4)) > 0.2) for _ in range(3))
    want = np.einsum(
        "nt,na,nb,ntabc->nc",
        wt,
        ow,
        iw,
        full[iv[:, :, None, None], iu[:, :, None, None], oi[:, None, :, None], ii[:, None, None, :]],
    )
    got = c.interpolate(iv, iu, wt, oi, ow, ii, iw)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    assert not c._dense.get("light")  # the stored coefficients only


def test_colour_survives(tmp_path):
    btf, _ = smooth_btf(h=4, w=4)
    btf[1, 2, :, :, 1:] = 0  # a saturated red texel
    btf[1, 2, :, :, 0] *= 3
    raw = write_store(tmp_path / "raw", btf)
    compress_store(raw, tmp_path / "c", CompressSettings())
    got = decode_all(CompressedBTF.load(tmp_path / "c"))[1, 2]
    red = got[..., 0].mean()
    assert red > 0.5 * btf[1, 2, ..., 0].mean()
    assert got[..., 1:].max() < 0.05 * red


def test_inconsistent_compressed_arrays_are_refused_before_publishing(tmp_path):
    """Both readers of the compressor's folder, the decoder and the bake's texture publisher
    (load_arrays), check the arrays against the manifest's component counts."""
    from usdbtf.formats.compressed import load_arrays

    btf, _ = smooth_btf(h=3, w=3)
    compress_store(write_store(tmp_path / "raw", btf), tmp_path / "c", CompressSettings())
    coeffs = np.load(tmp_path / "c" / "light_coeffs.npy")
    np.save(tmp_path / "c" / "light_coeffs.npy", coeffs[:, :, 1:])  # one coefficient map short
    for read in (load_arrays, CompressedBTF.load):
        with pytest.raises(usdbtf.InputError, match="light_coeffs has shape"):
            read(tmp_path / "c")


def test_black_texels_compress_to_nothing(tmp_path):
    btf, _ = smooth_btf(h=3, w=3)
    btf[0, 0] = 0  # a hole: rank 0
    raw = write_store(tmp_path / "raw", btf)
    r = compress_store(raw, tmp_path / "c", CompressSettings())
    assert r["ranks"]["histogram"]["0"] == 1
    assert np.all(decode_all(CompressedBTF.load(tmp_path / "c"))[0, 0] == 0)


# -- streaming -----------------------------------------------------------------------------------


def test_streams_blocks_within_the_budget(tmp_path, monkeypatch):
    btf, _ = smooth_btf(h=11, w=9)
    raw = write_store(tmp_path / "raw", btf)
    per_texel = btf.shape[2] * btf.shape[3] * 3 * 4
    calls = []
    original = RawStore.chunk_parts  # every read of a block of texels goes through it

    def spy(self, iv0, iv1, iu0, iu1):
        calls.append((iv1 - iv0) * (iu1 - iu0))
        return original(self, iv0, iv1, iu0, iu1)

    monkeypatch.setattr(RawStore, "chunk_parts", spy)
    whole = compress_store(raw, tmp_path / "a", CompressSettings(beta=0.8, block_bytes=10**9))
    calls_whole = list(calls)
    calls.clear()
    small = compress_store(raw, tmp_path / "b", CompressSettings(beta=0.8, block_bytes=3 * per_texel))
    assert max(calls) <= 3 and small["peak_block_bytes"] <= 3 * per_texel
    # every texel read once to factor, and once in each encode pass to measure the error: the
    # levels (a relative target) come from the sums the store kept with each view group
    assert sum(calls) == (1 + small["encode_passes"]) * 11 * 9
    assert len(calls) > len(calls_whole)
    # the same numbers, whatever the blocks (up to float16 rounding of the coefficients: moments
    # summed in another order can round a coefficient the other way)
    assert small["rmse"] == pytest.approx(whole["rmse"], rel=1e-4)
    assert small["coefficients_per_texel"] == whole["coefficients_per_texel"]
    np.testing.assert_allclose(
        decode_all(CompressedBTF.load(tmp_path / "b")), decode_all(CompressedBTF.load(tmp_path / "a")), atol=1e-4
    )


def test_progress_is_reported(tmp_path):
    btf, _ = smooth_btf(h=4, w=4)
    raw = write_store(tmp_path / "raw", btf)
    seen = []
    r = compress_store(raw, tmp_path / "c", CompressSettings(block_bytes=1), progress=lambda *a: seen.append(a))
    # one step per texel (block) in each pass over the raw store: the Tucker transform's three
    # (moments, cores, the error; the levels come from the sums the store kept)
    assert r["passes"] == 3
    steps = 16 * r["passes"]
    assert seen[-1] == ("compress", steps, steps) and len(seen) == steps
    # and one more, the levels', from a store without them
    for g in range(RawStore(raw).layout.view_groups):
        (raw / f"s.{g}.npy").unlink()
    seen.clear()
    r = compress_store(raw, tmp_path / "d", CompressSettings(block_bytes=1), progress=lambda *a: seen.append(a))
    assert r["passes"] == 4 and seen[-1] == ("compress", 64, 64) and len(seen) == 64


# -- bakes, the decoder and the CLI --------------------------------------------------------------


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    root = tmp_path_factory.mktemp("bake")
    spec = TileSpec([grid_mesh("ground", 4, 4, display_color=(0.9, 0.1, 0.05))])
    stage = write_tile_stage(root / "tile.usda", spec)
    usdbtf.bake(str(stage), root / "kept_btf.usda", BakeSettings(**TINY, keep_raw=True))
    usdbtf.bake(str(stage), root / "gone_btf.usda", BakeSettings(**TINY))
    return root


def test_bake_compresses_and_drops_the_raw_store(baked):
    gone = usdbtf.open_btf(baked / "gone_btf.usda")
    assert gone.record.raw_store == "" and not (baked / "gone_btf.btf" / "raw").exists()
    textures = gone.texture_paths()
    assert textures and all(p.parent == (baked / "gone_btf.btf" / "textures").resolve() for p in textures)
    assert not any("raw" in p.name or "vmf" in p.name for p in textures)
    with pytest.raises(usdbtf.InputError, match="keep-raw"):
        gone.raw_image(0, 0)
    kept = usdbtf.open_btf(baked / "kept_btf.usda")
    np.testing.assert_allclose(gone.image(3, 9), kept.image(3, 9))
    # the red plane stays red, close to its raw values
    np.testing.assert_allclose(kept.image(3, 9), kept.raw_image(3, 9), atol=0.02)
    img = gone.image(3, 9)
    assert np.all(img[..., 0] > 5 * img[..., 1])
    rep = gone.record.compression
    assert rep["raw_bytes"] == 8 * 8 * 32 * 32 * 3 * 4 and rep["compressed_bytes"] == sum(
        p.stat().st_size for p in textures
    )
    assert rep["ratio"] == pytest.approx(rep["raw_bytes"] / rep["compressed_bytes"])


def test_eval_at_grid_directions_equals_image(baked):
    btf = usdbtf.open_btf(baked / "gone_btf.usda")
    w, h = btf.resolution
    iv, iu = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    u, v = (iu.ravel() + 0.5) / w, (iv.ravel() + 0.5) / h
    n = len(u)
    for o, i in [(0, 0), (5, 17), (30, 9)]:
        got = btf.eval(u, v, np.tile(btf.directions[o], (n, 1)), np.tile(btf.directions[i], (n, 1)))
        np.testing.assert_allclose(got.reshape(h, w, 3), btf.image(o, i), rtol=1e-5, atol=1e-6)
    # between texels and directions, eval interpolates (periodic in u, v)
    mid = btf.eval([0.0], [0.5], [btf.directions[5]], [btf.directions[9]])
    assert np.all(np.isfinite(mid)) and mid.min() >= 0


def run_cli(*args, cwd):
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    return subprocess.run(
        [sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=300
    )


def test_compress_cli_and_info(baked):
    listing = sorted(p.name for p in (baked / "kept_btf.btf").iterdir())
    proc = run_cli("compress", "kept_btf.usda", "--beta", "0.9", "--json", cwd=baked)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["settings"]["beta"] == 0.9
    assert sorted(p.name for p in (baked / "kept_btf.btf").iterdir()) == listing  # raw kept, no leftovers
    info = json.loads(run_cli("info", "kept_btf.usda", "--json", cwd=baked).stdout)
    assert info["compression"]["settings"]["beta"] == 0.9 and info["compressed_bytes"] == report["compressed_bytes"]
    text = run_cli("info", "kept_btf.usda", cwd=baked).stdout
    assert "compression: 1:" in text and "RMSE" in text
    assert not re.search(r"\d\.\d{9}", text), text  # no float32 noise for people; --json keeps it
    proc = run_cli("compress", "kept_btf.usda", "--rate-distortion", "rd.png", "--betas", "0.5,0.9", cwd=baked)
    assert proc.returncode == 0, proc.stderr
    assert (baked / "rd.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in (baked / "kept_btf.btf").iterdir()) == listing


def test_rate_distortion_compares_every_method_on_one_chart(baked, tmp_path):
    """A sweep of error targets runs each method at each target (the one that ran is in the row);
    on a tile with shadows a coarser target is a smaller file within each method, each target
    met; the bake stays as it was."""
    out, _ = _sample_bake(tmp_path, "block")
    listing = sorted(p.name for p in out.with_suffix(".btf").iterdir())
    proc = run_cli(
        "compress", out.name, "--rate-distortion", "rd.png", "--targets", "0.02,0.08", "--json", cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert [(r["method"], r["label"]) for r in rows] == [
        ("tucker", "R=0.02"),
        ("tucker", "R=0.08"),
        ("nmf-pca", "R=0.02"),
        ("nmf-pca", "R=0.08"),
        ("tucker", "FLIP 0.016,0.04"),  # the default, visual target
    ]
    assert rows[-1]["target_met"] and rows[-1]["settings"]["max_slice_flip"] == [0.016, 0.04]
    for method in ("tucker", "nmf-pca"):
        fine, coarse = [r for r in rows if r["method"] == method and r["label"].startswith("R=")]
        assert coarse["compressed_bytes"] < fine["compressed_bytes"], method
        assert fine["target_met"] and coarse["target_met"], method
        assert fine["normalised_rmse"] <= 0.02 * (1 + 1e-6) and coarse["normalised_rmse"] <= 0.08 * (1 + 1e-6)
    assert (tmp_path / "rd.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.with_suffix(".btf").iterdir()) == listing
    for bad in (["--rate-distortion", "rd3.png", "--methods", "svd"], ["--methods", "tucker"]):
        proc = run_cli("compress", "kept_btf.usda", *bad, cwd=baked)
        assert proc.returncode == 2 and "--methods" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_info_rounds_what_people_read():
    from usdbtf.cli import _for_people

    tile = [float(np.float32(0.45)), float(np.float32(0.3))]
    assert tile != [0.45, 0.3] and _for_people(tile) == [0.45, 0.3]
    assert _for_people({"a": (float(np.float32(0.1)), 3, "x")}) == {"a": [0.1, 3, "x"]}


@pytest.mark.parametrize(
    "args, code, words",
    [
        (["compress", "gone_btf.usda"], 1, ["keep-raw"]),
        (["compress", "missing.usda"], 1, ["missing.usda"]),
        (["compress", "tile.usda"], 1, ["not a usdbtf bake"]),
        (["compress", "kept_btf.usda", "--beta", "0"], 2, ["--beta"]),
        (["compress", "kept_btf.usda", "--beta", "1.5"], 2, ["--beta"]),
        (["compress", "kept_btf.usda", "--max-rmse", "-1"], 2, ["--max-rmse"]),
        (["compress", "kept_btf.usda", "--pca-error", "0.02"], 2, ["--pca-error"]),
        (["compress", "kept_btf.usda", "--rate-distortion", "nodir/rd.png"], 1, ["nodir"]),
        (["bake", "tile.usda", "--beta", "x"], 2, ["--beta"]),
        (["compress", "kept_btf.usda", "--max-slice-flip", "0.02"], 2, ["--max-slice-flip", "MEAN,P95"]),
        (["compress", "kept_btf.usda", "--max-slice-flip", "0.02,2"], 2, ["--max-slice-flip"]),
        (
            ["compress", "kept_btf.usda", "--max-slice-flip", "0.02,0.05", "--max-relative-rmse", "0.01"],
            2,
            ["--max-slice-flip", "--max-relative-rmse"],
        ),
        (
            ["compress", "kept_btf.usda", "--max-slice-flip", "0.02,0.05", "--compression-method", "nmf-pca"],
            2,
            ["--max-slice-flip", "nmf-pca"],
        ),
        (["bake", "tile.usda", "--max-slice-flip", "0.02,0.05", "--beta", "0.9"], 2, ["--max-slice-flip", "--beta"]),
    ],
)
def test_compress_cli_bad_input(baked, args, code, words):
    before = sorted(str(p.relative_to(baked)) for p in baked.rglob("*"))
    proc = run_cli(*args, cwd=baked)
    assert proc.returncode == code, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("usdbtf: error:") and "Traceback" not in proc.stderr, proc.stderr
    assert all(w in lines[0] for w in words), lines[0]
    assert sorted(str(p.relative_to(baked)) for p in baked.rglob("*")) == before  # no partial output


def test_failed_compress_leaves_the_bake_as_it_was(baked, monkeypatch):
    from usdbtf.pipeline import recompress

    layer = baked / "kept_btf.usda"
    before = layer.read_bytes()
    listing = sorted(str(p.relative_to(baked)) for p in baked.rglob("*"))

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("usdbtf.usd.bake_layer.write_bake_layer", boom)
    with pytest.raises(OSError):
        recompress.compress_bake(layer, CompressSettings(beta=0.6))
    assert layer.read_bytes() == before
    assert sorted(str(p.relative_to(baked)) for p in baked.rglob("*")) == listing


# -- the default error target: relative, the same on every material ------------------------------


def _sample_bake(root, name: str, factor: float = 1.0):
    """A tiny bake (raw kept) of a sample tile, darkened by factor."""
    from usdbtf.tools.samples import darkened, generate

    spec = generate(name)
    stage = write_tile_stage(root / f"{name}_{factor:g}.usda", darkened(spec, factor) if factor != 1 else spec)
    out = root / f"{name}_{factor:g}_btf.usda"
    summary = usdbtf.bake(str(stage), out, BakeSettings(**TINY, keep_raw=True))
    return out, summary["compression"]


def test_rank_one_plane_round_trips_within_float16_rounding(tmp_path):
    """A flat white plane's BTF is exactly rank one: at the default setting it comes back within
    float16 rounding (2^-11 relative), at least as small as the error budget would make it."""
    out, report = _sample_bake(tmp_path, "plane")
    assert report["ranks"]["max"] == 1 and report["target_met"]
    assert report["relative_rmse"] < 2.0**-11
    btf = usdbtf.open_btf(out)
    for o, i in ((0, 0), (5, 17), (31, 3)):
        np.testing.assert_allclose(btf.image(o, i), btf.raw_image(o, i), rtol=2.0**-10, atol=1e-6)


def _separable_rank_two(h=6, w=5, n_theta=3, n_phi=6, seed=4):
    """A BTF whose square roots (what a relative target compresses) have rank exactly two, in
    (view x light) and across texels: (albedo(t) cos_o cos_i + gloss(t) lobe_o(o) lobe_i(i))^2,
    grey, so that the colour channels add no rank either."""
    rng = np.random.default_rng(seed)
    z = grid_directions(n_theta, n_phi).vectors[:, 2]
    albedo = rng.uniform(0.1, 0.9, (h, w, 1, 1, 1))
    gloss = rng.uniform(0.0, 0.5, (h, w, 1, 1, 1))
    root = albedo * np.outer(z, z)[None, None, :, :, None] + gloss * np.outer(z**8, z**4)[None, None, :, :, None]
    return np.broadcast_to(root**2, (h, w, len(z), len(z), 3)).astype(np.float32)


@pytest.mark.parametrize("method", ["tucker", "nmf-pca"])
def test_every_method_round_trips_a_btf_of_known_low_rank_and_a_constant_one(tmp_path, method):
    """Known answers for each method. A BTF of rank two (in the square roots it compresses) is
    found as rank two, two view and two light components (Tucker) or two factors a texel (NMF),
    and comes back within a tight target, relative 1e-3 (both methods are lossy by design and
    spend the target on quantisation; below about 1e-4 their float16 storage cannot meet it and
    the report says so): every value within 1 % of the largest (measured 0.41 and 0.58 %). A
    constant BTF comes back at the default as that one value everywhere."""
    btf = _separable_rank_two()
    settings = CompressSettings(max_relative_rmse=1e-3, method=method)
    report = compress_store(write_store(tmp_path / "raw", btf), tmp_path / "low", settings)
    assert report["target_met"]
    if method == "tucker":
        assert report["basis_components"] == [2, 2]
    else:
        assert report["ranks"]["max"] == 2
    error = np.abs(decode_all(CompressedBTF.load(tmp_path / "low")) - btf).max()
    assert error <= 0.01 * btf.max(), error / btf.max()
    constant = np.full((6, 5, 18, 18, 3), 0.37, np.float32)
    report = compress_store(write_store(tmp_path / "raw1", constant), tmp_path / "one", CompressSettings(method=method))
    decoded = decode_all(CompressedBTF.load(tmp_path / "one"))
    assert report["target_met"] and np.ptp(decoded) <= 2.0**-11 and decoded.mean() == pytest.approx(0.37, rel=2.0**-10)


def test_compressing_a_bake_from_before_the_light_importance_writes_one(tmp_path):
    """`usdbtf compress` of a version-5 bake (no btf:lightImportance) writes the table from the
    kept raw store, as a bake would have, and keeps it when it compresses again."""
    from pxr import Usd, UsdShade

    from usdbtf.pipeline.recompress import compress_bake

    out, _ = _sample_bake(tmp_path, "block")
    baked = usdbtf.open_btf(out).light_importance().table
    stage = Usd.Stage.Open(str(out))
    shader = UsdShade.Material(stage.GetDefaultPrim()).GetSurfaceOutput("usdbtf").GetConnectedSources()[0][0].source
    shader.GetPrim().RemoveProperty("btf:lightImportance")
    shader.GetPrim().GetAttribute("btf:formatVersion").Set(5)
    stage.GetRootLayer().Save()
    del stage, shader  # USD's layer registry would otherwise hand back this layer as edited here
    assert usdbtf.open_btf(out).light_importance() is None
    for _ in range(2):
        compress_bake(out, CompressSettings(max_relative_rmse=0.02))
        again = usdbtf.open_btf(out)
        assert again.record.format_version == 6 and again.record.light_importance.endswith("light_importance.exr")
        np.testing.assert_array_equal(again.light_importance().table, baked)


def _black_lift(btf) -> float:
    """The mean decoded value where the raw BTF is black (shadows, holes), over the BTF's RMS."""
    _, _, views, lights, _ = btf.raw.shape
    pairs = [(o, i) for o in range(views) for i in range(0, lights, 3)]
    raw = np.array([btf.raw_image(o, i) for o, i in pairs])
    decoded = np.array([btf.image(o, i) for o, i in pairs])
    assert (raw == 0).mean() > 0.1, "the tile should have shadows"
    return float(decoded[raw == 0].mean() / np.sqrt(np.mean(raw.astype(np.float64) ** 2)))


def test_shadows_stay_black_at_the_default(tmp_path):
    """The default (relative) target compresses the square root of the BTF: an error e there
    decodes to e^2 on black, so shadows are not lifted the way sRGB would show. At the same RMSE,
    an absolute target (which compresses the values as they are) lifts them over 100x more."""
    from usdbtf.pipeline.recompress import compress_bake

    out, report = _sample_bake(tmp_path, "block")
    assert report["value_encoding"] in SQUARED and usdbtf.open_btf(out).compressed.encoding in SQUARED
    sqrt_lift = _black_lift(usdbtf.open_btf(out))
    linear = compress_bake(out, CompressSettings(max_rmse=report["rmse"]))
    assert linear["value_encoding"] == "linear" and linear["rmse"] <= report["rmse"] * 1.001
    linear_lift = _black_lift(usdbtf.open_btf(out))
    assert sqrt_lift < 1e-4 and linear_lift > 100 * sqrt_lift, (sqrt_lift, linear_lift)


def test_a_dark_copy_compresses_to_the_same_relative_error(tmp_path):
    """Albedo x 0.1 does not change what the default target keeps: the relative error is the
    original's within 20 % (an absolute target would spend the whole signal on the dark copy)."""
    _, bright = _sample_bake(tmp_path, "block")
    _, dark = _sample_bake(tmp_path, "block", 0.1)
    assert bright["target_met"] and dark["target_met"]
    assert dark["relative_rmse"] == pytest.approx(bright["relative_rmse"], rel=0.2)
    assert dark["slice_flip"]["mean"] < 0.05


def test_dark_glossy_and_bright_tiles_meet_the_same_visual_target_at_the_default(tmp_path):
    """The default is invisible on a bright tile, its copy at a tenth of the albedo and the
    paper's glossy spheres (0.3 diffuse, 0.7 specular) alike: slice FLIP mean and 95th percentile
    within what the issue calls invisible (usdbtf.compress.plot). At 16x16 texels and 8x16
    directions (measured: 0.012 / 0.030, 0.006 / 0.015, 0.019 / 0.039); at 4x8 directions the
    glossy highlights, one or two directions wide, miss it (0.024 / 0.048: docs/COMPRESSION.md)."""
    from usdbtf.compress.plot import INVISIBLE_FLIP_MEAN, INVISIBLE_FLIP_P95
    from usdbtf.tools.samples import darkened, generate, spheres

    settings = BakeSettings(directions=grid_directions(8, 16), resolution=(16, 16), spp=2, bounces=0)
    tiles = {
        "bright": generate("block"),
        "dark": darkened(generate("block"), 0.1),
        "glossy": spheres(specular_heavy=True),
    }
    for name, spec in tiles.items():
        stage = write_tile_stage(tmp_path / f"{name}.usda", spec)
        report = usdbtf.bake(str(stage), tmp_path / f"{name}_btf.usda", settings)["compression"]
        flip = report["slice_flip"]
        assert report["target_met"], name
        assert flip["mean"] <= INVISIBLE_FLIP_MEAN and flip["p95"] <= INVISIBLE_FLIP_P95, (name, flip)


@pytest.mark.parametrize("name", ["vgroove", "colored_bumps", "leather", "spheres"])
def test_default_target_is_met_as_reported(tmp_path, name):
    """On the sample tiles' small bakes the default (visual) target is met, and the report's error
    is what the published BTF decodes to against its raw values."""
    out, report = _sample_bake(tmp_path, name)
    limits, search = report["max_slice_flip"], report["visual_search"]
    assert report["target_met"] and report["error_target"] == "visual"
    assert search is None or (search["mean"] <= limits[0] and search["p95"] <= limits[1]), search
    btf = usdbtf.open_btf(out)
    h, w = btf.resolution[1], btf.resolution[0]
    raw = btf.raw.texel_block(0, h, 0, w).astype(np.float64)
    decoded = btf.compressed.texel_block(0, h, 0, w)
    assert np.sqrt(np.mean((decoded - raw) ** 2) / np.mean(raw**2)) == pytest.approx(
        report["relative_rmse"], rel=1e-3, abs=1e-6
    )


def test_lossless_is_lossless_at_high_rank(tmp_path):
    """--max-rmse 0 (and --max-relative-rmse 0) is an exact round trip on a BTF of high rank,
    whose NMF would not converge: texels HALS does not reproduce are stored at full rank."""
    btf, _ = smooth_btf(h=6, w=6, n_theta=4, n_phi=8)
    btf += np.random.default_rng(3).uniform(0, 0.2, btf.shape).astype(np.float32)  # full rank
    raw = write_store(tmp_path / "raw", btf)
    for k, settings in enumerate(
        (
            CompressSettings(max_rmse=0.0),
            CompressSettings(max_relative_rmse=0.0),
            CompressSettings(beta=1.0, max_rmse=0.0),
        )
    ):
        report = compress_store(raw, tmp_path / f"c{k}", settings)
        got = decode_all(CompressedBTF.load(tmp_path / f"c{k}"))
        np.testing.assert_allclose(got, btf, atol=2e-5)
        assert report["target_met"] and report["relative_rmse"] < 1e-5


def test_a_beta_under_one_keeps_its_ranks_when_lossless(tmp_path):
    """An explicit beta is the paper's rank rule: with target 0 the PCA keeps every component, the
    NMF's error stands and the report says the target was missed."""
    btf, _ = smooth_btf()
    raw = write_store(tmp_path / "raw", btf)
    full = compress_store(raw, tmp_path / "f", CompressSettings(beta=1.0, max_rmse=0.0))
    half = compress_store(raw, tmp_path / "h", CompressSettings(beta=0.5, max_rmse=0.0))
    assert half["ranks"]["mean"] < full["ranks"]["mean"] and not half["target_met"]
    assert half["rmse"] == pytest.approx(half["nmf_rmse"], rel=1e-3)


def test_error_driven_rank_rule_is_the_svd_tail():
    sigma = np.array([[4.0, 2.0, 1.0, 0.5], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    # tails (sum of squares past k): 21.25, 5.25, 1.25, 0.25, 0 for the first texel
    got = nmf.rank_for_error(sigma, np.array([1.25, 0.0, 0.0]))
    assert got.tolist() == [2, 1, 0]
    assert nmf.rank_for_error(sigma[:1], np.array([0.2])).tolist() == [4]
    assert nmf.rank_for_error(sigma[:1], np.array([30.0])).tolist() == [0]


def test_level_normalisation_is_exact_and_undone_on_the_stored_arrays(tmp_path):
    """The gains are powers of two: a BTF with one dark corner and one dark light direction decodes
    like its raw values with the dark parts held to the same relative error as the rest."""
    from usdbtf.compress.levels import level_gain

    assert level_gain(np.array([1.0, 0.25, 1e-9, 4.0]), 1.0).tolist() == [1.0, 2.0, 16.0, 0.5]
    btf, _ = smooth_btf(h=8, w=8)
    btf[:4, :4] *= 0.05  # a dark corner
    btf[:, :, :, 3] *= 0.05  # a dark light
    raw = write_store(tmp_path / "raw", btf)
    r = compress_store(raw, tmp_path / "c", CompressSettings(max_relative_rmse=0.01))
    got = decode_all(CompressedBTF.load(tmp_path / "c"))
    rel = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2) / np.mean(b**2)))  # noqa: E731
    assert r["target_met"] and rel(got, btf) == pytest.approx(r["relative_rmse"], rel=1e-3)
    assert rel(got[:4, :4], btf[:4, :4]) < 0.03 and rel(got[:, :, :, 3], btf[:, :, :, 3]) < 0.03


def test_an_explicit_error_target_replaces_an_authored_one_of_the_other_kind():
    from usdbtf.core.settings import settings_for

    _, c = settings_for({"max_rmse": 0.05, "beta": 0.9}, {"max_relative_rmse": 0.01})
    assert c.relative and c.target == 0.01 and c.beta == 0.9
    _, c = settings_for({"max_relative_rmse": 0.002}, {"max_rmse": 0.1})
    assert not c.relative and c.target == 0.1
    _, c = settings_for({"max_rmse": 0.05}, {})
    assert not c.relative and c.target == 0.05


# -- the Tucker transform (the default) ----------------------------------------------------------


def test_the_tucker_report_is_what_the_decoder_gives(tmp_path):
    """The default compresses by the Tucker transform; the report's error against the raw values
    is the decoder's (CompressedBTF, which the renderer and the published textures follow), and
    the error it knows from its cores alone is within the target."""
    btf, _ = smooth_btf(h=6, w=5, n_theta=4, n_phi=8)
    r = compress_store(write_store(tmp_path / "raw", btf), tmp_path / "c", CompressSettings(block_bytes=2**16))
    assert r["value_encoding"] == "tucker-sqrt" and r["target_met"] and r["normalised_rmse"] <= 0.01 * (1 + 1e-9)
    decoded = CompressedBTF.load(tmp_path / "c").texel_block(0, 6, 0, 5).astype(np.float64)
    rmse = np.sqrt(np.mean((decoded - btf) ** 2))
    assert abs(rmse - r["rmse"]) <= 1e-6 * r["rmse"] + 1e-9
    assert r["relative_rmse"] == pytest.approx(rmse / np.sqrt(np.mean(btf.astype(np.float64) ** 2)), rel=1e-5)


def test_the_tucker_transform_meets_an_rmse_target_the_nmf_misses_at_16x32_directions(tmp_path):
    """At 16x32 directions a texel's NMF rank is capped (CAP_RANK: 64 of 512 views), and a tile of
    sharp shadows misses the relative RMSE default there; the Tucker transform meets it."""
    from usdbtf.core.compress_settings import DEFAULT_MAX_RELATIVE_RMSE
    from usdbtf.tools.samples import generate

    stage = write_tile_stage(tmp_path / "cb.usda", generate("colored_bumps"))
    settings = BakeSettings(directions=grid_directions(16, 32), resolution=(4, 4), spp=1, bounces=0, keep_raw=True)
    out = tmp_path / "cb_btf.usda"
    usdbtf.bake(str(stage), out, settings)
    from usdbtf.pipeline.recompress import compress_bake

    tucker = compress_bake(str(out), CompressSettings(max_relative_rmse=DEFAULT_MAX_RELATIVE_RMSE))
    nmf = compress_bake(str(out), CompressSettings(method="nmf-pca"))
    assert tucker["value_encoding"] == "tucker-sqrt" and tucker["target_met"]
    assert nmf["value_encoding"] == "sqrt" and not nmf["target_met"] and nmf["ranks"]["max"] == 64
    assert tucker["slice_flip"]["mean"] < nmf["slice_flip"]["mean"] / 2


@pytest.mark.parametrize("sample_misses", ["one texel", "every texel"])
def test_the_sampled_step_search_finds_the_full_searchs_step(sample_misses):
    """Past STEP_SAMPLE texels the step is first sought on a sample of them; the exact passes
    around that estimate give a step that fits the budget and that the full search would give
    (to its precision), also where the sample is a poor guide: one texel off the sample's stride
    far larger, or every sampled texel 0."""
    from usdbtf.compress import tucker

    rng = np.random.default_rng(3)
    cores = rng.laplace(0, 1, (4 * tucker.STEP_SAMPLE + 7, 6, 9)).astype(np.float32)
    if sample_misses == "one texel":
        cores[5] *= 40
    else:
        cores[::4] = 0  # the sample's stride is 4
    budget = 0.02 * float(np.sum(cores.astype(np.float64) ** 2))
    peak = float(np.abs(cores).max())
    full = tucker._bisect(lambda q: tucker._quantisation_error(cores, q) <= budget, peak / 32767, 2 * peak, 40)
    step = tucker.quantisation_step(cores, budget)
    assert tucker._quantisation_error(cores, step) <= budget
    assert full / tucker.STEP_PRECISION <= step <= full


def test_the_levels_from_the_kept_sums_are_those_of_a_pass_over_the_store(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    from usdbtf.compress.blocks import texel_blocks
    from usdbtf.compress.levels import levels_from_sums, measure_levels
    from usdbtf.formats.compressed import TUCKER

    btf, _ = smooth_btf(h=9, w=7)
    btf[2, 3] *= 1e-3  # a dark texel, to get a gain above 1
    store = RawStore(write_store(tmp_path / "raw", btf, budget=9 * 7 * 18 * 3 * 4 * 3))
    assert store.layout.view_groups > 1
    kept = levels_from_sums(store.level_sums(), store.layout)
    with ThreadPoolExecutor(1) as pool:
        passed = measure_levels(store, texel_blocks(9, 7, store.layout.texel_block, 16), pool, lambda m: None, TUCKER)
    for name in ("texel", "view", "light"):
        np.testing.assert_array_equal(getattr(kept, name), getattr(passed, name))
    assert kept.texel.max() > 1
    np.testing.assert_allclose(kept.raw_sq, passed.raw_sq, rtol=1e-6)


# -- the visual target (the Tucker transform's default) -------------------------------------------


def test_the_visual_search_measures_the_slices_the_decoder_gives(tmp_path):
    """The default target is visual: the search decodes its slices from the cores at each trial
    step; at the chosen step its FLIP is that of the decoder's slices of the same pairs against
    the raw ones, so it judges what is written. A block tile (shadows and edges) compressed in
    several blocks of texels, so that the cores' order is not the texel grid's."""
    from usdbtf.compress.plot import INVISIBLE_FLIP_MEAN, INVISIBLE_FLIP_P95
    from usdbtf.compress.visual import search_pairs
    from usdbtf.core.compare import flip_error

    out, _ = _sample_bake(tmp_path, "block")
    raw = usdbtf.open_btf(out).raw
    report = compress_store(raw.path, tmp_path / "c", CompressSettings(block_bytes=2**17))
    assert report["blocks"] > 2 and report["error_target"] == "visual" and report["target_met"], report
    search, limits = report["visual_search"], report["max_slice_flip"]
    assert search["mean"] <= limits[0] and search["p95"] <= limits[1] and search["pairs"] == 16 * 4
    views, lights = search_pairs(*raw.shape[2:4])
    pairs = [(o, i) for o, row in zip(views, lights) for i in row]
    decoded = CompressedBTF.load(tmp_path / "c").images(pairs)
    gain = np.float32(search["exposure"])
    maps = np.concatenate([flip_error(raw.image(o, i) * gain, d * gain).ravel() for (o, i), d in zip(pairs, decoded)])
    assert maps.mean() == pytest.approx(search["mean"], abs=2e-4)
    assert np.percentile(maps, 95) == pytest.approx(search["p95"], abs=2e-3)
    flip = report["slice_flip"]  # the report's own sample, drawn apart from the search's
    assert flip["mean"] <= INVISIBLE_FLIP_MEAN and flip["p95"] <= INVISIBLE_FLIP_P95, flip


def test_the_visual_step_is_the_coarsest_within_the_limits():
    """On a figure that grows with the step the search returns a step within the limits whose next
    coarser one (by the inner ladder's ratio) is not; the ladder moves down from its anchor and up
    as far as it must; a floor that fails is returned with its figure, a ceiling that passes too."""
    from usdbtf.compress import visual

    calls = []

    def flip(steps):
        calls.append(len(steps))
        return [(0.01 * q, 0.02 * q) for q in steps]

    inner = visual.LADDER_RATIO ** (1 / (visual.INNER + 1))
    for anchor in (1e-3, 1.3, 400.0):  # below, near and far above the answer
        calls.clear()
        step, figure = visual.visual_step(flip, anchor, 1e-6, 1e6, (0.016, 0.05))  # mean binds: q <= 1.6
        assert 1.6 / inner <= step <= 1.6 and figure == (0.01 * step, 0.02 * step), anchor
        ladders = np.log(max(anchor / 1.6, 1.6 / anchor)) / np.log(visual.LADDER_RATIO**visual.LADDER)
        assert len(calls) <= 2 + int(ladders) + 1, calls
    step, figure = visual.visual_step(flip, 1.0, 5.0, 10.0, (0.016, 0.05))
    assert step == 5.0 and figure == (0.05, 0.1)
    step, _ = visual.visual_step(flip, 1.0, 1e-6, 1.0, (0.016, 0.05))
    assert step == 1.0


def test_the_visual_decoder_kernel_is_the_quantised_tucker_sum():
    from usdbtf.compress.visual import _decode_slices

    rng = np.random.default_rng(5)
    cores = rng.laplace(0, 1, (7, 5, 6)).astype(np.float32)
    view_rows = rng.normal(size=(5, 3)).astype(np.float32)  # (Kv, V)
    light_rows = rng.normal(size=(3, 2, 3, 6)).astype(np.float32)  # (V, P, RGB, Kl)
    steps = np.array([0.3, 1.1])
    out = np.empty((2, 7, 3, 2, 3))
    _decode_slices(cores, steps, view_rows, light_rows, out)
    for s, q in enumerate(steps):
        quantised = q * np.round(cores.astype(np.float64) / q)
        want = np.einsum("jv,tjk,vpck->tvpc", view_rows, quantised, light_rows)
        np.testing.assert_allclose(out[s], want, rtol=1e-5, atol=1e-5)


def test_the_visual_target_is_the_default_and_an_rmse_target_replaces_it():
    from usdbtf.core.compress_settings import DEFAULT_MAX_SLICE_FLIP
    from usdbtf.core.settings import settings_for
    from usdbtf.errors import UsageError

    default = CompressSettings()
    assert default.visual and default.slice_flip_limits == DEFAULT_MAX_SLICE_FLIP and default.tucker
    assert CompressSettings.from_json(default.to_json()) == CompressSettings(max_slice_flip=DEFAULT_MAX_SLICE_FLIP)
    rmse = CompressSettings(max_relative_rmse=0.008)
    assert not rmse.visual and CompressSettings.from_json(rmse.to_json()) == rmse
    assert not CompressSettings(method="nmf-pca").visual and CompressSettings(method="nmf-pca").target == 0.008
    old = {"beta": None, "max_rmse": None, "max_relative_rmse": 0.008, "iterations": 10, "method": "tucker"}
    assert not CompressSettings.from_json(old).visual  # a record from before the visual target
    for bad, words in (
        (dict(max_slice_flip=(0.02, 0.05), max_relative_rmse=0.01), "not both"),
        (dict(max_slice_flip=(0.02, 0.05), method="nmf-pca"), "nmf-pca"),
        (dict(max_slice_flip=(0.02, 0.05), beta=0.9), "--beta"),
        (dict(max_slice_flip=(0.0, 0.05)), "(0, 1]"),
        (dict(max_slice_flip=(0.02,)), "MEAN,P95"),
    ):
        with pytest.raises(UsageError, match=re.escape(words)):
            CompressSettings(**bad)
    _, c = settings_for({"max_relative_rmse": 0.002}, {"max_slice_flip": (0.01, 0.03)})
    assert c.visual and c.slice_flip_limits == (0.01, 0.03)
    _, c = settings_for({"max_slice_flip": (0.01, 0.03)}, {"max_relative_rmse": 0.004})
    assert not c.visual and c.target == 0.004
    _, c = settings_for({"max_slice_flip": (0.01, 0.03)}, {})
    assert c.slice_flip_limits == (0.01, 0.03)
