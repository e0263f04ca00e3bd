"""A non-linear model of a BTF, measured: a latent code per texel and one small decoder shared by
all texels (the neural BTFs of Rainer et al. 2019 and 2020, and NeuMIP's decoder), trained on a
kept raw store on the CPU (docs/COMPRESSION.md, "A latent code per texel and a shared decoder").

    python benchmarks/study_compression_neural.py OUT.usda [--latent 32] [--width 128] [--layers 3]
                                                  [--steps 8000] [--batch 8192] [--seed 0]

OUT.usda is a bake made with --keep-raw; its whole BTF is read into memory (keep to 32x32 texels at
8x16 directions: 200 MB). The decoder is a multilayer perceptron: the texel's latent code and the
view and light directions (each with sines and cosines of three octaves of its coordinates) in,
`--layers` hidden layers of `--width` rectified units, the square root of RGB out (squared to a
value, as the Tucker transform's decoder squares its sum). The codes and the weights are fitted
together (an auto-decoder: no encoder), with Adam on the squared error of the square roots over
random (texel, view, light) samples, in numpy (its BLAS on both cores).

Prints one JSON line: the training time, the square roots' relative RMSE (on samples drawn apart
from training), the slice FLIP of the bake's report (compress/quality.py: the same pairs and
exposure), the ratio (the codes and weights in float16 against the raw float32 values), what
one value costs a renderer (a compiled single-value decode on one core), and beside them the
relative RMSE of the linear model a renderer could evaluate as cheaply: each texel's own SVD cut
to rank 8 to 64.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from usdbtf.compress.quality import slice_flip  # noqa: E402
from usdbtf.usd.bake_layer import open_btf  # noqa: E402

OCTAVES = 3  # sines and cosines of pi 2^k x, k < OCTAVES, beside each direction's coordinates
ADAM = (0.9, 0.999, 1e-8)
HELD_OUT = 200_000  # samples the RMSE is measured on


def encode_directions(dirs: np.ndarray) -> np.ndarray:
    """(D, 3 + 6 OCTAVES) float32: the coordinates and their sines and cosines."""
    features = [dirs]
    for k in range(OCTAVES):
        features += [np.sin(np.pi * 2**k * dirs), np.cos(np.pi * 2**k * dirs)]
    return np.concatenate(features, axis=1).astype(np.float32)


class Model:
    """Latent codes (T, Z) and the decoder's layers, with their Adam moments."""

    def __init__(self, texels: int, latent: int, inputs: int, width: int, layers: int, rng):
        sizes = [latent + inputs] + [width] * layers + [3]
        self.latent = latent
        self.codes = (0.1 * rng.standard_normal((texels, latent))).astype(np.float32)
        self.weights = [
            (rng.standard_normal((i, o)) * np.sqrt(2 / i)).astype(np.float32) for i, o in zip(sizes, sizes[1:])
        ]
        self.biases = [np.zeros(o, np.float32) for o in sizes[1:]]
        self.moments = [(np.zeros_like(p), np.zeros_like(p)) for p in self.parameters()]

    def parameters(self) -> list[np.ndarray]:
        return [self.codes, *self.weights, *self.biases]

    def forward(self, x: np.ndarray) -> list[np.ndarray]:
        """Every layer's output for inputs x (N, Z + inputs); the last is the square roots."""
        outputs = [x]
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            if k < len(self.weights) - 1:
                x = np.maximum(x, 0)
            outputs.append(x)
        return outputs

    def step(self, texel, inputs, target, lr: float, code_lr: float, t: int) -> float:
        """One Adam step on a batch; returns its mean squared error."""
        outputs = self.forward(np.concatenate([self.codes[texel], inputs], axis=1))
        grad = 2 * (outputs[-1] - target) / len(target)
        g_weights, g_biases = [], []
        for k in range(len(self.weights) - 1, -1, -1):
            g_weights.insert(0, outputs[k].T @ grad)
            g_biases.insert(0, grad.sum(axis=0))
            grad = grad @ self.weights[k].T
            if k > 0:
                grad *= outputs[k] > 0
        g_codes = np.zeros_like(self.codes)
        np.add.at(g_codes, texel, grad[:, : self.latent])
        b1, b2, eps = ADAM
        rates = [code_lr] + [lr] * (len(self.weights) + len(self.biases))
        for p, g, (m, v), rate in zip(self.parameters(), [g_codes, *g_weights, *g_biases], self.moments, rates):
            m *= b1
            m += (1 - b1) * g
            v *= b2
            v += (1 - b2) * g * g
            p -= rate * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)
        return float(np.mean((outputs[-1] - target) ** 2))


class Decoded:
    """The model's BTF slices in the form compress/quality.py's slice_flip reads."""

    def __init__(self, model: Model, features: np.ndarray, shape, level: float):
        self.model, self.features, self.shape, self.level = model, features, shape, level

    def images(self, pairs):
        h, w = self.shape[:2]
        for o, i in pairs:
            directions = np.concatenate([self.features[o], self.features[i]])
            x = np.concatenate([self.model.codes, np.broadcast_to(directions, (h * w, len(directions)))], axis=1)
            roots = self.model.forward(x)[-1] * self.level
            yield (roots**2).reshape(h, w, 3).astype(np.float32)


