"""Per-texel non-negative matrix factorisation with the paper's SVD rank rule (paper 3.4, eq. 2-3).

A texel's apparent BRDF is the matrix A[o, c*L + i] = BTF[iv, iu, o, i, c]: views x (RGB x lights),
the three colour planes side by side. A ~ F^T G with non-negative view factors F (k, n) and RGB
light factors G (k, 3L): rho_c(o, i) = sum_j F_j(o) G_j(c*L + i). Sharing the view factors across
the channels costs no rank (a texel needs about the rank of one channel, see docs/COMPRESSION.md)
and stores a third of the factors of one factorisation per channel.

Every function works on a stack of m texels at once: A is (m, n, 3L) float32.
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.compress_settings import HALS_TOLERANCE

# Singular values below this fraction of the largest are float32 rounding of the data, not signal:
# they count as zero, so that beta = 1 gives the numerical rank (the float64 Gram route resolves
# singular values down to about 1e-8 of the largest).
RANK_EPS = 1e-6
# Oversampling and power steps of the subspace iteration that finds the top-k singular vectors.
SUBSPACE_OVERSAMPLE = 8
SUBSPACE_STEPS = 3
_TINY = 1e-30


def gram(a: np.ndarray) -> np.ndarray:
    """(m, n, L) float32 -> (m, n, n) float64 Gram matrices A A^T (views x views).

    The singular values of A are the square roots of the Gram matrix's eigenvalues. In float64 they
    come out to ~1e-8 of the largest, as exact as an SVD of the float32 data for the rank rule,
    at half the cost (docs/COMPRESSION.md: the measured options).
    """
    a64 = a.astype(np.float64)
    return np.matmul(a64, a64.transpose(0, 2, 1))


def singular_values(g: np.ndarray) -> np.ndarray:
    """(m, n, n) Gram matrices -> (m, n) singular values of A, descending."""
    lam = np.linalg.eigvalsh(g)[:, ::-1]
    return np.sqrt(np.maximum(lam, 0.0))


def rank_for_beta(sigma: np.ndarray, beta: float) -> np.ndarray:
    """Paper eq. 3: smallest k with sum(sigma[:k]) >= beta * sum(sigma). sigma (m, r) descending.

    Singular values below RANK_EPS * sigma_1 count as zero; an all-zero texel (a hole) has rank 0.
    """
    sigma = np.where(sigma >= RANK_EPS * sigma[:, :1], sigma, 0.0)
    cum = np.cumsum(sigma, axis=1)
    total = cum[:, -1:]
    k = np.sum(cum < beta * total * (1 - 1e-12), axis=1) + 1
    return np.where(total[:, 0] > 0, np.minimum(k, np.count_nonzero(sigma, axis=1)), 0)


def rank_for_error(sigma: np.ndarray, budget: np.ndarray) -> np.ndarray:
    """The error-driven rank rule: per texel, the smallest k whose SVD tail, the squared error of
    the best rank-k approximation (sum of sigma_i^2 for i > k), is at most budget. sigma (m, r)
    descending, budget (m,) squared error. Singular values below RANK_EPS * sigma_1 count as zero
    (budget 0 gives the numerical rank); an all-zero texel has rank 0."""
    sigma = np.where(sigma >= RANK_EPS * sigma[:, :1], sigma, 0.0)
    lam = sigma * sigma
    # tail[:, k] = sum over i >= k of lam[:, i]: the error of keeping the first k
    tail = np.cumsum(lam[:, ::-1], axis=1)[:, ::-1]
    tail = np.concatenate([tail, np.zeros((len(lam), 1))], axis=1)
    k = np.argmax(tail <= np.asarray(budget, np.float64)[:, None] * (1 + 1e-12), axis=1)
    return np.minimum(k, np.count_nonzero(sigma, axis=1))


def top_singular_vectors(a: np.ndarray, g: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leading k singular triplets of each A from its Gram matrix, by subspace iteration.

    Returns u (m, k, n), s (m, k), v (m, k, 3L). Approximate (they only start the NMF), deterministic.
    """
    m, n, _ = g.shape
    p = min(n, k + SUBSPACE_OVERSAMPLE)
    q = np.random.default_rng(0).standard_normal((n, p))
    q = np.broadcast_to(q, (m, n, p))
    for _ in range(SUBSPACE_STEPS):
        q, _ = np.linalg.qr(np.matmul(g, q))
    lam, w = np.linalg.eigh(np.matmul(q.transpose(0, 2, 1), np.matmul(g, q)))
    u = np.matmul(q, w[:, :, ::-1][:, :, :k]).transpose(0, 2, 1)  # (m, k, n)
    s = np.sqrt(np.maximum(lam[:, ::-1][:, :k], 0.0))
    # singular values at float32 rounding (a rank asked past the numerical one) give no direction
    live = s > RANK_EPS * s[:, :1]
    s = np.where(live, s, 0.0)
    v = np.matmul(u.astype(np.float32), a) / np.where(live, s, 1.0)[:, :, None].astype(np.float32)
    return u, s, np.where(live[:, :, None], v, 0.0).astype(np.float32)


