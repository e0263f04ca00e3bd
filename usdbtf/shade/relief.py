"""The relief maps of a tile: what a texturing tool bakes for a conventional material.

A BTF is shown only by a BTF-aware renderer. Everywhere else the material's UsdPreviewSurface
fallback is what people see, so the bake gives it the maps a texturing tool (Substance, Marmoset)
would bake from the same geometry, seen straight down the tile's +Z like the view (0, 0, 1):

- height: metres above the tile's lowest point, for `displacement`;
- normal: the shading normal in the tile frame, which is the surface's tangent frame
  (docs/DESIGN.md section 7), for `normal`;
- occlusion: the cosine-weighted share of the sky the surface sees through the periodic tile, for
  `occlusion`;
- coverage: the share of the texel that has geometry under it, for `opacity` where the tile has
  holes;
- diffuse colour, specular colour and roughness: the tile's own UsdPreviewSurface inputs at the
  surface seen, in the specular workflow (a metallic material's (1 - metallic) kd and its F0).

Each is the mean over the texel's jittered samples (holes excluded from height, normal and
occlusion), so that the maps are the texel's footprint average like the BTF's values are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdbtf.core.materials import DIELECTRIC_F0
from usdbtf.core.precomputed import SampleGrid, sample_grid
from usdbtf.core.sampling import cosine_directions
from usdbtf.core.trace import PeriodicTracer
from usdbtf.shade.direct import prepare_view

# Occlusion rays per jittered sample, traced for this many samples at a time (4 M rays: about
# 200 MB of origins and directions).
OCCLUSION_RAYS = 16
OCCLUSION_SAMPLES_AT_ONCE = 2**18
UP = np.array([0.0, 0.0, 1.0])


@dataclass
class ReliefMaps:
    """(H, W) maps, rows iv, columns iu (the BTF's texel order)."""

    height: np.ndarray  # float32, metres above the tile's lowest point (0 in holes)
    normal: np.ndarray  # (H, W, 3) float32, unit, tile frame ((0, 0, 1) in holes)
    occlusion: np.ndarray  # float32 in [0, 1]: 1 sees the whole sky (1 in holes)
    coverage: np.ndarray  # float32 in [0, 1]: share of the texel's samples that hit geometry
    diffuse: np.ndarray  # (H, W, 3) float32, the specular workflow's diffuse colour (0 in holes)
    specular: np.ndarray  # (H, W, 3) float32, its specular colour F0 (0 without a specular lobe)
    roughness: np.ndarray  # float32, GGX roughness (1 without a specular lobe)


def relief_maps(tracer: PeriodicTracer, grid: SampleGrid, rng: np.random.Generator) -> ReliefMaps:
    """Trace the tile straight down at every jittered sample of `grid` and average per texel."""
    scene = tracer.scene
    origins = grid.jittered_origins(rng)
    # Start above the slab, so that geometry lying on the reference plane is hit, not straddled.
    lift = tracer.z_top - grid.z_ref
    hits = tracer.intersect(origins + lift * UP, np.broadcast_to(-UP, origins.shape))
    depth = hits.t - lift
    view = prepare_view(scene, scene.face_normals(), hits.tri, hits.b1, hits.b2, UP)
    hit = view.valid
    h, w, k = grid.height, grid.width, grid.samples_per_texel
    # Samples are texel-major (precompute.hits): k consecutive samples per texel.
    count = hit.reshape(h, w, k).sum(axis=2)

    def texel_mean(values: np.ndarray, empty: float) -> np.ndarray:
        """Per texel, the mean of `values` (N, ...) over its samples that hit; `empty` where none did."""
        keep = hit.reshape(-1, *[1] * (values.ndim - 1))
        total = np.where(keep, values, 0.0).reshape(h, w, k, *values.shape[1:]).sum(axis=2)
        n = count.reshape(h, w, *[1] * (values.ndim - 1))
        return np.where(n > 0, total / np.maximum(n, 1), empty).astype(np.float32)

    normal = texel_mean(view.normal, 0.0)
    normal[count == 0] = UP
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-30)

    sky = np.zeros(len(hit))
    hits_at = np.nonzero(hit)[0]
    for first in range(0, len(hits_at), OCCLUSION_SAMPLES_AT_ONCE):  # bounded memory: a chunk at a time
        idx = hits_at[first : first + OCCLUSION_SAMPLES_AT_ONCE]
        start = tracer.surface_origins(view.position[idx], view.geometric_normal[idx])
        n = np.repeat(view.normal[idx], OCCLUSION_RAYS, axis=0)
        u = rng.random((2, len(n)))
        dirs = cosine_directions(n, u[0], u[1])
        # A shading normal may tip a direction below the geometric surface: that ray is blocked.
        below = np.einsum("ij,ij->i", dirs, np.repeat(view.geometric_normal[idx], OCCLUSION_RAYS, axis=0)) <= 0.0
        blocked = tracer.occluded(np.repeat(start, OCCLUSION_RAYS, axis=0), dirs) | below
        sky[idx] = 1.0 - blocked.reshape(-1, OCCLUSION_RAYS).mean(axis=1)
    return ReliefMaps(
        height=texel_mean(grid.z_ref - depth - scene.z_min, 0.0),
        normal=normal,
        occlusion=texel_mean(sky, 1.0),
        coverage=(count / k).astype(np.float32),
        diffuse=texel_mean(view.diffuse, 0.0),
        specular=texel_mean(np.where(view.specular[:, None], view.f0, 0.0), 0.0),
        # prepare_view's alpha2 is roughness^4 (alpha = roughness^2)
        roughness=texel_mean(np.where(view.specular, np.sqrt(np.sqrt(view.alpha2)), 1.0), 1.0),
    )


