"""A whole bake against what a user would do instead: path trace every (view, light) image with Mitsuba 3.

    python benchmarks/bench_brute_force.py [--directions 16x32] [--resolution 16] [--spp 2] [--bounces 2]
                                           [--pairs 8] [--reference-spp 8192] [--out DIR]

The tile is the floating spheres, Lambertian (each material's diffuse colour, no specular lobe:
the Mitsuba twin of tests/mitsuba_scene.py is exact only for Lambertian and pure GGX surfaces).

1. usdbtf bakes it at the given settings, compression included: the bake's wall time T.
2. For `pairs` (view, light) pairs drawn from the direction set (seeded), Mitsuba 3 renders
   every texel's BTF value (pi L / E over the rays through the texel's square: a sheared
   orthographic sensor, `MitsubaTile.sensor`) with the `path` integrator at bounces + 2 path
   segments, at reference_spp rays a texel: the converged reference.
3. usdbtf's error: the RMSE of its decoded images on those pairs against the reference, relative
   to the reference's RMS value.
4. Mitsuba's error at 1, 2, 4, ... rays a texel (other seeds) and its seconds an image; the ray
   count N whose error equals usdbtf's, interpolated on log-log axes.
5. Brute force: every (view, light) image at N rays a texel, i.e. views x lights times the
   seconds of one image at N: the pairs rendered TIMING_REPEATS times at floor(N) and at
   floor(N) + 1 rays, the median time of each, interpolated linearly in N (a sweep's single
   timings of millisecond images jitter by as much as they measure); the speed-up is that over T.

The reference's own noise is in every error (its variance is Mitsuba's at reference_spp), so
N comes out a little low, in the brute force's favour. Mitsuba's scene holds at most --copies
periodic copies of the tile on each side: a ray that leaves them at a grazing angle sees black,
in the reference and the brute force alike, which usdbtf's periodic tracer never does (an error
counted against usdbtf, again in the brute force's favour). Prints one JSON line; docs/FARM.md quotes it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# Renders of the pairs timed at each ray count next to the matching one (the median is kept).
TIMING_REPEATS = 7
sys.path.insert(0, str(ROOT / "tests"))


def lambertian_spheres():
    """The spheres sample with every material Lambertian: the mesh's display colour is the
    material's diffuse colour, and the mesh has no material."""
    from usdbtf.tools.samples import generate

    spec = generate("spheres")
    diffuse = {m.name: tuple(m.diffuse) for m in spec.materials}
    meshes = [dataclasses.replace(m, material=None, display_color=diffuse[m.material]) for m in spec.meshes]
    return dataclasses.replace(spec, meshes=meshes, materials=[], doc="Lambertian " + spec.doc)


def relative_rmse(images: np.ndarray, reference: np.ndarray) -> float:
    return float(np.sqrt(np.mean((images - reference) ** 2) / np.mean(reference**2)))


