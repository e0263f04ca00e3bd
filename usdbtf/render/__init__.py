"""The reference renderer: USD scenes whose meshes carry BTF materials (docs/CONVENTIONS.md, rendering).

It reads only what a bake publishes (the BTF material and its textures), never the baker's
internals: nothing here imports usdbtf.precompute or usdbtf.shade.
"""


def render(stage_or_path, camera: str | None = None, resolution: tuple[int, int] | None = None, spp: int = 16,
           method: str = "btf", *, seed: int = 0, time: float | None = None, bounces: int | None = None,
           raw: bool = False,
           light_at_hit: bool = False, jitter: bool = True, progress=None):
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
    centres (for tests that compare texel for texel).
    """
    return render_result(stage_or_path, camera=camera, resolution=resolution, spp=spp, method=method, seed=seed,
                         time=time, bounces=bounces, raw=raw, light_at_hit=light_at_hit, jitter=jitter,
                         progress=progress).image


def render_result(stage_or_path, *, time: float | None = None, **options):
    """render() with its statistics and notes (usdbtf.render.pipeline.RenderResult)."""
    from ..usd.render_scene import read_render_scene
    from .pipeline import check_options, render_scene

    check_options(options.get("resolution"), options.get("spp", 16), options.get("bounces"),
                  options.get("method", "btf"), options.get("seed", 0))
    scene = read_render_scene(stage_or_path, time, tiles=options.get("method") == "ground-truth")
    return render_scene(scene, **options)


class _CallableModule(__import__("types").ModuleType):
    """`usdbtf.render(...)` is the render function itself, while `usdbtf.render.camera` etc. stay
    its submodules (a package attribute cannot be both otherwise)."""

    def __call__(self, *args, **kwargs):
        return render(*args, **kwargs)


__import__("sys").modules[__name__].__class__ = _CallableModule
