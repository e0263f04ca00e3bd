"""Command line: argument parsing, progress display and exit codes only."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import signal
import sys
import threading
from pathlib import Path

from usdbtf.core.version import __version__
from usdbtf.errors import EXIT_FAILED, EXIT_OK, EXIT_USAGE, Terminated, UsageError, UsdbtfError

# Relative error targets of `usdbtf compress --rate-distortion` unless --betas is given.
RATE_DISTORTION_TARGETS = (0.004, 0.008, 0.016, 0.032, 0.064, 0.128)


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr and exit code 2."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"usdbtf: error: {message} (see {self.prog} --help)\n")


def _int_at_least(minimum: int):
    """An argparse type: an integer >= minimum."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1)
_non_negative_int = _int_at_least(0)


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="usdbtf", description="Bake simulated BTFs from OpenUSD meso-geometry tiles.")
    parser.add_argument("--version", action="version", version=f"usdbtf {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    _add_bake_parser(sub)
    _add_stage_parsers(sub)
    _add_render_parsers(sub)
    _add_compress_parsers(sub)
    _add_samples_parser(sub)
    return parser


def _add_bake_parser(sub) -> None:
    b = sub.add_parser(
        "bake",
        help="bake the BTF and VMF of a tile stage, or the BTF materials of a scene",
        description="Bake the BTF and VMF of the tile in STAGE (its default prim, or "
        "STAGE:/Prim/Path) into OUT.usda and the data folder OUT.btf/. When STAGE is "
        "a scene whose materials carry bake settings (usdbtf assign), bake each "
        "material's tile instead and write OUT.usda as a layer that sublayers the "
        "scene and adds the BTFs; the options given override the authored settings, "
        "and unchanged bakes are reused from OUT.btf/.",
    )
    b.add_argument("stage", metavar="STAGE", help="USD stage holding the meso-geometry tile, or a scene")
    b.add_argument("-o", "--output", metavar="OUT", help="output layer (default: STAGE_btf.usda beside STAGE)")
    b.add_argument(
        "--in-place",
        action="store_true",
        help="scene form: author the BTFs into the scene's own root layer instead of a new layer",
    )
    b.add_argument(
        "--directions", metavar="NTxNP", help="direction grid (theta x phi) or a file of 'x y z' rows (default 16x32)"
    )
    b.add_argument("--resolution", metavar="N|WxH", help="BTF texels (default 64)")
    b.add_argument("--spp", type=_positive_int, metavar="N", help="N x N jittered samples per texel (default 6)")
    b.add_argument(
        "--bounces", type=_non_negative_int, metavar="N", help="interreflections (default 3); 0 = direct light only"
    )
    b.add_argument(
        "--gi",
        choices=("network", "pathtrace"),
        help="interreflections through the precomputed network of points (default), or by "
        "brute-force path tracing (the slow reference)",
    )
    b.add_argument(
        "--links",
        type=_positive_int,
        metavar="N1",
        help="links from each direct hit point into the network (paths per point with --gi pathtrace; default 4)",
    )
    b.add_argument(
        "--network-points",
        type=_positive_int,
        metavar="N",
        help="about N network points, both sides of the surface counted (default 65536)",
    )
    b.add_argument(
        "--alpha-rays",
        type=_positive_int,
        metavar="N",
        help="rays per network point for its visibility factor alpha (default 256)",
    )
    b.add_argument(
        "--shadows",
        choices=("vsm", "exact"),
        help="light visibility: variance shadow maps (default) or exact embree shadow rays",
    )
    b.add_argument(
        "--light-footprint",
        choices=("cell", "point"),
        help="a grid light's glossy highlight: averaged over the light's cell of the grid (default; "
        "the BTF then holds the energy its interpolation spreads over the cell) or at the light's "
        "own direction (a point sample, like a measured BTF)",
    )
    b.add_argument("--seed", type=_non_negative_int, help="seed of the sample jitter (default 0)")
    b.add_argument(
        "--time",
        type=_finite_float,
        default=None,
        help="time code to read (default: default values, else the first time sample)",
    )
    b.add_argument(
        "--keep-raw",
        action="store_true",
        help="keep the uncompressed BTF beside the output (else deleted once compressed)",
    )
    b.add_argument(
        "--raw-dtype",
        choices=("float32", "float16"),
        help="the uncompressed BTF's values on disk: float32 (default), or float16 at half the "
        "disk (relative rounding 2^-11, far under the compression's error)",
    )
    b.add_argument(
        "--resume",
        action="store_true",
        help="continue an unfinished bake of the same inputs and settings into OUT (killed, "
        "or out of disk) from the view groups it finished; keep the work if this run fails too",
    )
    scale = b.add_mutually_exclusive_group()
    scale.add_argument(
        "--shard",
        metavar="K/N",
        help="render farms: shade only the K-th of N slices of the view groups into OUT's work "
        "area and publish nothing; `usdbtf merge OUT` publishes once all N are done",
    )
    scale.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help="shade on a Dask LocalCluster of N processes, and run the compression's passes "
        "over the raw BTF and its textures' pages on them (needs usdbtf[cluster])",
    )
    scale.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="shade and run the compression's passes on the Dask cluster at ADDRESS "
        "(tcp://host:8786), whose workers see this file system (needs usdbtf[cluster])",
    )
    _add_compression_options(b, defaults=False)
    b.add_argument("--preview", metavar="PNG", help="also write a PNG grid of BTF slices (tile form)")
    b.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    b.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_stage_parsers(sub) -> None:
    """assign, validate, package, env and info: the commands about stages and bakes."""
    a = sub.add_parser(
        "assign",
        help="give a scene's material bake settings for a tile",
        description="Apply BtfBakeSettingsAPI to the Material MATERIAL of SCENE (a prim path, "
        "defined if absent, or the name of the one Material so named) and point it at the tile "
        "stage TILE, with the bake settings given; `usdbtf bake SCENE` then bakes it. This "
        "rewrites SCENE's root layer.",
    )
    a.add_argument("scene", metavar="SCENE", help="the scene stage to edit")
    a.add_argument(
        "material",
        metavar="MATERIAL",
        help="absolute prim path of the material, or the name of the one Material prim so named",
    )
    a.add_argument("tile", metavar="TILE", help="the meso-geometry tile stage")
    a.add_argument(
        "--tile-size",
        type=_positive_float,
        nargs=2,
        metavar=("SX", "SY"),
        help="size of one tile repeat on the scene's surfaces, in the scene's units (default: the tile's own size)",
    )
    a.add_argument("--directions", metavar="NTxNP", help="the material's direction grid (btf:bake:directionGrid)")
    a.add_argument("--resolution", metavar="N|WxH", help="the material's BTF texels (btf:bake:resolution)")
    a.add_argument("--spp", type=_positive_int, metavar="N", help="the material's samples per texel (btf:bake:spp)")
    a.add_argument("--bounces", type=_non_negative_int, metavar="N", help="the material's interreflections")

    v = sub.add_parser(
        "validate",
        help="check a stage with every USD validator and usdbtf's",
        description="Run every UsdValidation validator, usdbtf's included (BTF textures and "
        "ranks, bake settings and meso-geometry), over STAGE. Prints one line per "
        "finding, then Success! or Failed!; exit 0 when there are no errors, 1 "
        "otherwise.",
    )
    v.add_argument("stage", metavar="STAGE", help="the stage to check")

    pk = sub.add_parser(
        "package",
        help="package a bake (or scene) and its textures as a .usdz",
        description="Write OUT.usda and every file it depends on into a .usdz package "
        "(UsdUtils.CreateNewUsdzPackage); no partial file is left on failure.",
    )
    pk.add_argument("layer", metavar="OUT", help="the layer to package")
    pk.add_argument("-o", "--output", metavar="USDZ", required=True, help="the .usdz to write")

    sub.add_parser(
        "env",
        help="print the environment line that lets USD hosts find usdbtf's schema",
        description="Print PXR_PLUGINPATH_NAME=... for DCC hosts and USD tools that do not import "
        'usdbtf (for example: export "$(usdbtf env)").',
    )

    i = sub.add_parser("info", help="describe a baked BTF", description="Describe the bake recorded in OUT.usda.")
    i.add_argument("bake", metavar="OUT", help="a bake layer, or OUT.usda:/Material/Path")
    i.add_argument("--json", action="store_true", help="print JSON on stdout")

    ex = sub.add_parser(
        "export",
        help="write a BTF in a research interchange format (ubo2014: Bonn's DFMF .btf)",
        description="Write the BTF of OUT.usda as a DFMF .btf file, the format of the UBO2014 "
        "measured BTFs: each RGB channel a truncated SVD of its (view, light) pairs x texels "
        "matrix in half floats (docs/FORMAT.md#interchange-ubo2014).",
    )
    ex.add_argument("bake", metavar="OUT", help="a bake layer, or OUT.usda:/Material/Path")
    ex.add_argument("--format", default="ubo2014", choices=["ubo2014"], help="the format (default ubo2014)")
    ex.add_argument("-o", "--output", metavar="NAME.btf", required=True, help="the file to write")
    ex.add_argument(
        "--components",
        type=int,
        help="the most SVD components a channel keeps (default: as many as 2 GB of factors hold; fewer "
        "where --max-relative-rmse allows)",
    )
    ex.add_argument(
        "--max-relative-rmse",
        type=float,
        default=0.005,
        help="each channel keeps the fewest components whose truncation error is within this share "
        "of its norm (default 0.005; 0: all --components)",
    )

    ba = sub.add_parser(
        "blender-addon",
        help="write the Blender add-on as an installable .zip",
        description="Write usdbtf's Blender add-on (Blender 4.2 and later: Edit > Preferences > Get "
        "Extensions > Install from Disk) as ZIP. It exports USD with BTFs by running this usdbtf "
        "(docs/BLENDER.md).",
    )
    ba.add_argument("-o", "--output", metavar="ZIP", default="usdbtf_blender.zip", help="(default usdbtf_blender.zip)")

    im = sub.add_parser(
        "import",
        help="turn a DFMF .btf (UBO2014) into a BTF material",
        description="Read a DFMF .btf file (the UBO2014 measured BTFs' format) and write it as a "
        "BTF material layer OUT.usda with its data in OUT.btf/: compressed like a bake, flat "
        "(no VMF: the surface lies on the reference plane), the mean albedo as its fallback. "
        "`usdbtf assign` puts it on a mesh; `usdbtf render` renders it.",
    )
    im.add_argument("source", metavar="NAME.btf", help="the DFMF file")
    im.add_argument("-o", "--output", metavar="OUT.usda", required=True, help="the layer to write")