@njit(cache=True, fastmath=True)  # the sums vectorised, as a renderer would compile them
def _decode_many(codes, features, weights, biases, widest, texel, view, light, out):
    """out[n] = RGB at (texel[n], view[n], light[n]), one value at a time as a renderer would;
    widest: the most units of any layer, its inputs included."""
    a = np.empty(widest, np.float32)
    b = np.empty_like(a)
    z, f = codes.shape[1], features.shape[1]
    for n in range(len(texel)):
        a[:z] = codes[texel[n]]
        a[z : z + f] = features[view[n]]
        a[z + f : z + 2 * f] = features[light[n]]
        size = z + 2 * f
        for k in range(len(weights)):
            w, bias = weights[k], biases[k]  # w: (outputs, inputs), so that the sum reads along a row
            for j in range(w.shape[0]):
                s = bias[j]
                for i in range(size):
                    s += a[i] * w[j, i]
                b[j] = max(s, 0.0) if k < len(weights) - 1 else s
            size = w.shape[0]
            a, b = b, a
        for c in range(3):
            out[n, c] = a[c] * a[c]


def seconds_a_value(model: Model, features: np.ndarray, rng, count: int = 200_000) -> float:
    from numba.typed import List

    texel = rng.integers(0, len(model.codes), count)
    view, light = rng.integers(0, len(features), count), rng.integers(0, len(features), count)
    weights = List([np.ascontiguousarray(w.T) for w in model.weights])
    biases = List(model.biases)
    widest = max(w.shape[0] for w in model.weights)
    out = np.empty((count, 3), np.float32)
    args = (model.codes, features, weights, biases, widest)
    _decode_many(*args, texel[:10], view[:10], light[:10], out[:10])  # compiled before it is timed
    t = time.perf_counter()
    _decode_many(*args, texel, view, light, out)
    return (time.perf_counter() - t) / count


def texel_svd_errors(roots: np.ndarray, ranks=(8, 16, 32, 64)) -> dict:
    """The linear model beside it: each texel's (views, lights x RGB) matrix of square roots cut to
    rank r by its own SVD (r (views + 3 lights) numbers a texel), the relative RMSE over all
    texels at each r."""
    tails = np.zeros(len(ranks))
    for texel in roots:
        s = np.linalg.svd(texel.reshape(texel.shape[0], -1).astype(np.float64), compute_uv=False) ** 2
        tails += [s[r:].sum() for r in ranks]
    total = float(np.sum(roots.astype(np.float64) ** 2))
    return {str(r): float(np.sqrt(t / total)) for r, t in zip(ranks, tails)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("usda")
    p.add_argument("--latent", type=int, default=32)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--layers", type=int, default=3)
    p.add_argument("--steps", type=int, default=8000)
    p.add_argument("--batch", type=int, default=8192)
    p.add_argument("--lr", type=float, default=3e-3, help="the decoder's (cosine decay to 0)")
    p.add_argument("--code-lr", type=float, default=3e-2, help="the latent codes' (cosine decay to 0)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()

    btf = open_btf(a.usda)
    store = btf.raw
    h, w, n, lights, _ = store.shape
    values = store.texel_block(0, h, 0, w).reshape(h * w, n, lights, 3)
    roots = np.sqrt(np.maximum(values, 0))
    level = float(np.sqrt(np.mean(roots**2)))
    roots /= level
    features = encode_directions(np.asarray(btf.directions, np.float64))
    rng = np.random.default_rng(a.seed)
    model = Model(h * w, a.latent, 2 * features.shape[1], a.width, a.layers, rng)

    def batch(size):
        t, o, i = rng.integers(0, h * w, size), rng.integers(0, n, size), rng.integers(0, lights, size)
        return t, np.concatenate([features[o], features[i]], axis=1), roots[t, o, i]

    start = time.perf_counter()
    for s in range(a.steps):
        decay = 0.5 * (1 + np.cos(np.pi * s / a.steps))
        loss = model.step(*batch(a.batch), a.lr * decay, a.code_lr * decay, s + 1)
        if s % 1000 == 0:
            print(f"step {s}: mean squared error {loss:.5f} ({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    train_seconds = time.perf_counter() - start

    t, x, y = batch(HELD_OUT)
    fit = model.forward(np.concatenate([model.codes[t], x], axis=1))[-1]
    flips = slice_flip(store, Decoded(model, features, store.shape, level))
    stored = 2 * sum(p.size for p in model.parameters())  # float16
    print(
        json.dumps(
            {
                "bake": a.usda,
                "latent": a.latent,
                "width": a.width,
                "layers": a.layers,
                "steps": a.steps,
                "batch": a.batch,
                "train_seconds": round(train_seconds, 1),
                "relative_rmse_of_roots": float(np.sqrt(np.mean((fit - y) ** 2) / np.mean(y**2))),
                "slice_flip_mean": flips["mean"],
                "slice_flip_p95": flips["p95"],
                "ratio": values.nbytes / stored,
                "microseconds_a_value": 1e6 * seconds_a_value(model, features, rng),
                "texel_svd_relative_rmse_of_roots": texel_svd_errors(roots),
            }
        )
    )


if __name__ == "__main__":
    main()
