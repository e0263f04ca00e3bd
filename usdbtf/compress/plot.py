"""Rate-distortion plot of a compression sweep (matplotlib, off-screen): a line per method, beside
what others reach."""

from __future__ import annotations

import os
from pathlib import Path

# The paper's Table 2 (Hinojosa et al.): tile, ratio, RMSE of its compressed BTFs (at 64x64 or
# 128x128 texels and 16x32 directions, its per-texel NMF and PCA, beta 0.7 to 0.8).
PAPER_TABLE_2 = (
    ("ceiling", 330, 0.073),
    ("braiding", 240, 0.062),
    ("colored bump", 190, 0.068),
    ("brick (direct)", 372, 0.071),
    ("brick (global)", 448, 0.065),
    ("leather", 323, 0.076),
)
# Havran et al. 2010, multi-level vector quantisation of measured BTFs: the range of its ratios.
HAVRAN_RATIOS = (233, 2040)
# The aim for usdbtf's default (issue 34): at least this ratio, invisible (slice FLIP mean at most
# INVISIBLE_FLIP_MEAN, 95th percentile at most INVISIBLE_FLIP_P95).
RATIO_AIM = 400
INVISIBLE_FLIP_MEAN = 0.02
INVISIBLE_FLIP_P95 = 0.05


def _by_method(rows: list[dict]) -> dict[str, list[dict]]:
    """Rows grouped by their method (in order of first appearance), each group by ratio."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r.get("method", ""), []).append(r)
    return {m: sorted(g, key=lambda r: r["ratio"]) for m, g in groups.items()}


def _annotate(ax, group: list[dict], key: str) -> None:
    """Each point's label; points of one method that coincide (a method whose error stops falling,
    such as the NMF at its rank cap) get one label naming the first and last of them."""
    spots: dict[tuple, list[str]] = {}
    for r in group:
        spots.setdefault((round(r["ratio"], 6), round(r[key], 9)), []).append(r["label"])
    for (ratio, value), labels in spots.items():
        text = labels[0] if len(labels) == 1 else f"{labels[0]} to {labels[-1]}"
        ax.annotate(text, (ratio, value), textcoords="offset points", xytext=(4, 4), fontsize=7)


def _others(ax) -> None:
    """The paper's range of ratios and Havran's, shaded; the ratio usdbtf aims at, a line."""
    ratios = [ratio for _, ratio, _ in PAPER_TABLE_2]
    ax.axvspan(min(ratios), max(ratios), color="tab:orange", alpha=0.12, label="the paper's ratios (Table 2)")
    ax.axvspan(*HAVRAN_RATIOS, color="tab:purple", alpha=0.07, label="Havran et al. 2010 (measured BTFs)")
    ax.axvline(RATIO_AIM, color="black", linestyle="-.", linewidth=0.8, label=f"1:{RATIO_AIM}, the aim")


def write_rate_distortion(rows: list[dict], png: Path, title: str = "") -> None:
    """rows : dicts with label, method, ratio, rmse (one point each), and flip_mean, flip_p95
    (slice FLIP, usdbtf.compress.quality, in a second panel). Written atomically to png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _by_method(rows)
    with_flip = all("flip_mean" in r for r in rows)
    fig, axes = plt.subplots(1, 2 if with_flip else 1, figsize=(12 if with_flip else 6.5, 4.6), dpi=120, squeeze=False)
    ax = axes[0, 0]
    colours = {}
    for method, group in groups.items():
        line = ax.plot([r["ratio"] for r in group], [r["rmse"] for r in group], "o-", label=method or "usdbtf")
        colours[method] = line[0].get_color()
        _annotate(ax, group, "rmse")
    ax.plot(
        [ratio for _, ratio, _ in PAPER_TABLE_2],
        [rmse for _, _, rmse in PAPER_TABLE_2],
        "*",
        color="black",
        markersize=8,
        label="the paper's BTFs (Table 2, other tiles and bakes)",
    )
    _others(ax)
    ax.set_yscale("log")
    ax.set_xscale("log")
    ax.set_xlabel("compression ratio (raw float32 RGB / compressed bytes)")
    ax.set_ylabel("RMSE (reflectance units)")
    ax.set_title(f"{title}: rate-distortion" if title else "usdbtf compression: rate-distortion", fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    if with_flip:
        fx = axes[0, 1]
        for method, group in groups.items():
            ratios = [r["ratio"] for r in group]
            colour = colours[method]
            fx.plot(ratios, [r["flip_mean"] for r in group], "o-", color=colour, label=f"{method}: mean")
            fx.plot(ratios, [r["flip_p95"] for r in group], "s--", color=colour, alpha=0.6, label=f"{method}: p95")
            _annotate(fx, group, "flip_mean")
        fx.axhline(INVISIBLE_FLIP_MEAN, color="red", linestyle=":", linewidth=0.8, label="invisible: mean 0.02")
        fx.axhline(INVISIBLE_FLIP_P95, color="red", linestyle="--", linewidth=0.6, label="and p95 0.05")
        _others(fx)
        fx.set_xscale("log")
        fx.set_yscale("log")
        fx.set_xlabel("compression ratio")
        fx.set_ylabel("slice FLIP (sRGB, raw vs decoded)")
        fx.set_title("as a viewer sees it (the paper gives no FLIP)", fontsize=10)
        fx.legend(fontsize=7, loc="lower right")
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
