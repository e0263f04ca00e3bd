"""Accuracy and equal-error figures of the interreflections (issue: interreflections), as in
docs/INTERREFLECTIONS.md and docs/BENCHMARKS.md. Run on purpose:

    python benchmarks/bench_interreflections.py accuracy   # test tiles: furnace, bias vs brute force, density, Mitsuba
    python benchmarks/bench_interreflections.py equal-error  # test tile: RMSE and time against 128-path brute force
    python benchmarks/bench_interreflections.py noise        # brick, benchmark sampling at 16x16 texels:
                                                             # noise between seeds

Bakes go to a temporary folder. The test tiles and sampling are those of tests/test_interreflections.py.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_interreflections import DIRS, GI, LIGHTS, block_means, block_tile, reflected_fraction  # noqa: E402

import usdbtf  # noqa: E402
from usdbtf.core.settings import BakeSettings  # noqa: E402
from usdbtf.tools.samples import generate  # noqa: E402
from usdbtf.tools.samples.shapes import vgroove  # noqa: E402
from usdbtf.usd.tile_writer import write_tile_stage  # noqa: E402

TILES = {"groove": lambda: vgroove(90.0, kd=1.0), "block": block_tile, "lambert": lambda: block_tile(False)}
PAIRS = [(o, i) for o in range(0, len(DIRS), 11) for i in range(3, len(DIRS), 13)]


class Bakes:
    """Bakes by (tile, name), each made once."""

    def __init__(self, root: Path):
        self.root = root
        self.done = {}

    def __call__(self, tile, name, base=GI, **settings):
        if (tile, name) not in self.done:
            self.done[tile, name] = self._bake(tile, name, base, settings)
        return self.done[tile, name]

    def _bake(self, tile, name, base, settings):
        stage = self.root / f"{tile}.usda"
        if not stage.exists():
            spec = TILES[tile]() if tile in TILES else generate(tile, triangles=100_000, seed=0)
            write_tile_stage(stage, spec)
        out = self.root / f"{tile}_{name}_btf.usda"
        summary = usdbtf.bake(str(stage), out, BakeSettings(**{**base, **settings}))
        return usdbtf.open_btf(out), summary["seconds"]


def indirect_bias(direct, a, b, pairs=PAIRS):
    """Relative difference of the mean interreflected light of a against b, and the mean
    4x4-texel block difference."""
    sa = sb = err = 0.0
    for o, i in pairs:
        base = direct.raw_image(o, i)
        x, y = a.raw_image(o, i) - base, b.raw_image(o, i) - base
        sa, sb = sa + x.mean(), sb + y.mean()
        err += np.abs(block_means(x) - block_means(y)).mean()
    return {"bias": round(float(sa / sb - 1), 4), "block_error": round(float(err / len(pairs)), 4)}


def accuracy(bakes: Bakes) -> dict:
    out = {}
    direct, _ = bakes("groove", "direct", bounces=0)
    net4, _ = bakes("groove", "net4", bounces=4)
    pt4, _ = bakes("groove", "pt4", bounces=4, gi="pathtrace", links=16)
    out["furnace"] = {
        name: [round(float(reflected_fraction(b, light)[0]), 4) for light in LIGHTS]
        for name, b in (("direct", direct), ("network", net4), ("pathtrace", pt4))
    }
    for tile in ("groove", "block"):
        direct, _ = bakes(tile, "direct", bounces=0)
        paths, _ = bakes(tile, "pt3", bounces=3, gi="pathtrace", links=16)
        for points in (4096, 16384, 65536):
            net, _ = bakes(tile, f"net3_{points}", bounces=3, network_points=points)
            out[f"{tile} network {points} vs pathtrace"] = indirect_bias(direct, net, paths)
    out["lambert vs Mitsuba"] = mitsuba(bakes)
    return out


def mitsuba(bakes: Bakes) -> dict:
    try:
        import mitsuba_scene
    except ImportError:
        return {"skipped": "mitsuba is not installed"}
    spec = block_tile(glossy=False)
    direct, _ = bakes("lambert", "direct_exact", shadows="exact", bounces=0)
    ours = {
        "network": bakes("lambert", "net3_exact", shadows="exact", bounces=3)[0],
        "pathtrace": bakes("lambert", "pt3_exact", shadows="exact", bounces=3, gi="pathtrace", links=16)[0],
    }
    copies = mitsuba_scene.copies_needed(spec, DIRS.vectors) + 1
    plain = mitsuba_scene.MitsubaTile(spec, copies, integrator={"type": "direct"})
    paths = mitsuba_scene.MitsubaTile(spec, copies, integrator={"type": "path", "max_depth": 5, "rr_depth": 100})
    theirs, sums = 0.0, dict.fromkeys(ours, 0.0)
    for o, i in PAIRS:
        wi, wo = DIRS.vectors[i], DIRS.vectors[o]
        a = plain.stratum_samples(plain.scene(wi), wo, (8, 8), 2, 16, np.random.default_rng([o, i])).mean()
        b = paths.stratum_samples(paths.scene(wi), wo, (8, 8), 2, 16, np.random.default_rng([o, i])).mean()
        theirs += b - a
        for name, btf in ours.items():
            sums[name] += (btf.raw_image(o, i) - direct.raw_image(o, i)).mean()
    return {name: round(float(s / theirs - 1), 4) for name, s in sums.items()}


def equal_error(bakes: Bakes) -> dict:
    pairs = [(o, i) for o in range(0, len(DIRS), 5) for i in range(2, len(DIRS), 7)]
    ref, _ = bakes("block", "ref128", bounces=3, gi="pathtrace", links=128)
    r = np.array([ref.raw_image(o, i) for o, i in pairs])
    out = {}
    for name, extra in [
        ("pathtrace 4", dict(gi="pathtrace", links=4)),
        ("pathtrace 16", dict(gi="pathtrace", links=16)),
        ("network 16k", dict()),
        ("network 65k", dict(network_points=65536)),
    ]:
        btf, sec = bakes("block", name.replace(" ", ""), bounces=3, **extra)
        a = np.array([btf.raw_image(o, i) for o, i in pairs])
        out[name] = {
            "rmse": round(float(np.sqrt(((a - r) ** 2).mean())), 4),
            "bias": round(float((a - r).mean()), 5),
            "interreflection_seconds": round(sec["network"] + sec["indirect"], 1),
        }
    return out


def noise(bakes: Bakes) -> dict:
    base = dict(resolution=(16, 16), keep_raw=True)
    pairs = [(o, i) for o in range(0, 512, 37) for i in range(5, 512, 41)]
    images = lambda b: np.array([b.raw_image(o, i) for o, i in pairs])  # noqa: E731
    direct = [images(bakes("brick", f"direct{s}", base=base, bounces=0, seed=s)[0]) for s in (0, 1)]
    out = {}
    for name, extra in [
        ("network", {}),
        ("pathtrace 4", dict(gi="pathtrace", links=4)),
        ("pathtrace 8", dict(gi="pathtrace", links=8)),
    ]:
        runs = [bakes("brick", f"{name.replace(' ', '')}{s}", base=base, bounces=3, seed=s, **extra) for s in (0, 1)]
        ind = [images(b) - direct[s] for s, (b, _) in enumerate(runs)]
        out[name] = {
            "mean": round(float(ind[0].mean()), 5),
            "noise_rms": round(float(np.sqrt(((ind[0] - ind[1]) ** 2).mean() / 2)), 5),
            "interreflection_seconds": [round(sec["network"] + sec["indirect"], 1) for _, sec in runs],
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("accuracy", "equal-error", "noise"))
    ap.add_argument("--out", help="folder for the bakes (default: a temporary folder, removed after)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.out) as work:
        bakes = Bakes(Path(work))
        result = {"accuracy": accuracy, "equal-error": equal_error, "noise": noise}[args.what](bakes)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
