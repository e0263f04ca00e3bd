"""Rate-distortion plot of a compression sweep (matplotlib, off-screen)."""

from __future__ import annotations

import os
from pathlib import Path


def write_rate_distortion(rows: list[dict], png: Path, title: str = "") -> None:
    """rows : dicts with label, ratio, relative_rmse (one point each), optionally normalised_rmse
    (the error a relative target bounds) and flip_mean, flip_p95 (slice FLIP,
    usdbtf.compress.quality, in a second panel). Written atomically to png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_flip = all("flip_mean" in r for r in rows)
    fig, axes = plt.subplots(1, 2 if with_flip else 1, figsize=(11 if with_flip else 6, 4), dpi=120, squeeze=False)
    ax = axes[0, 0]
    ratios = [r["ratio"] for r in rows]
    ax.plot(ratios, [100 * r["relative_rmse"] for r in rows], "o-", label="RMSE / the BTF's RMS")
    if all(r.get("normalised_rmse") is not None for r in rows):
        ax.plot(
            ratios,
            [100 * r["normalised_rmse"] for r in rows],
            "x--",
            color="grey",
            label="the same, level-normalised (what --max-relative-rmse bounds)",
        )
    ax.legend(fontsize=8)
    for r in rows:
        ax.annotate(
            r["label"], (r["ratio"], 100 * r["relative_rmse"]), textcoords="offset points", xytext=(4, 4), fontsize=8
        )
    ax.set_yscale("log")
    ax.set_xscale("log")
    ax.set_xlabel("compression ratio (raw float32 RGB / compressed bytes)")
    ax.set_ylabel("relative RMSE (%)")
    ax.set_title(f"{title}: rate-distortion" if title else "usdbtf compression: rate-distortion", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if with_flip:
        fx = axes[0, 1]
        ratios = [r["ratio"] for r in rows]
        fx.plot(ratios, [r["flip_mean"] for r in rows], "o-", label="mean")
        for r in rows:
            fx.annotate(r["label"], (r["ratio"], r["flip_mean"]), textcoords="offset points", xytext=(4, 4), fontsize=8)
        fx.plot(ratios, [r["flip_p95"] for r in rows], "s--", label="95th percentile")
        fx.axhline(0.05, color="red", linestyle=":", linewidth=0.8, label="0.05: differences start to show")
        fx.set_xscale("log")
        fx.set_yscale("log")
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
