"""Direction sets shared by views and lights (docs/DESIGN.md section 3) and interpolation between them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdbtf.errors import UsageError

# Directions closer than this to the horizon (z component) are rejected: a BTF has no
# meaning for rays parallel to the reference plane.
MIN_DIRECTION_Z = 1e-4


@dataclass(frozen=True)
class DirectionSet:
    """Unit vectors in the upper hemisphere of the tile frame.

    vectors : (D, 3) float64
    grid : (n_theta, n_phi) when the set is the paper's regular grid (index d = k*n_phi + j),
        else None.
    """

    vectors: np.ndarray
    grid: tuple[int, int] | None = None

    def __len__(self) -> int:
        return len(self.vectors)

    def describe(self) -> str:
        if self.grid is not None:
            return f"{self.grid[0]}x{self.grid[1]}"
        return f"{len(self)} directions"

    def interpolation(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices and weights of the set's directions that interpolate direction(s) w.

        w : (N, 3) unit vectors. Returns (indices (N, 4) int64, weights (N, 4) float64) with
        weights summing to 1. On the grid: bilinear in (theta, phi), phi periodic, theta
        clamped to the last ring; inside the first ring (theta below its polar angle) blended
        toward the pole, valued as the mean of the two phi neighbours and the two opposite them,
        so the weights are continuous through the pole. Otherwise: the 3 nearest directions weighted by
        the inverse of their angular distance (an exact hit gets all the weight), padded
        with a zero-weight fourth entry.
        """
        w = np.asarray(w, dtype=np.float64).reshape(-1, 3)
        if self.grid is not None:
            return _grid_weights(w, *self.grid)
        return _nearest_weights(self.vectors, w)


def grid_directions(n_theta: int, n_phi: int) -> DirectionSet:
    """The paper's grid: theta_k = (k + 1/2) * 90deg / n_theta, phi_j = j * 360deg / n_phi."""
    if n_theta < 1 or n_phi < 1:
        raise UsageError(f"direction grid must be at least 1x1, got {n_theta}x{n_phi}")
    theta = (np.arange(n_theta) + 0.5) * (0.5 * np.pi / n_theta)
    phi = np.arange(n_phi) * (2 * np.pi / n_phi)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    vectors = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    return DirectionSet(vectors.reshape(-1, 3), grid=(n_theta, n_phi))


def cell_strata(directions: DirectionSet, per_axis: int) -> np.ndarray:
    """(D, per_axis^2, 3) the centres of per_axis x per_axis strata of equal solid angle over each
    grid direction's cell (theta in [k, k + 1] x 90deg / Ntheta, phi in [j - 1/2, j + 1/2] x
    360deg / Nphi; strata uniform in cos theta and phi), row-major in (theta, phi). Off the grid,
    or with one stratum, each direction is its only stratum: explicit lists have no cells."""
    v = directions.vectors
    if directions.grid is None or per_axis == 1:
        return np.repeat(v[:, None, :], per_axis * per_axis, axis=1)
    n_theta, n_phi = directions.grid
    edges = np.cos(np.arange(n_theta + 1) * (0.5 * np.pi / n_theta))
    u = (np.arange(per_axis) + 0.5) / per_axis
    cos_t = edges[:-1, None] - u[None, :] * (edges[:-1] - edges[1:])[:, None]  # (n_theta, m)
    phi = (np.arange(n_phi)[:, None] - 0.5 + u[None, :]) * (2 * np.pi / n_phi)  # (n_phi, m)
    sin_t = np.sqrt(1.0 - cos_t**2)
    shape = (n_theta, n_phi, per_axis, per_axis)
    ct = np.broadcast_to(cos_t[:, None, :, None], shape)
    st = np.broadcast_to(sin_t[:, None, :, None], shape)
    ph = np.broadcast_to(phi[None, :, None, :], shape)
    out = np.stack([st * np.cos(ph), st * np.sin(ph), ct], axis=-1)
    return out.reshape(n_theta * n_phi, per_axis * per_axis, 3)


