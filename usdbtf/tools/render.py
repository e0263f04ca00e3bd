"""usdbtf.render: a USD scene whose meshes carry BTF materials, read at the USD boundary and
rendered by the reference renderer (usdbtf.renderer, docs/RENDERING.md)."""

from __future__ import annotations

from os import PathLike
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

if TYPE_CHECKING:
    from usdbtf.renderer.pipeline import RenderResult


def render(
    stage_or_path: str | PathLike | Any,
    camera: str | None = None,
    resolution: tuple[int, int] | None = None,
    spp: int = 16,
    method: str = "btf",
    *,
    seed: int = 0,
    time: float | None = None,
    bounces: int | None = None,
    raw: bool = False,
    light_at_hit: bool = False,
    jitter: bool = True,
    progress: Callable[..., Any] | None = None,
    noise: float | None = None,
) -> np.ndarray:
    """Render a USD scene -> (H, W, 4) float32 linear RGBA (A: the fraction of a pixel's samples
    that hit geometry, where silhouettes and holes show).

    stage_or_path : a scene file or an open Usd.Stage. camera : a UsdGeom.Camera prim path (default:
    the first camera, else one that frames the scene). resolution : (W, H), default 512 wide at
    the camera's aspect. method : "btf" (BTF materials through the shell, with VMF silhouettes),
    "preview" (their UsdPreviewSurface fallback on the base mesh) or "ground-truth" (the tile each
    BTF was baked from, instanced on the mesh as real triangles and path traced).
    bounces : indirect bounces (default 1, and 3 for the ground truth, whose bounces include the
    tile's own interreflections; Russian roulette after 2).
    raw : evaluate the uncompressed BTF a --keep-raw bake kept. light_at_hit : take the light
    direction in the slab of the view hit only (paper Figure 11, right). jitter=False samples pixel
    centres (for tests that compare texel for texel). noise : render until the image's estimated
    relative noise (the RMS of the two halves' difference over 2, over the RMS of the image) is at
    most this, spp samples a pixel at most (checked at 8, 16, 32, ...).
    """
    return render_result(
        stage_or_path,
        camera=camera,
        resolution=resolution,
        spp=spp,
        method=method,
        seed=seed,
        time=time,
        bounces=bounces,
        raw=raw,
        light_at_hit=light_at_hit,
        jitter=jitter,
        progress=progress,
        noise=noise,
    ).image


def render_result(stage_or_path: str | PathLike | Any, *, time: float | None = None, **options: Any) -> RenderResult:
    """render() with its statistics and notes (usdbtf.renderer.pipeline.RenderResult)."""
    from usdbtf.renderer.pipeline import check_options, render_scene
    from usdbtf.usd.render_scene import read_render_scene

    check_options(
        options.get("resolution"),
        options.get("spp", 16),
        options.get("bounces"),
        options.get("method", "btf"),
        options.get("seed", 0),
        options.get("noise"),
    )
    scene = read_render_scene(stage_or_path, time, tiles=options.get("method") == "ground-truth")
    return render_scene(scene, **options)
