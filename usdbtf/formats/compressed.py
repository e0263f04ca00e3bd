"""The compressed BTF on disk, and its decoder.

DIR/manifest.json   {"format": "usdbtf-nmf-pca", "version": 4, shape, per-slot component counts,
                     the value encoding, the compression settings}
DIR/view_basis.npy  (D_views, Pv) float16: view basis functions, one column per component
DIR/light_basis.npy (D_lights, Pl, 3) float16: RGB light basis functions
                     (both float32 when compressed without an error budget; readers take either)
DIR/view_coeffs.npy (H, W, Nv) float16: per-texel coefficient maps of the view factors
DIR/light_coeffs.npy (H, W, Nl) float16: per-texel coefficient maps of the light factors
                     (float32 when compressed without an error budget, or when a light factor's
                     norm nears float16's range; version 1 wrote float32 always, and reads the same)

A texel has K factor slots. Slot j keeps the first view_components[j] view components and the first
light_components[j] light components; its coefficients are channels off_j .. off_j + P_j - 1 of the
maps (slots one after another). Decoding, for texel t, view o, light i, channel c:

    F_j(o)    = max(0, sum_p view_coeffs[t, off_j + p] * view_basis[o, p])
    G_j(c, i) = max(0, sum_p light_coeffs[t, off_j + p] * light_basis[i, p, c])
    S[t, o, i, c]   = sum_j F_j(o) * G_j(c, i)
    BTF[t, o, i, c] = S            (encoding "linear")
                      S^2          (encoding "sqrt": the factors approximate the BTF's square root)

Encoding "tucker-sqrt" (version 4; the default) has no view coefficients (view_components all 0,
view_coeffs (H, W, 0)); slot j's view factor is the view basis's column j, and nothing is clamped:

    F_j(o) = view_basis[o, j],  G_j(c, i) = sum_p light_coeffs[t, off_j + p] * light_basis[i, p, c]
    BTF = (sum_j F_j(o) * G_j(c, i))^2

The square root spreads a fixed error the way the eye sees it (sRGB is close to a square-root
curve): a shadow at 0 decodes to e^2 instead of e (docs/COMPRESSION.md). Version 2 and older
are "linear".

Reconstructed factors of "linear" and "sqrt" are clamped at zero (PCA truncation can dip below),
so every decoded factor is non-negative and could drive importance sampling. A slot past a texel's NMF rank has zero
coefficients and decodes to nothing.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from numba import njit, prange

from usdbtf.errors import InputError
from usdbtf.formats.store import release_pages

FORMAT_NAME = "usdbtf-nmf-pca"
FORMAT_VERSION = 4
# Versions this decoder reads: 1 differs only in its float32 coefficient maps, 1 and 2 in having no
# "encoding" (they are "linear"), 3 in having no "tucker-sqrt".
READS_VERSIONS = (1, 2, 3, 4)
# How the factors are formed and their sum S becomes a BTF value: "linear" (S), "sqrt" (S^2), both
# with clamped factors from coefficients; "tucker-sqrt" (S^2): slot j's view factor is column j of
# the view basis itself, and no factor is clamped (the square keeps every value non-negative).
ENCODINGS = ("linear", "sqrt", "tucker-sqrt")
SQUARED = ("sqrt", "tucker-sqrt")
TUCKER = "tucker-sqrt"
MANIFEST = "manifest.json"
FILES = {
    "view_basis": "view_basis.npy",
    "light_basis": "light_basis.npy",
    "view_coeffs": "view_coeffs.npy",
    "light_coeffs": "light_coeffs.npy",
}
# Points decoded at once by eval: bounds the gathered coefficients to some tens of MB.
EVAL_CHUNK_FLOATS = 8 * 2**20
# Texels decoded at once by CompressedBTF.images.
IMAGE_TEXELS = 256


def offsets(counts: np.ndarray) -> np.ndarray:
    """(K,) component counts -> (K + 1,) start of each slot's coefficients in a map."""
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def to_dense(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(..., N) slot-after-slot coefficients -> (..., K, max P) zero-padded."""
    off = offsets(counts)
    out = np.zeros(flat.shape[:-1] + (len(counts), int(max(counts, default=0))), np.float32)
    for j, p in enumerate(counts):
        out[..., j, :p] = flat[..., off[j] : off[j] + p]
    return out


def to_flat(dense: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Inverse of to_dense: (..., K, >= max P) -> (..., N)."""
    empty = np.zeros(dense.shape[:-2] + (0,), dense.dtype)  # also when there are no slots (K = 0)
    return np.concatenate([dense[..., j, :p] for j, p in enumerate(counts)] + [empty], axis=-1)


def write_manifest(path: Path, meta: dict) -> None:
    tmp = Path(path) / f"{MANIFEST}.tmp"
    tmp.write_text(json.dumps({"format": FORMAT_NAME, "version": FORMAT_VERSION, **meta}, indent=1))
    os.replace(tmp, Path(path) / MANIFEST)


def read_manifest(path: Path) -> dict:
    try:
        meta = json.loads((Path(path) / MANIFEST).read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the compressed BTF {path}: {exc}") from None
    if meta.get("format") != FORMAT_NAME or meta.get("version") not in READS_VERSIONS:
        raise InputError(
            f"{path}: unsupported compressed BTF format {meta.get('format')} v{meta.get('version')} "
            f"(this usdbtf reads {FORMAT_NAME} v{', v'.join(map(str, READS_VERSIONS))})"
        )
    if meta.setdefault("encoding", "linear") not in ENCODINGS:
        raise InputError(
            f"{path}: unknown value encoding {meta['encoding']!r} (this usdbtf reads {', '.join(ENCODINGS)})"
        )
    return meta


def encode_values(btf: np.ndarray, encoding: str) -> np.ndarray:
    """BTF values -> what the factors approximate (the inverse of decode_values; a new array)."""
    if encoding not in SQUARED:
        return np.array(btf, np.float32)
    # in place on one new array: numpy's chained temporaries ran 3-5x slower on blocks this size
    out = np.maximum(btf, 0)
    return np.sqrt(out, out=out)


def texel_matrices(block: np.ndarray) -> np.ndarray:
    """(bh, bw, views, lights, 3) -> (bh*bw, views, 3*lights) float32: [o, c*lights + i]."""
    bh, bw, n, l, _ = block.shape
    return np.ascontiguousarray(block.transpose(0, 1, 2, 4, 3)).reshape(bh * bw, n, 3 * l)


def read_texel_matrices(store, rect, encoding: str, gains=None) -> np.ndarray:
    """texel_matrices of the values compressed (encode_values) of the raw store's block rect =
    (iv0, iv1, iu0, iu1), times gains = (per texel of the block (m,), per view (n,), per column
    (3L,)) where given: one compiled pass from the chunks' memory maps, the same values as
    texel_matrices(encode_values(texel_block)) scaled (the gains are powers of two, so any order
    of the products is exact)."""
    iv0, iv1, iu0, iu1 = rect
    lay = store.layout
    bw, m, n, l = iu1 - iu0, (iv1 - iv0) * (iu1 - iu0), lay.views, lay.lights
    texel_gain, view_gain, col_gain = (
        gains if gains is not None else (np.ones(m, np.float32), np.ones(n, np.float32), np.ones(3 * l, np.float32))
    )
    out = np.empty((m, n, 3 * l), np.float32)
    for part, (r, c), views in store.chunk_parts(iv0, iv1, iu0, iu1):
        values = part.astype(np.float32) if part.dtype == np.float16 else np.asarray(part)  # numba has no float16
        _fill_texel_matrices(values, out, r, c, bw, views.start, texel_gain, view_gain, col_gain, encoding in SQUARED)
    return out


@njit(parallel=True, cache=True, nogil=True)
def _fill_texel_matrices(values, out, r, c, bw, v0, texel_gain, view_gain, col_gain, square_root):
    """One chunk piece (rows, columns, views, L, 3) into out[(r + row) * bw + c + column, v0 + view,
    channel * L + light], its square root where asked, times the texel's, view's and column's gains."""
    rows, cols, nv, l, _ = values.shape
    for k in prange(rows * cols):
        row = k // cols
        col = k - row * cols
        t = (r + row) * bw + c + col
        for o in range(nv):
            g = texel_gain[t] * view_gain[v0 + o]
            for i in range(l):
                for ch in range(3):
                    x = values[row, col, o, i, ch]
                    if square_root:
                        x = np.sqrt(x) if x > 0 else np.float32(0.0)
                    out[t, v0 + o, ch * l + i] = x * g * col_gain[ch * l + i]


def decode_values(s: np.ndarray, encoding: str) -> np.ndarray:
    """The factors' sum S -> BTF values (in place for "sqrt")."""
    return np.square(s, out=s) if encoding in SQUARED else s


def basis_widths(view_counts, light_counts, encoding: str) -> tuple[int, int]:
    """Columns of the view and light bases: the most components a slot keeps; for "tucker-sqrt"
    the view basis has a column per slot (slot j's view factor)."""
    pv = len(light_counts) if encoding == TUCKER else int(max(view_counts, default=0))
    return pv, int(max(light_counts, default=0))


def check_shapes(meta: dict, arrays: dict[str, np.ndarray], where: str) -> None:
    """InputError unless the arrays' shapes agree with the manifest's size and component counts."""
    view_counts, light_counts = meta["view_components"], meta["light_components"]
    if len(view_counts) != len(light_counts):
        raise InputError(f"{where}: {len(view_counts)} view slots but {len(light_counts)} light slots")
    h, w = meta["height"], meta["width"]
    pv, pl = basis_widths(view_counts, light_counts, meta.get("encoding", "linear"))
    if meta.get("encoding") == TUCKER and any(view_counts):
        raise InputError(f"{where}: a tucker-sqrt BTF has no view coefficients, but view_components are {view_counts}")
    expect = {
        "view_coeffs": (h, w, int(sum(view_counts))),
        "light_coeffs": (h, w, int(sum(light_counts))),
        "view_basis": (meta["views"], pv),
        "light_basis": (meta["lights"], pl, 3),
    }
    for key, shape in expect.items():
        if arrays[key].shape != shape:
            raise InputError(f"{where}: {key} has shape {arrays[key].shape}, expected {shape}")


def load_arrays(path: Path, mmap: bool = False) -> tuple[dict, dict[str, np.ndarray]]:
    """The compressor's output folder as (manifest, {FILES key: array as stored}), shapes checked;
    mmap: the arrays memory-mapped, read-only (a paper-size BTF's maps are gigabytes)."""
    path = Path(path)
    meta = read_manifest(path)
    arrays = {}
    for key, name in FILES.items():
        try:
            arrays[key] = np.load(path / name, mmap_mode="r" if mmap else None)
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: cannot read {name}: {exc}") from None
    check_shapes(meta, arrays, str(path))
    return meta, arrays


class CompressedBTF:
    """Decoder of a compressed BTF. Values are float32 reflectance factors, linear RGB.

    meta: height, width, views, lights, view_components, light_components and encoding (the
    manifest's keys; a missing encoding is "linear");
    arrays: the FILES keys. CompressedBTF.load reads the compressor's folder; a published bake's
    textures give the same arrays (usdbtf.formats.textures.read_compressed).
    """

    def __init__(self, meta: dict, arrays: dict[str, np.ndarray], where: str = "compressed BTF"):
        self.meta = meta
        self.encoding = meta.get("encoding", "linear")
        if self.encoding not in ENCODINGS:
            raise InputError(f"{where}: unknown value encoding {self.encoding!r}")
        self.view_counts = np.asarray(meta["view_components"], np.int64)
        self.light_counts = np.asarray(meta["light_components"], np.int64)
        self.view_basis = np.asarray(arrays["view_basis"], np.float32)  # (Dv, Pv)
        self.light_basis = np.asarray(arrays["light_basis"], np.float32)  # (Dl, Pl, 3)
        check_shapes(meta, arrays, where)
        self._flat = {"view": arrays["view_coeffs"], "light": arrays["light_coeffs"]}  # (H, W, N) as stored
        self._dense: dict[str, np.ndarray] = {}

    # Zero-padded (H, W, K, P) coefficients: one matrix product decodes every slot at once. Made
    # when first asked for (at the paper's size a Tucker BTF's are gigabytes; images do without).
    @property
    def view_coeffs(self) -> np.ndarray:
        return self._dense_coeffs("view", self.view_counts)

    @property
    def light_coeffs(self) -> np.ndarray:
        return self._dense_coeffs("light", self.light_counts)

    def flat_coeffs(self, side: str) -> np.ndarray:
        """(H, W, N) coefficient maps of side "view" or "light" as stored: slot j's at offsets(counts)[j]
        onward, without the dense form's padding."""
        return self._flat[side]

    def _dense_coeffs(self, side: str, counts: np.ndarray) -> np.ndarray:
        if side not in self._dense:
            self._dense[side] = to_dense(self._flat[side], counts)
        return self._dense[side]

    @classmethod
    def load(cls, path: Path, mmap: bool = False) -> "CompressedBTF":
        """Open the compressor's output folder (manifest.json and .npy arrays; mmap: memory-mapped)."""
        meta, arrays = load_arrays(path, mmap)
        return cls(meta, arrays, str(path))

    @property
    def shape(self) -> tuple[int, ...]:
        m = self.meta
        return m["height"], m["width"], m["views"], m["lights"], 3

    def _factors(self, x: np.ndarray) -> np.ndarray:
        """Reconstructed factors as the encoding uses them: clamped at zero but for "tucker-sqrt"."""
        return x if self.encoding == TUCKER else np.maximum(x, 0)

    def view_factors(self, o: int) -> np.ndarray:
        """(H, W, K) float32: every texel's view factors at view direction o."""
        if self.encoding == TUCKER:
            return np.broadcast_to(self.view_basis[o], self.light_coeffs.shape[:3])
        return np.maximum(self.view_coeffs @ self.view_basis[o], 0)

    def light_factors(self, i: int) -> np.ndarray:
        """(H, W, K, 3) float32: every texel's RGB light factors at light direction i."""
        return self._factors(self.light_coeffs @ self.light_basis[i])

    def image(self, o: int, i: int) -> np.ndarray:
        """(H, W, 3) float32 decoded BTF image of view o and light i."""
        if self.encoding == TUCKER:
            return self.images([(o, i)])[0]
        return decode_values(np.einsum("hwk,hwkc->hwc", self.view_factors(o), self.light_factors(i)), self.encoding)

    def images(self, pairs) -> list[np.ndarray]:
        """image(o, i) of every (view, light) pair. For "tucker-sqrt" a value is linear in the
        stored coefficients before the square, S[t, c] = sum_n L[t, n] M[n, c] with M[n, c] = Bv[o, j]
        Bl[i, p, c] for channel n = off_j + p: so all pairs come from one pass over the maps, a
        block of texels at a time, without their zero-padded copy."""
        pairs = [(int(o), int(i)) for o, i in pairs]
        if self.encoding != TUCKER:
            return [self.image(o, i) for o, i in pairs]
        h, w = self.meta["height"], self.meta["width"]
        slot = np.repeat(np.arange(len(self.light_counts)), self.light_counts)
        comp = np.concatenate([np.arange(c) for c in self.light_counts] + [np.zeros(0, np.int64)])
        m = np.stack([self.view_basis[o, slot][:, None] * self.light_basis[i, comp, :] for o, i in pairs], axis=1)
        m = m.reshape(len(slot), 3 * len(pairs))  # (N, pairs x 3)
        flat = self._flat["light"].reshape(h * w, len(slot))
        s = np.empty((h * w, m.shape[1]), np.float32)
        for t in range(0, h * w, IMAGE_TEXELS):
            s[t : t + IMAGE_TEXELS] = np.asarray(flat[t : t + IMAGE_TEXELS], np.float32) @ m
            release_pages(flat)
        s = decode_values(s, self.encoding).reshape(h, w, len(pairs), 3)
        return [np.ascontiguousarray(s[:, :, k]) for k in range(len(pairs))]

    def texel_block(self, iv0: int, iv1: int, iu0: int, iu1: int) -> np.ndarray:
        """(iv1 - iv0, iu1 - iu0, views, lights, 3) float32: the decoded BTF of a block of texels at
        every view and light, laid out like RawStore.texel_block (so the two compare directly)."""
        if self.encoding == TUCKER:
            return self._tucker_block(iv0, iv1, iu0, iu1)
        g = self._factors(np.einsum("hwkp,ipc->hwkic", self.light_coeffs[iv0:iv1, iu0:iu1], self.light_basis))
        f = np.maximum(self.view_coeffs[iv0:iv1, iu0:iu1] @ self.view_basis.T, 0)  # (bh, bw, K, views)
        return decode_values(np.einsum("hwko,hwkic->hwoic", f, g), self.encoding)

    def _tucker_block(self, iv0: int, iv1: int, iu0: int, iu1: int) -> np.ndarray:
        """texel_block for "tucker-sqrt" from the stored coefficients, as matrix products: per slot j,
        G_j = L_j (texels x P_j) @ the light basis' first P_j components (P_j x lights * 3), then
        S = view basis (views x K) @ G per texel. No zero-padded copy of the maps (gigabytes at the
        paper's size) and no einsum loops (a paper-size texel row: about a second)."""
        h, w = iv1 - iv0, iu1 - iu0
        views, lights = self.meta["views"], self.meta["lights"]
        flat = np.asarray(self._flat["light"][iv0:iv1, iu0:iu1], np.float32).reshape(h * w, -1)
        if "light_rows" not in self._dense:  # (P, lights * 3): component p's values at every (light, channel)
            self._dense["light_rows"] = np.ascontiguousarray(
                self.light_basis.transpose(1, 0, 2).reshape(-1, lights * 3)
            )
        rows = self._dense["light_rows"]
        g = np.zeros((h * w, len(self.light_counts), lights * 3), np.float32)
        for j, (start, count) in enumerate(zip(offsets(self.light_counts)[:-1], self.light_counts)):
            if count:
                g[:, j] = flat[:, start : start + count] @ rows[:count]
        s = np.matmul(self.view_basis[:, : len(self.light_counts)], g)  # (texels, views, lights * 3)
        return decode_values(s, self.encoding).reshape(h, w, views, lights, 3)

    def interpolate(
        self,
        iv: np.ndarray,
        iu: np.ndarray,
        wt: np.ndarray,
        oi: np.ndarray,
        ow: np.ndarray,
        ii: np.ndarray,
        iw: np.ndarray,
    ) -> np.ndarray:
        """(N, 3) float64: sum over texels t, views a and lights b of wt * ow * iw * BTF[t, o_a, i_b].

        iv, iu, wt : (N, T) texel indices and weights; oi, ow / ii, iw : (N, A) direction indices and
        weights: the decoded values at the neighbouring grid points, blended.
        """
        if self.encoding == TUCKER:
            return self._tucker_interpolate(iv, iu, wt, oi, ow, ii, iw)
        n, t = iv.shape
        k = self.light_coeffs.shape[2]
        a, b = oi.shape[1], ii.shape[1]
        per_point = t * (k * (self.view_coeffs.shape[3] + self.light_coeffs.shape[3]) + k * (a + 3 * b) + 3 * a * b)
        step = max(1, EVAL_CHUNK_FLOATS // max(per_point, 1))
        out = np.empty((n, 3))
        for s in range(0, n, step):
            sl = slice(s, s + step)
            cl = self.light_coeffs[iv[sl], iu[sl]]  # (n, T, K, Pl)
            cv = self.view_coeffs[iv[sl], iu[sl]]  # (n, T, K, Pv)
            f = np.maximum(np.einsum("ntkp,nap->ntak", cv, self.view_basis[oi[sl]]), 0)
            g = self._factors(np.einsum("ntkp,nbpc->ntbkc", cl, self.light_basis[ii[sl]]))
            values = decode_values(
                np.einsum("ntak,ntbkc->ntabc", f.astype(np.float64), g.astype(np.float64)), self.encoding
            )
            out[sl] = np.einsum("nt,na,nb,ntabc->nc", wt[sl], ow[sl], iw[sl], values)
        return out

    def _tucker_interpolate(self, iv, iu, wt, oi, ow, ii, iw) -> np.ndarray:
        """interpolate for "tucker-sqrt", compiled, from the stored coefficients: no zero-padded
        copy of the maps (5 GB at the paper's size) and per (texel, light) one pass over the texel's
        coefficients, whatever the views blended."""
        out = np.empty((len(iv), 3))
        flat = np.asarray(self._flat["light"])  # a memory map stays one: the kernel reads the rows it needs
        if flat.dtype != np.float32 or not flat.flags.c_contiguous:
            flat = np.ascontiguousarray(flat, np.float32)
        _tucker_values(
            flat.reshape(-1, flat.shape[-1]),
            offsets(self.light_counts),
            self.view_basis,
            self.light_basis,
            np.asarray(iv, np.int64) * self.meta["width"] + np.asarray(iu, np.int64),
            np.asarray(wt, np.float64),
            np.asarray(oi, np.int64),
            np.asarray(ow, np.float64),
            np.asarray(ii, np.int64),
            np.asarray(iw, np.float64),
            out,
        )
        return out


@njit(parallel=True, cache=True, nogil=True)
def _tucker_values(flat, off, view_basis, light_basis, texel, wt, oi, ow, ii, iw, out):
    """out[q] = sum over texels t, views a, lights b of wt ow iw (sum_j Bv[o_a, j] G_j)^2, with
    G_j[c] = sum_p L[t, off_j + p] Bl[i_b, p, c]: slot j's light factor at light i_b (RGB)."""
    slots = len(off) - 1
    for q in prange(texel.shape[0]):
        g = np.empty((slots, 3))
        acc = np.zeros(3)
        for t in range(texel.shape[1]):
            if wt[q, t] == 0.0:
                continue
            row = flat[texel[q, t]]
            for b in range(ii.shape[1]):
                if iw[q, b] == 0.0:
                    continue
                basis = light_basis[ii[q, b]]
                for j in range(slots):
                    s0 = s1 = s2 = 0.0
                    for p in range(off[j + 1] - off[j]):
                        x = np.float64(row[off[j] + p])
                        s0 += x * basis[p, 0]
                        s1 += x * basis[p, 1]
                        s2 += x * basis[p, 2]
                    g[j, 0], g[j, 1], g[j, 2] = s0, s1, s2
                for a in range(oi.shape[1]):
                    if ow[q, a] == 0.0:
                        continue
                    views = view_basis[oi[q, a]]
                    v0 = v1 = v2 = 0.0
                    for j in range(slots):
                        x = np.float64(views[j])
                        v0 += x * g[j, 0]
                        v1 += x * g[j, 1]
                        v2 += x * g[j, 2]
                    w = wt[q, t] * ow[q, a] * iw[q, b]
                    acc[0] += w * v0 * v0
                    acc[1] += w * v1 * v1
                    acc[2] += w * v2 * v2
        out[q, 0], out[q, 1], out[q, 2] = acc[0], acc[1], acc[2]