def _add_compress_parsers(sub) -> None:
    """compress (again) and merge (a sharded bake's shards)."""
    c = sub.add_parser(
        "compress",
        help="compress (again) a bake that kept its raw BTF",
        description="Compress the raw BTF of the bake OUT.usda (baked with --keep-raw) into "
        "OUT.btf/textures/ and record it in OUT.usda; the raw BTF is kept. With "
        "--rate-distortion, sweep error targets (or betas) instead and plot error "
        "and slice FLIP against ratio (the bake is left as it is).",
    )
    c.add_argument("bake", metavar="OUT", help="a bake layer, or OUT.usda:/Material/Path")
    _add_compression_options(c)
    c.add_argument(
        "--rate-distortion",
        metavar="PNG",
        help="write a rate-distortion plot of every method (--methods) over --targets, or of the NMF over "
        "--betas, to PNG",
    )
    c.add_argument(
        "--methods",
        type=_method_list,
        default=None,
        metavar="M1,M2",
        help="the methods a rate-distortion sweep compares (default: all of tucker,nmf-pca)",
    )
    sweep = c.add_mutually_exclusive_group()
    sweep.add_argument(
        "--targets",
        type=_target_list,
        default=RATE_DISTORTION_TARGETS,
        metavar="R1,R2,...",
        help="relative error targets of the rate-distortion sweep (default "
        f"{','.join(map(str, RATE_DISTORTION_TARGETS))})",
    )
    sweep.add_argument(
        "--betas",
        type=_beta_list,
        default=None,
        metavar="B1,B2,...",
        help="sweep the paper's rank rule over these betas instead, at the error target given",
    )
    c.add_argument("--json", action="store_true", help="print the compression report as JSON on stdout")
    c.add_argument("--quiet", action="store_true", help="no progress bar")

    m = sub.add_parser(
        "merge",
        help="publish a bake whose shards (bake --shard K/N) are all done",
        description="Check that every shard of the bake into OUT.usda is done and from the same "
        "inputs and settings, then compress and publish it as one bake would.",
    )
    m.add_argument("output", metavar="OUT", help="the output layer the shards were baked into (-o OUT)")
    cluster = m.add_mutually_exclusive_group()
    cluster.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help="run the compression's passes over the raw BTF and its textures' pages on a Dask "
        "LocalCluster of N processes (needs usdbtf[cluster])",
    )
    cluster.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run them on the Dask cluster at ADDRESS, whose workers see this file system",
    )
    m.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    m.add_argument("--quiet", action="store_true", help="no progress bar")


def _beta(text: str) -> float:
    value = _finite_float(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text!r}")
    return value


def _beta_list(text: str) -> tuple[float, ...]:
    return tuple(_beta(t) for t in text.split(","))


def _method_list(text: str) -> tuple[str, ...]:
    from usdbtf.core.compress_settings import METHODS

    methods = tuple(t.strip() for t in text.split(","))
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise argparse.ArgumentTypeError(f"methods are among {','.join(METHODS)}, got {text!r}")
    return methods


