"""Compress a kept raw store with the compressor's constants or settings changed, and say where
its slice FLIP comes from: the measurements behind docs/COMPRESSION.md's choices.

    python benchmarks/study_compression_variants.py RAW_DIR [--settings '{"max_relative_rmse": 0.01}']
                                                    [--set nmf_pca.FULL_RANK_SHARE=1.0 ...] [--where]

RAW_DIR is a bake's raw store (OUT.btf/raw of a bake made with --keep-raw, for example the study
bakes of benchmarks/study_compression_quality.py --out DIR). --settings: CompressSettings fields as
JSON; --set: constants of usdbtf.compress modules patched for this run (MODULE.NAME; a bare NAME
is nmf_pca's). The result is published as textures (in a temporary folder) so the ratio is the one
on disk. Prints one JSON line; with --where, then one line per sampled slice: its FLIP, and the
mean raw and decoded values where FLIP is over 0.1.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("raw", type=Path)
    parser.add_argument("--settings", default="{}", help="CompressSettings fields, as JSON")
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="MODULE.NAME=VALUE",
        help="constants of a usdbtf.compress module to patch (tucker.STEP_SAMPLE=64)",
    )
    parser.add_argument("--where", action="store_true", help="per sampled slice: where its FLIP comes from")
    args = parser.parse_args()

    import importlib

    from usdbtf.compress import CompressedBTF, CompressSettings, compress_store
    from usdbtf.compress.quality import slice_pairs
    from usdbtf.core.compare import flip_error
    from usdbtf.formats.store import RawStore
    from usdbtf.pipeline.bake import publish_compressed

    for item in args.set:
        target, value = item.split("=")
        module_name, _, name = target.rpartition(".")
        module = importlib.import_module(f"usdbtf.compress.{module_name or 'nmf_pca'}")
        if not hasattr(module, name):
            raise SystemExit(f"{module.__name__} has no {name}")
        setattr(module, name, type(getattr(module, name))(float(value)))
    folder = Path(tempfile.mkdtemp())
    try:
        t = time.perf_counter()
        r = compress_store(args.raw, folder / "c", CompressSettings(**json.loads(args.settings)))
        decoded = CompressedBTF.load(folder / "c")
        publish_compressed(folder / "c", folder / "textures", r)
        full = r["ranks"]["histogram"].get(str(decoded.shape[2]), 0)
        print(
            json.dumps(
                {
                    "settings": args.settings,
                    "set": args.set,
                    "ratio": round(r["ratio"], 2),
                    "relative_rmse": round(r["relative_rmse"], 5),
                    "normalised_rmse": round(r["normalised_rmse"], 5),
                    "nmf_error": r.get("nmf_error") and round(r["nmf_error"], 5),
                    "target_met": r["target_met"],
                    "rank_mean": round(r["ranks"]["mean"], 1),
                    "full_rank_texels": full,
                    "quantisation_step": r["quantisation_step"],
                    "slice_flip_mean": round(r["slice_flip"]["mean"], 4),
                    "slice_flip_p95": round(r["slice_flip"]["p95"], 4),
                    "seconds": r["seconds"],
                    "wall_seconds": round(time.perf_counter() - t, 1),
                }
            ),
            flush=True,
        )
        if args.where:
            raw = RawStore(args.raw)
            _, _, views, lights, _ = decoded.shape
            for o, i in slice_pairs(views, lights):
                a, b = raw.image(o, i), decoded.image(o, i)
                f = flip_error(a, b)
                hi = f > 0.1
                print(
                    json.dumps(
                        {
                            "view": int(o),
                            "light": int(i),
                            "flip_mean": round(float(f.mean()), 4),
                            "flip_p95": round(float(np.percentile(f, 95)), 4),
                            "share_over_0.1": round(float(hi.mean()), 4),
                            "raw_where_over": round(float(a[hi].mean()), 5) if hi.any() else None,
                            "decoded_where_over": round(float(b[hi].mean()), 5) if hi.any() else None,
                        }
                    )
                )
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
