"""compress_store: raw store -> compressed BTF, streaming blocks of texels (paper 3.4).

1. factor: each block of texels is read from the raw store (all views x lights x RGB), each texel
   factored by NMF with the rank of eq. 3 (nmf.py); its factors go to a scratch file and into the
   second-moment matrices of the view and light factor sets (pca.py).
2. PCA: bases from the moments; the energy of every coefficient of every slot, read back from the
   scratch factors; components per slot for the target error.
3. encode: each block's factors are projected onto the bases and written into the coefficient
   maps; the block is read from the raw store again and compared with its decoded values, which
   gives the exact RMSE of the result.

Memory is bounded by the block budget (a block's raw values, its float64 Gram matrices and the
working copies of one piece per thread), whatever the resolution.
"""

from __future__ import annotations

import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..store import RawStore
from . import nmf
from .format import FILES, CompressedBTF, to_flat, write_manifest
from .pca import Moments, allocate, components_for_tail
from .settings import CompressSettings

Progress = Callable[[str, int, int], None]

# Texels per task handed to a thread (small enough to balance 2 threads over a block).
PIECE = 4
# Share of the PCA error budget that the components past the per-set cut-off may take.
TAIL_SHARE = 0.05


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


def texel_blocks(height: int, width: int, chunk: int, texels: int) -> list[tuple[int, int, int, int]]:
    """Rectangles (iv0, iv1, iu0, iu1) of at most `texels` texels, inside the raw store's chunks."""
    bw = min(chunk, width, texels)
    bh = min(chunk, height, max(1, texels // bw))
    out = []
    for r0 in range(0, height, chunk):
        for c0 in range(0, width, chunk):
            r_end, c_end = min(r0 + chunk, height), min(c0 + chunk, width)
            for iv in range(r0, r_end, bh):
                for iu in range(c0, c_end, bw):
                    out.append((iv, min(iv + bh, r_end), iu, min(iu + bw, c_end)))
    return out


def texel_matrices(block: np.ndarray) -> np.ndarray:
    """(bh, bw, views, lights, 3) -> (bh*bw, views, 3*lights) float32: [o, c*lights + i]."""
    bh, bw, n, l, _ = block.shape
    return np.ascontiguousarray(block.transpose(0, 1, 2, 4, 3)).reshape(bh * bw, n, 3 * l)


class _Scratch:
    """NMF factors of each block, one flat float32 file per block: per texel F (k, n) then G (k, 3L)."""

    def __init__(self, path: Path, n: int, cols: int):
        self.path, self.n, self.cols = path, n, cols
        path.mkdir(parents=True, exist_ok=True)

    def write(self, b: int, factors: list[tuple[np.ndarray, np.ndarray]]) -> None:
        parts = [x.ravel() for f, g in factors for x in (f, g)]
        np.concatenate(parts or [np.zeros(0, np.float32)]).astype(np.float32).tofile(self.path / f"b{b}.f32")

    def read(self, b: int, ranks: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        flat = np.fromfile(self.path / f"b{b}.f32", np.float32)
        out, pos = [], 0
        for k in ranks:
            f = flat[pos:pos + k * self.n].reshape(k, self.n)
            pos += k * self.n
            g = flat[pos:pos + k * self.cols].reshape(k, self.cols)
            pos += k * self.cols
            out.append((f, g))
        return out


def _factor_piece(a: np.ndarray, g: np.ndarray, k: int, iterations: int):
    """NMF of texels sharing rank k, with their contributions to the PCA moments (float32 products)."""
    f, h = nmf.factor(a, g, k, iterations)
    err = nmf.squared_error(a, f, h)
    fv, hv = f.reshape(-1, f.shape[2]), h.reshape(-1, h.shape[2])
    weight = np.einsum("ij,ij->i", hv, hv)
    mv = (fv * weight[:, None]).T @ fv
    ml = hv.T @ hv
    return f, h, err, mv, ml


def compress_store(raw_dir: Path, out_dir: Path, settings: CompressSettings | None = None,
                   progress: Progress | None = None) -> dict:
    """Compress the raw store in raw_dir into the (new) folder out_dir. Returns the report.

    The report: raw_bytes (float32 RGB, H*W*D*D*3*4 as the paper counts them), compressed_bytes
    (the files written), ratio (raw / compressed), rmse (over all BTF values, against the raw
    store), nmf_rmse (the factors before PCA), ranks (mean, max, histogram), components, seconds.
    """
    from threadpoolctl import threadpool_limits

    settings = settings or CompressSettings()
    progress = progress or _no_progress
    t_start = time.perf_counter()
    store = RawStore(raw_dir)
    lay = store.layout
    h, w, n, l = lay.height, lay.width, lay.views, lay.lights
    cols = 3 * l
    per_texel = n * l * 3 * 4
    blocks = texel_blocks(h, w, lay.texel_block, max(1, settings.block_bytes // per_texel))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True)
    scratch = _Scratch(out_dir / ".scratch", n, cols)
    ranks = np.zeros((h, w), np.int64)
    moments_v, moments_l = Moments(n), Moments(cols)
    nmf_sq = 0.0
    peak_block = 0
    total_steps = 2 * h * w
    done = 0
    timings = {}

    def read_block(rect):
        nonlocal peak_block
        iv0, iv1, iu0, iu1 = rect
        a = texel_matrices(store.texel_block(iv0, iv1, iu0, iu1))
        peak_block = max(peak_block, a.nbytes)
        return a

    with threadpool_limits(1), ThreadPoolExecutor(settings.threads) as pool:
        # -- 1. factor ------------------------------------------------------------------------
        t = time.perf_counter()
        for b, rect in enumerate(blocks):
            a = read_block(rect)
            m = len(a)
            pieces = [slice(s, s + PIECE) for s in range(0, m, PIECE)]
            grams = list(pool.map(lambda s: nmf.gram(a[s]), pieces))
            sigma = np.concatenate(list(pool.map(nmf.singular_values, grams)))
            g = np.concatenate(grams)
            del grams
            k = nmf.rank_for_beta(sigma, settings.beta)
            jobs = []
            for kk in np.unique(k[k > 0]):
                idx = np.flatnonzero(k == kk)
                jobs += [(idx[s:s + PIECE], int(kk)) for s in range(0, len(idx), PIECE)]
            results = list(pool.map(lambda job: _factor_piece(a[job[0]], g[job[0]], job[1], settings.iterations),
                                    jobs))
            factors = [(np.zeros((0, n), np.float32), np.zeros((0, cols), np.float32))] * m
            for (idx, _), (f, hh, err, mv, ml) in zip(jobs, results):
                for pos, t_idx in enumerate(idx):
                    factors[t_idx] = (f[pos], hh[pos])
                nmf_sq += float(err.sum())
                moments_v.matrix += mv
                moments_l.matrix += ml
            # texels of rank 0 (all zero) have no factors and no error
            scratch.write(b, factors)
            iv0, iv1, iu0, iu1 = rect
            ranks[iv0:iv1, iu0:iu1] = k.reshape(iv1 - iv0, iu1 - iu0)
            del a, g, results, factors
            done += m
            progress("compress", done, total_steps)
        timings["factor"] = time.perf_counter() - t

        # -- 2. PCA ---------------------------------------------------------------------------
        t = time.perf_counter()
        values = h * w * n * l * 3
        budget = settings.pca_error ** 2 * values
        lam_v, basis_v = moments_v.basis()
        lam_l, basis_l = moments_l.basis()
        pv = components_for_tail(lam_v, TAIL_SHARE * budget)
        pl = components_for_tail(lam_l, TAIL_SHARE * budget)
        basis_v, basis_l = basis_v[:, :pv].astype(np.float32), basis_l[:, :pl].astype(np.float32)
        slots = int(ranks.max(initial=0))
        energy_v, energy_l = np.zeros((slots, pv)), np.zeros((slots, pl))
        total_v, total_l = np.zeros(slots), np.zeros(slots)
        for b, rect in enumerate(blocks):
            iv0, iv1, iu0, iu1 = rect
            for f, g in scratch.read(b, ranks[iv0:iv1, iu0:iu1].ravel()):
                k = len(f)
                weight = np.einsum("ij,ij->i", g, g).astype(np.float64)
                energy_v[:k] += weight[:, None] * (f @ basis_v).astype(np.float64) ** 2
                energy_l[:k] += (g @ basis_l).astype(np.float64) ** 2
                total_v[:k] += weight  # view factors are unit vectors
                total_l[:k] += weight
        tail = (total_v.sum() - energy_v.sum()) + (total_l.sum() - energy_l.sum())
        counts_v, counts_l = allocate([energy_v, energy_l], max(budget - max(tail, 0.0), 0.0))
        # A slot decodes to F_j G_j: a slot with components on one side only would decode to 0.
        counts_v[(counts_v == 0) & (counts_l > 0)] = min(1, pv)
        counts_l[(counts_l == 0) & (counts_v > 0)] = min(1, pl)
        used = np.flatnonzero((counts_v > 0) & (counts_l > 0))
        slots = int(used[-1]) + 1 if len(used) else 0
        counts_v, counts_l = counts_v[:slots], counts_l[:slots]
        pv, pl = int(counts_v.max(initial=0)), int(counts_l.max(initial=0))
        basis_v, basis_l = basis_v[:, :pv], basis_l[:, :pl]
        timings["pca"] = time.perf_counter() - t

        # -- 3. encode, and the error against the raw values -----------------------------------
        t = time.perf_counter()
        coeffs_v = np.lib.format.open_memmap(out_dir / FILES["view_coeffs"], "w+", np.float32,
                                             (h, w, int(counts_v.sum())))
        coeffs_l = np.lib.format.open_memmap(out_dir / FILES["light_coeffs"], "w+", np.float32,
                                             (h, w, int(counts_l.sum())))
        mask_v = np.arange(pv)[None, :] < counts_v[:, None]  # (K, Pv)
        mask_l = np.arange(pl)[None, :] < counts_l[:, None]
        sq = 0.0
        for b, rect in enumerate(blocks):
            iv0, iv1, iu0, iu1 = rect
            m = (iv1 - iv0) * (iu1 - iu0)
            cv = np.zeros((m, slots, pv), np.float32)
            cl = np.zeros((m, slots, pl), np.float32)
            for t_idx, (f, g) in enumerate(scratch.read(b, ranks[iv0:iv1, iu0:iu1].ravel())):
                k = min(len(f), slots)
                cv[t_idx, :k] = (f[:k] @ basis_v) * mask_v[:k]
                cl[t_idx, :k] = (g[:k] @ basis_l) * mask_l[:k]
            coeffs_v[iv0:iv1, iu0:iu1] = to_flat(cv, counts_v).reshape(iv1 - iv0, iu1 - iu0, -1)
            coeffs_l[iv0:iv1, iu0:iu1] = to_flat(cl, counts_l).reshape(iv1 - iv0, iu1 - iu0, -1)
            a = read_block(rect)

            def block_error(s, a=a, cv=cv, cl=cl):
                f = np.maximum(cv[s] @ basis_v.T, 0)  # (p, K, n)
                g = np.maximum(cl[s] @ basis_l.T, 0)  # (p, K, 3L)
                return float(nmf.squared_error(a[s], f, g).sum())

            sq += sum(pool.map(block_error, [slice(s, s + PIECE) for s in range(0, m, PIECE)]))
            del a
            done += m
            progress("compress", done, total_steps)
        coeffs_v.flush()
        coeffs_l.flush()
        del coeffs_v, coeffs_l
        timings["encode"] = time.perf_counter() - t

    shutil.rmtree(out_dir / ".scratch")
    np.save(out_dir / FILES["view_basis"], basis_v)
    # light basis vectors are indexed [c * lights + i]: stored as (lights, P, RGB)
    np.save(out_dir / FILES["light_basis"], np.ascontiguousarray(basis_l.reshape(3, l, pl).transpose(1, 2, 0)))
    timings["total"] = time.perf_counter() - t_start
    raw_bytes = values * 4
    hist = np.bincount(ranks.ravel())
    report = {
        "settings": settings.to_json(),
        "raw_bytes": raw_bytes,
        "rmse": float(np.sqrt(sq / values)),
        "nmf_rmse": float(np.sqrt(max(nmf_sq, 0.0) / values)),
        "ranks": {"mean": float(ranks.mean()), "max": int(ranks.max(initial=0)),
                  "histogram": {str(k): int(c) for k, c in enumerate(hist) if c}},
        "slots": slots,
        "view_components": counts_v.tolist(),
        "light_components": counts_l.tolist(),
        "coefficients_per_texel": int(counts_v.sum() + counts_l.sum()),
        "peak_block_bytes": int(peak_block),
        "blocks": len(blocks),
        "seconds": {key: round(v, 3) for key, v in timings.items()},
    }
    write_manifest(out_dir, {"height": h, "width": w, "views": n, "lights": l, "channels": 3,
                             "view_components": counts_v.tolist(), "light_components": counts_l.tolist(),
                             "settings": settings.to_json()})
    report["compressed_bytes"] = sum(f.stat().st_size for f in out_dir.iterdir() if f.is_file())
    report["ratio"] = raw_bytes / report["compressed_bytes"]
    return report


def open_compressed(path: Path) -> CompressedBTF:
    if not Path(path).is_dir():
        raise InputError(f"no compressed BTF at {path}")
    return CompressedBTF(path)
