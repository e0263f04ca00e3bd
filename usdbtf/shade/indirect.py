"""Interreflections (paper 3.2.2): L = L_dir + L_ind through the network of points.

Normalisation (what makes the estimator converge to the rendering equation). All radiances are in
the BTF's unit, pi * L / E_perp. At a surface point x seen from w_o, the indirect term is

    L_ind(x, w_o) = integral over the hemisphere of f(x; w_o, w) L(y(w) -> x) cos dw.

* From a direct hit point, N1 link directions are drawn from the cosine density cos / pi
  (stratified), so each link's weight is pi f(x; w_o, w) / N1, and a ray that escapes counts 0:
  the hit fraction is alpha(x), estimated by the N1 link rays themselves. (The paper estimates
  alpha at direct hit points with 256 extra rays; at 64^2 texels x 6^2 samples x 512 views that is
  1.9e10 rays, hours on two cores, for a factor the link rays already estimate without bias.)
* A network point y has one link, drawn from the cosine density *conditioned on hitting geometry*
  (retried until it hits), whose density is cos / (pi alpha(y)); its weight is therefore
  alpha(y) pi f(y; out, w): alpha is the cosine-weighted occluded fraction (`precompute/network.py`).
* The linked point is the network point nearest the ray's hit, chosen by form factor: as the
  network gets denser it converges to the hit point, and the estimator to the integral.

So with Lam(y) = pi L arriving at y along its link from z = link(y), and bounces counted as the
paper counts them,

    Lam_1(y) = pi f(z; -w_y, w_l) cos V_l(z)                       (direct light at z toward y)
    Lam_b(y) = Lam_1(y) + rr_b(y) alpha(z) pi f(z; -w_y, w_z) Lam_{b-1}(z)
    BTF_ind(x) = sum_links pi f(x; w_o, w)/N1 [pi f(y; -w, w_l) cos V_l(y) + alpha(y) pi f(y; -w, w_y) Lam_{B-1}(y)]

with Russian roulette rr_b in {0, 1/q}: a chain continues past its second bounce with probability
q = min(1, the largest channel of its reflectance factor), the same for every light. The network's
Lam for a light is computed once and reused by every view: no ray is traced per (view, light).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from usdbtf.core.brdf import ZERO, evaluate_pi_f_cos, half_vector_terms, specular_common, view_specular_factor
from usdbtf.core.materials import ShadingInputs
from usdbtf.core.network import Network, SurfacePoints, connect, network_rng
from usdbtf.core.sampling import cosine_directions
from usdbtf.core.trace import PeriodicTracer
from usdbtf.shade.direct import ViewSamples
from usdbtf.shade.stack import stack_f32
from usdbtf.shade.visibility import MapFrame, vsm_visibility

# Light visibility of many points is computed for this many points at a time (bounded memory).
VISIBILITY_BATCH = 1 << 16
# The network's radiance is chained for this many lights at a time (points x 3 x this float64).
RADIANCE_LIGHTS = 32
# A link ray that hits geometry but cannot be connected is redrawn up to this many times.
CONNECT_RETRIES = 2
# Russian roulette starts after this many bounces.
ROULETTE_AFTER = 2
# The gathering kernel sums this many lights at a time (a texel's sums of them on the stack, 12 KB).
LIGHT_CHUNK = 1024
# The specular loop holds cos_i at least this (where the light is behind the point its lobe is dropped).
LOBE_EPS = np.float32(1e-6)


def pi_f(normal, wo, wi, inputs: ShadingInputs) -> np.ndarray:
    """(N, 3) reflectance factor pi * f(wi, wo) at N points (0 where wi or wo is below)."""
    cos_i = np.einsum("ij,ij->i", np.asarray(normal, np.float64), np.asarray(wi, np.float64))
    return evaluate_pi_f_cos(normal, wo, wi, inputs) / np.maximum(cos_i, 1e-12)[:, None]


def _inputs(points: SurfacePoints, rows) -> ShadingInputs:
    return ShadingInputs(points.diffuse[rows], points.f0[rows], np.sqrt(points.alpha2[rows]), points.specular[rows])


# -- light visibility at arbitrary points -----------------------------------------------------


@njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def _vsm_points(coords, normals, lights, light_consts, shadow_maps, out):
    rows, cols = shadow_maps.shape[1], shadow_maps.shape[2]
    for i in prange(lights.shape[0]):
        kx, ky, inv_wz = light_consts[i, 0], light_consts[i, 1], light_consts[i, 2]
        bias, min_var = light_consts[i, 3], light_consts[i, 4]
        light_map = shadow_maps[i].ravel()
        for k in range(coords.shape[0]):
            ndl = normals[k, 0] * lights[i, 0] + normals[k, 1] * lights[i, 1] + normals[k, 2] * lights[i, 2]
            v = vsm_visibility(
                coords[k, 0], coords[k, 1], coords[k, 2], kx, ky, inv_wz, bias, min_var, light_map, rows, cols
            )
            out[i, k] = v if ndl > 0 else np.float32(0.0)


@dataclass
class LightVisibility:
    """How light visibility is found at points that are not primary hits: the variance shadow
    maps (`shadow_maps`, placed by `frame`) or exact shadow rays (`tracer`)."""

    lights: np.ndarray  # (D, 3) float64
    frame: MapFrame
    shadow_maps: np.ndarray | None = None
    tracer: PeriodicTracer | None = None

    def __call__(self, position: np.ndarray, normal: np.ndarray, geometric_normal: np.ndarray) -> np.ndarray:
        """(D, N) float32 visibility of every light at N points, 0 where it is behind the surface."""
        if self.shadow_maps is not None:
            out = np.zeros((len(self.lights), len(position)), np.float32)
            coords = self.frame.point_coords(position).astype(np.float32)
            _vsm_points(
                coords,
                np.ascontiguousarray(normal, np.float32),
                self.lights.astype(np.float32),
                self.frame.light_constants(self.lights),
                self.shadow_maps,
                out,
            )
            return out
        return self.tracer.light_visibility(position, normal, geometric_normal, self.lights)


# -- the network's radiance, once per light ----------------------------------------------------


def roulette(reflectance: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N,) path weights after Russian roulette: 1/q with probability q, else 0."""
    q = np.clip(reflectance.max(axis=1), 0.0, 1.0)
    survive = rng.random(len(q)) < q
    return np.where(survive, 1.0 / np.maximum(q, 1e-12), 0.0)