# The relief maps are this many times finer than the BTF's texels (at most RELIEF_MAX_SIZE a
# side): a normal map at a 64-texel BTF's resolution would blur the relief that the fallback is for.
RELIEF_SCALE = 4
RELIEF_MAX_SIZE = 1024
RELIEF_SPP = 3
# The fallback's random streams: apart from the bake's (precompute.hits.direction_rng).
RELIEF_STREAM = 0xFA11BAC


def fallback_maps(
    tracer: PeriodicTracer, resolution: tuple[int, int], seed: int, albedo: np.ndarray
) -> dict[str, np.ndarray]:
    """The UsdPreviewSurface fallback's maps, by the input each drives (formats.textures.FALLBACK_MAPS),
    RELIEF_SCALE times finer than the BTF's W x H texels. Opacity only for a tile with holes.

    albedo : (H, W, 3) the BTF's mean albedo (pipeline.bake.mean_albedo). The diffuse colour is the
    tile's own, darkened per BTF texel and channel so that its mean is at most that albedo: the
    shadowing and occlusion the BTF shows and a flat surface with a normal map cannot. (Measured on
    the brick wall: FLIP against the ground truth 0.177 with the tile's colour alone, 0.083 darkened.)
    """
    w, h = resolution
    scale = max(1, min(RELIEF_SCALE, RELIEF_MAX_SIZE // max(w, h)))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), RELIEF_STREAM]))
    relief = relief_maps(tracer, sample_grid(tracer.scene, w * scale, h * scale, RELIEF_SPP), rng)
    texel_mean = relief.diffuse.reshape(h, scale, w, scale, 3).mean(axis=(1, 3))
    darkening = np.clip(np.asarray(albedo, np.float64) / np.maximum(texel_mean, 1e-6), 0.0, 1.0)
    diffuse = relief.diffuse * np.repeat(np.repeat(darkening, scale, axis=0), scale, axis=1)
    maps = {
        "diffuseColor": diffuse.astype(np.float32),
        "specularColor": relief.specular,
        "roughness": relief.roughness,
        "normal": relief.normal,
        "displacement": relief.height,
        "occlusion": relief.occlusion,
    }
    if relief.coverage.min() < 1.0:
        maps["opacity"] = relief.coverage
    if np.all(np.abs(relief.specular - DIELECTRIC_F0) <= 1e-3):
        # Every surface a dielectric of the metallic workflow: the fallback is that workflow itself
        # (metallic 0), which importers read exactly (Blender's takes a specular colour for a tint).
        del maps["specularColor"]
    return maps
