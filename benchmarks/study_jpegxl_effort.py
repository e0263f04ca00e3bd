"""How libjxl's encoder effort trades bytes for time when a bake publishes its coefficient textures.

    python benchmarks/study_jpegxl_effort.py OUT.btf/raw [--efforts 3,4,5,7]

OUT.btf/raw is the raw store of a bake made with --keep-raw. It is compressed once at the
defaults (`compress_store`, into a temporary folder); then the compressed arrays are published as
textures (`textures.write_compressed`, what a bake writes) once per effort, with
`textures.JPEGXL_EFFORT` set to it. Prints one JSON line per effort: the bytes of every texture
file, the seconds publishing took, the coefficients written per second, and the seconds reading
the textures back took (what opening the BTF costs a renderer). docs/COMPRESSION.md quotes it;
the choice of JPEG XL's effort is made there.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("raw", type=Path, help="a raw store (OUT.btf/raw of a bake made with --keep-raw)")
    parser.add_argument("--efforts", default="3,4,5,7")
    args = parser.parse_args()

    from usdbtf.compress import compress_store
    from usdbtf.formats import textures
    from usdbtf.formats.compressed import load_arrays

    with tempfile.TemporaryDirectory() as tmp:
        compressed = Path(tmp) / "compressed"
        compress_store(args.raw, compressed)
        meta, arrays = load_arrays(compressed)
        coefficients = sum(a.size for k, a in arrays.items() if k.endswith("_coeffs"))
        for effort in [int(e) for e in args.efforts.split(",")]:
            folder = Path(tmp) / f"effort{effort}"
            folder.mkdir()
            textures.JPEGXL_EFFORT = effort
            start = time.perf_counter()
            tex = textures.write_compressed(
                folder, arrays, meta["view_components"], meta["light_components"], meta["encoding"]
            )
            seconds = time.perf_counter() - start
            size = sum(p.stat().st_size for p in folder.iterdir())
            start = time.perf_counter()
            textures.read_compressed(folder, tex, (meta["height"], meta["width"]), meta["views"])
            read_seconds = time.perf_counter() - start
            print(
                json.dumps(
                    {
                        "effort": effort,
                        "megabytes": round(size / 1e6, 2),
                        "seconds": round(seconds, 1),
                        "coefficients_per_second_millions": round(coefficients / seconds / 1e6, 1),
                        "read_seconds": round(read_seconds, 1),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