def rays_for_error(counts: list[int], errors: list[float], target: float) -> float:
    """The ray count at which Mitsuba's error falls to target, log-log interpolated between the
    measured counts (extrapolated as error ~ N^-1/2 past the last). The errors are made
    non-increasing first (a noisy sweep), as interpolation needs."""
    errors = list(np.minimum.accumulate(errors))
    logs_n, logs_e = np.log(counts), np.log(errors)
    if target >= errors[0]:
        return float(counts[0])
    if target < errors[-1]:
        return float(counts[-1] * (errors[-1] / target) ** 2)
    return float(np.exp(np.interp(np.log(target), logs_e[::-1], logs_n[::-1])))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--directions", default="16x32")
    parser.add_argument("--resolution", type=int, default=16)
    parser.add_argument("--spp", default="2")
    parser.add_argument("--bounces", type=int, default=2)
    parser.add_argument("--pairs", type=int, default=8)
    parser.add_argument("--reference-spp", type=int, default=8192)
    parser.add_argument("--max-spp", type=int, default=1024, help="Mitsuba's largest ray count a texel")
    parser.add_argument(
        "--copies",
        type=int,
        default=8,
        help="periodic copies of the tile on each side in Mitsuba's scene, at most (the "
        "bound that no ray leaves them, copies_needed, is 26 at 16x32 directions: 56 M triangles)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("/tmp/usdbtf_bench_brute_force"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    from mitsuba_scene import MitsubaTile, copies_needed

    import usdbtf
    from usdbtf.usd.tile_writer import write_tile_stage

    spec = lambertian_spheres()
    stage = write_tile_stage(args.out / "spheres_lambertian.usda", spec)
    out = args.out / "spheres_lambertian_btf.usda"
    start = time.perf_counter()
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "usdbtf",
            "bake",
            str(stage),
            "-o",
            str(out),
            "--directions",
            args.directions,
            "--resolution",
            str(args.resolution),
            "--spp",
            args.spp,
            "--bounces",
            str(args.bounces),
            "--json",
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    bake_seconds = time.perf_counter() - start
    if run.returncode:
        raise SystemExit(run.stderr)
    baked = json.loads(run.stdout)
    btf = usdbtf.open_btf(out)
    directions = btf.directions
    count = len(directions)

    rng = np.random.default_rng(args.seed)
    pairs = [(int(o), int(i)) for o, i in rng.integers(0, count, (args.pairs, 2))]
    copies = min(args.copies, copies_needed(spec, directions))
    tile = MitsubaTile(spec, copies, integrator={"type": "path", "max_depth": args.bounces + 2})
    scene = tile.scene(directions[0])
    resolution = (args.resolution, args.resolution)

    def render(spp: int, seed: int) -> tuple[np.ndarray, float]:
        """The pairs' images at spp rays a texel, and the seconds an image took."""
        images, seconds = [], 0.0
        for k, (o, i) in enumerate(pairs):
            tile.set_light(scene, directions[i])
            sensor = tile.sensor(directions[o], resolution, spp)
            t = time.perf_counter()
            images.append(tile.texel_image(scene, sensor, spp, seed + k))
            seconds += time.perf_counter() - t
        return np.stack(images), seconds / len(pairs)

    render(1, 0)  # the first render pays for Mitsuba's set-up
    reference, reference_seconds = render(args.reference_spp, 10**6)
    usdbtf_images = np.stack([btf.image(o, i) for o, i in pairs]).astype(np.float64)
    usdbtf_error = relative_rmse(usdbtf_images, reference)
    counts, errors, seconds = [], [], []
    n = 1
    while n <= args.max_spp:
        images, s = render(n, 1000 * n)
        counts.append(n)
        errors.append(relative_rmse(images, reference))
        seconds.append(s)
        n *= 2
    rays = rays_for_error(counts, errors, usdbtf_error)
    # An image at a few rays a texel takes milliseconds, mostly fixed cost with a jitter as large
    # (one sweep's times were not even monotonic in the rays): timed again at the two ray counts
    # around `rays`, the median of TIMING_REPEATS renders of the pairs each, interpolated linearly.
    lo = max(1, int(np.floor(rays)))
    at = {n: float(np.median([render(n, 10**7 + 100 * n + r)[1] for r in range(TIMING_REPEATS)])) for n in {lo, lo + 1}}
    image_seconds = at[lo] + (at[lo + 1] - at[lo]) * (rays - lo)
    brute = count * count * image_seconds
    print(
        json.dumps(
            {
                "directions": args.directions,
                "resolution": args.resolution,
                "spp": args.spp,
                "bounces": args.bounces,
                "triangles": baked["triangles"],
                "mitsuba_copies": copies,
                "mitsuba_triangles": tile.triangles,
                "pairs": pairs,
                "usdbtf_seconds": round(bake_seconds, 1),
                "usdbtf_seconds_split": baked["seconds"],
                "usdbtf_error": round(usdbtf_error, 4),
                "ratio": round(baked["compression"]["ratio"], 1),
                "mitsuba": [
                    {"spp": c, "error": round(e, 4), "seconds_per_image": round(s, 4)}
                    for c, e, s in zip(counts, errors, seconds)
                ],
                "reference_spp": args.reference_spp,
                "reference_seconds_per_image": round(reference_seconds, 3),
                "mitsuba_spp_for_usdbtf_error": round(rays, 1),
                "mitsuba_seconds_per_image": round(image_seconds, 4),
                "mitsuba_median_seconds_per_image": {str(n): round(v, 4) for n, v in sorted(at.items())},
                "brute_force_seconds": round(brute, 1),
                "speed_up": round(brute / bake_seconds, 1),
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
