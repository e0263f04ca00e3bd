"""Study (issue: compression): how far the compressed BTF's colours are from the raw ones.

For some 8x8 blocks of texels of a bake that kept its raw BTF, every view and light: the L1
distance between the chromaticities (r, g, b divided by r + g + b) of the raw and the decoded
values, where the raw r + g + b exceeds 0.05. Prints the mean, the 99th percentile and the maximum.
Used to choose LIGHT_STEP (usdbtf/compress/nmf_pca.py): edit it, `usdbtf compress OUT.usda`, run this.

    python benchmarks/study_chromaticity.py OUT.usda [--blocks 3]
"""

from __future__ import annotations

import argparse

import numpy as np

import usdbtf

BLOCK = 8
MIN_SUM = 0.05


def block_chromaticity_error(btf, iv0: int, iu0: int) -> np.ndarray:
    """(N,) L1 chromaticity errors of the values of one block of texels (all views and lights)."""
    rect = (iv0, iv0 + BLOCK, iu0, iu0 + BLOCK)
    raw = btf.raw.texel_block(*rect).astype(np.float64)  # (b, b, views, lights, 3)
    decoded = btf.compressed.texel_block(*rect).astype(np.float64)
    raw_sum, dec_sum = raw.sum(-1), decoded.sum(-1)
    sel = raw_sum > MIN_SUM
    chroma_raw = raw[sel] / raw_sum[sel][:, None]
    chroma_dec = decoded[sel] / np.maximum(dec_sum[sel], 1e-12)[:, None]
    return np.abs(chroma_dec - chroma_raw).sum(-1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bake", help="a bake layer made with --keep-raw (or compressed again with usdbtf compress)")
    ap.add_argument("--blocks", type=int, default=3, help="8x8 blocks of texels, spread along the diagonal")
    args = ap.parse_args()
    btf = usdbtf.open_btf(args.bake)
    if btf.compressed is None:
        raise SystemExit(f"{args.bake} holds no compressed BTF")
    w, h = btf.resolution
    starts = np.linspace(0, [max(h - BLOCK, 0), max(w - BLOCK, 0)], args.blocks).astype(int)
    err = np.concatenate([block_chromaticity_error(btf, int(iv), int(iu)) for iv, iu in starts])
    print(
        f"chromaticity L1 error over {len(err)} values: mean {err.mean():.4f}, "
        f"99th percentile {np.percentile(err, 99):.4f}, max {err.max():.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
