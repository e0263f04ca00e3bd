"""Rate-distortion plot of a compression sweep (matplotlib, off-screen)."""

from __future__ import annotations

import os
from pathlib import Path


def write_rate_distortion(rows: list[dict], png: Path, title: str = "") -> None:
    """rows : dicts with beta, ratio, rmse (one point each), optionally nmf_rmse (the NMF's share,
    drawn below its point), max_rmse (the target, a dashed line) and flip_mean, flip_p95 (slice
    FLIP, usdbtf.compress.quality, in a second panel). Written atomically to png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_flip = all("flip_mean" in r for r in rows)
    fig, axes = plt.subplots(1, 2 if with_flip else 1, figsize=(11 if with_flip else 6, 4), dpi=120, squeeze=False)
    ax = axes[0, 0]
    ax.plot([r["ratio"] for r in rows], [r["rmse"] for r in rows], "o-", label="total RMSE")
    if all("nmf_rmse" in r for r in rows):
        ax.plot([r["ratio"] for r in rows], [r["nmf_rmse"] for r in rows], "x", color="grey",
                label="NMF's share (before PCA)")
    targets = {r["max_rmse"] for r in rows if "max_rmse" in r}
    for target in targets:
        ax.axhline(target, color="red", linestyle="--", linewidth=0.8, label=f"--max-rmse {target:g}")
    ax.legend(fontsize=8)
    for r in rows:
        ax.annotate(f"β={r['beta']:g}", (r["ratio"], r["rmse"]), textcoords="offset points", xytext=(4, 4),
                    fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("compression ratio (raw float32 RGB / compressed bytes)")
    ax.set_ylabel("RMSE (reflectance)")
    ax.set_title(title or "usdbtf compression: rate-distortion", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if with_flip:
        fx = axes[0, 1]
        ratios = [r["ratio"] for r in rows]
        fx.plot(ratios, [r["flip_mean"] for r in rows], "o-", label="mean")
        fx.plot(ratios, [r["flip_p95"] for r in rows], "s--", label="95th percentile")
        fx.axhline(0.05, color="red", linestyle=":", linewidth=0.8, label="0.05: differences start to show")
        fx.set_xscale("log")
        fx.set_xlabel("compression ratio")
        fx.set_ylabel("slice FLIP (sRGB, raw vs decoded)")
        fx.set_title("as a viewer sees it", fontsize=10)
        fx.legend(fontsize=8)
        fx.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    png = Path(png)
    tmp = png.with_name(f".{png.stem}.tmp{os.getpid()}.png")
    try:
        fig.savefig(tmp)
        os.replace(tmp, png)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
