"""Levers on the size of a compressed BTF at the default's error, measured on one kept raw store
with one bit estimate, so that they compare (docs/COMPRESSION.md, "What limits the ratio").

    python benchmarks/study_compression_levers.py OUT.usda [--levers tucker,clusters,texel-basis,texel-dct,...]
                                                  [--clusters 4,16] [--target 0.008] [--cells 1]

OUT.usda is a bake made with --keep-raw; the whole BTF is read into memory (32x32 texels at 16x32
directions: 3.2 GB as float32 texel matrices, twice that at the peak), so keep to that size.

- tucker: the default's transform (tucker.py: one view and one light basis, a core per texel,
  quantised with one step so that truncation and quantisation just meet the target).
- clusters: the texels split by k-means into K clusters, each with its own two bases (local PCA,
  Mueller et al. 2003); the same target over all, the bases' float16 values counted.
- texel-basis: the cores rotated into the eigenvectors of the texel mode (a third Tucker mode);
  its T x T basis counted in float16.
- texel-dct, texel-haar: the cores transformed over the texel grid by a fixed orthonormal 2D DCT
  or Haar wavelet instead (nothing stored, inverted in T log T operations a coefficient).
- aligned: not a coder but a model's error. Each (texel, view) is re-indexed by the surface cell
  its ray hits (the VMF's depth; cells of a texel's size, `--cells` times finer), and each cell keeps
  one light vector, the mean of the values seen there: for a Lambertian tile without antialiasing
  the BTF would be exactly that, view-independent.

The bit estimate: quantised coefficients are integers; their order-0 entropy is measured per
class of coefficients of like size (rows and columns pooled by the half-octave of their RMS), and
the bases are added as float16. Against the bake's own JPEG XL textures it is within about 20 %
(docs/COMPRESSION.md). Prints one JSON line per lever (per K for clusters).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def class_entropy_bits(q: np.ndarray) -> float:
    """Order-0 entropy (bits) of integer coefficients q (rows, columns), pooled in classes of rows
    and columns whose RMS falls in the same half-octave."""
    sq = q.astype(np.float64) ** 2
    row = np.floor(2 * np.log2(np.maximum(np.sqrt(sq.mean(axis=1)), 1e-9))).astype(int)
    col = np.floor(2 * np.log2(np.maximum(np.sqrt(sq.mean(axis=0)), 1e-9))).astype(int)
    bits = 0.0
    for r in np.unique(row):
        rows = q[row == r]
        for c in np.unique(col):
            v = rows[:, col == c].ravel()
            if v.size:
                _, counts = np.unique(v, return_counts=True)
                p = counts / v.size
                bits -= v.size * float(np.sum(p * np.log2(p)))
    return bits


def quantisation_step(parts: list[np.ndarray], budget: float) -> float:
    """The largest step whose rounding error over all parts fits budget (squared), by bisection."""
    lo, hi = 1e-7, 16.0
    for _ in range(40):
        mid = float(np.sqrt(lo * hi))
        err = sum(float(np.sum((p - mid * np.round(p / mid)) ** 2, dtype=np.float64)) for p in parts)
        lo, hi = (mid, hi) if err <= budget else (lo, mid)
    return lo


def tucker_cores(a: np.ndarray, tail_budget: float):
    """Bases and cores of texel matrices a (T, n, 3L) whose dropped eigenvalues sum to tail_budget
    (split between the modes): (cores (T, Kv * Kl), truncation error, basis values)."""
    from usdbtf.compress.tucker import leading_basis

    t, n, cols = a.shape
    rows = a.reshape(-1, cols)
    views = np.ascontiguousarray(a.transpose(1, 0, 2)).reshape(n, -1)
    basis_v, _ = leading_basis(views.astype(np.float64) @ views.T, tail_budget / 2)
    basis_l, _ = leading_basis(rows.T.astype(np.float64) @ rows, tail_budget / 2)
    cores = np.stack([basis_v.T @ (a[i] @ basis_l) for i in range(t)]).reshape(t, -1)
    total = float(np.einsum("i,i->", a.ravel(), a.ravel(), dtype=np.float64))
    kept = float(np.einsum("i,i->", cores.ravel(), cores.ravel(), dtype=np.float64))
    return cores, max(total - kept, 0.0), basis_v.size + basis_l.size


def coded(parts: list[np.ndarray], budget: float) -> tuple[float, float, int]:
    """(step, bytes of the quantised parts by the estimate, nonzero coefficients)."""
    step = quantisation_step(parts, budget)
    ints = [np.round(p / step).astype(np.int32) for p in parts]
    return step, sum(class_entropy_bits(i) for i in ints) / 8, sum(int(np.count_nonzero(i)) for i in ints)


def lever_clusters(a, k: int, target_sq: float, total_sq: float, share: float) -> dict:
    from scipy.cluster.vq import kmeans2

    t, _, cols = a.shape
    rows = a.reshape(-1, cols)
    _, vec = np.linalg.eigh(rows.T.astype(np.float64) @ rows)
    features = (a @ vec[:, ::-1][:, :16].astype(np.float32)).reshape(t, -1)
    labels = np.zeros(t, int) if k == 1 else kmeans2(features, k, seed=1, minit="++")[1]
    parts, truncation, basis_values = [], 0.0, 0
    for c in range(k):
        block = a[labels == c]
        block_sq = float(np.einsum("i,i->", block.ravel(), block.ravel(), dtype=np.float64))
        cores, trunc, values = tucker_cores(block, share * target_sq * block_sq / total_sq)
        parts.append(cores)
        truncation += trunc
        basis_values += values
    step, coefficient_bytes, nonzero = coded(parts, target_sq - truncation)
    return {
        "lever": "tucker" if k == 1 else "clusters",
        "clusters": k,
        "step": step,
        "nonzero_per_texel": nonzero / t,
        "coefficient_bytes": coefficient_bytes,
        "basis_bytes": 2 * basis_values,
        "sizes": np.bincount(labels).tolist(),
    }


def lever_texel_basis(a, target_sq: float, share: float) -> dict:
    t = len(a)
    cores, truncation, basis_values = tucker_cores(a, share * target_sq)
    lam, vec = np.linalg.eigh(cores.astype(np.float64) @ cores.T.astype(np.float64))
    lam, vec = lam[::-1], vec[:, ::-1].astype(np.float32)
    rotated = vec.T @ cores
    del cores
    step, coefficient_bytes, nonzero = coded([rotated], target_sq - truncation)
    return {
        "lever": "texel-basis",
        "energy_share_of_leading": {str(k): float(lam[:k].sum() / lam.sum()) for k in (16, 64, 256) if k < t},
        "step": step,
        "nonzero_per_texel": nonzero / t,
        "coefficient_bytes": coefficient_bytes,
        "basis_bytes": 2 * (basis_values + t * t),
    }


def haar2(x: np.ndarray, levels: int) -> np.ndarray:
    """Orthonormal 2D Haar transform over the first two axes of x (H, W, ...), `levels` deep."""
    y = x.astype(np.float32, copy=True)
    h, w = y.shape[:2]
    for _ in range(levels):
        if h % 2 or w % 2:
            break
        part = y[:h, :w]
        a, b = part[0::2], part[1::2]
        rows = np.concatenate([(a + b) / np.sqrt(2), (a - b) / np.sqrt(2)])
        a, b = rows[:, 0::2], rows[:, 1::2]
        y[:h, :w] = np.concatenate([(a + b) / np.sqrt(2), (a - b) / np.sqrt(2)], axis=1)
        h, w = h // 2, w // 2
    return y


def lever_texel_transform(a, shape: tuple[int, int], kind: str, target_sq: float, share: float) -> dict:
    """The cores transformed over the texel grid by a fixed orthonormal transform (kind "dct": a 2D
    DCT-II; "haar": a 2D Haar wavelet), which a decoder inverts in T log T a coefficient."""
    from scipy.fft import dctn

    t = len(a)
    cores, truncation, basis_values = tucker_cores(a, share * target_sq)
    grid = cores.reshape(shape + cores.shape[1:])
    if kind == "dct":
        moved = dctn(grid, type=2, axes=(0, 1), norm="ortho", workers=2).astype(np.float32)
    else:
        moved = haar2(grid, int(np.log2(min(shape))))
    del cores, grid
    step, coefficient_bytes, nonzero = coded([moved.reshape(t, -1)], target_sq - truncation)
    return {
        "lever": f"texel-{kind}",
        "step": step,
        "nonzero_per_texel": nonzero / t,
        "coefficient_bytes": coefficient_bytes,
        "basis_bytes": 2 * basis_values,
    }


def lever_aligned(btf, cells_per_texel: float) -> dict:
    """The error left by one light vector per surface cell (module docstring)."""
    from usdbtf.compress.quality import slice_pairs
    from usdbtf.core.compare import flip_error

    rec = btf.record
    h, w = btf.resolution
    dirs = btf.directions
    n = len(dirs)
    raw = btf.raw.texel_block(0, h, 0, w)  # (h, w, n, n, 3)
    vmf = btf.vmf_volume()  # (n, h, w)
    (x0, y0), (sx, sy) = rec.tile_origin, rec.tile_size
    iv, iu = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    hole = ~np.isfinite(vmf)
    depth = np.where(hole, 0.0, vmf)
    hit = [
        c[None] - depth * dirs[:, k, None, None]
        for k, c in enumerate((x0 + (iu + 0.5) * sx / w, y0 + (iv + 0.5) * sy / h))
    ]
    cw, ch = int(round(w * cells_per_texel)), int(round(h * cells_per_texel))
    cu = np.floor((hit[0] - x0) / sx * cw).astype(np.int64) % cw
    cv = np.floor((hit[1] - y0) / sy * ch).astype(np.int64) % ch
    cz = np.maximum(np.floor(depth * dirs[:, 2, None, None] / (sx / w / cells_per_texel)).astype(np.int64), 0)
    cell = np.where(hole, -1, (cz * ch + cv) * cw + cu).transpose(1, 2, 0).reshape(-1)  # (texel, view) order
    seen = cell >= 0
    used, index = np.unique(cell[seen], return_inverse=True)
    values = raw.reshape(h * w * n, n * 3)
    mean = np.zeros((len(used), n * 3))
    np.add.at(mean, index, values[seen])
    mean /= np.bincount(index, minlength=len(used))[:, None]
    model = np.zeros_like(values)
    model[seen] = mean[index]
    model = model.reshape(raw.shape)
    roots, model_roots = np.sqrt(np.maximum(raw, 0)), np.sqrt(np.maximum(model, 0))
    maps = [flip_error(raw[:, :, o, i], model[:, :, o, i]) for o, i in slice_pairs(n, n)]
    flips = np.concatenate([m.ravel() for m in maps])
    theta = np.degrees(np.arccos(np.clip(dirs[:, 2], -1, 1)))
    per_view = np.sqrt(
        ((roots - model_roots) ** 2).sum(axis=(0, 1, 3, 4)) / np.maximum((roots**2).sum(axis=(0, 1, 3, 4)), 1e-30)
    )
    return {
        "lever": "aligned",
        "cells_per_texel": cells_per_texel,
        "cells": int(len(used)),
        "stored_values_per_texel": len(used) * n * 3 / (h * w),
        "relative_rmse": float(np.sqrt(((raw - model) ** 2).sum() / (raw**2).sum())),
        "relative_rmse_of_square_roots": float(np.sqrt(((roots - model_roots) ** 2).sum() / (roots**2).sum())),
        "slice_flip_mean": float(flips.mean()),
        "slice_flip_p95": float(np.percentile(flips, 95)),
        "square_root_error_by_view_theta": {
            f"{lo}-{lo + 30}": float(per_view[(theta >= lo) & (theta < lo + 30)].mean()) for lo in (0, 30, 60)
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bake", type=Path)
    parser.add_argument("--levers", default="tucker,clusters,texel-basis,texel-dct,texel-haar,aligned")
    parser.add_argument("--clusters", default="4,16")
    parser.add_argument("--target", type=float, default=0.008, help="relative RMSE of the level-normalised roots")
    parser.add_argument("--cells", type=float, default=1.0, help="aligned: cells per texel edge")
    args = parser.parse_args()

    from threadpoolctl import threadpool_limits

    from usdbtf.compress.levels import levels_from_sums
    from usdbtf.compress.tucker import TRUNCATION_SHARE, read_block
    from usdbtf.usd.bake_layer import open_btf

    btf = open_btf(args.bake)
    store = btf.raw
    lay = store.layout
    levers = args.levers.split(",")
    raw_bytes = lay.height * lay.width * lay.views * lay.lights * 3 * 4
    common = {"bake": str(args.bake), "texels": [lay.height, lay.width], "directions": lay.views, "target": args.target}
    with threadpool_limits(2):
        if {"tucker", "clusters", "texel-basis", "texel-dct", "texel-haar"} & set(levers):
            a = read_block(store, (0, lay.height, 0, lay.width), levels_from_sums(store.level_sums(), lay))
            total_sq = float(np.einsum("i,i->", a.ravel(), a.ravel(), dtype=np.float64))
            target_sq = args.target**2 * total_sq
            runs = [("tucker", 1)] if "tucker" in levers else []
            runs += [("clusters", int(k)) for k in args.clusters.split(",")] if "clusters" in levers else []
            for _, k in runs:
                t = time.perf_counter()
                row = lever_clusters(a, k, target_sq, total_sq, TRUNCATION_SHARE)
                row["ratio"] = raw_bytes / (row["coefficient_bytes"] + row["basis_bytes"])
                print(json.dumps({**common, **row, "seconds": round(time.perf_counter() - t, 1)}), flush=True)
            for kind in ("dct", "haar"):
                if f"texel-{kind}" in levers:
                    t = time.perf_counter()
                    row = lever_texel_transform(a, (lay.height, lay.width), kind, target_sq, TRUNCATION_SHARE)
                    row["ratio"] = raw_bytes / (row["coefficient_bytes"] + row["basis_bytes"])
                    print(json.dumps({**common, **row, "seconds": round(time.perf_counter() - t, 1)}), flush=True)
            if "texel-basis" in levers:
                t = time.perf_counter()
                row = lever_texel_basis(a, target_sq, TRUNCATION_SHARE)
                row["ratio"] = raw_bytes / (row["coefficient_bytes"] + row["basis_bytes"])
                print(json.dumps({**common, **row, "seconds": round(time.perf_counter() - t, 1)}), flush=True)
            a = None
        if "aligned" in levers:
            t = time.perf_counter()
            row = lever_aligned(btf, args.cells)
            print(json.dumps({**common, **row, "seconds": round(time.perf_counter() - t, 1)}), flush=True)


if __name__ == "__main__":
    main()