def chain_factors(net: Network) -> np.ndarray:
    """(M, 3) alpha(z) pi f(z; -w_y, w_z) of every point y linked to a point z that has a link."""
    pts = net.points
    m = len(net)
    out = np.zeros((m, 3))
    rows = np.nonzero(net.link >= 0)[0]
    z = net.link[rows]
    rows, z = rows[net.link[z] >= 0], z[net.link[z] >= 0]
    if len(rows):
        out[rows] = net.alpha[z, None] * pi_f(pts.normal[z], -net.link_dir[rows], net.link_dir[z], _inputs(pts, z))
    return out


def network_radiance(net: Network, visibility: LightVisibility, bounces: int, seed: int) -> np.ndarray:
    """(M, 4, D) float32 per network point y, quantity and light l: [cos V_l(y), Lam_{B-1}(y) RGB].

    Laid out point-major so that a link reads every light of its point from one contiguous row,
    each quantity over the lights in order, so that the gathering kernel's light loop runs on
    consecutive values (it vectorises).
    """
    pts = net.points
    lights = visibility.lights
    m, n_lights = len(net), len(lights)
    table = np.zeros((m, 4, n_lights), np.float32)
    if m == 0:
        return table
    linked = np.nonzero(net.link >= 0)[0]
    z = net.link[linked]
    chain = chain_factors(net)[linked]
    rng = network_rng(seed, 3)
    weights = [roulette(chain, rng) if b > ROULETTE_AFTER else np.ones(len(linked)) for b in range(2, bounces)]
    for p0 in range(0, m, VISIBILITY_BATCH):
        sl = slice(p0, min(p0 + VISIBILITY_BATCH, m))
        vis = visibility(pts.position[sl], pts.normal[sl], pts.geometric_normal[sl])  # (D, n)
        cos = pts.normal[sl] @ lights.T  # (n, D), in place from here: the table's layout
        np.clip(cos, 0.0, None, out=cos)
        table[sl, 0] = np.multiply(cos, vis.T, out=cos)
    if bounces < 2 or len(linked) == 0:
        return table
    back = -net.link_dir[linked]
    inputs = _inputs(pts, z)
    normal = pts.normal[z]
    # Lam of RADIANCE_LIGHTS lights at a time, light-major, then into the table's rows at once:
    # written a light at a time, every point's row was revisited 512 times (a quarter of the time).
    block = np.empty((max(1, min(RADIANCE_LIGHTS, n_lights)), m, 3))
    for i0 in range(0, n_lights, len(block)):
        count = min(len(block), n_lights - i0)
        for k in range(count):
            wi = lights[i0 + k]
            # Direct light at z toward y, then the chain, bounce by bounce.
            v = table[z, 0, i0 + k] / np.maximum(normal @ wi, 1e-12)
            direct = evaluate_pi_f_cos(normal, back, np.broadcast_to(wi, normal.shape), inputs) * v[:, None]
            lam = np.zeros((m, 3))
            lam[linked] = direct
            for w in weights:
                nxt = np.zeros((m, 3))
                nxt[linked] = direct + (chain * w[:, None]) * lam[z]
                lam = nxt
            block[k] = lam
        table[:, 1:, i0 : i0 + count] = block[:count].transpose(1, 2, 0)
    return table