def _target_list(text: str) -> tuple[float, ...]:
    return tuple(_non_negative_float(t) for t in text.split(","))


def _slice_flip_limits(text: str) -> tuple[float, float]:
    values = tuple(_finite_float(t) for t in text.split(","))
    if len(values) != 2 or not all(0 < v <= 1 for v in values):
        raise argparse.ArgumentTypeError(f"must be MEAN,P95, two numbers in (0, 1], got {text!r}")
    return values  # type: ignore[return-value]


def _non_negative_float(text: str) -> float:
    value = _finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {text!r}")
    return value


def _unit_float(text: str) -> float:
    value = _finite_float(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def _add_compression_options(p, defaults: bool = True) -> None:
    """--max-slice-flip, --max-relative-rmse or --max-rmse, --beta and --compression-method;
    defaults=False leaves the method None when not given (bake: a scene's authored settings fill
    it). No target given: the visual one (the NMF method: the relative RMSE default)."""
    from usdbtf.core.compress_settings import DEFAULT_MAX_RELATIVE_RMSE, DEFAULT_MAX_SLICE_FLIP, METHODS

    target = p.add_mutually_exclusive_group()
    target.add_argument(
        "--max-slice-flip",
        type=_slice_flip_limits,
        metavar="MEAN,P95",
        default=None,
        help="the visual target (the default, %s): the coarsest quantisation whose BTF slices keep "
        "within this FLIP (mean and 95th percentile) against the uncompressed ones"
        % ",".join(f"{x:g}" for x in DEFAULT_MAX_SLICE_FLIP),
    )
    target.add_argument(
        "--max-relative-rmse",
        type=_non_negative_float,
        metavar="R",
        default=None,
        help=f"an RMSE target instead: RMS error of the compressed BTF relative to its RMS value, on the "
        f"square roots of the BTF with every texel, view and light brought to one level, "
        f"so that dark tiles, shadows and grazing lights keep their detail; 0 is lossless "
        f"(the nmf-pca method's default {DEFAULT_MAX_RELATIVE_RMSE})",
    )
    target.add_argument(
        "--max-rmse",
        type=_non_negative_float,
        default=None,
        metavar="E",
        help="an absolute error target instead: total RMS error in reflectance units",
    )
    p.add_argument(
        "--beta",
        type=_beta,
        default=None,
        metavar="B",
        help="rank each texel's NMF by the paper's rule (eq. 3: keep the singular values summing "
        "to B of the total) instead of by the error target (implies --compression-method nmf-pca)",
    )
    p.add_argument(
        "--compression-method",
        choices=METHODS,
        default=METHODS[0] if defaults else None,
        help="tucker (default): shared view and light bases and a quantised core per texel; nmf-pca: the "
        "paper's per-texel NMF and PCA across texels (always used for --max-rmse, a lossless "
        "target or --beta)",
    )


def _compression_line(report: dict) -> str:
    payload = f", payload 1:{report['payload_ratio']:.0f}" if "payload_ratio" in report else ""
    line = (
        f"compression: 1:{report['ratio']:.0f} ({report['compressed_bytes'] / 1e6:.2f} MB of "
        f"{report['raw_bytes'] / 1e6:.0f} MB{payload}), RMSE {report['rmse']:.4f}"
        + (f" ({100 * report['relative_rmse']:.1f} % of the BTF's RMS)" if "relative_rmse" in report else "")
        + (
            f", slice FLIP mean {report['slice_flip']['mean']:.3f} p95 {report['slice_flip']['p95']:.3f}"
            if "slice_flip" in report
            else ""
        )
        + f", rank mean "
        f"{report['ranks']['mean']:.1f} max {report['ranks']['max']}, {report['seconds']['total']:.1f} s"
        + (f" + {report['seconds']['publish']:.1f} s writing the textures" if "publish" in report["seconds"] else "")
    )
    if report.get("target_met") is False and report.get("error_target") == "visual":
        search = report["visual_search"]
        line += (
            f"; misses --max-slice-flip {','.join(f'{x:g}' for x in report['max_slice_flip'])}: the finest "
            f"quantisation's slices have FLIP {search['mean']:.3f} / {search['p95']:.3f}"
        )
    elif report.get("target_met") is False:  # reports of older bakes have no target
        target = (
            f"--max-relative-rmse {report['max_relative_rmse']:g}"
            if report.get("max_rmse") is None
            else f"--max-rmse {report['max_rmse']:g}"
        )
        nmf = report.get("nmf_error", report.get("nmf_rmse"))  # reports before nmf_error have nmf_rmse
        line += f"; misses {target}: the NMF alone has {nmf:.4f}" + (
            " at this --beta (raise it)" if report["settings"].get("beta") is not None else ""
        )
    return line


def _resolution(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        w, h = (int(p) for p in parts) if len(parts) == 2 else (int(text), int(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {text!r}") from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return w, h


def _add_view_options(p, default_width: int) -> None:
    """--camera, --resolution, --spp and --seed, shared by render and validate-bake."""
    p.add_argument(
        "--camera",
        metavar="PRIM",
        help="UsdGeom.Camera prim (default: the scene's first camera, else one that frames the scene)",
    )
    p.add_argument(
        "--resolution",
        type=_resolution,
        metavar="WxH",
        help=f"image size (default {default_width} wide at the camera's aspect)",
    )
    p.add_argument("--spp", type=_positive_int, default=16, metavar="N", help="samples per pixel (default 16)")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--noise",
        type=_unit_float,
        metavar="E",
        help="render until the image's estimated relative noise (from its two halves of samples) is at "
        "most E, for example 0.01; the spp options are then the most samples a pixel takes",
    )


def _add_render_parsers(sub) -> None:
    r = sub.add_parser(
        "render",
        help="render a USD scene whose meshes carry BTF materials",
        description="Render SCENE with a reference path tracer: meshes bound to BTF materials "
        "through an extruded shell ray-marched against the VMF (silhouettes, holes), "
        "other meshes with their UsdPreviewSurface; UsdLux distant, sphere and dome "
        "lights. Writes linear RGBA (.exr) or 8-bit sRGB with alpha (.png); alpha is "
        "the fraction of a pixel's samples that hit geometry.",
    )
    r.add_argument("scene", metavar="SCENE", help="USD scene (a baked scene layer, or a scene referencing bakes)")
    r.add_argument("-o", "--output", metavar="IMAGE", required=True, help="output image (.exr or .png)")
    _add_view_options(r, default_width=512)
    r.add_argument("--time", type=_finite_float, metavar="T", help="time code to render (default: the scene's)")
    r.add_argument(
        "--bounces",
        type=_non_negative_int,
        metavar="N",
        help="indirect bounces (default 1; 3 for the ground truth, whose bounces include the tile's own "
        "interreflections; Russian roulette after 2)",
    )
    r.add_argument(
        "--method",
        choices=("btf", "preview", "ground-truth"),
        default="btf",
        help="btf: the BTF with VMF silhouettes (default); preview: the materials' UsdPreviewSurface "
        "fallback on the base mesh; ground-truth: the tile each BTF was baked from, instanced on "
        "the mesh as real triangles and path traced (to validate the BTF with usdbtf compare)",
    )
    r.add_argument("--raw", action="store_true", help="evaluate the uncompressed BTF kept by bake --keep-raw")
    r.add_argument(
        "--light-at-hit",
        action="store_true",
        help="take the BTF's light direction in the slab the view ray hits, without tracing it "
        "through the neighbouring slabs (paper Figure 11, right)",
    )
    r.add_argument("--json", action="store_true", help="print timings, rays and memory as JSON")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    cmp = sub.add_parser(
        "compare",
        help="compare two renders: RMSE, PSNR, FLIP, coverage IoU",
        description="Compare image B with the reference A (.exr or .png, the same size): RMSE and "
        "PSNR of the linear colour, mean and 95th-percentile LDR FLIP of the sRGB "
        "images, and the soft IoU of their alpha coverage. Over the whole image and "
        "over the BTF-mapped pixels (the btf.coverage channel usdbtf render writes "
        "into .exr, in either image, or --mask). Exit 0 with the figures, 1 when "
        "--max-flip is exceeded.",
    )
    cmp.add_argument("reference", metavar="A", help="the reference image (for example the ground truth)")
    cmp.add_argument("test", metavar="B", help="the image to judge (for example the BTF render)")
    cmp.add_argument("--heatmap", metavar="PNG", help="write A, B and the FLIP error map side by side")
    cmp.add_argument(
        "--mask",
        metavar="IMAGE",
        help="the BTF-mapped pixels: where this image's red channel is above 0.5 (a white-on-black mask)",
    )
    cmp.add_argument(
        "--max-flip",
        type=_unit_float,
        metavar="X",
        help="exit 1 when the mean FLIP (over the BTF-mapped pixels, when there are any) is above X",
    )
    cmp.add_argument("--json", action="store_true", help="print the figures as JSON")
    vb = sub.add_parser(
        "validate-bake",
        help="render a baked scene's BTFs and their ground truth, and compare",
        description="Render SCENE with its BTF materials and with their ground truth (the tiles "
        "they were baked from, instanced on the surfaces and path traced), with the "
        "scene's camera and lights, and compare them per BTF material over the pixels "
        "it covers. One line per material; exit 1 when one is over --max-flip or under "
        "--min-iou (or not seen by the camera).",
    )
    vb.add_argument("scene", metavar="SCENE", help="a baked scene (usdbtf bake's output layer)")
    _add_view_options(vb, default_width=256)
    vb.add_argument(
        "--truth-spp",
        type=_positive_int,
        default=64,
        metavar="N",
        help="ground-truth samples per pixel (default 64: its noise is then near the BTF render's)",
    )
    vb.add_argument("--bounces", type=_non_negative_int, metavar="N", help="BTF render bounces (default 1)")
    vb.add_argument("--truth-bounces", type=_non_negative_int, metavar="N", help="ground-truth bounces (default 3)")
    vb.add_argument("--max-flip", type=_unit_float, default=0.10, metavar="X", help="mean FLIP allowed (default 0.10)")
    vb.add_argument(
        "--min-iou", type=_unit_float, default=0.95, metavar="X", help="alpha coverage IoU required (default 0.95)"
    )
    vb.add_argument(
        "--noise-floor",
        action="store_true",
        help="also render the ground truth with a second seed and report their FLIP (the part of "
        "the figures that is noise)",
    )
    vb.add_argument(
        "--explain",
        action="store_true",
        help="also render the variants that change one part of the BTF render each (compression, "
        "view and light interpolation, light direction, texels) and both renders with a second seed, "
        "and print per material what each one does to the FLIP and which setting to change",
    )
    vb.add_argument("--output-dir", metavar="DIR", help="write btf.exr, ground_truth.exr and heatmap.png there")
    vb.add_argument("--json", action="store_true", help="print the figures as JSON")
    vb.add_argument("--quiet", action="store_true", help="no progress bar")
    u = sub.add_parser(
        "uv",
        help="write xatlas texture coordinates for BTF-mapped meshes without st",
        description="Parameterise every BTF-mapped mesh of SCENE that has no st primvar with "
        "xatlas (charts scaled so that one st unit is one scene unit of surface) and "
        "write the st into OUT.usda, a new layer over SCENE; SCENE is not modified.",
    )
    u.add_argument("scene", metavar="SCENE")
    u.add_argument("-o", "--output", metavar="OUT", required=True, help="the layer to write (.usda)")
    u.add_argument("--time", type=_finite_float, metavar="T", help="time code of the points (default: the scene's)")

    i = sub.add_parser(
        "instance",
        help="write the ground truth's meso-geometry of a baked scene as USD meshes",
        description="Write OUT, a new layer over the baked SCENE in which every BTF-mapped mesh gives "
        "way to the meso-geometry its tile instances on it (what --method ground-truth traces), as "
        "plain meshes bound to the tile's own materials: any USD renderer can then render the real "
        "geometry. SCENE is not modified. Use .usdc for large tiles.",
    )
    i.add_argument("scene", metavar="SCENE")
    i.add_argument("-o", "--output", metavar="OUT", required=True, help="the layer to write (.usda, .usdc)")
    i.add_argument("--time", type=_finite_float, metavar="T", help="time code to read (default: the scene's)")
    i.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def _cmd_instance(args) -> int:
    from usdbtf.tools.instance import instance_scene

    summary = instance_scene(args.scene, args.output, time=args.time)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(
            f"wrote {summary['output']}: {summary['triangles']:,} triangles in {summary['meshes']} meshes, "
            f"{summary['materials']} tile materials"
        )
    return EXIT_OK


def _cmd_render(args) -> int:
    from usdbtf.formats.render_image import check_output

    check_output(args.output)  # before any work: an unwritable output fails at once
    from usdbtf.tools.render import render_result

    bar = _ProgressBar(not args.quiet)
    bar.UNITS = {"render": "sample"}
    try:
        result = render_result(
            args.scene,
            camera=args.camera,
            resolution=args.resolution,
            spp=args.spp,
            seed=args.seed,
            time=args.time,
            bounces=args.bounces,
            method=args.method,
            raw=args.raw,
            light_at_hit=args.light_at_hit,
            progress=bar,
            noise=args.noise,
        )
    finally:
        bar.close()
    from usdbtf.formats.render_image import write_image

    write_image(args.output, result.image, coverage=result.btf_coverage.sum(axis=-1))
    if not args.json:  # --json carries them in its "notes"
        for note in result.notes:
            print(f"usdbtf: note: {note}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {"output": args.output, "camera": result.camera, "notes": result.notes, **result.stats}, indent=1
            )
        )
    elif not args.quiet:
        s = result.stats
        print(
            f"rendered {args.output}: {s['resolution'][0]}x{s['resolution'][1]}, {s['spp']} spp in "
            f"{s['seconds']['trace']:.1f} s ({s['samples_per_second'] / 1e3:.0f} k samples/s, "
            f"{s['btf_evaluations_per_second'] / 1e3:.0f} k BTF evaluations/s), peak {s['peak_memory_mb']:.0f} MB"
        )
    return EXIT_OK


def _cmd_compare(args) -> int:
    import numpy as np

    from usdbtf.core.compare import compare_images, heatmap
    from usdbtf.errors import InputError
    from usdbtf.formats.render_image import check_output, read_image, write_srgb_png

    if args.heatmap:
        check_output(args.heatmap)
    a, cover_a = read_image(args.reference)
    b, cover_b = read_image(args.test)
    mask = None
    if args.mask:
        m, _ = read_image(args.mask)
        mask = m[..., 0] > 0.5
        if mask.shape != a.shape[:2]:
            raise InputError(f"the mask {args.mask} is not the images' size")
    elif cover_a is not None or cover_b is not None:
        covers = [c for c in (cover_a, cover_b) if c is not None and c.shape == a.shape[:2]]
        mask = np.maximum.reduce(covers) > 0 if covers else None
    result = compare_images(a, b, mask)
    if args.heatmap:
        write_srgb_png(args.heatmap, heatmap(a, b))
    judged = result.mapped if result.mapped is not None and result.mapped.pixels else result.whole
    over = args.max_flip is not None and judged.flip_mean > args.max_flip
    if args.json:
        print(
            json.dumps(
                {
                    "reference": args.reference,
                    "test": args.test,
                    **result.as_dict(),
                    "max_flip": args.max_flip,
                    "passed": not over,
                },
                indent=1,
            )
        )
    else:
        h, w = a.shape[:2]
        print(_figures_line(f"whole image ({w}x{h})", result.whole))
        if result.mapped is not None:
            print(_figures_line(f"BTF-mapped ({result.mapped.pixels} px)", result.mapped))
    if over:
        print(f"usdbtf: error: mean FLIP {judged.flip_mean:.4f} is over --max-flip {args.max_flip:g}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _figures_line(label: str, f) -> str:
    if not f.pixels:
        return f"{label}: no pixels"
    return (
        f"{label}: RMSE {f.rmse:.4f}, PSNR {f.psnr:.1f} dB, FLIP mean {f.flip_mean:.4f} p95 {f.flip_p95:.4f}, "
        f"coverage IoU {f.coverage_iou:.4f}"
    )


def _check_folder_can_be_made(folder: Path) -> None:
    """An InputError unless `folder` is a folder, or can be made in the nearest one that exists."""
    from usdbtf.errors import InputError

    if folder.exists():
        if not folder.is_dir():
            raise InputError(f"{folder} exists and is not a folder")
        return
    parent = next(p for p in folder.absolute().parents if p.exists())
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot make the output folder {folder}: {parent} is not a writable folder")


def _cmd_validate_bake(args) -> int:
    from usdbtf.formats.render_image import write_image, write_srgb_png
    from usdbtf.tools.validate_bake import CAUSES, validate_bake

    out = Path(args.output_dir) if args.output_dir else None
    if out is not None:
        _check_folder_can_be_made(out)  # made once the images exist: a failed validation leaves nothing
    bar = _ProgressBar(not args.quiet)
    bar.UNITS = {"btf render": "sample", "ground truth": "sample", "ground truth, second seed": "sample"}
    bar.UNITS.update({"btf render, second seed": "sample", **{cause[0]: "sample" for cause in CAUSES}})
    try:
        result = validate_bake(
            args.scene,
            camera=args.camera,
            resolution=args.resolution,
            spp=args.spp,
            truth_spp=args.truth_spp,
            bounces=args.bounces,
            truth_bounces=args.truth_bounces,
            seed=args.seed,
            max_flip=args.max_flip,
            min_iou=args.min_iou,
            noise_floor=args.noise_floor,
            explain=args.explain,
            noise=args.noise,
            progress=bar,
        )
    finally:
        bar.close()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_image(out / "btf.exr", result.btf.image, coverage=result.btf.btf_coverage.sum(axis=-1))
        write_image(out / "ground_truth.exr", result.truth.image, coverage=result.truth.btf_coverage.sum(axis=-1))
        write_srgb_png(out / "heatmap.png", result.heatmap())
    if args.json:
        print(json.dumps({"scene": args.scene, **result.as_dict()}, indent=1))
    else:
        for note in result.notes:
            print(f"usdbtf: note: {note}", file=sys.stderr)
        for check in result.checks:
            print(check.line())
        if result.noise_flip is not None:
            print(f"ground-truth noise (two seeds): FLIP mean {result.noise_flip:.3f}")
        for explanation in result.explanations:
            print("\n".join(explanation.lines()))
    failed = [c for c in result.checks if not c.passed]
    if failed:
        print(
            f"usdbtf: error: {len(failed)} of {len(result.checks)} BTF materials failed validation "
            f"({', '.join(c.material for c in failed[:3])}{', ...' if len(failed) > 3 else ''})",
            file=sys.stderr,
        )
        return EXIT_FAILED
    return EXIT_OK


def _cmd_uv(args) -> int:
    from usdbtf.usd.uv_layer import write_uv_layer

    if Path(args.output).suffix not in (".usda", ".usdc", ".usd"):
        raise UsageError(f"output must be a .usda, .usdc or .usd layer, got {args.output}")
    meshes = write_uv_layer(args.scene, args.output, time=args.time)
    print(
        f"wrote {args.output}: st for {len(meshes)} mesh{'es' if len(meshes) != 1 else ''}"
        + (f" ({', '.join(meshes[:4])}{', ...' if len(meshes) > 4 else ''})" if meshes else "")
    )
    return EXIT_OK


def _sample_listing() -> str:
    from usdbtf.tools.samples import SAMPLE_DESCRIPTIONS

    width = max(map(len, SAMPLE_DESCRIPTIONS))
    return "\n".join(f"  {name:<{width}}  {text}" for name, text in SAMPLE_DESCRIPTIONS.items())


def _add_samples_parser(sub) -> None:
    s = sub.add_parser(
        "samples",
        help="write a procedural, periodic sample tile as a stage",
        description="Generate the sample tile NAME and write it as a Z-up stage in metres\n"
        "(the tile is its default prim), ready for 'usdbtf bake'.",
        epilog=f"samples:\n{_sample_listing()}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument("name", metavar="NAME", nargs="?", help="the sample to write (listed below)")
    s.add_argument(
        "--triangles",
        type=_positive_int,
        default=None,
        metavar="N",
        help="about N triangles, within 25%% from ~1k to ~1M (default: the sample's own)",
    )
    s.add_argument("-o", "--output", metavar="PATH", help="output stage (default: NAME.usda in the current folder)")
    s.add_argument(
        "--seed",
        type=_non_negative_int,
        default=0,
        help="seed of the randomised samples (brick, colored_bumps, leather; default 0)",
    )
    s.add_argument("--list", action="store_true", help="list the samples and exit")


class _ProgressBar:
    """tqdm on stderr when it is a terminal; silent otherwise. With USDBTF_PROGRESS=lines (for hosts
    that run usdbtf, such as the Blender add-on), one JSON line per update on stderr instead:
    {"stage": ..., "done": ..., "total": ...}."""

    # What a stage counts: directions for the bake's passes, texels for compression (compress_store
    # reports them block by block).
    UNITS = {"compress": "texel", "export": "block"}

    def __init__(self, enabled: bool):
        self.lines = enabled and os.environ.get("USDBTF_PROGRESS") == "lines"
        self.enabled = enabled and sys.stderr.isatty() and not self.lines
        self.bar = None
        self.stage = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.lines:
            print(json.dumps({"stage": stage, "done": int(done), "total": int(total)}), file=sys.stderr, flush=True)
            return
        if not self.enabled:
            return
        from tqdm import tqdm

        if stage != self.stage:
            self.close()
            self.stage = stage
            self.bar = tqdm(total=total, desc=stage, unit=self.UNITS.get(stage, "dir"), file=sys.stderr, leave=False)
        self.bar.n = done
        self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


# bake options that are settings: (argument, BakeSettings / CompressSettings field)
_SETTING_OPTIONS = (
    ("spp", "spp"),
    ("bounces", "bounces"),
    ("gi", "gi"),
    ("links", "links"),
    ("network_points", "network_points"),
    ("alpha_rays", "alpha_rays"),
    ("shadows", "shadows"),
    ("light_footprint", "light_footprint"),
    ("seed", "seed"),
    ("time", "time"),
    ("beta", "beta"),
    ("max_rmse", "max_rmse"),
    ("max_relative_rmse", "max_relative_rmse"),
    ("max_slice_flip", "max_slice_flip"),
    ("raw_dtype", "raw_dtype"),
    ("compression_method", "method"),
)


def _given_settings(args) -> dict:
    """The settings the command line gave explicitly (field -> value)."""
    from usdbtf.core.directions import parse_directions
    from usdbtf.core.settings import parse_resolution

    given = {field: getattr(args, arg) for arg, field in _SETTING_OPTIONS if getattr(args, arg) is not None}
    if args.directions is not None:
        given["directions"] = parse_directions(args.directions)
    if args.resolution is not None:
        given["resolution"] = parse_resolution(args.resolution)
    if args.keep_raw:
        given["keep_raw"] = True
    return given


def _cmd_bake(args) -> int:
    from usdbtf.core.settings import settings_for

    given = _given_settings(args)
    settings, compress = settings_for({}, given)  # checks every option before the bake starts
    from usdbtf.usd.stage import stage_file  # after the options: bad ones fail first

    source = stage_file(args.stage)
    stage_path, prim_path = source.path, source.prim
    from usdbtf.usd.scene_form import is_scene, open_scene

    if prim_path is None and is_scene(open_scene(stage_path)):
        return _bake_scene(args, stage_path, given)
    if args.in_place:
        raise UsageError("--in-place applies to a scene whose materials carry bake settings (usdbtf assign)")
    from usdbtf.pipeline.bake import bake
    from usdbtf.pipeline.workarea import parse_shard

    shard = parse_shard(args.shard) if args.shard is not None else None
    if shard is not None and args.preview:
        raise UsageError("--preview applies to a whole bake, not to a shard")
    bar = _ProgressBar(not args.quiet)
    try:
        if args.workers is not None or args.scheduler is not None:
            from usdbtf.pipeline.cluster import bake_on_cluster

            summary = bake_on_cluster(
                source,
                args.output,
                settings,
                compress,
                workers=args.workers,
                scheduler=args.scheduler,
                resume=args.resume,
                progress=bar,
            )
        else:
            summary = bake(
                source, args.output, settings, progress=bar, compress=compress, resume=args.resume, shard=shard
            )
    finally:
        bar.close()
    if shard is not None:
        return _print_shard(summary, args.json)
    if args.preview:
        from usdbtf.tools.preview import write_slice_grid
        from usdbtf.usd.bake_layer import open_btf

        write_slice_grid(open_btf(summary["output"]), args.preview)
        summary["preview"] = args.preview
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        s = summary["seconds"]
        print(
            f"baked {summary['output']}: {summary['triangles']} triangles, "
            f"{summary['directions']} view x {summary['directions']} light directions, "
            f"{settings.resolution[0]}x{settings.resolution[1]} texels in {s['total']:.1f} s"
        )
        print(_compression_line(summary["compression"]))
    return EXIT_OK


def _print_shard(summary: dict, as_json: bool) -> int:
    if as_json:
        print(json.dumps(summary, indent=1))
    else:
        k, n = summary["shard"]
        left = summary["view_groups_left"]
        print(
            f"shard {k}/{n} of {summary['output']} done in {summary['seconds']['total']:.1f} s; "
            + (
                f"{left} view groups of other shards left"
                if left
                else f"all shards done: usdbtf merge {summary['output']}"
            )
        )
    return EXIT_OK


def _cmd_merge(args) -> int:
    from usdbtf.pipeline.bake import merge

    bar = _ProgressBar(not args.quiet)
    try:
        if args.workers is not None or args.scheduler is not None:
            from usdbtf.pipeline.cluster import merge_on_cluster

            summary = merge_on_cluster(args.output, workers=args.workers, scheduler=args.scheduler, progress=bar)
        else:
            summary = merge(args.output, progress=bar)
    finally:
        bar.close()
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"merged {summary['output']} in {summary['seconds']['total']:.1f} s")
        print(_compression_line(summary["compression"]))
    return EXIT_OK


def _bake_scene(args, scene: str, given: dict) -> int:
    from usdbtf.pipeline.scenes import bake_scene

    if args.shard is not None or args.resume or args.workers is not None or args.scheduler is not None:
        raise UsageError(
            "--shard, --resume, --workers and --scheduler apply to a tile bake; a scene's bakes are "
            "cached and reused instead"
        )
    if args.preview:
        raise UsageError("--preview applies to a tile bake; preview a scene's materials with their own layers")
    bar = _ProgressBar(not args.quiet)
    try:
        summary = bake_scene(scene, args.output, overrides=given, in_place=args.in_place, progress=bar)
    finally:
        bar.close()
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        for m in summary["materials"]:
            print(f"{m['material']}: {'reused the cached bake' if m['cached'] else 'baked'} {m['tile']}")
        print(f"wrote {summary['output']}")
    return EXIT_OK


def _cmd_compress(args) -> int:
    from usdbtf.core.compress_settings import CompressSettings

    if not args.rate_distortion and (args.methods or args.betas):
        raise UsageError(f"{'--methods' if args.methods else '--betas'} is for --rate-distortion PNG")
    settings = CompressSettings(
        beta=args.beta,
        max_rmse=args.max_rmse,
        max_relative_rmse=args.max_relative_rmse,
        max_slice_flip=args.max_slice_flip,
        method=args.compression_method,
    )
    from usdbtf.pipeline.recompress import compress_bake, rate_distortion

    bar = _ProgressBar(not args.quiet)
    try:
        if args.rate_distortion:
            if args.betas:  # the NMF's rank rule: one method
                points = [(f"β={b:g}", dataclasses.replace(settings, beta=b, method="nmf-pca")) for b in args.betas]
            else:
                from usdbtf.core.compress_settings import METHODS

                methods = args.methods or METHODS
                rmse = dataclasses.replace(settings, max_rmse=None, max_slice_flip=None)
                points = [
                    (f"R={t:g}", dataclasses.replace(rmse, method=m, max_relative_rmse=t))
                    for m in methods
                    for t in args.targets
                ]
                if "tucker" in methods:  # and the visual target, the default
                    limits = settings.slice_flip_limits  # --max-slice-flip, or the default
                    visual = dataclasses.replace(
                        rmse, method="tucker", max_relative_rmse=None, beta=None, max_slice_flip=limits
                    )
                    points.append(("FLIP " + ",".join(f"{x:g}" for x in limits), visual))
            rows = rate_distortion(args.bake, args.rate_distortion, points, progress=bar)
        else:
            report = compress_bake(args.bake, settings, progress=bar)
    finally:
        bar.close()
    if args.rate_distortion:
        if args.json:
            print(json.dumps(rows, indent=1))
        else:
            for r in rows:
                print(
                    f"{r['method']} {r['label']}: ratio 1:{r['ratio']:.0f}, RMSE {r['rmse']:.4f} "
                    f"({100 * r['relative_rmse']:.2f} %), slice FLIP mean "
                    f"{r['flip_mean']:.3f} p95 {r['flip_p95']:.3f}, rank mean {r['rank_mean']:.1f}, "
                    f"{r['seconds']:.1f} s"
                )
            print(f"wrote {args.rate_distortion}")
    elif args.json:
        print(json.dumps(report, indent=1))
    else:
        print(_compression_line(report))
    return EXIT_OK


def _for_people(value):
    """Numbers as people read them: floats to 6 significant digits (a float32 0.45 read back as
    0.44999998807907104 prints as 0.45), inside lists and dicts too; --json keeps full precision."""
    if isinstance(value, float):
        return float(f"{value:.6g}")
    if isinstance(value, (list, tuple)):
        return [_for_people(v) for v in value]
    if isinstance(value, dict):
        return {k: _for_people(v) for k, v in value.items()}
    return value


def _cmd_info(args) -> int:
    from usdbtf.usd.bake_layer import open_btf

    btf = open_btf(args.bake)
    rec = btf.record
    info = {
        "bake": str(btf.path),
        "material": rec.prim_path,
        "format_version": rec.format_version,
        "resolution": list(rec.resolution),
        "directions": len(rec.directions),
        "direction_grid": list(rec.direction_grid) if rec.direction_grid else None,
        "tile_origin_m": list(rec.tile_origin),
        "tile_size_m": list(rec.tile_size),
        "reference_height_m": rec.reference_height,
        "settings": rec.settings,
        "source": rec.source,
        "source_prim": rec.source_prim,
        "bake_hash": rec.bake_hash,
        "raw_store": rec.raw_store,
        "vmf": rec.vmf,
        "albedo": rec.albedo,
        "light_importance": rec.light_importance,
        "warnings": rec.warnings,
    }
    if rec.raw_store:
        info["raw_bytes"] = btf.raw.nbytes_on_disk()
    elif rec.compression:
        info["raw_bytes"] = rec.compression["raw_bytes"]  # deleted: its size as float32 RGB
    paths = btf.texture_paths()
    info["textures"] = [str(p) for p in paths]
    if rec.compression:
        info["compressed_bytes"] = sum(p.stat().st_size for p in paths if p.exists())
        info["compression"] = rec.compression
    for key, name in (("vmf_bytes", rec.vmf), ("light_importance_bytes", rec.light_importance)):
        if name and Path(name).exists():
            info[key] = Path(name).stat().st_size
    if args.json:
        print(json.dumps(info, indent=1))
    else:
        for key, value in info.items():
            if key not in ("compression", "warnings"):
                print(f"{key}: {_for_people(value)}")
        if rec.compression:
            print(_compression_line(rec.compression))
        print(f"warnings: {len(rec.warnings) or 'none'}")
        for warning in rec.warnings:  # what the bake said on stderr, kept for whoever opens it later
            print(f"warning: {warning}")
    return EXIT_OK


def _cmd_assign(args) -> int:
    from usdbtf.core.directions import parse_directions
    from usdbtf.core.settings import parse_resolution
    from usdbtf.usd.scene_form import assign

    settings: dict = {}
    if args.directions is not None:
        grid = parse_directions(args.directions).grid
        if grid is None:
            raise UsageError("assign --directions takes a grid NTxNP (a direction file is a bake option)")
        settings["direction_grid"] = grid
    if args.resolution is not None:
        settings["resolution"] = parse_resolution(args.resolution)
    for key in ("spp", "bounces"):
        if getattr(args, key) is not None:
            settings[key] = getattr(args, key)
    path = assign(args.scene, args.material, args.tile, tuple(args.tile_size) if args.tile_size else None, settings)
    print(f"{args.scene}: {path} bakes {args.tile}")
    return EXIT_OK


def _cmd_validate(args) -> int:
    from usdbtf.usd.checks import validate

    findings = validate(args.stage)
    for f in findings:
        print(f.line())
    failed = any(f.severity == "Error" for f in findings)
    print("Failed!" if failed else "Success!")
    return EXIT_FAILED if failed else EXIT_OK


def _cmd_package(args) -> int:
    from usdbtf.usd.checks import package

    names = package(args.layer, args.output)
    print(f"wrote {args.output}: {len(names)} files")
    return EXIT_OK


def _cmd_export(args) -> int:
    from usdbtf.pipeline.interchange import export_btf

    if args.max_relative_rmse < 0:
        raise UsageError(f"--max-relative-rmse must be 0 or more, got {args.max_relative_rmse}")
    bar = _ProgressBar(True)
    try:
        s = export_btf(
            args.bake,
            args.output,
            args.format,
            components=args.components,
            max_relative_rmse=args.max_relative_rmse,
            progress=bar,
        )
    finally:
        bar.close()
    errors = ", ".join(f"{e:.2%}" for e in s["relative_rmse"])
    print(
        f"wrote {s['output']}: {s['bytes'] / 1e6:.2f} MB, components {'/'.join(map(str, s['components']))} "
        f"(R/G/B), truncation error {errors}, {s['seconds']:.1f} s"
    )
    return EXIT_OK


def _cmd_import(args) -> int:
    from usdbtf.pipeline.interchange import import_btf

    s = import_btf(args.source, args.output)
    w, h = s["resolution"]
    print(
        f"wrote {s['output']}: {w}x{h} texels, {s['directions']} view x {s['directions']} light directions, "
        f"tile {s['tile_size_m'][0] * 1000:.1f} x {s['tile_size_m'][1] * 1000:.1f} mm, compression 1:{s['ratio']:.0f}, "
        f"{s['seconds']:.1f} s"
    )
    return EXIT_OK


def _cmd_blender_addon(args) -> int:
    from usdbtf.tools.blender_addon import write_addon_zip

    names = write_addon_zip(args.output)
    command = shutil.which("usdbtf") or f"{sys.executable} -m usdbtf"
    print(f"wrote {args.output}: {', '.join(names)}; in its preferences, set the usdbtf command to {command}")
    return EXIT_OK


def _cmd_env(args) -> int:
    from usdbtf.usd.schema import env_line

    print(env_line())
    return EXIT_OK


def _cmd_samples(args) -> int:

    from usdbtf.errors import InputError
    from usdbtf.tools.samples import SAMPLES, generate

    if args.list:
        print(_sample_listing())
        return EXIT_OK
    if args.name is None:
        raise UsageError("samples needs a sample NAME, or --list (see usdbtf samples --help)")
    if args.name not in SAMPLES:
        raise UsageError(f"unknown sample {args.name!r}; choose one of {', '.join(SAMPLES)}")
    out = Path(args.output) if args.output else Path(f"{args.name}.usda")
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise UsageError(f"output must be a .usda, .usdc or .usd stage, got {out}")
    if not out.parent.is_dir():
        raise InputError(f"output folder {out.parent} does not exist")
    try:
        spec = generate(args.name, triangles=args.triangles, seed=args.seed)
    except ValueError as exc:
        raise UsageError(f"sample {args.name}: {exc}") from None
    from usdbtf.usd.tile_writer import write_tile_stage

    write_tile_stage(out, spec)
    sx, sy = spec.tile_size
    print(f"wrote {out}: {spec.name}, {spec.triangle_count} triangles, tile {sx * 1000:g} x {sy * 1000:g} mm")
    return EXIT_OK


def _os_error_line(exc: OSError) -> str:
    """An I/O failure in words a pipeline TD can act on: a full disk or a file size limit says so."""
    import errno

    where = f" ({exc.filename})" if exc.filename else ""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"{exc.strerror or 'No space left on device'}{where}: the disk is full, nothing was published"
    if exc.errno == errno.EFBIG or "requested and" in str(exc):  # numpy's word for a short write
        return f"a write was cut short{where} (disk full, or the file size limit of ulimit -f): nothing was published"
    return str(exc)


class _Signals:
    """SIGTERM and Ctrl-C raise in the main thread while main() runs, and the interrupt is recorded:
    raised while compiled code returns or inside a library's cleanup, it can reach main() as another
    error (CPython's SystemError "returned a result with an exception set", with or without the
    interrupt as its cause), and the user must still see "interrupted", not an internal error."""

    def __init__(self) -> None:
        self.received: KeyboardInterrupt | None = None
        self._previous: dict[int, object] = {}

    def _raise(self, signum, frame):
        self.received = Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()
        raise self.received

    def __enter__(self) -> "_Signals":
        if threading.current_thread() is threading.main_thread():
            self._previous[signal.SIGTERM] = signal.signal(signal.SIGTERM, self._raise)
            # An ignored SIGINT (a job started in the background) stays ignored.
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self._previous[signal.SIGINT] = signal.signal(signal.SIGINT, self._raise)
        return self

    def __exit__(self, *exc_info) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def _interrupted(exc: KeyboardInterrupt) -> int:
    """The line and exit code of a bake stopped by SIGTERM (Terminated) or Ctrl-C."""
    if isinstance(exc, Terminated):
        print("usdbtf: terminated", file=sys.stderr)
        return Terminated.exit_code
    print("usdbtf: interrupted", file=sys.stderr)
    return 130


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(format="usdbtf: warning: %(message)s", level=logging.WARNING, stream=sys.stderr)
    parser = build_parser()
    args = parser.parse_args(argv)
    with _Signals() as signals:
        return _run_command(args, signals)


def _run_command(args: argparse.Namespace, signals: _Signals) -> int:
    try:
        return {
            "bake": _cmd_bake,
            "info": _cmd_info,
            "samples": _cmd_samples,
            "compress": _cmd_compress,
            "assign": _cmd_assign,
            "validate": _cmd_validate,
            "package": _cmd_package,
            "export": _cmd_export,
            "import": _cmd_import,
            "blender-addon": _cmd_blender_addon,
            "env": _cmd_env,
            "render": _cmd_render,
            "uv": _cmd_uv,
            "instance": _cmd_instance,
            "compare": _cmd_compare,
            "validate-bake": _cmd_validate_bake,
            "merge": _cmd_merge,
        }[args.command](args)
    except KeyboardInterrupt as exc:
        return _interrupted(exc)
    except Exception as exc:
        if signals.received is not None:  # the interrupt's aftermath, reaching us as another error
            return _interrupted(signals.received)
        return _failed(exc)


def _failed(exc: Exception) -> int:
    """One line on stderr for an error that ended a command, and its exit code."""
    if isinstance(exc, UsdbtfError):
        print(f"usdbtf: error: {exc}", file=sys.stderr)
        return exc.exit_code
    if isinstance(exc, MemoryError):
        print(f"usdbtf: error: out of memory{f': {exc}' if str(exc) else ''}", file=sys.stderr)
        return EXIT_FAILED
    if isinstance(exc, OSError):
        print(f"usdbtf: error: {_os_error_line(exc)}", file=sys.stderr)
        return EXIT_FAILED
    if os.environ.get("USDBTF_DEBUG"):
        raise exc
    print(f"usdbtf: internal error: {type(exc).__name__}: {exc} (set USDBTF_DEBUG=1 for a traceback)", file=sys.stderr)
    return EXIT_FAILED


def run() -> None:
    """The `usdbtf` program: main(), then exit. A bake stopped by a signal or Ctrl-C has cleaned up by
    the time main() returns, but its worker threads may still be tracing a batch nobody will use
    (minutes of a network's visibility rays), and Python's exit would wait for them: so the
    process ends at once."""
    code = main()
    if code in (Terminated.exit_code, 130):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    raise SystemExit(code)


__all__ = ["main", "run", "build_parser"]
