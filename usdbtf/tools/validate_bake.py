"""validate_bake(): render a baked scene with its BTFs and with their ground truth, and compare the
two per BTF material, the check an asset pipeline runs before a BTF ships.

Both renders use the scene's camera and lights and the same pixel filter; the ground truth is the
tile each BTF was baked from, instanced on the surface and path traced (usdbtf.renderer.instancing),
which shares no BTF or VMF code with the BTF render. Each material is judged over its own pixels
(those whose first hit is on it in either render) by its mean FLIP and its alpha coverage IoU.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdbtf.core.compare import Comparison, compare_images, flip_error, heatmap
from usdbtf.core.compress_settings import DEFAULT_MAX_SLICE_FLIP
from usdbtf.errors import InputError, UsageError
from usdbtf.renderer.btf_eval import BtfLookups

# Defaults: the thresholds the paper's comparisons meet (docs/VALIDATION.md), and the budget.
MAX_FLIP = 0.10
MIN_IOU = 0.95
BTF_SPP = 16
TRUTH_SPP = 64
WIDTH = 256


@dataclass
class MaterialCheck:
    material: str
    comparison: Comparison | None  # None: the camera does not see the material
    max_flip: float
    min_iou: float

    @property
    def passed(self) -> bool:
        m = self.comparison.mapped if self.comparison is not None else None
        return m is not None and m.pixels > 0 and m.flip_mean <= self.max_flip and m.coverage_iou >= self.min_iou

    def line(self) -> str:
        m = self.comparison.mapped if self.comparison is not None else None
        if m is None or m.pixels == 0:
            return f"{self.material}: not seen by the camera, not checked (choose another with --camera): FAILED"
        verdict = "ok" if self.passed else "FAILED"
        return (
            f"{self.material}: FLIP mean {m.flip_mean:.3f} (max {self.max_flip:g}), p95 {m.flip_p95:.3f}, "
            f"coverage IoU {m.coverage_iou:.3f} (min {self.min_iou:g}), RMSE {m.rmse:.4f}, "
            f"{m.pixels} px: {verdict}"
        )

    def as_dict(self) -> dict:
        return {
            "material": self.material,
            "passed": self.passed,
            "max_flip": self.max_flip,
            "min_iou": self.min_iou,
            **({} if self.comparison is None else self.comparison.as_dict()),
        }


# validate-bake --explain: each cause of a BTF render's error, the render variant that changes
# that part alone (render_scene options), and the setting a pipeline user would change.
CAUSES = (
    (
        "compression",
        "the raw BTF instead of the compressed one",
        {"raw": True},
        "re-compress tighter (usdbtf compress OUT.usda --max-slice-flip MEAN,P95 under the default "
        + ",".join(f"{x:g}" for x in DEFAULT_MAX_SLICE_FLIP)
        + ")",
    ),
    (
        "view interpolation",
        "grid views blended at one texel instead of following parallax",
        {"lookups": BtfLookups(view_interpolation="blend")},
        "more --directions (the view grid is coarse for this geometry's parallax)",
    ),
    (
        "light interpolation and shadows",
        "grid lights blended with their shadows cross-faded instead of kept",
        {"lookups": BtfLookups(shadow_interpolation="blend")},
        "more --directions (the light grid is coarse for these shadows and highlights)",
    ),
    (
        "light direction",
        "the light direction taken at the hit instead of traced through the slabs",
        {"light_at_hit": True},
        "a finer mesh, or a smaller tile against the surface's curvature",
    ),
    (
        "texel resolution and filtering",
        "the nearest texel instead of four blended",
        {"lookups": BtfLookups(texel_filter="nearest")},
        "more --resolution (the texels are coarse against the pixels)",
    ),
    (
        "pixel footprint",
        "every lookup at the texels' own level instead of its footprint's",
        {"lookups": BtfLookups(footprint_filter="none")},
        "more --spp if the figure falls instead (the filter averages each sample's share of the pixel, "
        + "which shrinks as the samples grow)",
    ),
)


# The cause of --explain whose variant is a ground truth instead: the meso-geometry path traced with
# the bake's own bounces (the interreflections the BTF holds), against the BTF render as it is.
DEPTH_CAUSE = (
    "interreflection depth",
    "the ground truth at the bake's --bounces",
    "bake more --bounces (the ground truth's light bounces more often in the tile than the bake's)",
)
# Causes whose variant takes that part's error away (rather than adding to it).
REMOVING_CAUSES = ("compression", DEPTH_CAUSE[0])


@dataclass
class CauseFigure:
    """One row of --explain for one material: the FLIP against the ground truth of the variant
    that changes one part of the BTF render (None: not measured, with why in `note`)."""

    cause: str
    variant: str
    flip: float | None
    default_flip: float
    advice: str
    note: str = ""

    @property
    def difference(self) -> float | None:
        return None if self.flip is None else self.flip - self.default_flip

    def line(self) -> str:
        if self.flip is None:
            return f"  {self.cause}: not measured ({self.note})"
        d = self.difference
        if self.cause in REMOVING_CAUSES:  # the variant is the render without this error
            share = f"accounts for {-d:+.3f}" if abs(d) >= 0.005 else "accounts for none of it"
            return f"  {self.cause}: FLIP {self.flip:.3f} with {self.variant} ({share}); if large: {self.advice}"
        return (
            f"  {self.cause}: FLIP {self.flip:.3f} with {self.variant} ({d:+.3f}); "
            f"a large rise says this part matters here: {self.advice}"
        )

    def as_dict(self) -> dict:
        return {
            "cause": self.cause,
            "variant": self.variant,
            "flip_mean": self.flip,
            "difference": self.difference,
            "advice": self.advice,
            "note": self.note,
        }


@dataclass
class Explanation:
    """validate-bake --explain for one material: the noise floors and one CauseFigure per cause."""

    material: str
    flip: float
    btf_noise: float | None
    truth_noise: float | None
    causes: list[CauseFigure]

    def lines(self) -> list[str]:
        noise = (
            f"  Monte Carlo noise: two seeds differ by FLIP {_fmt(self.btf_noise)} (BTF) and "
            f"{_fmt(self.truth_noise)} (ground truth); the figure is bias only where both are well "
            "under it: raise --spp and --truth-spp until they are"
        )
        return [f"{self.material}: FLIP mean {self.flip:.3f}, explained:", noise] + [c.line() for c in self.causes]

    def as_dict(self) -> dict:
        return {
            "material": self.material,
            "flip_mean": self.flip,
            "btf_noise_flip": self.btf_noise,
            "truth_noise_flip": self.truth_noise,
            "causes": [c.as_dict() for c in self.causes],
        }


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


@dataclass
class BakeValidation:
    checks: list[MaterialCheck]
    btf: object  # usdbtf.renderer.pipeline.RenderResult
    truth: object
    noise_flip: float | None = None  # mean FLIP between two seeds of the ground truth, when measured
    notes: list[str] = field(default_factory=list)
    explanations: list[Explanation] = field(default_factory=list)  # --explain, per material

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def as_dict(self) -> dict:
        return {
            "passed": self.passed,
            "materials": [c.as_dict() for c in self.checks],
            "ground_truth_noise_flip": self.noise_flip,
            "btf_stats": self.btf.stats,
            "truth_stats": self.truth.stats,
            "notes": self.notes,
            **({"explain": [e.as_dict() for e in self.explanations]} if self.explanations else {}),
        }

    def heatmap(self) -> np.ndarray:
        return heatmap(self.truth.image, self.btf.image)


def validate_bake(
    scene_path,
    *,
    camera: str | None = None,
    resolution: tuple[int, int] | None = None,
    spp: int = BTF_SPP,
    truth_spp: int = TRUTH_SPP,
    bounces: int | None = None,
    truth_bounces: int | None = None,
    seed: int = 0,
    max_flip: float = MAX_FLIP,
    min_iou: float = MIN_IOU,
    noise_floor: bool = False,
    explain: bool = False,
    noise: float | None = None,
    progress=None,
) -> BakeValidation:
    """Render scene_path with --method btf and ground-truth and compare them per BTF material.
    noise_floor: render the ground truth with a second seed too. explain: render the variants of
    CAUSES and the BTF with a second seed too (implies noise_floor), for BakeValidation.explanations.
    noise: render every image to this estimated relative noise (render_scene's noise), spp and
    truth_spp samples at most."""
    from usdbtf.core.render_scene import RenderScene
    from usdbtf.renderer.pipeline import DEFAULT_BOUNCES, BtfCache, check_options, render_scene
    from usdbtf.usd.render_scene import read_render_scene

    for name, value, lo, hi in (("max_flip", max_flip, 0.0, 1.0), ("min_iou", min_iou, 0.0, 1.0)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
            raise UsageError(f"{name} must be a number in [{lo:g}, {hi:g}], got {value!r}")
    check_options(resolution, truth_spp, truth_bounces, "ground-truth", seed, noise)
    scene: RenderScene = read_render_scene(scene_path, tiles=True)
    if not scene.btf_materials:
        raise InputError(f"{scene_path}: the scene has no BTF material to validate")
    if resolution is None:
        cam = scene.find_camera(camera)
        resolution = (WIDTH, WIDTH if cam is None else max(1, round(WIDTH / cam.aspect)))

    def stage(label):  # each render's progress under its own name
        return None if progress is None else (lambda _, done, total: progress(label, done, total))

    common = {"camera": camera, "resolution": resolution, "noise": noise}
    btfs = BtfCache()  # every BTF render below reads and decodes the BTFs once
    btf = render_scene(
        scene, spp=spp, bounces=bounces, method="btf", seed=seed, progress=stage("btf render"), cache=btfs, **common
    )
    truth = render_scene(
        scene,
        spp=truth_spp,
        bounces=truth_bounces,
        method="ground-truth",
        seed=seed,
        progress=stage("ground truth"),
        **common,
    )
    notes = list(dict.fromkeys(btf.notes + truth.notes))
    noise = None
    other = None
    if noise_floor or explain:
        other = render_scene(
            scene,
            spp=truth_spp,
            bounces=truth_bounces,
            method="ground-truth",
            seed=seed + 1,
            progress=stage("ground truth, second seed"),
            **common,
        )
        mask = np.maximum(truth.btf_coverage, other.btf_coverage).max(axis=-1) > 0
        noise = float(flip_error(truth.image[..., :3], other.image[..., :3])[mask].mean()) if mask.any() else None
    checks = []
    flip_map = flip_error(truth.image[..., :3], btf.image[..., :3])  # once for every material's mask
    for k, name in enumerate(btf.btf_materials):
        mask = np.maximum(btf.btf_coverage[..., k], truth.btf_coverage[..., k]) > 0
        comparison = compare_images(truth.image, btf.image, mask, flip_map) if mask.any() else None
        checks.append(MaterialCheck(name, comparison, float(max_flip), float(min_iou)))
    result = BakeValidation(checks=checks, btf=btf, truth=truth, noise_flip=noise, notes=notes)
    if explain:

        def variant(label, seed=seed, **options):
            return render_scene(
                scene,
                spp=spp,
                bounces=bounces,
                method="btf",
                seed=seed,
                progress=stage(label),
                cache=btfs,
                **common,
                **options,
            )

        def truth_at(bake_bounces: int):
            return render_scene(
                scene,
                spp=truth_spp,
                bounces=bake_bounces,
                method="ground-truth",
                seed=seed,
                progress=stage(f"ground truth at {bake_bounces} bounces"),
                **common,
            )

        btf_again = variant("btf render, second seed", seed=seed + 1)
        truth_depth = DEFAULT_BOUNCES["ground-truth"] if truth_bounces is None else truth_bounces
        depth = [_bake_bounces(scene.materials[k].btf) for k in scene.btf_materials]
        result.explanations = _explain(result, variant, btf_again, other, depth, truth_depth, truth_at)
    return result


def _bake_bounces(record) -> int | None:
    """The --bounces a material's BTF was baked with (None when its record does not say)."""
    value = record.settings.get("bounces") if record is not None else None
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _explain(
    result: BakeValidation, variant, btf_again, truth_again, depth, truth_bounces, truth_at
) -> list[Explanation]:
    """One Explanation per seen material: each CAUSES variant rendered (variant(label, **options))
    and compared with the ground truth over the material's pixels; then the interreflection depth:
    the BTF render against the ground truth rendered with the material's bake bounces (depth[k];
    truth_at(bounces) renders it, once per distinct count), where they differ from truth_bounces."""
    btf, truth = result.btf, result.truth
    depth_maps = {
        b: flip_error(truth_at(b).image[..., :3], btf.image[..., :3])
        for b in sorted({b for b in depth if b is not None and b != truth_bounces})
    }
    figures = {}  # cause -> (flip per material index, or None with a note)
    for cause, _, options, _ in CAUSES:
        try:
            image = variant(cause, **options).image
        except InputError as e:  # a bake without --keep-raw has no raw BTF: said, not fatal
            figures[cause] = (None, str(e).split(": ", 1)[-1])
            continue
        flip_map = flip_error(truth.image[..., :3], image[..., :3])
        figures[cause] = (flip_map, "")
    btf_noise_map = flip_error(btf.image[..., :3], btf_again.image[..., :3])
    truth_noise_map = flip_error(truth.image[..., :3], truth_again.image[..., :3])
    out = []
    for k, check in enumerate(result.checks):
        if check.comparison is None or check.comparison.mapped is None or check.comparison.mapped.pixels == 0:
            continue
        mask = np.maximum(btf.btf_coverage[..., k], truth.btf_coverage[..., k]) > 0
        default = check.comparison.mapped.flip_mean
        rows = []
        for cause, text, _, advice in CAUSES:
            flip_map, note = figures[cause]
            value = None if flip_map is None else float(flip_map[mask].mean())
            rows.append(CauseFigure(cause, text, value, default, advice, note))
        cause, text, advice = DEPTH_CAUSE
        b = depth[k]
        if b is None or b == truth_bounces:
            note = (
                "the bake's record gives no --bounces"
                if b is None
                else f"the bake's {b} bounces are the ground truth's"
            )
            rows.append(CauseFigure(cause, text, None, default, advice, note))
        else:
            value = float(depth_maps[b][mask].mean())
            rows.append(CauseFigure(cause, f"{text} ({b}, not {truth_bounces})", value, default, advice))
        out.append(
            Explanation(
                check.material,
                default,
                float(btf_noise_map[mask].mean()),
                float(truth_noise_map[mask].mean()),
                rows,
            )
        )
    return out