# -- the links of one view's direct hit points -----------------------------------------------------


@dataclass
class ViewLinks:
    """N1 links per direct hit sample of one view, in sample order (L = samples x N1)."""

    target: np.ndarray  # (L,) int32 network point, 0 where the link missed (weights are 0)
    diffuse_weight: np.ndarray  # (L, 3) float32 pi f(x)/N1 * kd(y): multiplies cos V_l(y)
    chain_weight: np.ndarray  # (L, 3) float32 pi f(x)/N1 * alpha(y) pi f(y; -w, w_y): multiplies Lam(y)
    weight: np.ndarray  # (L, 3) float32 pi f(x)/N1, for the specular lobe of y
    back: np.ndarray  # (L, 3) float32 unit direction from y toward x
    specular: np.ndarray  # (L,) bool: y has a specular lobe
    count: int  # links that carry light (a weight above 0)


def link_view(
    tracer: PeriodicTracer,
    net: Network,
    view: ViewSamples,
    wo: np.ndarray,
    n1: int,
    rng: np.random.Generator,
    bounces: int,
) -> ViewLinks:
    """Connect every direct hit point of a view to N1 network points (stratified cosine directions)."""
    n = len(view.valid)
    total = n * n1
    rows = np.nonzero(view.valid)[0]
    link_rows = (rows[:, None] * n1 + np.arange(n1)).ravel()
    src = np.repeat(rows, n1)
    u = rng.random((len(src), 3))
    u[:, 0] = (np.tile(np.arange(n1), len(rows)) + u[:, 0]) / n1
    y = np.full(len(src), -1, np.int64)
    unit = np.zeros((len(src), 3))
    todo = np.arange(len(src))
    for _ in range(1 + CONNECT_RETRIES):
        d = cosine_directions(view.normal[src[todo]], u[todo, 0], u[todo, 1])
        y[todo], unit[todo], hit = connect(
            tracer,
            net.index,
            net.points.normal,
            net.spacing,
            view.position[src[todo]],
            view.normal[src[todo]],
            view.geometric_normal[src[todo]],
            d,
            u[todo, 2],
        )
        # A ray that hit geometry but found no visible network point to connect to is drawn again
        # (an escape is a true 0): dropping it would darken creases, where such rays are common.
        todo = todo[hit & (y[todo] < 0)]
        u[todo] = rng.random((len(todo), 3))
    ok = y >= 0
    link_rows, src, y, unit = link_rows[ok], src[ok], y[ok], unit[ok]
    x_inputs = ShadingInputs(view.diffuse[src], view.f0[src], np.sqrt(view.alpha2[src]), view.specular[src])
    w = pi_f(view.normal[src], np.broadcast_to(wo, unit.shape), unit, x_inputs) / n1
    pts = net.points

    def per_link(values: np.ndarray) -> np.ndarray:
        """(linked, 3) values of the linked rows -> (L, 3) float32, 0 for the links that missed."""
        out = np.zeros((total, 3), np.float32)
        out[link_rows] = values
        return out

    chain = np.zeros((len(y), 3))
    if bounces >= 2:
        has = net.link[y] >= 0
        yy = y[has]
        chain[has] = w[has] * net.alpha[yy, None] * pi_f(pts.normal[yy], -unit[has], net.link_dir[yy], _inputs(pts, yy))
    target = np.zeros(total, np.int32)
    target[link_rows] = y
    specular = np.zeros(total, bool)
    specular[link_rows] = pts.specular[y]
    return ViewLinks(
        target,
        per_link(w * pts.diffuse[y]),
        per_link(chain),
        per_link(w),
        per_link(-unit),
        specular,
        int(np.count_nonzero(w.max(axis=1, initial=0.0) > 0)),
    )


