"""Benchmark the renderer on the paper's Figure 13 scene (sample_stages/scenes/cylinder_spheres.usda:
a cylinder section under the floating-spheres BTF, a distant light and a dome), run on purpose:

    python benchmarks/bench_render.py [--bake OUT_btf.usda] [--resolution 512x512] [--spp 16]

Bakes the scene with the bake settings authored on its material (8x16 directions, 32x32 texels)
unless --bake names an existing baked layer of it. With --default-bake it instead bakes the
spheres tile at usdbtf's defaults (16x32 directions, 64x64 texels, 6x6 samples, 3 bounces; reused
from OUT/spheres_default_btf.usda when there) and renders the scene through a layer that
references that bake on the scene's material. Then it renders with --method btf and --method
preview and prints one JSON object: seconds, rays and BTF evaluations per second, peak memory
(each render in its own process, so the peaks are its own), and the cost of one BTF lookup from
each form the sampler can decode (the values, the factor tables, the coefficients).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "sample_stages" / "scenes" / "cylinder_spheres.usda"


def run(*args) -> dict:
    r = subprocess.run([sys.executable, "-m", "usdbtf", *map(str, args)], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(r.stderr.strip())
    return json.loads(r.stdout)


def with_tile_bake(tile_bake: Path, out: Path) -> Path:
    """A layer over the scene whose spheres material references a tile-form bake."""
    from pxr import Sdf, Usd, UsdGeom

    scene = Usd.Stage.Open(str(SCENE))
    stage = Usd.Stage.CreateNew(str(out))
    stage.GetRootLayer().subLayerPaths.append(str(SCENE))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(scene))  # a new layer would read as Y-up cm
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(scene))
    material = stage.OverridePrim(Sdf.Path("/World/Looks/Spheres"))
    material.GetReferences().AddReference(str(tile_bake.resolve()))
    stage.Save()
    return out


def random_lookups(n: int, seed: int = 0):
    """n random BTF lookups above the surface: tile fractions fu, fv (n,), uniform numbers xi (n, 3)
    and unit directions wo, wi (n, 3) with z > 0."""
    import numpy as np

    rng = np.random.default_rng(seed)
    fu, fv, xi = rng.random(n), rng.random(n), rng.random((n, 3))
    wo, wi = (np.abs(rng.normal(size=(n, 3))) for _ in range(2))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    return fu, fv, wo, wi, xi


def lookup_costs(layer: Path, picked: int = 100_000, blended: int = 20_000) -> dict:
    """Microseconds per BTF lookup of the scene's BTF at random points and directions, from each
    form the sampler can decode (BtfSampler.FORMS: the values, the factor tables, the
    coefficients), picking one neighbour of each kind (texel, view, light: stochastic filtering)
    and blending all of them (BTF.eval's value)."""
    from usdbtf.formats.btf import BTF
    from usdbtf.renderer.btf_eval import BtfLookups, BtfSampler
    from usdbtf.usd.render_scene import read_render_scene

    scene = read_render_scene(str(layer))
    material = next(m for m in scene.materials if m.btf is not None)
    fu, fv, wo, wi, xi = random_lookups(picked)
    costs = {}
    pick = BtfLookups(texel_lookups="pick", light_lookups="pick")
    for name in BtfSampler.FORMS:
        sampler = BtfSampler(BTF(Path(scene.source), material.btf), form=name)
        sampler(fu[:10], fv[:10], wo[:10], wi[:10], xi[:10], lookups=pick)  # compile
        t = time.perf_counter()
        sampler(fu, fv, wo, wi, xi, lookups=pick)
        costs[f"{name}_picked_us"] = (time.perf_counter() - t) / picked * 1e6
        t = time.perf_counter()
        sampler(fu[:blended], fv[:blended], wo[:blended], wi[:blended])
        costs[f"{name}_blended_us"] = (time.perf_counter() - t) / blended * 1e6
    return costs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bake", type=Path, help="an existing bake of the scene (default: bake it now)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench_out", help="folder for the bake and images")
    ap.add_argument(
        "--default-bake",
        action="store_true",
        help="the spheres tile baked at usdbtf's defaults instead of the scene's settings",
    )
    ap.add_argument("--resolution", default="512x512")
    ap.add_argument("--spp", type=int, default=16)
    args = ap.parse_args()
    args.out.mkdir(exist_ok=True)
    report = {"scene": str(SCENE.relative_to(ROOT))}
    layer = args.bake
    if layer is None and args.default_bake:
        tile_bake = args.out / "spheres_default_btf.usda"
        if not tile_bake.exists():
            t = time.perf_counter()
            run("bake", ROOT / "sample_stages" / "spheres.usda", "-o", tile_bake, "--json", "--quiet")
            report["bake_seconds"] = time.perf_counter() - t
        layer = with_tile_bake(tile_bake, args.out / "cylinder_spheres_default.usda")
        report["tile_bake"] = str(tile_bake)
    elif layer is None:
        layer = args.out / "cylinder_spheres_btf.usda"
        t = time.perf_counter()
        run("bake", SCENE, "-o", layer, "--json", "--quiet")
        report["bake_seconds"] = time.perf_counter() - t
    report["bake"] = str(layer)
    for method in ("btf", "preview"):
        stats = run(
            "render",
            layer,
            "-o",
            args.out / f"fig13_{method}.png",
            "--resolution",
            args.resolution,
            "--spp",
            args.spp,
            "--method",
            method,
            "--json",
            "--quiet",
        )
        report[method] = {
            k: stats[k]
            for k in (
                "seconds",
                "resolution",
                "spp",
                "rays",
                "rays_per_second",
                "btf_evaluations",
                "btf_evaluations_per_second",
                "samples_per_second",
                "slabs",
                "peak_memory_mb",
            )
        }
    report["btf_lookup"] = lookup_costs(layer)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
