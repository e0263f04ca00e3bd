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
from usdbtf.errors import InputError, UsageError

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


@dataclass
class BakeValidation:
    checks: list[MaterialCheck]
    btf: object  # usdbtf.renderer.pipeline.RenderResult
    truth: object
    noise_flip: float | None = None  # mean FLIP between two seeds of the ground truth, when measured
    notes: list[str] = field(default_factory=list)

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
    progress=None,
) -> BakeValidation:
    """Render scene_path with --method btf and ground-truth and compare them per BTF material."""
    from usdbtf.core.render_scene import RenderScene
    from usdbtf.renderer.pipeline import check_options, render_scene
    from usdbtf.usd.render_scene import read_render_scene

    for name, value, lo, hi in (("max_flip", max_flip, 0.0, 1.0), ("min_iou", min_iou, 0.0, 1.0)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
            raise UsageError(f"{name} must be a number in [{lo:g}, {hi:g}], got {value!r}")
    check_options(resolution, truth_spp, truth_bounces, "ground-truth", seed)
    scene: RenderScene = read_render_scene(scene_path, tiles=True)
    if not scene.btf_materials:
        raise InputError(f"{scene_path}: the scene has no BTF material to validate")
    if resolution is None:
        cam = scene.find_camera(camera)
        resolution = (WIDTH, WIDTH if cam is None else max(1, round(WIDTH / cam.aspect)))

    def stage(label):  # each render's progress under its own name
        return None if progress is None else (lambda _, done, total: progress(label, done, total))

    common = {"camera": camera, "resolution": resolution}
    btf = render_scene(scene, spp=spp, bounces=bounces, method="btf", seed=seed, progress=stage("btf render"), **common)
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
    if noise_floor:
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
    return BakeValidation(checks=checks, btf=btf, truth=truth, noise_flip=noise, notes=notes)
