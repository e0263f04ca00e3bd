"""The chunked raw store: what goes in one view group at a time comes out by image, block and gather."""

import numpy as np

from usdbtf.formats.store import RawStore, RawStoreWriter, plan_layout


def test_round_trip_across_chunks(tmp_path):
    h, w, views, lights = 20, 13, 50, 5
    # A tiny budget forces view groups of 3 views (the last ragged), and 20 x 13 texels several
    # (ragged) texel blocks.
    layout = plan_layout(h, w, views, lights, texel_block=8, budget_bytes=h * w * lights * 3 * 4 * 3)
    assert layout.views_per_chunk == 3 and layout.view_groups == 17
    # and a large budget still gives MIN_VIEW_GROUPS groups, the units of resume and of farm shards
    assert plan_layout(h, w, views, lights).view_groups == 17 and plan_layout(h, w, 7, lights).view_groups == 7
    btf = np.random.default_rng(1).random((h, w, views, lights, 3), dtype=np.float32)
    writer = RawStoreWriter(tmp_path / "raw", layout)
    for g in range(layout.view_groups):
        r = layout.view_range(g)
        writer.write_view_group(g, btf[:, :, r.start : r.stop])
    writer.finish()

    store = RawStore(tmp_path / "raw")
    assert store.shape == btf.shape
    for o, i in [(0, 0), (4, 2), (49, 4)]:
        np.testing.assert_array_equal(store.image(o, i), btf[:, :, o, i])
    np.testing.assert_array_equal(store.texel_block(5, 19, 3, 12), btf[5:19, 3:12])
    rng = np.random.default_rng(2)
    idx = [rng.integers(0, n, 500) for n in (h, w, views, lights)]
    np.testing.assert_array_equal(store.gather(*idx), btf[idx[0], idx[1], idx[2], idx[3]])


def test_a_float16_store_takes_half_the_disk_and_rounds_like_float16(tmp_path):
    import pytest

    from usdbtf.errors import InputError

    h, w, views, lights = 9, 8, 6, 4
    btf = (np.random.default_rng(3).random((h, w, views, lights, 3), dtype=np.float32) * 20).astype(np.float32)
    stores = {}
    for dtype in ("float32", "float16"):
        layout = plan_layout(h, w, views, lights, texel_block=8, dtype=dtype)
        writer = RawStoreWriter(tmp_path / dtype, layout)
        for g in range(layout.view_groups):
            r = layout.view_range(g)
            writer.write_view_group(g, btf[:, :, r.start : r.stop])
        writer.finish()
        stores[dtype] = RawStore(tmp_path / dtype)
    half = stores["float16"].texel_block(0, h, 0, w)
    assert half.dtype == np.float32
    np.testing.assert_array_equal(half, btf.astype(np.float16).astype(np.float32))
    payload = btf.nbytes
    # the same files, headers and all, holding half the bytes
    assert stores["float16"].nbytes_on_disk() - payload / 2 == stores["float32"].nbytes_on_disk() - payload
    with pytest.raises(InputError, match="float16"):
        RawStoreWriter(tmp_path / "big", plan_layout(h, w, views, lights, dtype="float16")).write_view_group(
            0, np.full((h, w, 1, lights, 3), 1e5, np.float32)
        )


def test_the_level_sums_kept_with_each_view_group_are_those_of_the_values_as_stored(tmp_path):
    h, w, views, lights = 11, 9, 7, 4
    # signed values: the sums of max(v, 0) and of v^2 must tell them apart
    btf = (np.random.default_rng(4).normal(size=(h, w, views, lights, 3)) * 3).astype(np.float32)
    for dtype in ("float32", "float16"):
        layout = plan_layout(h, w, views, lights, texel_block=8, budget_bytes=h * w * lights * 3 * 4 * 2, dtype=dtype)
        assert layout.view_groups > 1
        writer = RawStoreWriter(tmp_path / dtype, layout)
        for g in range(layout.view_groups):
            r = layout.view_range(g)
            writer.write_view_group(g, btf[:, :, r.start : r.stop])
        writer.finish()
        store = RawStore(tmp_path / dtype)
        stored = store.texel_block(0, h, 0, w).astype(np.float64)
        positive = np.maximum(stored, 0)
        sums = store.level_sums()
        np.testing.assert_allclose(sums.texel, positive.sum(axis=(2, 3, 4)), rtol=1e-12)
        np.testing.assert_allclose(sums.view, positive.sum(axis=(0, 1, 3, 4)), rtol=1e-12)
        np.testing.assert_allclose(sums.channel_light, positive.sum(axis=(0, 1, 2)).T, rtol=1e-12)
        np.testing.assert_allclose(sums.squares, np.square(stored).sum(), rtol=1e-12)
        # a store without them (written before they were kept) has none
        (tmp_path / dtype / "s.1.npy").unlink()
        assert RawStore(tmp_path / dtype).level_sums() is None
