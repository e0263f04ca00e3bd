"""Study (issue: compression ratio): how many bytes a clustered PCA of the NMF factors would need
against the one global basis per factor set that usdbtf uses now.

Factors every texel of a kept raw store as the compressor does (beta 0.75, 10 HALS sweeps), then,
for several kept fractions of the factors' (weighted) energy, prints the bytes of
- the global basis: N factors x k float16 coefficients + D x k float32 basis;
- C clusters (k-means on the unit factor directions), each with its own basis, components handed
  out greedily by energy saved per byte (a component of cluster c costs n_c x 2 + D x 4 bytes).
The cluster index per texel and slot (a byte) is left out. View factors are weighted by ||G||^2,
as the compressor weighs them.

    python benchmarks/study_clustered_pca.py RAW_DIR [--beta 0.75] [--clusters 4,16,64]

RAW_DIR is a bake's kept raw store (usdbtf bake ... --keep-raw; OUT.btf/raw).
"""

from __future__ import annotations

import argparse
import heapq
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from scipy.cluster.vq import kmeans2
from threadpoolctl import threadpool_limits

from usdbtf.compress import nmf
from usdbtf.compress.blocks import texel_blocks
from usdbtf.formats.compressed import texel_matrices
from usdbtf.formats.store import RawStore

KEPT = (0.97, 0.99, 0.995)


def texel_factors(raw: Path, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """Every texel's NMF factors, stacked: view factors (N, D) and RGB light factors (N, 3 D)."""
    store = RawStore(raw)
    lay = store.layout
    views, lights = [], []
    with threadpool_limits(1), ThreadPoolExecutor(2) as pool:
        for iv0, iv1, iu0, iu1 in texel_blocks(lay.height, lay.width, lay.texel_block, 64):
            a = texel_matrices(store.texel_block(iv0, iv1, iu0, iu1))
            g = nmf.gram(a)
            ranks = nmf.rank_for_beta(nmf.singular_values(g), beta)
            jobs = [t for t in range(len(a)) if ranks[t] > 0]
            for f, h in pool.map(lambda t: nmf.factor(a[t : t + 1], g[t : t + 1], int(ranks[t]), 10), jobs):
                views.append(f[0])
                lights.append(h[0])
    return np.concatenate(views).astype(np.float64), np.concatenate(lights).astype(np.float64)


def eigenvalues(x: np.ndarray, weight: np.ndarray) -> np.ndarray:
    return np.maximum(np.linalg.eigvalsh((x * weight[:, None]).T @ x)[::-1], 0.0)


def global_bytes(x: np.ndarray, weight: np.ndarray, tail: float) -> int:
    lam = eigenvalues(x, weight)
    discarded = np.concatenate([np.cumsum(lam[::-1])[::-1], [0.0]])
    k = int(np.argmax(discarded <= tail))
    return len(x) * k * 2 + x.shape[1] * k * 4


def clustered_bytes(x: np.ndarray, weight: np.ndarray, tail: float, clusters: int) -> int:
    unit = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    _, label = kmeans2(unit, clusters, minit="++", seed=0, iter=20)
    parts = [
        (int((label == c).sum()), eigenvalues(x[label == c], weight[label == c]))
        for c in range(clusters)
        if (label == c).any()
    ]
    left = float((weight[:, None] * x**2).sum())
    cost = [n * 2 + x.shape[1] * 4 for n, _ in parts]
    kept = [0] * len(parts)
    heap = [(-lam[0] / cost[c], c) for c, (_, lam) in enumerate(parts)]
    heapq.heapify(heap)
    spent = 0
    while left > tail and heap:
        _, c = heapq.heappop(heap)
        lam = parts[c][1]
        left -= lam[kept[c]]
        kept[c] += 1
        spent += cost[c]
        if kept[c] < len(lam):
            heapq.heappush(heap, (-lam[kept[c]] / cost[c], c))
    return spent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("raw", type=Path)
    ap.add_argument("--beta", type=float, default=0.75)
    ap.add_argument("--clusters", default="4,16,64")
    args = ap.parse_args()
    t = time.perf_counter()
    f, g = texel_factors(args.raw, args.beta)
    print(f"{len(f)} factors in {time.perf_counter() - t:.0f} s")
    sets = {"view factors": (f, np.einsum("ij,ij->i", g, g)), "light factors": (g, np.ones(len(g)))}
    clusters = [int(c) for c in args.clusters.split(",")]
    print("| factors | kept energy | global basis MB | " + " | ".join(f"{c} clusters MB" for c in clusters) + " |")
    print("|---|---|---|" + "---|" * len(clusters))
    for name, (x, weight) in sets.items():
        total = float((weight[:, None] * x**2).sum())
        for kept in KEPT:
            tail = (1 - kept) * total
            row = [global_bytes(x, weight, tail)] + [clustered_bytes(x, weight, tail, c) for c in clusters]
            print(f"| {name} | {kept} | " + " | ".join(f"{b / 1e6:.2f}" for b in row) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
