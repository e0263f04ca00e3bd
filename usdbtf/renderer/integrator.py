"""The path tracer: camera rays, direct light by next-event estimation, and `bounces` indirect
bounces, over BTF-mapped surfaces (through the shell) and plain UsdPreviewSurface ones.

Radiance bookkeeping: a BTF value is pi L / E_perp with the light's cosine included, and the
material model's kernels give pi f cos_i; both are divided by pi and multiplied by what the light
sample delivers (its radiance over its pdf, or a delta light's irradiance).

Plain surfaces sample their BRDF (usdbtf.core.brdf_sampling: the cosine or GGX's visible normals)
and weigh it against light sampling by multiple importance sampling (the power heuristic): a light
sample's weight counts against the BRDF's density of its direction, and a bounce that leaves the
scene brings back the domes and distant lights with an angle, weighed the other way
(LightSet.escaped_radiance). Delta and sphere lights are found by light sampling only. BTF
surfaces do the same with their light importance (usdbtf.core.light_cells) as the density their
bounces are drawn with (the cosine for a bake without one), one light sample among the delta and
sphere lights and one of each other light, but for constant domes, of which they take a share
(by the normal's tilt from the scene's up axis) by a control variate (_btf_dome: the BTF's integral
over the lights, plus a sample of what differs) that their bounces then do not bring back; camera
rays that escape see the dome: no light is counted twice.
`brdf_sampling="cosine"` is the earlier estimator (cosine bounces, next-event estimation only),
kept to check the two against each other.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from usdbtf.core.brdf import evaluate_pi_f_cos
from usdbtf.core.brdf_sampling import brdf_pdf, sample_brdf, specular_probability
from usdbtf.core.camera import generate_rays, pixel_cone
from usdbtf.core.lights import is_constant_dome
from usdbtf.core.materials import ShadingInputs, evaluate_materials, shading_normals
from usdbtf.core.render_scene import Camera
from usdbtf.core.sampling import cosine_directions, pixel_offsets, power_heuristic, tangent_frames
from usdbtf.core.scene_arrays import interpolate_corners
from usdbtf.errors import UsageError
from usdbtf.renderer import march as mk
from usdbtf.renderer.btf_eval import BtfLookups, BtfSampler
from usdbtf.renderer.lookup import substream
from usdbtf.renderer.shell import Shell
from usdbtf.renderer.tracer import BTF, SOLID, UNDERSIDE, SceneTracer

# Camera rays traced at once: bounds the per-batch arrays to some hundreds of MB.
BATCH_RAYS = 1 << 16
# Random streams of a hit's rays (usdbtf.renderer.lookup.substream of the bounce's seeds).
LIGHT_TAG, SHADOW_TAG, BOUNCE_TAG, EXIT_TAG = 1, 2, 3, 4
# The shadow rays of the lights sampled one each (MIS), a stream each from this tag on.
ESCAPING_TAG = 16
TILE_NORMAL = np.array([0.0, 0.0, 1.0])
# Paths that have bounced this often go on by Russian roulette: with the probability of their
# throughput's largest channel (at most 1), their weight divided by it, so the mean is unchanged.
ROULETTE_AFTER = 2
# Tilts of a BTF hit's normal from the scene's up axis, degrees, up to which a constant dome is
# taken all by its control variate, and past which none of it is (Integrator._dome_share).
DOME_CONTROL_FULL, DOME_CONTROL_NONE = 25.0, 60.0
# A camera pixel's footprint on a BTF surface widens as 1 / sqrt(cos) of its slant (the width of a
# square of its area), up to this cosine: past it the footprint is a streak no square describes.
FOOTPRINT_MIN_COS = 0.05
# Where samples lie in their pixel (render_pixels).
PIXEL_SAMPLING = ("sobol", "random")
# The random streams of each pixel's shifts of its sample positions (render_pixels; this tag and
# the next): past any sample number, so that they are no sample's stream.
PIXEL_SHIFT_TAG = 1 << 32
# How plain surfaces bounce (the module docstring).
BRDF_SAMPLING = ("mis", "cosine")


@dataclass
class Solids:
    """The scene's plain triangles (everything without a BTF, or everything for --method preview)."""

    corners: np.ndarray  # (S, 3, 3)
    normals: np.ndarray  # (S, 3, 3)
    st: np.ndarray  # (S, 3, 2)
    color: np.ndarray  # (S, 3, 3)
    material: np.ndarray  # (S,) index into `materials`
    materials: list  # usdbtf.core.materials.Material
    mapped: np.ndarray  # (S,) int64: the BTF material (index in RenderScene.btf_materials) a triangle
    # belongs to, for the BTF coverage (the preview's base mesh, the ground truth's tile), else -1

    def face_normals(self) -> np.ndarray:
        n = np.cross(self.corners[:, 1] - self.corners[:, 0], self.corners[:, 2] - self.corners[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


@dataclass
class RenderStats:
    seconds: dict = field(default_factory=dict)
    btf_evaluations: int = 0
    lost_rays: int = 0  # marches that found no way out of a slab (counted as misses / unlit)
    samples: int = 0  # samples a pixel taken (fewer than asked when a noise target was met)
    noise: float | None = None  # the image's estimated relative noise, when rendered to a target


class Integrator:
    """Path tracing over one scene's tracer, plain surfaces and BTF samplers (module docstring)."""

    def __init__(
        self,
        tracer: SceneTracer,
        solids: Solids,
        shell: Shell,
        samplers: list[BtfSampler],
        lights,
        bounces: int,
        light_at_hit: bool,
        stochastic: bool = True,
        brdf_sampling: str = "mis",
        lookups: BtfLookups = BtfLookups(),
        dome_control: bool = True,
        up: np.ndarray = TILE_NORMAL,
    ):
        if brdf_sampling not in BRDF_SAMPLING:
            raise UsageError(f"brdf_sampling must be one of {', '.join(BRDF_SAMPLING)}, got {brdf_sampling!r}")
        self.tracer = tracer
        self.solids = solids
        self.solid_face_normals = solids.face_normals()
        self.shell = shell
        self.samplers = samplers
        self.lights = lights
        self.bounces = bounces
        self.light_mode = mk.EXIT if light_at_hit else mk.LIGHT
        self.stochastic = stochastic  # pick BTF neighbours at random (btf_eval), not blend them
        self.mis = brdf_sampling == "mis"
        self.lookups = lookups  # how BTF lookups interpolate (btf_eval.BtfLookups)
        # Constant domes at BTF hits by a control variate (_btf_dome), read with the lights blended.
        self.dome_control = dome_control
        self.up = np.asarray(up, np.float64)  # the scene's up axis (_dome_share)
        self.dome_lookups = replace(lookups, shadow_interpolation="blend", light_lookups="blend")
        # With MIS: one sample among the lights only light sampling finds, one of each other light.
        self.sampled_alone, self.escaping = lights.for_mis()
        self.texture_scale = shell.texture_scale()  # tile metres per world unit, per slab
        self.stats = RenderStats()

    # -- one batch of camera samples --------------------------------------------------------

    def radiance(self, origins, directions, t_max, seeds: np.ndarray, rng: np.random.Generator, cone=None):
        """(rgb (N, 3), alpha (N,), mapped (N,)) of camera rays: mapped is the BTF material (index
        in RenderScene.btf_materials) of the first hit, -1 where it is not BTF-mapped. cone: (width
        at the origin, growth per unit of distance) of the part of the pixel each ray stands for
        (usdbtf.core.camera.pixel_cone), the footprint of the BTF lookups at the camera rays' hits;
        None: points."""
        n = len(origins)
        rgb = np.zeros((n, 3))
        throughput = np.ones((n, 3))
        alive = np.arange(n)
        o, d, tm = origins, directions, t_max
        alpha = np.zeros(n)
        mapped = np.full(n, -1, np.int64)
        came_from = None  # the bounce that cast each ray: _Bounce (its MIS density, point, normal)
        for depth in range(self.bounces + 1):
            if len(alive) == 0:
                break
            depth_seeds = substream(seeds, depth)  # this bounce's stream of every path
            hits = self.tracer.intersect(o, d, tm, depth_seeds[alive])
            if depth == 0:
                alpha = (hits.kind != 0).astype(np.float64)
                on_solid, on_btf = hits.kind == SOLID, np.isin(hits.kind, (BTF, UNDERSIDE))
                mapped[on_solid] = self.solids.mapped[hits.tri[on_solid]]
                mapped[on_btf] = self.shell.btf[hits.slab[on_btf]]
                miss = hits.kind == 0
                if miss.any():
                    rgb[alive[miss]] += self.lights.dome_radiance(d[miss])
            elif came_from is not None:
                escaped = np.nonzero((hits.kind == 0) & np.isfinite(came_from.density))[0]
                if len(escaped):
                    rgb[alive[escaped]] += throughput[alive[escaped]] * self.lights.escaped_radiance(
                        came_from.point[escaped],
                        d[escaped],
                        came_from.normal[escaped],
                        came_from.density[escaped],
                        came_from.dome_control[escaped],
                    )
            found = hits.kind != 0
            alive, o, d, throughput_a = alive[found], o[found], d[found], throughput[alive[found]]
            sub = _take(hits, found)
            if depth == 0 and cone is not None:
                self._set_footprints(sub, cone)
            pos = o + d * sub.t[:, None]
            new_o = np.zeros_like(pos)
            new_d = np.zeros_like(pos)
            weight = np.zeros_like(pos)
            bounce = _Bounce(np.full(len(pos), np.nan), np.zeros_like(pos), np.zeros_like(pos), np.zeros(len(pos)))
            keep = np.zeros(len(alive), bool)
            for kind, shade in ((SOLID, self._shade_solid), (BTF, self._shade_btf), (UNDERSIDE, self._shade_underside)):
                sel = np.nonzero(sub.kind == kind)[0]
                if len(sel) == 0:
                    continue
                direct, nxt = shade(
                    _take(sub, sel), pos[sel], d[sel], depth_seeds[alive[sel]], rng, depth < self.bounces
                )
                rgb[alive[sel]] += throughput_a[sel] * direct
                if nxt is not None:
                    k, no, nd, w, cast = nxt
                    new_o[sel[k]], new_d[sel[k]], weight[sel[k]] = no, nd, w
                    if cast is not None:
                        cast_density, cast_point, cast_normal, cast_domes = cast
                        bounce.density[sel[k]], bounce.point[sel[k]], bounce.normal[sel[k]] = (
                            cast_density,
                            cast_point,
                            cast_normal,
                        )
                        bounce.dome_control[sel[k]] = cast_domes
                    keep[sel[k]] = True
            throughput[alive] = throughput_a * weight
            if depth >= ROULETTE_AFTER:  # the path has bounced `depth` times
                survive = np.minimum(throughput[alive].max(axis=1), 1.0)
                keep &= rng.random(len(alive)) < survive
                throughput[alive[keep]] /= survive[keep, None]
            alive, o, d = alive[keep], new_o[keep], new_d[keep]
            came_from = _Bounce(
                bounce.density[keep], bounce.point[keep], bounce.normal[keep], bounce.dome_control[keep]
            )
            tm = np.full(len(alive), np.inf)
        return rgb, alpha, mapped

    def _set_footprints(self, hits, cone) -> None:
        """hits.footprint at BTF hits of camera rays: the ray's width at the hit (cone), in tile
        metres, widened for the surface's slant to the width of a square of the footprint's area
        (an ellipse 1 / cos_o times as long as wide), up to 1 / FOOTPRINT_MIN_COS."""
        k = np.flatnonzero(hits.kind == BTF)
        width = (cone[0] + cone[1] * hits.t[k]) * self.texture_scale[hits.slab[k]]
        hits.footprint[k] = width / np.sqrt(np.maximum(np.abs(hits.wo[k, 2]), FOOTPRINT_MIN_COS))

    # -- plain surfaces ---------------------------------------------------------------------

    def _shade_solid(self, hits, pos, d, seeds, rng, continue_path):
        s = self.solids
        tri, b1, b2 = hits.tri, hits.b1, hits.b2
        ng = self.solid_face_normals[tri]
        ns = shading_normals(s.materials, s.material, s.corners, s.normals, s.st, tri, b1, b2)
        # Two-sided: both normals turned toward the viewer.
        flip = _facing(ng, d)
        ng, ns = ng * flip, ns * flip
        ns = np.where(np.einsum("ij,ij->i", ns, d)[:, None] > 0, ng, ns)
        inputs = evaluate_materials(s.materials, s.material, s.st, s.color, tri, b1, b2)
        return self._shade_plain(pos, d, ng, ns, inputs, seeds, rng, continue_path)

    def _shade_plain(self, pos, d, ng, ns, inputs, seeds, rng, continue_path):
        """Direct light and the next bounce at points of a UsdPreviewSurface BRDF (inputs), with
        geometric and shading normals ng, ns facing the rays d."""
        wo = -d
        n_points = len(pos)
        start = pos + self.tracer.offset * ng
        # A bounce follows: light samples share the light with it (MIS), else they carry it all.
        mis = self.mis and continue_path
        p_spec = specular_probability(inputs) if mis else None
        direct = np.zeros((n_points, 3))
        if not mis:
            if len(self.lights):
                wi, value, dist = self.lights.sample(pos, rng.random((n_points, 3)), ns)
                direct += self._light_sample(ns, ng, wo, inputs, start, seeds, wi, value, dist)
        else:
            if len(self.sampled_alone):
                wi, value, dist = self.sampled_alone.sample(pos, rng.random((n_points, 3)), ns)
                direct += self._light_sample(ns, ng, wo, inputs, start, seeds, wi, value, dist)
            for j, light in enumerate(self.escaping):
                u = rng.random((n_points, 2))
                wi, value, dist = light.sample(pos, u[:, 0], u[:, 1], ns)
                weight = power_heuristic(light.pdf(pos, wi, ns), brdf_pdf(ns, wo, wi, inputs, p_spec))
                tag = substream(seeds, ESCAPING_TAG + j)
                direct += self._light_sample(ns, ng, wo, inputs, start, tag, wi, value * weight[:, None], dist)
        if not continue_path:
            return direct, None
        if not self.mis:
            u = rng.random((n_points, 2))
            wi = cosine_directions(ns, u[:, 0], u[:, 1])
            cos_i = np.einsum("ij,ij->i", ns, wi)
            ok = (cos_i > 1e-9) & (np.einsum("ij,ij->i", ng, wi) > 0)
            k = np.nonzero(ok)[0]
            w = evaluate_pi_f_cos(ns[k], wo[k], wi[k], _take(inputs, k)) / cos_i[k, None]
            return direct, (k, start[k], wi[k], w, None)
        wi = sample_brdf(ns, wo, inputs, rng.random((n_points, 3)), p_spec)
        density = brdf_pdf(ns, wo, wi, inputs, p_spec)
        cos_i = np.einsum("ij,ij->i", ns, wi)
        ok = (cos_i > 1e-9) & (np.einsum("ij,ij->i", ng, wi) > 0) & (density > 0)
        k = np.nonzero(ok)[0]
        w = evaluate_pi_f_cos(ns[k], wo[k], wi[k], _take(inputs, k)) / np.pi / density[k, None]
        return direct, (k, start[k], wi[k], w, (density[k], pos[k], ns[k], 0.0))

    def _light_sample(self, ns, ng, wo, inputs, start, seeds, wi, value, dist):
        """(N, 3) the light one sample per point brings: pi f cos_i / pi times value (L_i over its
        density, weighed), where the shadow ray from `start` toward wi reaches the light."""
        direct = np.zeros((len(wi), 3))
        k = np.nonzero((np.einsum("ij,ij->i", ng, wi) > 0) & (value.max(axis=1) > 0))[0]
        if len(k):
            f = evaluate_pi_f_cos(ns[k], wo[k], wi[k], _take(inputs, k))
            vis = self.tracer.visible(
                start[k], wi[k], dist[k] * (1 - 1e-7) - self.tracer.offset, substream(seeds[k], SHADOW_TAG)
            )
            direct[k] = f / np.pi * value[k] * vis[:, None]
        return direct

    def _shade_underside(self, hits, pos, d, seeds, rng, continue_path):
        """The meso-geometry of a BTF surface met from below (inside a closed mesh, behind an
        open one). Its BTF records the surface seen from above only: the underside is shaded as a
        Lambertian surface facing the ray, of the albedo the BTF gives the same line seen from
        above (BtfSampler.ambient: the top of the geometry the line meets, the tile's own shadows
        and interreflections included), lit by what reaches it through the shell from below."""
        n = self._frames(hits)[2]
        n = n * _facing(n, d)
        albedo = np.clip(self._btf_ambient(hits, None), 0.0, 1.0).astype(np.float32)
        k = len(pos)
        inputs = ShadingInputs(albedo, np.zeros((k, 3), np.float32), np.ones(k, np.float32), np.zeros(k, bool))
        return self._shade_plain(pos, d, n, n, inputs, seeds, rng, continue_path)

    # -- BTF surfaces -----------------------------------------------------------------------

    def _btf_values(self, hits, k, wi, rng, xi=None, lookups=None):
        """BTF values at the BTF hits k (indices into hits: their slabs, tile fractions, views in
        the tile frame and the points seen, in tile metres, for the interpolations that follow
        them) for the tile-frame lights wi (len(k), 3). xi: the numbers that pick neighbours, one
        row per hit of hits (drawn here when None and the lookups pick); lookups: other than the
        integrator's."""
        out = np.zeros((len(k), 3))
        which = self.shell.btf[hits.slab[k]]
        picks = None
        if xi is not None:
            picks = xi[k]
        elif self.stochastic:
            picks = rng.random((len(k), 3))
        for m in np.unique(which):
            j = np.nonzero(which == m)[0]
            h = k[j]
            out[j] = self.samplers[m](
                hits.fu[h],
                hits.fv[h],
                hits.wo[h],
                wi[j],
                None if picks is None else picks[j],
                hits.tex[h],
                lookups=self.lookups if lookups is None else lookups,
                footprint=hits.footprint[h],
            )
        self.stats.btf_evaluations += len(k)
        return out

    def _btf_ambient(self, hits, xi):
        """(N, 3) BtfSampler.ambient at BTF hits, with the neighbours xi picks."""
        out = np.zeros((len(hits.slab), 3))
        which = self.shell.btf[hits.slab]
        for m in np.unique(which):
            k = np.nonzero(which == m)[0]
            out[k] = self.samplers[m].ambient(
                hits.fu[k],
                hits.fv[k],
                hits.wo[k],
                None if xi is None else xi[k],
                hits.tex[k],
                self.dome_lookups,
                footprint=hits.footprint[k],
            )
        self.stats.btf_evaluations += len(hits.slab)
        return out

    def _leave_shell(self, mode, pos, wi, hits, seeds):
        """March from BTF hits toward wi out of their own slab and shell: (t_end, status, w)."""
        t_end, _, _, _, status, _, _, w = self.tracer.march(
            mode,
            pos,
            wi,
            hits.slab,
            np.full(len(pos), -1),
            np.zeros(len(pos)),
            hits.tex,
            np.full(len(pos), np.inf),
            seeds,
        )
        return t_end, status, w

    def _shade_btf(self, hits, pos, d, seeds, rng, continue_path):
        n = len(pos)
        direct = np.zeros((n, 3))
        frame = self._frames(hits)
        # One light sample among the delta and sphere lights and one of each dome and distant light
        # with an angle, as on plain surfaces: one sample among them all, picked by irradiance,
        # leaves a sun out of a quarter of the hits under a dome a third as bright.
        if len(self.sampled_alone):
            wi, value, dist = self.sampled_alone.sample(pos, rng.random((n, 3)), frame[2])
            direct += self._btf_light_sample(hits, pos, seeds, rng, wi, value, dist)
        # A bounce follows: the lights its ray can find share their light with it (MIS), but for
        # the share of the constant domes that their control variate takes (_dome_share, _btf_dome).
        mis = self.mis and continue_path
        dome_share = self._dome_share(frame[2])
        controlled = np.zeros(n, bool)  # the hits where a constant dome's control variate works
        # The control variate's numbers: the same neighbours for its integral, its control and its
        # light sample. With MIS a bounce that follows is that light sample too (its ray finds the
        # dome, escaped_radiance), drawn first: one ray out of the shell and the scene, not two.
        xi = rng.random((n, 3)) if self.stochastic else None
        bounce = self._btf_bounce(hits, rng.random((n, 3))) if mis else None
        for j, light in enumerate(self.escaping):
            tag = substream(seeds, ESCAPING_TAG + j)
            share = dome_share if is_constant_dome(light) else np.zeros(n)
            k = np.nonzero(share > 0)[0]
            if len(k):
                controlled[k] = True
                on = _take(hits, k), pos[k], tuple(axis[k] for axis in frame), tag[k], rng, light
                drawn = None if bounce is None else (bounce[0][k], bounce[1][k])
                direct[k] += share[k, None] * self._btf_dome(*on, None if xi is None else xi[k], drawn)
            k = np.nonzero(share < 1)[0]
            if len(k) == 0:
                continue
            sub, p, f = _take(hits, k), pos[k], tuple(axis[k] for axis in frame)
            u = rng.random((len(k), 2))
            wi, value, dist = light.sample(p, u[:, 0], u[:, 1], f[2])
            value = value * (1.0 - share[k, None])
            if mis:
                local = np.stack([np.einsum("ij,ij->i", wi, axis) for axis in f], axis=1)
                weight = power_heuristic(light.pdf(p, wi, f[2]), self._btf_bounce_density(sub, local))
                value = value * weight[:, None]
            direct[k] += self._btf_light_sample(sub, p, tag[k], rng, wi, value, dist)
        if not continue_path:
            return direct, None
        # Indirect light: a direction in the tile frame at the hit, drawn from the BTF's light
        # importance (with MIS; the cosine for a bake without one, and for brdf_sampling "cosine").
        local, density = bounce if bounce is not None else self._btf_bounce(hits, rng.random((n, 3)))
        wi = local[:, :1] * frame[0] + local[:, 1:2] * frame[1] + local[:, 2:3] * frame[2]
        wi /= np.maximum(np.linalg.norm(wi, axis=1, keepdims=True), 1e-300)
        t_end, status, w_tile = self._leave_shell(mk.EXIT, pos, wi, hits, substream(seeds, BOUNCE_TAG))
        self.stats.lost_rays += int((status == mk.LOST).sum())
        ok = np.isin(status, (mk.LEFT_TOP, mk.LEFT_SIDE)) & (w_tile[:, 2] > 1e-9) & (density > 0)
        # The BTF at the direction the way out gives in the slab's texture space, as a light sample
        # along wi takes it (_btf_light_sample): the two strategies then integrate the same values,
        # which MIS needs (on a curved mesh the slab's direction differs from the frame's, local).
        # Where the ray is a dome's control-variate sample too, read as the control variate reads.
        if bounce is None:  # the control variates drew their own light samples
            controlled[:] = False
        f = np.zeros((n, 3))
        for group, lookups in ((ok & ~controlled, None), (ok & controlled, self.dome_lookups)):
            g = np.nonzero(group)[0]
            picks = None if xi is None or lookups is None else xi
            f[g] = self._btf_values(hits, g, w_tile[g], rng, xi=picks, lookups=lookups)
        k = np.nonzero(ok)[0]
        w = f[k] / np.pi / density[k, None]
        start = pos[k] + wi[k] * (t_end[k] + self.tracer.eps)[:, None]
        # The share of the constant domes its ray brings back for the control variate, unweighed.
        cast = (density[k], pos[k], frame[2][k], dome_share[k] * controlled[k]) if self.mis else None
        return direct, (k, start, wi[k], w, cast)

    def _dome_share(self, normals: np.ndarray) -> np.ndarray:
        """(N,) how much of a constant dome's light BTF hits with these normals take by its control
        variate (_btf_dome); light samples weighed against the bounces take the rest. The control
        variate is quiet where the dome is open, and noisier than MIS with the light importance
        where the scene hides much of it, as a floor does half the sky from a wall: all of it up to
        DOME_CONTROL_FULL degrees from the scene's up axis, none past DOME_CONTROL_NONE, blended
        between (both estimators are unbiased, so any share is)."""
        if not self.dome_control:
            return np.zeros(len(normals))
        tilt = np.degrees(np.arccos(np.clip(normals @ self.up, -1.0, 1.0)))
        return np.clip((DOME_CONTROL_NONE - tilt) / (DOME_CONTROL_NONE - DOME_CONTROL_FULL), 0.0, 1.0)

    def _btf_dome(self, hits, pos, frame, seeds, rng, dome, xi, drawn=None):
        """(N, 3) a constant dome's light at BTF hits, by a control variate: its radiance c times
        the BTF's integral over the lights (BtfSampler.ambient: exactly what the dome gives a flat
        tile with nothing else in its way), plus one light sample (drawn as the bounces are) of what
        differs from that, the light through the shell and the scene minus c times the BTF there.
        Both read the BTF with the lights blended (self.dome_lookups), with the same neighbours
        picked (xi), so on a flat open surface the two cancel and the dome adds no noise; the sample
        stays unbiased where the scene hides part of the dome or the surface curves. Bounces from
        the hits bring back only the share of the dome this did not take (_dome_share).

        drawn: (tile-frame directions, densities) of the bounce that follows, which is then the
        light sample: this returns c times the integral minus the control, and the bounce's ray
        brings the light through (escaped_radiance's dome_control). None: the sample is drawn and
        traced here. Either way its light direction is the hit slab's (the march's EXIT mode),
        where the control reads the BTF."""
        n = len(pos)
        # Drawn as the bounces are, from the light importance: the BTF over the density then stays
        # near the albedo, so a sample the scene blocks takes away little more than the mean.
        local, density = drawn if drawn is not None else self._btf_bounce(hits, rng.random((n, 3)))
        value = dome.radiance * np.where(density > 0, 1.0 / np.where(density > 0, density, 1.0), 0.0)[:, None]
        through = np.zeros((n, 3))
        if drawn is None:
            wi = local[:, :1] * frame[0] + local[:, 1:2] * frame[1] + local[:, 2:3] * frame[2]
            wi /= np.maximum(np.linalg.norm(wi, axis=1, keepdims=True), 1e-300)
            dist = np.full(n, np.inf)
            lookups = self.dome_lookups
            through = self._btf_light_sample(hits, pos, seeds, rng, wi, value, dist, xi, lookups, mk.EXIT)
        k = np.nonzero((local[:, 2] > 0) & (density > 0))[0]
        control = np.zeros((n, 3))
        if len(k):
            f = self._btf_values(hits, k, local[k], rng, xi=xi, lookups=self.dome_lookups)
            control[k] = f / np.pi * value[k]
        return dome.radiance * self._btf_ambient(hits, xi) + through - control

    def _btf_bounce(self, hits, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tile-frame directions (N, 3), their densities (N,)) of bounces off BTF hits, from
        uniform numbers u (N, 3): drawn from each BTF's light importance with MIS, else the cosine."""
        n = len(u)
        local = cosine_directions(np.broadcast_to(TILE_NORMAL, (n, 3)), u[:, 1], u[:, 2])
        density = local[:, 2] / np.pi
        if self.mis:
            which = self.shell.btf[hits.slab]
            for m in np.unique(which):
                importance = self.samplers[m].importance
                if importance is not None:
                    k = np.nonzero(which == m)[0]
                    local[k], density[k] = importance.sample(hits.fu[k], hits.fv[k], hits.wo[k], u[k])
        return local, density

    def _btf_bounce_density(self, hits, local: np.ndarray) -> np.ndarray:
        """(N,) the density _btf_bounce draws tile-frame directions local (N, 3) with at the hits."""
        density = np.maximum(local[:, 2], 0.0) / np.pi
        which = self.shell.btf[hits.slab]
        for m in np.unique(which):
            importance = self.samplers[m].importance
            if importance is not None:
                k = np.nonzero(which == m)[0]
                density[k] = importance.density(hits.fu[k], hits.fv[k], hits.wo[k], local[k])
        return density

    def _btf_light_sample(self, hits, pos, seeds, rng, wi, value, dist, xi=None, lookups=None, mode=None):
        """(N, 3) the light one sample per BTF hit brings (wi, L_i over its density, distance): the
        BTF value for the light direction where the way out of the shell and the scene beyond
        reach the light. xi, lookups: as _btf_values takes them (per hit); mode: the march's rule
        for the light direction (None: self.light_mode)."""
        n = len(pos)
        direct = np.zeros((n, 3))
        mode = self.light_mode if mode is None else mode
        t_end, status, w_tile = self._leave_shell(mode, pos, wi, hits, substream(seeds, LIGHT_TAG))
        self.stats.lost_rays += int((status == mk.LOST).sum())
        lit = (w_tile[:, 2] > 0) & (value.max(axis=1) > 0)
        # A light direction decided inside the shell (the paper's rule) still needs the rest of the
        # scene: the way out of the shell, without the VMF, and on from there.
        decided = np.nonzero(lit & (status == mk.DECIDED))[0]
        if len(decided):
            t_out, out_status, _ = self._leave_shell(
                mk.EXIT, pos[decided], wi[decided], _take(hits, decided), substream(seeds[decided], EXIT_TAG)
            )
            t_end[decided], status[decided] = t_out, out_status
        outside = lit & np.isin(status, (mk.LEFT_TOP, mk.LEFT_SIDE))
        vis = np.zeros(n, bool)
        k = np.nonzero(outside)[0]
        if len(k):
            start = pos[k] + wi[k] * (t_end[k] + self.tracer.eps)[:, None]
            vis[k] = self.tracer.visible(
                start, wi[k], dist[k] * (1 - 1e-7) - t_end[k] - self.tracer.eps, substream(seeds[k], SHADOW_TAG)
            )
        k = np.nonzero(vis)[0]
        if len(k):
            f = self._btf_values(hits, k, w_tile[k], rng, xi=xi, lookups=lookups)
            direct[k] = f / np.pi * value[k]
        return direct

    def _frames(self, hits):
        """(tangent, bitangent, normal) (N, 3) each: the surface's frame at BTF hits, interpolated
        over the slab's base triangle at the hit's texture point and orthonormalised."""
        s = self.shell
        tex = s.tex[hits.slab]  # (N, 3, 2)
        e1 = tex[:, 1] - tex[:, 0]
        e2 = tex[:, 2] - tex[:, 0]
        q = hits.tex[:, :2] - tex[:, 0]
        det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
        safe = np.abs(det) > 1e-300
        det = np.where(safe, det, 1.0)
        b1 = np.where(safe, (q[:, 0] * e2[:, 1] - e2[:, 0] * q[:, 1]) / det, 1 / 3)
        b2 = np.where(safe, (e1[:, 0] * q[:, 1] - q[:, 0] * e1[:, 1]) / det, 1 / 3)
        n = interpolate_corners(s.normals[hits.slab], b1, b2)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        t = interpolate_corners(s.tangents[hits.slab], b1, b2)
        b = interpolate_corners(s.bitangents[hits.slab], b1, b2)
        t -= n * np.einsum("ij,ij->i", t, n)[:, None]
        length = np.linalg.norm(t, axis=1, keepdims=True)
        fallback, _ = tangent_frames(n)
        t = np.where(length > 1e-12, t / np.maximum(length, 1e-300), fallback)
        bb = np.cross(n, t)
        # Mirrored st keeps its handedness: +Y follows dp/dt.
        bb *= np.where(np.einsum("ij,ij->i", bb, b) < 0, -1.0, 1.0)[:, None]
        return t, bb, n


@dataclass
class _Bounce:
    """What the bounce that cast each ray knew, for the light its ray finds leaving the scene:
    its BRDF density (MIS; NaN: the ray brings back no emission), its point and shading normal,
    and the share of the constant domes' light the ray brings back unweighed, as the light sample
    of its BTF hit's control variate (_btf_dome; 0 elsewhere): MIS weighs the rest."""

    density: np.ndarray  # (N,)
    point: np.ndarray  # (N, 3)
    normal: np.ndarray  # (N, 3)
    dome_control: np.ndarray  # (N,) float


def _facing(normals: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N, 1) the sign that turns each normal toward the viewer of the rays d."""
    return np.where(np.einsum("ij,ij->i", normals, d) > 0, -1.0, 1.0)[:, None]


def _take(arrays, sel):
    """A dataclass of per-point arrays (Hits, ShadingInputs) restricted to the points sel."""
    return type(arrays)(**{name: value[sel] for name, value in arrays.__dict__.items()})


def render_pixels(
    integrator: Integrator,
    camera: Camera,
    width: int,
    height: int,
    spp: int,
    seed: int,
    jitter: bool = True,
    progress=None,
    btf_count: int = 0,
    noise: float | None = None,
    pixel_sampling: str = "sobol",
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 4) float32 linear RGBA: the mean of `spp` samples per pixel (a box filter over the
    pixel), A the fraction of samples that hit something; and (H, W, btf_count) float32 the
    fraction whose first hit is on each BTF material.

    pixel_sampling: where in its pixel each sample lies (with jitter): "sobol", the even samples and
    the odd ones each a (0, 2)-sequence shifted for the pixel (usdbtf.core.sampling.pixel_offsets),
    or "random", independent uniform positions.

    noise: stop before `spp` once the image's estimated noise is at most this (image_noise, checked
    at 8, 16, 32, ... samples); integrator.stats.samples says how many were taken."""
    n_pixels = width * height
    halves = np.zeros((2, n_pixels, 4))  # even and odd samples, for the noise estimate
    coverage = np.zeros((n_pixels, btf_count))
    pixel = np.arange(n_pixels, dtype=np.int64)
    total = spp * n_pixels
    done = 0
    taken = spp
    cone = pixel_cone(camera, width)
    if pixel_sampling not in PIXEL_SAMPLING:
        raise UsageError(f"pixel_sampling must be one of {', '.join(PIXEL_SAMPLING)}, got {pixel_sampling!r}")
    # Each pixel's digital shifts of its sample positions (pixel_offsets), from its seed: one pair
    # for the even samples and one for the odd, so that the two halves the noise estimate compares
    # are independent stratified sets (the even points of one Sobol sequence share a half-pixel).
    shift_bits = [substream(substream(pixel.astype(np.uint64), seed), PIXEL_SHIFT_TAG + h) for h in (0, 1)]
    pixel_shifts = [np.stack([b & np.uint64(0xFFFFFFFF), b >> np.uint64(32)], axis=1) for b in shift_bits]
    t0 = time.perf_counter()
    for s in range(spp):
        acc = halves[s % 2]
        for start in range(0, n_pixels, BATCH_RAYS):
            ids = pixel[start : start + BATCH_RAYS]
            # One stream per (seed, sample, batch): the same numbers whatever else was rendered.
            rng = np.random.default_rng([seed, s, start])
            if not jitter:
                off = np.full((len(ids), 2), 0.5)
            elif pixel_sampling == "sobol":
                off = pixel_offsets(s // 2, pixel_shifts[s % 2][start : start + BATCH_RAYS])
            else:
                off = rng.random((len(ids), 2))
            px = ids % width + off[:, 0]
            py = ids // width + off[:, 1]
            o, d, tmax = generate_rays(camera, width, height, px, py)
            seeds = substream(substream(ids.astype(np.uint64), s), seed)  # one per (pixel, sample, seed)
            # Sample s stands for 1 / (s + 1) of its pixel, its share once s + 1 are taken: its
            # lookups average over that much (footprint.py), so the filter's blur vanishes as the
            # samples grow (and a sample's filter does not depend on how many follow it), while a
            # far surface's texels, many to a sample, come averaged instead of one at random.
            share = 1.0 / np.sqrt(s + 1)
            rgb, alpha, mapped = integrator.radiance(o, d, tmax, seeds, rng, (cone[0] * share, cone[1] * share))
            acc[ids, :3] += rgb
            acc[ids, 3] += alpha
            on = mapped >= 0
            np.add.at(coverage, (ids[on], mapped[on]), 1.0)
            done += len(ids)
            if progress is not None:
                progress("render", done, total)
        n = s + 1
        if noise is not None and n >= NOISE_CHECK_FROM and n & (n - 1) == 0 and n < spp:
            if image_noise(halves[0] / (n // 2), halves[1] / (n // 2)) <= noise:
                taken = n
                if progress is not None:
                    progress("render", total, total)
                break
    integrator.stats.seconds["trace"] = time.perf_counter() - t0
    integrator.stats.samples = taken
    if noise is not None and taken >= 2:
        integrator.stats.noise = image_noise(halves[0] / (taken // 2), halves[1] / ((taken + 1) // 2))
    return (
        (halves.sum(axis=0) / taken).reshape(height, width, 4).astype(np.float32),
        (coverage / taken).reshape(height, width, btf_count).astype(np.float32),
    )


# Renders to a noise target check it from this many samples a pixel on (fewer say little).
NOISE_CHECK_FROM = 8


def image_noise(a: np.ndarray, b: np.ndarray) -> float:
    """The estimated noise of the mean of two independent half renders a, b (N, 4) of the same
    image: the RMS over pixels of (a - b) / 2 (the standard error of their mean, per pixel) over
    the RMS of the mean, in RGB. 0 for an image that is black."""
    mean = 0.5 * (a[:, :3] + b[:, :3])
    scale = float(np.sqrt(np.mean(mean**2)))
    if scale == 0.0:
        return 0.0
    return float(np.sqrt(np.mean((0.5 * (a[:, :3] - b[:, :3])) ** 2))) / scale
