"""The chunked raw store: what goes in one view group at a time comes out by image, block and gather."""

import numpy as np

from usdbtf.store import RawStore, RawStoreWriter, plan_layout


def test_round_trip_across_chunks(tmp_path):
    h, w, views, lights = 20, 13, 7, 5
    # A tiny budget forces several view groups, and 20 x 13 texels several (ragged) texel blocks.
    layout = plan_layout(h, w, views, lights, texel_block=8, budget_bytes=h * w * lights * 3 * 4 * 3)
    assert layout.views_per_chunk == 3 and layout.view_groups == 3
    btf = np.random.default_rng(1).random((h, w, views, lights, 3), dtype=np.float32)
    writer = RawStoreWriter(tmp_path / "raw", layout)
    for g in range(layout.view_groups):
        r = layout.view_range(g)
        writer.write_view_group(g, btf[:, :, r.start:r.stop])
    writer.finish()

    store = RawStore(tmp_path / "raw")
    assert store.shape == btf.shape
    for o, i in [(0, 0), (4, 2), (6, 4)]:
        np.testing.assert_array_equal(store.image(o, i), btf[:, :, o, i])
    np.testing.assert_array_equal(store.texel_block(5, 19, 3, 12), btf[5:19, 3:12])
    rng = np.random.default_rng(2)
    idx = [rng.integers(0, n, 500) for n in (h, w, views, lights)]
    np.testing.assert_array_equal(store.gather(*idx), btf[idx[0], idx[1], idx[2], idx[3]])