def explicit_directions(vectors) -> DirectionSet:
    """An arbitrary set of upper-hemisphere unit vectors (normalised here)."""
    v = np.asarray(vectors, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise UsageError("a direction list must be a non-empty (D, 3) array")
    norm = np.linalg.norm(v, axis=1)
    if not np.all(np.isfinite(v)) or np.any(norm == 0):
        raise UsageError("direction vectors must be finite and non-zero")
    v = v / norm[:, None]
    if np.any(v[:, 2] < MIN_DIRECTION_Z):
        raise UsageError("every direction must point into the upper hemisphere (z > 0)")
    return DirectionSet(v, grid=None)


def parse_directions(text: str) -> DirectionSet:
    """Parse a `--directions` value: 'NTxNP' (grid) or a path to a text file of x y z rows."""
    parts = text.lower().split("x")
    if len(parts) == 2 and all(p.strip().isdigit() for p in parts):
        n_theta, n_phi = (int(p) for p in parts)
        if n_theta < 1 or n_phi < 1:
            raise UsageError(f"--directions must be positive, got {text!r}")
        return grid_directions(n_theta, n_phi)
    try:
        rows = np.loadtxt(text, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise UsageError(
            f"--directions: expected NTHETAxNPHI or a file of 'x y z' rows, got {text!r} ({exc})"
        ) from None
    return explicit_directions(rows)


def _grid_weights(w: np.ndarray, n_theta: int, n_phi: int):
    theta = np.arccos(np.clip(w[:, 2], -1.0, 1.0))
    phi = np.mod(np.arctan2(w[:, 1], w[:, 0]), 2 * np.pi)
    ft = np.clip(theta / (0.5 * np.pi / n_theta) - 0.5, 0.0, n_theta - 1)
    fp = phi / (2 * np.pi / n_phi)
    k0 = np.minimum(np.floor(ft).astype(np.int64), max(n_theta - 2, 0))
    k1 = np.minimum(k0 + 1, n_theta - 1)
    at = ft - k0
    j0 = np.floor(fp).astype(np.int64)
    ap = fp - j0
    j0 %= n_phi
    j1 = (j0 + 1) % n_phi
    idx = np.stack([k0 * n_phi + j0, k0 * n_phi + j1, k1 * n_phi + j0, k1 * n_phi + j1], axis=1)
    wts = np.stack([(1 - at) * (1 - ap), (1 - at) * ap, at * (1 - ap), at * ap], axis=1)
    # Inside the first ring: toward the pole, whose value is the mean of the two phi neighbours
    # and the two opposite them (so that the weights are continuous through the pole).
    cap = np.nonzero(theta < 0.25 * np.pi / n_theta)[0]
    if len(cap):
        a = theta[cap] / (0.25 * np.pi / n_theta)
        opposite = n_phi // 2
        j0c, j1c, apc = j0[cap], j1[cap], ap[cap]
        idx[cap] = np.stack([j0c, j1c, (j0c + opposite) % n_phi, (j1c + opposite) % n_phi], axis=1)
        near, far = 0.5 * (1 + a), 0.5 * (1 - a)
        wts[cap] = np.stack([(1 - apc) * near, apc * near, (1 - apc) * far, apc * far], axis=1)
    return idx, wts


def _nearest_weights(vectors: np.ndarray, w: np.ndarray):
    cos = np.clip(w @ vectors.T, -1.0, 1.0)
    k = min(3, len(vectors))
    nearest = np.argsort(-cos, axis=1)[:, :k]
    ang = np.arccos(np.take_along_axis(cos, nearest, axis=1))
    inv = 1.0 / np.maximum(ang, 1e-9)
    wts = inv / inv.sum(axis=1, keepdims=True)
    idx = np.zeros((len(w), 4), dtype=np.int64)
    out = np.zeros((len(w), 4))
    idx[:, :k] = nearest
    out[:, :k] = wts
    return idx, out
