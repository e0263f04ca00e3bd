"""`--gi pathtrace`: the same interreflections by brute-force Monte Carlo path tracing (the reference).

From every direct hit point of a view, N paths (`--links`) of up to `--bounces` vertices are traced
with embree: cosine-sampled directions (the first stratified over the N paths), throughput
pi f / N, Russian roulette after the second bounce. A path does not depend on the light, so each is
traced once per view; every vertex then takes next-event estimation from every light, with the
same light visibility as the rest of the bake (variance shadow maps, or exact shadow rays under
`--shadows exact`). No network, no approximation beyond Monte Carlo noise.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from usdbtf.core.brdf import point_pi_f_cos
from usdbtf.core.materials import ShadingInputs
from usdbtf.core.network import surface_points
from usdbtf.core.sampling import cosine_directions
from usdbtf.core.scene import TileScene
from usdbtf.core.trace import PeriodicTracer
from usdbtf.shade.direct import ViewSamples
from usdbtf.shade.indirect import ROULETTE_AFTER, VISIBILITY_BATCH, LightVisibility, pi_f, roulette


@njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def _vertex_kernel(texel, normal, wo, kd, f0, alpha2, specular, beta, lights, vis, scale, out):
    """out[texel[v], l] += scale * beta[v] * pi f(v; wo, l) cos V_l(v), for every light l (parallel)."""
    for i in prange(lights.shape[0]):
        for v in range(texel.shape[0]):
            if vis[i, v] <= 0:
                continue
            r, g, b = point_pi_f_cos(normal[v], wo[v], lights[i], kd[v], f0[v], alpha2[v], specular[v])
            t = texel[v]
            s = vis[i, v] * scale
            out[t, i, 0] += beta[v, 0] * r * s
            out[t, i, 1] += beta[v, 1] * g * s
            out[t, i, 2] += beta[v, 2] * b * s


def pathtrace_view(
    tracer: PeriodicTracer,
    scene: TileScene,
    view: ViewSamples,
    wo: np.ndarray,
    n_paths: int,
    bounces: int,
    visibility: LightVisibility,
    samples_per_texel: int,
    rng: np.random.Generator,
    out: np.ndarray,
) -> int:
    """Add the indirect light of one view to out (texels, D_lights, 3); returns the path vertices."""
    rows = np.repeat(np.nonzero(view.valid)[0], n_paths)
    texel = rows // samples_per_texel
    position, normal, gn = view.position[rows], view.normal[rows], view.geometric_normal[rows]
    out_dir = np.broadcast_to(np.asarray(wo, np.float64), position.shape)
    inputs = ShadingInputs(view.diffuse[rows], view.f0[rows], np.sqrt(view.alpha2[rows]), view.specular[rows])
    beta = np.full((len(rows), 3), 1.0 / n_paths)
    vertices = 0
    for bounce in range(1, bounces + 1):
        if len(texel) == 0:
            break
        u = rng.random((len(texel), 2))
        if bounce == 1:
            u[:, 0] = (np.tile(np.arange(n_paths), len(texel) // n_paths) + u[:, 0]) / n_paths
        d = cosine_directions(normal, u[:, 0], u[:, 1])
        reflectance = pi_f(normal, out_dir, d, inputs)
        hits = tracer.intersect(tracer.surface_origins(position, gn), d)
        alive = (hits.tri >= 0) & (np.einsum("ij,ij->i", d, gn) > 0.0)
        beta = beta * reflectance
        if bounce > ROULETTE_AFTER:
            beta *= roulette(reflectance, rng)[:, None]
        alive &= beta.max(axis=1) > 0.0
        d, texel, beta = d[alive], texel[alive], beta[alive]
        tri = hits.tri[alive]
        face = scene.face_normals()[tri]
        side = np.where(np.einsum("ij,ij->i", face, -d) > 0.0, 1.0, -1.0)
        pts = surface_points(scene, tri, hits.b1[alive], hits.b2[alive], side)
        position, normal, gn, out_dir = pts.position, pts.normal, pts.geometric_normal, -d
        inputs = ShadingInputs(pts.diffuse, pts.f0, np.sqrt(pts.alpha2), pts.specular)
        _next_event(texel, pts, out_dir, beta, visibility, 1.0 / samples_per_texel, out)
        vertices += len(texel)
    return vertices


def _next_event(texel, pts, out_dir, beta, visibility: LightVisibility, scale: float, out: np.ndarray) -> None:
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    for p0 in range(0, len(texel), VISIBILITY_BATCH):
        sl = slice(p0, min(p0 + VISIBILITY_BATCH, len(texel)))
        vis = visibility(pts.position[sl], pts.normal[sl], pts.geometric_normal[sl])
        _vertex_kernel(
            texel[sl].astype(np.int64),
            f32(pts.normal[sl]),
            f32(out_dir[sl]),
            f32(pts.diffuse[sl]),
            f32(pts.f0[sl]),
            f32(pts.alpha2[sl]),
            np.ascontiguousarray(pts.specular[sl]),
            f32(beta[sl]),
            f32(visibility.lights),
            vis,
            np.float32(scale),
            out,
        )
