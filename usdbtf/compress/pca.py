"""PCA across texels of the NMF factors (paper 3.4): one basis for all view factors, one for all
RGB light factors, and how many components each factor slot keeps for a target error.

Uncentred PCA (the eigenvectors of the factors' second-moment matrix; the first component plays
the mean's part), so that a factor whose coefficients are all dropped decodes to zero, not to a
mean. The view factors are unit vectors and their light factors carry the scale, so an error e in
view factor F_j costs ||G_j|| e in the BTF while an error in G_j costs it unscaled: the view-factor
moments are weighted by ||G_j||^2, and every coefficient's squared value (times that weight) is
what dropping it adds to the BTF's squared error, to first order (the factors of a texel are not
orthogonal, and decoding clamps reconstructed factors at zero). Because it is only first order, the
NMF-PCA (nmf_pca.py) searches the budget handed to `allocate` until the exactly measured PCA error
fits what the total target max_rmse leaves after the NMF.
"""

from __future__ import annotations

import heapq

import numpy as np


class Moments:
    """Second-moment matrix of a set of vectors, accumulated block by block (float64)."""

    def __init__(self, dim: int):
        self.matrix = np.zeros((dim, dim))

    def add(self, x: np.ndarray, weight: np.ndarray | None = None) -> None:
        """x (N, dim); weight (N,) or None."""
        x = np.asarray(x, np.float64)
        xw = x if weight is None else x * weight[:, None]
        self.matrix += xw.T @ x

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """(eigenvalues (dim,), eigenvectors (dim, dim) as columns), largest first."""
        lam, vec = np.linalg.eigh(self.matrix)
        return np.maximum(lam[::-1], 0.0), vec[:, ::-1]


def components_for_tail(eigenvalues: np.ndarray, tail: float) -> int:
    """Smallest P whose discarded eigenvalues (p >= P) sum to at most `tail`."""
    discarded = np.concatenate([np.cumsum(eigenvalues[::-1])[::-1], [0.0]])
    return int(np.argmax(discarded <= tail))


def allocate(energy: list[np.ndarray], budget: float) -> list[np.ndarray]:
    """How many leading coefficients each factor slot keeps.

    energy : per factor set, (slots, P) float64: squared error that coefficient p of slot j adds to
        the BTF (summed over texels) if dropped.
    budget : squared error that all dropped coefficients together may add.
    Returns per set (slots,) int counts. Greedy: keep the coefficient of largest energy among the
    next ones of every slot until what is left fits the budget (each slot keeps a prefix, so its
    coefficient maps are a contiguous range of the basis).
    """
    counts = [np.zeros(len(e), np.int64) for e in energy]
    left = float(sum(e.sum() for e in energy))
    heap = [(-e[j, 0], s, j) for s, e in enumerate(energy) for j in range(len(e)) if e.shape[1] > 0]
    heapq.heapify(heap)
    while heap and left > budget:
        gain, s, j = heapq.heappop(heap)
        left += gain
        counts[s][j] += 1
        p = counts[s][j]
        if p < energy[s].shape[1]:
            heapq.heappush(heap, (-energy[s][j, p], s, j))
    return counts
