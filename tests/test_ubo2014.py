"""The research interchange format (issue 35): `usdbtf export --format ubo2014` writes Bonn's DFMF
.btf, `usdbtf import` reads one back as a BTF material; an independent reader (btf-extractor, in
the virtual environment USDBTF_BTF_EXTRACTOR_PYTHON names: .ci/run builds it, since it needs
numpy < 2) reads the export with the same values."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import usdbtf
from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.formats.ubo2014 import read_dfmf
from usdbtf.pipeline.interchange import export_btf, import_btf
from usdbtf.tools.samples.spheres import spheres
from usdbtf.usd.tile_writer import write_tile_stage

SIZE = 8
DIRS = (4, 8)  # 32 directions: 1,024 pairs
LOSSLESS = CompressSettings(beta=1.0, max_rmse=0.0)


def run_cli(*args) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "USDBTF_DEBUG"}
    return subprocess.run(
        [sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True, env=env, timeout=300
    )


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A small direct-light bake of the coloured, glossy spheres tile, exported at full rank (its
    64 texels: exact but for the halves)."""
    root = tmp_path_factory.mktemp("ubo2014")
    bake = root / "spheres_btf.usda"
    usdbtf.bake(
        str(write_tile_stage(root / "spheres.usda", spheres())),
        bake,
        BakeSettings(directions=grid_directions(*DIRS), resolution=(SIZE, SIZE), spp=2, bounces=0),
    )
    out = root / "spheres.btf"
    summary = export_btf(bake, out, components=SIZE * SIZE, max_relative_rmse=0.0)
    return root, bake, out, summary


def _images(btf, pairs):
    return np.stack([btf.image(o, i) for o, i in pairs])


PAIRS = [(0, 0), (3, 17), (12, 5), (31, 31), (20, 9)]


def test_the_export_holds_the_btf_within_half_precision(exported):
    _, bake, out, summary = exported
    btf = usdbtf.open_btf(bake)
    dfmf = read_dfmf(out)
    n = len(btf.directions)
    assert summary["components"] == [SIZE * SIZE] * 3
    assert (dfmf.width, dfmf.height, len(dfmf.views), len(dfmf.lights)) == (SIZE, SIZE, n, n)
    np.testing.assert_allclose(dfmf.view_directions, btf.directions, atol=1e-6)
    expected = _images(btf, PAIRS)
    got = dfmf.values(np.array([o * n + i for o, i in PAIRS]))
    # float16 keeps 11 bits: the factors' rounding is a few 1e-4 of the values' scale.
    assert np.abs(got - expected).max() <= 2e-3 * np.abs(expected).max()
    assert dfmf.pixels_per_mm == pytest.approx(SIZE / (btf.record.tile_size[0] * 1000), rel=1e-6)


def test_a_truncated_export_keeps_what_its_error_target_needs(exported):
    root, bake, _, _ = exported
    summary = export_btf(bake, root / "truncated.btf", components=64, max_relative_rmse=0.05)
    assert all(1 <= k < 64 for k in summary["components"])
    assert all(e <= 0.05 for e in summary["relative_rmse"])
    btf, dfmf = usdbtf.open_btf(bake), read_dfmf(root / "truncated.btf")
    n = len(btf.directions)
    everything = [(o, i) for o in range(n) for i in range(n)]
    expected = _images(btf, everything)
    got = dfmf.values(np.arange(n * n))
    assert np.sqrt(((got - expected) ** 2).sum() / (expected**2).sum()) <= 0.05
    assert summary["warnings"] == []
    short = export_btf(bake, root / "short.btf", components=2, max_relative_rmse=0.001)
    assert short["components"] == [2, 2, 2] and "components a channel leave a truncation error" in short["warnings"][0]


def test_export_then_import_round_trips(exported):
    """Imported losslessly, the BTF is the exported one within half precision; with the default
    compression within its visually lossless error. Directions, resolution and tile size survive."""
    root, bake, out, _ = exported
    original = usdbtf.open_btf(bake)
    import_btf(out, root / "exact.usda", compress=LOSSLESS)
    exact = usdbtf.open_btf(root / "exact.usda")
    np.testing.assert_allclose(exact.directions, original.directions, atol=1e-6)
    assert exact.resolution == original.resolution
    np.testing.assert_allclose(exact.record.tile_size, original.record.tile_size, rtol=1e-5)
    expected = _images(original, PAIRS)
    assert np.abs(_images(exact, PAIRS) - expected).max() <= 2e-3 * np.abs(expected).max()
    np.testing.assert_array_equal(exact.vmf(0), 0.0)  # flat: the surface on the reference plane
    summary = run_cli("import", out, "-o", root / "default.usda")
    assert summary.returncode == 0, summary.stderr
    default = usdbtf.open_btf(root / "default.usda")
    got = _images(default, PAIRS)
    assert np.sqrt(((got - expected) ** 2).mean() / (expected**2).mean()) <= 0.03


def test_an_imported_btf_renders_on_a_mesh(exported, tmp_path):
    import render_scenes as rs

    root, _, out, _ = exported
    layer = root / "render_me.usda"
    import_btf(out, layer)
    scene = rs.quad_scene(tmp_path / "scene.usda", layer, 0.2, (0.3, 0.0, 1.0), light=(0.2, 0.3, 1.0))
    image = usdbtf.render(scene, resolution=(32, 32), spp=2)
    assert image[..., 3].min() == 1.0  # flat: the quad is covered everywhere
    assert image[..., :3].mean() > 0.05


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda b: b[:-1], "truncated"),
        (lambda b: b + b"\0", "bytes after"),
        (lambda b: b"!NOTDFMF!!" + b[10:], "not a DFMF"),
        (lambda b: b[:200], "truncated"),
    ],
)
def test_an_odd_btf_file_gets_one_line(exported, tmp_path, damage, message):
    _, _, out, _ = exported
    bad = tmp_path / "bad.btf"
    bad.write_bytes(damage(out.read_bytes()))
    r = run_cli("import", bad, "-o", tmp_path / "out.usda")
    assert r.returncode == 1 and message in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "out.usda").exists() and not (tmp_path / "out.btf").exists()