# -- the render pass: every light of one view ----------------------------------------------------


@njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def _indirect_kernel(
    links_per_texel,
    target,
    diffuse_weight,
    chain_weight,
    weight,
    back,
    specular,
    pt_normal,
    pt_f0,
    pt_alpha2,
    light_axes,
    table,
    scale,
    out,
):
    """out[t, l] += scale * sum over the links of texel t of their indirect light, for every light l.
    The light loop is innermost: a link reads its point's rows of `table` (all lights) in order.
    The sums are kept per colour in stack buffers (stack.py) of LIGHT_CHUNK lights, so that LLVM
    can tell them from the table and vectorise the light loop. The specular lobe of a linked point
    is evaluated for every light without a branch (a select, not a `continue`), with the link's
    own terms taken out of the loop and the lights as three coordinate rows (light_axes (3, D)),
    so that it vectorises too: lights behind the point or in its shadow give 0."""
    n_lights = light_axes.shape[1]
    n_texels = out.shape[0]
    lx, ly, lz = light_axes[0], light_axes[1], light_axes[2]
    for t in prange(n_texels):
        acc0, acc1, acc2 = stack_f32(LIGHT_CHUNK), stack_f32(LIGHT_CHUNK), stack_f32(LIGHT_CHUNK)
        for i0 in range(0, n_lights, LIGHT_CHUNK):
            n = min(LIGHT_CHUNK, n_lights - i0)
            for i in range(n):
                acc0[i], acc1[i], acc2[i] = 0.0, 0.0, 0.0
            for k in range(t * links_per_texel, (t + 1) * links_per_texel):
                y = target[k]
                wd0, wd1, wd2 = diffuse_weight[k, 0], diffuse_weight[k, 1], diffuse_weight[k, 2]
                wc0, wc1, wc2 = chain_weight[k, 0], chain_weight[k, 1], chain_weight[k, 2]
                # 1-D views of the rows: indexing them vectorises, indexing the 3-D table did not
                e, r, g, b = (
                    table[y, 0, i0 : i0 + n],
                    table[y, 1, i0 : i0 + n],
                    table[y, 2, i0 : i0 + n],
                    table[y, 3, i0 : i0 + n],
                )
                for i in range(n):
                    acc0[i] += wd0 * e[i] + wc0 * r[i]
                    acc1[i] += wd1 * e[i] + wc1 * g[i]
                    acc2[i] += wd2 * e[i] + wc2 * b[i]
                if not specular[k]:
                    continue
                nx, ny, nz = pt_normal[y, 0], pt_normal[y, 1], pt_normal[y, 2]
                bx, by, bz = back[k, 0], back[k, 1], back[k, 2]
                n_dot_wo = nx * bx + ny * by + nz * bz  # wo: from y back toward x
                if n_dot_wo < 0:
                    continue
                alpha2 = pt_alpha2[y]
                spec_o = view_specular_factor(n_dot_wo, alpha2)
                # weight * F = weight * f0 + weight * (1 - f0) * (1 - wi.h)^5, per colour
                w0, w1, w2 = weight[k, 0], weight[k, 1], weight[k, 2]
                f0w0, f0w1, f0w2 = w0 * pt_f0[y, 0], w1 * pt_f0[y, 1], w2 * pt_f0[y, 2]
                fcw0, fcw1, fcw2 = w0 - f0w0, w1 - f0w1, w2 - f0w2
                for i in range(n):
                    j = i0 + i
                    n_dot_wi = nx * lx[j] + ny * ly[j] + nz * lz[j]
                    lit = (n_dot_wi > 0) & (e[i] > 0)
                    n_dot_wi = max(n_dot_wi, LOBE_EPS)  # finite where the select below drops it
                    inv_len, c5 = half_vector_terms(bx * lx[j] + by * ly[j] + bz * lz[j])
                    # the lobe times the visibility V = e / cos_i
                    lobe = specular_common(n_dot_wi, n_dot_wo, inv_len, alpha2, spec_o) * (e[i] / n_dot_wi)
                    lobe = lobe if lit else ZERO
                    acc0[i] += (f0w0 + fcw0 * c5) * lobe
                    acc1[i] += (f0w1 + fcw1 * c5) * lobe
                    acc2[i] += (f0w2 + fcw2 * c5) * lobe
            for i in range(n):
                out[t, i0 + i, 0] += acc0[i] * scale
                out[t, i0 + i, 1] += acc1[i] * scale
                out[t, i0 + i, 2] += acc2[i] * scale