def nndsvd(a: np.ndarray, g: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """NNDSVD initialisation (Boutsidis and Gallopoulos 2008): W (m, k, n), H (m, k, 3L), float32.

    Factor j comes from singular pair j: the positive or the negative parts of (u_j, v_j), whichever
    carries more of sigma_j. The first pair of a non-negative matrix is non-negative (Perron).
    """
    u, s, v = top_singular_vectors(a, g, k)
    u = u.astype(np.float32)
    up, un = np.maximum(u, 0), np.maximum(-u, 0)
    vp, vn = np.maximum(v, 0), np.maximum(-v, 0)
    nup, nun = np.linalg.norm(up, axis=2), np.linalg.norm(un, axis=2)
    nvp, nvn = np.linalg.norm(vp, axis=2), np.linalg.norm(vn, axis=2)
    pos = nup * nvp >= nun * nvn
    mass = np.where(pos, nup * nvp, nun * nvn)
    x = np.where(pos[:, :, None], up, un) / np.maximum(np.where(pos, nup, nun), _TINY)[:, :, None]
    y = np.where(pos[:, :, None], vp, vn) / np.maximum(np.where(pos, nvp, nvn), _TINY)[:, :, None]
    scale = np.sqrt(s * mass).astype(np.float32)[:, :, None]
    return x * scale, y * scale


def hals(
    a: np.ndarray, w: np.ndarray, h: np.ndarray, iterations: int, tol: float = HALS_TOLERANCE
) -> tuple[np.ndarray, np.ndarray]:
    """Hierarchical alternating least squares (Cichocki and Phan 2009; Gillis 2014): A ~ W^T H.

    a (m, n, 3L), w (m, k, n), h (m, k, 3L) float32, non-negative; updated rows one at a time, each
    the exact non-negative least-squares minimiser with the others fixed, so the fit never worsens.
    A texel stops after `iterations` sweeps, or once its residual falls by less than a relative
    `tol` in a sweep; each texel's result is independent of the others in the stack.
    """
    k = w.shape[1]
    w, h = w.copy(), h.copy()
    live = np.arange(len(a))
    al, wl, hl = a, w, h
    a_sq = np.einsum("mij,mij->m", a, a, dtype=np.float64)
    previous = None
    for _ in range(iterations):
        # H rows given W
        wa = np.matmul(wl, al)  # (m, k, 3L)
        ww = np.matmul(wl, wl.transpose(0, 2, 1))  # (m, k, k)
        for j in range(k):
            step = (wa[:, j] - np.matmul(ww[:, j : j + 1], hl)[:, 0]) / np.maximum(ww[:, j, j], _TINY)[:, None]
            hl[:, j] = np.maximum(hl[:, j] + step, 0)
        # W rows given H
        ha = np.matmul(hl, al.transpose(0, 2, 1))  # (m, k, n)
        hh = np.matmul(hl, hl.transpose(0, 2, 1))
        for j in range(k):
            step = (ha[:, j] - np.matmul(hh[:, j : j + 1], wl)[:, 0]) / np.maximum(hh[:, j, j], _TINY)[:, None]
            wl[:, j] = np.maximum(wl[:, j] + step, 0)
        # ||A - W^T H||^2 = ||A||^2 - 2 <W, H A^T> + <W W^T, H H^T>
        ww = np.matmul(wl, wl.transpose(0, 2, 1))
        err = (
            a_sq[live]
            - 2 * np.einsum("mkn,mkn->m", wl, ha, dtype=np.float64)
            + np.einsum("mij,mij->m", ww, hh, dtype=np.float64)
        )
        if previous is not None:
            done = previous - err <= tol * np.maximum(previous, _TINY)
            if done.any():
                w[live], h[live] = wl, hl
                keep = ~done
                live, err = live[keep], err[keep]
                if len(live) == 0:
                    break
                al, wl, hl = a[live], wl[keep], hl[keep]
        previous = err
    if len(live):
        w[live], h[live] = wl, hl
    return w, h


def normalise(w: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit-norm view factors, the scale moved into the light factors; factors sorted by the norm of
    their light factor (their weight in the BTF), largest first. Zero factors end up last, zero."""
    norm = np.linalg.norm(w, axis=2)
    w = w / np.maximum(norm, _TINY)[:, :, None]
    h = h * norm[:, :, None]
    order = np.argsort(-np.linalg.norm(h, axis=2), axis=1, kind="stable")
    return np.take_along_axis(w, order[:, :, None], 1), np.take_along_axis(h, order[:, :, None], 1)


def factor(
    a: np.ndarray, g: np.ndarray, k: int, iterations: int, tol: float = HALS_TOLERANCE
) -> tuple[np.ndarray, np.ndarray]:
    """Rank-k NMF of each texel of a stack that shares rank k: view factors F (m, k, n), unit-norm,
    and RGB light factors G (m, k, 3L), float32, non-negative, A ~ F^T G.

    At full rank (k = n views) the factorisation is exact and needs no iteration: F = I, G = A.
    """
    m, n, cols = a.shape
    if k >= n:
        w = np.broadcast_to(np.eye(n, dtype=np.float32), (m, n, n)).copy()
        return normalise(w, a.astype(np.float32, copy=True))
    w, h = nndsvd(a, g, k)
    w, h = hals(a, w, h, iterations, tol)
    return normalise(w, h)


def squared_error(a: np.ndarray, f: np.ndarray, g: np.ndarray) -> np.ndarray:
    """(m,) float64: ||A - F^T G||^2 of each texel."""
    r = a - np.matmul(f.transpose(0, 2, 1), g)
    return np.einsum("mij,mij->m", r, r, dtype=np.float64)