def test_btf_extractor_reads_the_export_with_the_same_values(exported):
    """btf-extractor (Python 3, a C++ reader derived from the Bonn format's reference code) returns
    an image per (light, view) angle tuple in degrees, BGR, rows in our [iv, iu] order."""
    python = os.environ.get("USDBTF_BTF_EXTRACTOR_PYTHON")
    if not python:
        pytest.skip("USDBTF_BTF_EXTRACTOR_PYTHON is not set (.ci/run builds btf-extractor and sets it)")
    _, bake, out, _ = exported
    script = textwrap.dedent(
        f"""
        import json, sys
        import numpy as np
        from btf_extractor import Ubo2014
        btf = Ubo2014({str(out)!r})
        found = {{}}
        for key, (light, view) in btf.angles_vs_index_dict.items():
            found[f"{{view}},{{light}}"] = btf.angles_to_image(*key)[..., ::-1].tolist()
        json.dump(found, sys.stdout)
        """
    )
    r = subprocess.run([python, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    images = json.loads(r.stdout)
    btf = usdbtf.open_btf(bake)
    n = len(btf.directions)
    assert len(images) == n * n
    for o, i in PAIRS:
        expected = btf.image(o, i)
        got = np.array(images[f"{o},{i}"], np.float32)
        assert np.abs(got - expected).max() <= 2e-3 * max(np.abs(expected).max(), 1e-3)


def test_a_measured_style_file_decodes_its_log_yuv_and_gains_the_cosine(tmp_path):
    """UBO2014's own encoding: colour model 11 (log luminance, U/Y, V/Y) and values without the
    light's cosine (cosine flag 0). A file of one RGB per texel, constant over the pairs, imports
    as that colour times cos theta_i (BT.601's YUV, which model 11 inverts)."""
    from usdbtf.formats.ubo2014 import LOG_EPSILON, LOG_YUV_MODEL, Dfmf, angles_of, write_dfmf

    rgb = np.array([[[0.6, 0.3, 0.1], [0.2, 0.5, 0.7]], [[0.9, 0.9, 0.9], [0.05, 0.1, 0.02]]])  # [iv, iu]
    y = rgb @ [0.299, 0.587, 0.114]
    u, v = 0.492 * (rgb[..., 2] - y), 0.877 * (rgb[..., 0] - y)
    channels = np.stack([np.log(y + LOG_EPSILON), u / (y + LOG_EPSILON), v / (y + LOG_EPSILON)], axis=-1)
    per_texel = channels[::-1].reshape(4, 3)  # texel t = y * W + x, y = 0 the top row
    dirs = grid_directions(2, 4).vectors
    n = len(dirs)
    angles = angles_of(dirs)
    ones = np.ones((n * n, 1))
    dfmf = Dfmf(
        views=angles,
        lights=angles,
        width=2,
        height=2,
        u=[ones] * 3,
        sxv=[per_texel[:, k : k + 1] for k in range(3)],
        color_model=LOG_YUV_MODEL,
        cosine_flag=0,
        pixels_per_mm=0.2,
    )
    write_dfmf(tmp_path / "measured.btf", dfmf)
    import_btf(tmp_path / "measured.btf", tmp_path / "measured.usda", compress=LOSSLESS)
    btf = usdbtf.open_btf(tmp_path / "measured.usda")
    assert btf.record.tile_size == pytest.approx((0.01, 0.01))  # 2 texels at 0.2 per mm: 10 mm
    for o, i in [(0, 0), (3, 5), (7, 2)]:
        # half-float factors and the log: within a few parts in a thousand
        np.testing.assert_allclose(btf.image(o, i), rgb * dirs[i, 2], rtol=5e-3, atol=1e-3)


def test_the_reported_truncation_error_is_the_real_one_on_16_million_values_a_channel():
    """A pairs x texels matrix of 16,384 x 1,024 a channel, the size of a sample scene's BTF (a
    known spectrum: rank 40 plus noise): the error the factorisation reports for the components it
    keeps is the measured one, within its target, with fewer components than allowed."""
    from usdbtf.compress.pair_svd import factor_pairs

    rng = np.random.default_rng(4)
    h = w = 32
    views = lights = 128
    # Values about 1, as a BTF's are.
    a = rng.standard_normal((3, views * lights, 40)) @ rng.standard_normal((3, 40, h * w)) / np.sqrt(40)
    a += 0.02 * rng.standard_normal(a.shape)
    # The block reader's layout: (bh, w, V, L, 3) with texel t = y * W + x, y = H - 1 - iv.
    values = a.transpose(2, 1, 0).reshape(h, w, views, lights, 3)[::-1].astype(np.float32)
    factors = factor_pairs(lambda iv0, iv1, iu0, iu1: values[iv0:iv1, iu0:iu1], (h, w, views, lights), 200, 0.025)
    for c in range(3):
        actual = np.linalg.norm(a[c] - factors.u[c] @ factors.sxv[c].T) / np.linalg.norm(a[c])
        assert factors.relative_rmse[c] == pytest.approx(actual, abs=2e-3)
        assert actual <= 0.025 and factors.u[c].shape[1] < 200