@dataclass
class NetworkShading:
    """What the render pass needs of the network, shared by every view (float32)."""

    table: np.ndarray  # (M, 4, D) network_radiance
    normal: np.ndarray  # (M, 3)
    f0: np.ndarray  # (M, 3)
    alpha2: np.ndarray  # (M,)
    lights: np.ndarray  # (D, 3)


def network_shading(net: Network, visibility: LightVisibility, bounces: int, seed: int) -> NetworkShading:
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    pts = net.points
    return NetworkShading(
        network_radiance(net, visibility, bounces, seed),
        f32(pts.normal),
        f32(pts.f0),
        f32(pts.alpha2),
        f32(visibility.lights),
    )


def shade_indirect(links: ViewLinks, shading: NetworkShading, samples_per_texel: int, out: np.ndarray) -> None:
    """Add the indirect light of one view's links to out (texels, D_lights, 3)."""
    if len(shading.table) == 0:
        return
    n1 = len(links.target) // (out.shape[0] * samples_per_texel)
    _indirect_kernel(
        samples_per_texel * n1,
        links.target,
        links.diffuse_weight,
        links.chain_weight,
        links.weight,
        links.back,
        links.specular,
        shading.normal,
        shading.f0,
        shading.alpha2,
        np.ascontiguousarray(shading.lights.T),
        shading.table,
        np.float32(1.0 / samples_per_texel),
        out,
    )
