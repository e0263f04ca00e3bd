"""The lights of the reference renderer as plain numpy data, and their sampling.

Everything is in the world space of the stage, in stage units; directions are unit 3-vectors.
Radiance is in UsdLux's units (a light of intensity 1 and exposure 0 seen head-on is 1 nit), RGB
in the rendering colour space (linear Rec.709). `usdbtf.usd.lights.read_lights` builds these from
UsdLux prims; this module knows nothing of USD.

A light sample for a shading point p is (wi, value, distance):
- wi: unit direction from p toward the light;
- value: the incident radiance L_i(p, wi) divided by the pdf of wi in solid angle and by the
  probability of having picked this light. For a delta light (a DistantLight of angle 0, a point
  light) it is the irradiance that light gives a surface facing it, over the choice probability.
  The estimator of the irradiance of a surface of normal n is then mean(value * max(0, n . wi));
  the renderer uses mean(f_btf * value) / pi in the same way;
- distance: from p to the sampled point of the light, np.inf for distant and dome lights, so that
  a shadow ray is traced with t_max = distance * (1 - eps).
A sample that cannot contribute (a point inside a one-sided sphere light, a set with no light)
has value 0 and distance 0, and still a unit wi.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdbtf.core.sampling import cosine_directions, power_heuristic, tangent_frames

# Rec.709 luminance weights: the rendering colour space of UsdLux colours (linear Rec.709/sRGB).
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])
# A distant light whose cos(half angle) rounds to this or above is a delta light: its cone is
# narrower than float64 can sample (half angles below ~1e-8 rad).
DELTA_COS = 1.0
TWO_PI = 2.0 * np.pi
FOUR_PI = 4.0 * np.pi


def luminance(rgb: np.ndarray) -> np.ndarray:
    """(...,) Rec.709 luminance of (..., 3) linear RGB."""
    return np.asarray(rgb, np.float64) @ LUMINANCE_WEIGHTS


def _rgb(value, what: str) -> np.ndarray:
    """A finite, non-negative (3,) float64 RGB; a ValueError names `what` otherwise."""
    v = np.broadcast_to(np.asarray(value, np.float64), (3,)).copy()
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError(f"{what} must be finite and non-negative, got {v.tolist()}")
    return v


def _unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise ValueError(f"{what} must be a finite non-zero vector, got {v.tolist()}")
    return v / n


def _around(axis: np.ndarray, cos_t: np.ndarray, sin_t: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """(N, 3) unit directions at polar angle (cos_t, sin_t) and azimuth phi about the unit axes
    (N, 3) or (3,)."""
    axis = np.broadcast_to(axis, (len(cos_t), 3))
    t, s = tangent_frames(axis)
    d = t * (sin_t * np.cos(phi))[:, None] + s * (sin_t * np.sin(phi))[:, None] + axis * cos_t[:, None]
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _cone(axis: np.ndarray, one_minus_cos: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Directions uniform in the solid angle of the cone of axis `axis` and 1 - cos(half angle)
    `one_minus_cos` (the cancellation-free form, so that tiny cones keep their precision)."""
    x = u * one_minus_cos  # 1 - cos(theta)
    cos_t = 1.0 - x
    sin_t = np.sqrt(np.maximum(0.0, x * (2.0 - x)))
    return _around(axis, cos_t, sin_t, TWO_PI * v)


# -- distant lights --------------------------------------------------------------------------


@dataclass(eq=False)
class DistantLight:
    """A light from infinitely far away: a delta direction or a cone of uniform radiance.

    Attributes
    ----------
    direction : (3,) unit, world: from the scene toward the light (the light's +Z axis).
    irradiance : (3,) RGB irradiance E that a surface facing the light receives (normal along
        `direction`); for a cone wider than a hemisphere, only the part in front of that surface.
    cos_half_angle : cosine of the cone's half angle; 1.0 for a delta light.
    name : the prim path, for messages.
    radiance : (3,) derived: the uniform radiance of the cone (0 for a delta light).
    """

    direction: np.ndarray
    irradiance: np.ndarray
    cos_half_angle: float = 1.0
    name: str = ""
    radiance: np.ndarray = field(init=False)

    def __post_init__(self):
        self.direction = _unit(self.direction, f"DistantLight {self.name} direction")
        self.irradiance = _rgb(self.irradiance, f"DistantLight {self.name} irradiance")
        c = float(np.clip(self.cos_half_angle, -1.0, 1.0))
        self.cos_half_angle = c
        self.one_minus_cos = 1.0 - c
        self.solid_angle = TWO_PI * self.one_minus_cos
        if self.is_delta:
            self.radiance = np.zeros(3)
        else:
            # E = L * integral of max(0, cos) over the cone = L pi sin^2 (half angle) up to a
            # hemisphere, L pi beyond it (the rest of the cone lies behind the surface).
            front = np.pi * (1.0 - c * c) if c >= 0.0 else np.pi
            self.radiance = self.irradiance / front

    @property
    def is_delta(self) -> bool:
        return self.cos_half_angle >= DELTA_COS

    def choice_weight(self, points: np.ndarray) -> np.ndarray:
        """(N,) the luminance of the irradiance it gives a surface facing it (the same everywhere)."""
        return np.full(len(points), luminance(self.irradiance))

    def sample(self, points, u, v, normals=None):
        """wi (N, 3), L_i / pdf (N, 3), distance (N,) for N points and uniform numbers u, v (N,)."""
        n = len(points)
        if self.is_delta:
            wi = np.broadcast_to(self.direction, (n, 3)).copy()
            return wi, np.broadcast_to(self.irradiance, (n, 3)).copy(), np.full(n, np.inf)
        wi = _cone(self.direction, np.full(n, self.one_minus_cos), u, v)
        value = np.broadcast_to(self.radiance * self.solid_angle, (n, 3)).copy()
        return wi, value, np.full(n, np.inf)

    def inside(self, directions: np.ndarray) -> np.ndarray:
        """(N,) bool: the directions lie in the cone (always False for a delta light)."""
        if self.is_delta:
            return np.zeros(len(directions), bool)
        return directions @ self.direction >= self.cos_half_angle

    def pdf(self, points, directions, normals=None) -> np.ndarray:
        """(N,) solid-angle pdf of `sample` producing the directions (0 for a delta light)."""
        if self.is_delta:
            return np.zeros(len(directions))
        return np.where(self.inside(directions), 1.0 / self.solid_angle, 0.0)

    def radiance_along(self, directions: np.ndarray) -> np.ndarray:
        """(N, 3) radiance seen along the directions: the cone's radiance inside it, else 0."""
        return self.inside(directions)[:, None] * self.radiance


# -- sphere and point lights -----------------------------------------------------------------


@dataclass(eq=False)
class SphereLight:
    """A one-sided sphere of uniform radiance (UsdLux: no light is emitted inside it), or a point
    light when `radius` is 0.

    Attributes
    ----------
    position : (3,) world centre, stage units.
    radius : world radius, stage units; 0 for a point light (UsdLux treatAsPoint).
    radiance : (3,) RGB radiance of the surface (unused by a point light).
    name : the prim path, for messages.
    intensity : (3,) RGB radiant intensity of a point light (radiance x stage units^2): it gives a
        surface facing it at distance d the irradiance intensity / d^2. Derived for a sphere:
        radiance * pi * radius^2, its far field.
    """

    position: np.ndarray
    radius: float
    radiance: np.ndarray
    name: str = ""
    intensity: np.ndarray | None = None

    def __post_init__(self):
        self.position = np.asarray(self.position, np.float64).reshape(3)
        self.radius = float(self.radius)
        if not np.all(np.isfinite(self.position)) or not np.isfinite(self.radius) or self.radius < 0:
            raise ValueError(f"SphereLight {self.name}: position and radius must be finite, radius >= 0")
        self.radiance = _rgb(self.radiance, f"SphereLight {self.name} radiance")
        if self.is_point:
            if self.intensity is None:
                raise ValueError(f"SphereLight {self.name}: a point light (radius 0) needs an intensity")
            self.intensity = _rgb(self.intensity, f"SphereLight {self.name} intensity")
        else:
            self.intensity = self.radiance * np.pi * self.radius**2

    @property
    def is_point(self) -> bool:
        return self.radius == 0.0

    def _geometry(self, points):
        """Unit axes toward the centre (N, 3), distances d (N,), sin^2 and 1 - cos of the cone the
        sphere subtends (N,), and whether each point lies outside the sphere (N,)."""
        to_c = self.position - points
        d = np.linalg.norm(to_c, axis=1)
        outside = d > self.radius
        safe = np.where(d > 0, d, 1.0)
        axis = np.where((d > 0)[:, None], to_c / safe[:, None], np.array([0.0, 0.0, 1.0]))
        sin2 = np.where(outside, (self.radius / safe) ** 2, 1.0)
        one_minus_cos = sin2 / (1.0 + np.sqrt(np.maximum(0.0, 1.0 - sin2)))
        return axis, d, sin2, one_minus_cos, outside

    def choice_weight(self, points: np.ndarray) -> np.ndarray:
        """(N,) the luminance of the irradiance on a surface facing it: pi L sin^2 of the cone
        (intensity / d^2 for a point); 0 inside the sphere, where it gives no light."""
        _, d, sin2, _, outside = self._geometry(points)
        if self.is_point:
            return np.where(outside, luminance(self.intensity) / np.where(outside, d, 1.0) ** 2, 0.0)
        return np.where(outside, luminance(self.radiance) * np.pi * sin2, 0.0)

    def sample(self, points, u, v, normals=None):
        """wi (N, 3), L_i / pdf (N, 3), distance (N,): uniform in the solid angle of the cone the
        sphere subtends (pbrt's and Mitsuba's choice: no sample is wasted on the hidden half)."""
        axis, d, _, one_minus_cos, outside = self._geometry(points)
        n = len(points)
        if self.is_point:
            value = np.where(outside[:, None], self.intensity / np.where(outside, d, 1.0)[:, None] ** 2, 0.0)
            return axis, value, np.where(outside, d, 0.0)
        wi = _cone(axis, one_minus_cos, u, v)
        # Near intersection of p + t wi with the sphere (d cos - sqrt(r^2 - d^2 sin^2)).
        cos_t = np.einsum("ij,ij->i", wi, axis)
        disc = np.maximum(0.0, self.radius**2 - d * d * np.maximum(0.0, 1.0 - cos_t * cos_t))
        dist = np.maximum(0.0, d * cos_t - np.sqrt(disc))
        value = np.zeros((n, 3))
        value[outside] = self.radiance * (TWO_PI * one_minus_cos[outside])[:, None]
        return np.where(outside[:, None], wi, axis), value, np.where(outside, dist, 0.0)

    def pdf(self, points, directions, normals=None) -> np.ndarray:
        """(N,) solid-angle pdf of `sample` producing the directions (0 for a point light)."""
        if self.is_point:
            return np.zeros(len(directions))
        axis, _, _, one_minus_cos, outside = self._geometry(points)
        cos_max = 1.0 - one_minus_cos
        hit = outside & (np.einsum("ij,ij->i", directions, axis) >= cos_max)
        return np.where(hit, 1.0 / (TWO_PI * np.where(outside, one_minus_cos, 1.0)), 0.0)

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N,) distance along unit rays to the sphere's outside surface, np.inf where they miss it
        or start inside it (one-sided: only the outside emits); always inf for a point light."""
        if self.is_point:
            return np.full(len(origins), np.inf)
        oc = origins - self.position
        b = np.einsum("ij,ij->i", oc, directions)
        c = np.einsum("ij,ij->i", oc, oc) - self.radius**2
        disc = b * b - c
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        return np.where((disc >= 0) & (c > 0) & (t > 0), t, np.inf)


# -- dome lights -----------------------------------------------------------------------------


@dataclass(eq=False)
class DomeLight:
    """Light from infinitely far away in every direction: a constant radiance, or a lat-long image.

    Attributes
    ----------
    radiance : (3,) RGB multiplier (color * intensity * 2^exposure).
    image : (H, W, 3) float32 lat-long image in the light's frame, or None for a constant dome.
        UsdLux / OpenEXR convention: column 0 is longitude +pi, the last column -pi; row 0 is
        latitude +pi/2 (+Y), the last row -pi/2; longitude 0 at latitude 0 is +Z, longitude pi/2
        is +X. Each pixel covers 2 pi / W of longitude and pi / H of latitude and is constant
        over it (OpenEXR puts the first and last pixel centres on the seam and the poles; the
        difference is under a pixel and lets the pixels tile the sphere).
    to_light : (3, 3) rotation taking world directions into the light's frame:
        d_light = to_light @ d_world.
    name : the prim path, for messages.

    Sampling: a textured dome is importance sampled by luminance * sin(theta) of each pixel (a 2D
    piecewise-constant distribution: marginal over rows, conditional per row); a constant dome
    uniformly over the sphere, or cosine-weighted about the normals when `sample` gets them.
    """

    radiance: np.ndarray
    image: np.ndarray | None = None
    to_light: np.ndarray = field(default_factory=lambda: np.eye(3))
    name: str = ""

    def __post_init__(self):
        self.radiance = _rgb(self.radiance, f"DomeLight {self.name} radiance")
        self.to_light = np.asarray(self.to_light, np.float64).reshape(3, 3)
        if not np.allclose(self.to_light @ self.to_light.T, np.eye(3), atol=1e-6):
            raise ValueError(f"DomeLight {self.name}: to_light must be a rotation")
        if self.image is None:
            self.mean_luminance = 1.0  # of the image factor: 1 everywhere
            return
        img = np.asarray(self.image, np.float32)
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
            raise ValueError(f"DomeLight {self.name}: image must be (H, W, 3), got {img.shape}")
        if not np.all(np.isfinite(img)) or np.any(img < 0):
            raise ValueError(f"DomeLight {self.name}: image must be finite and non-negative")
        self.image = img
        self._build_tables()

    def _build_tables(self) -> None:
        h, w = self.image.shape[:2]
        theta_edges = np.pi * np.arange(h + 1) / h
        sin_centre = np.sin(np.pi * (np.arange(h) + 0.5) / h)
        lum = luminance(self.image)  # (H, W)
        # Mean luminance over the sphere (exact pixel solid angles), for the choice of light.
        pixel_solid_angle = (TWO_PI / w) * (np.cos(theta_edges[:-1]) - np.cos(theta_edges[1:]))
        self.mean_luminance = float((lum * pixel_solid_angle[:, None]).sum() / FOUR_PI)
        weights = lum * sin_centre[:, None]
        if weights.sum() <= 0.0:  # a black image: any valid distribution; every value is 0
            weights = np.broadcast_to(sin_centre[:, None], (h, w)).copy()
        total = weights.sum()
        row = weights.sum(axis=1)
        self._row_pdf = row / total  # probability of each row
        self._row_cdf = np.concatenate([[0.0], np.cumsum(self._row_pdf)])
        self._row_cdf[-1] = 1.0
        cond = np.where(row[:, None] > 0, weights / np.where(row > 0, row, 1.0)[:, None], 1.0 / w)
        cdf = np.concatenate([np.zeros((h, 1)), np.cumsum(cond, axis=1)], axis=1)
        cdf[:, -1] = 1.0
        self._cond_cdf = cdf  # (H, W + 1)
        # Row i's CDF shifted into [i, i + 1]: one searchsorted finds the column for every sample.
        self._flat_cdf = (cdf + np.arange(h)[:, None]).ravel()
        # Density over the unit square of (u, v) = (column, row) / (W, H).
        self._pdf_uv = weights / total * (h * w)

    # The lat-long mapping (local frame of the light) -----------------------------------------

    def _pixel(self, directions: np.ndarray):
        """Row and column (N,) of the pixel seen along world directions, and sin(theta) (N,)."""
        h, w = self.image.shape[:2]
        local = directions @ self.to_light.T
        y = np.clip(local[:, 1], -1.0, 1.0)
        theta = np.arccos(y)
        longitude = np.arctan2(local[:, 0], local[:, 2])
        u = (np.pi - longitude) / TWO_PI
        col = np.floor(u * w).astype(np.int64) % w
        row = np.clip(np.floor(theta / np.pi * h).astype(np.int64), 0, h - 1)
        return row, col, np.sqrt(np.maximum(0.0, 1.0 - y * y))

    def _direction(self, u: np.ndarray, v: np.ndarray):
        """World directions (N, 3) and sin(theta) (N,) at image coordinates u, v in [0, 1]."""
        theta = np.pi * v
        longitude = np.pi - TWO_PI * u
        sin_t = np.sin(theta)
        local = np.stack([np.sin(longitude) * sin_t, np.cos(theta), np.cos(longitude) * sin_t], axis=-1)
        return local @ self.to_light, sin_t

    # Light interface ---------------------------------------------------------------------------

    def choice_weight(self, points: np.ndarray) -> np.ndarray:
        """(N,) pi * mean luminance: the irradiance of a surface under a dome of its mean radiance."""
        return np.full(len(points), np.pi * luminance(self.radiance) * self.mean_luminance)

    def radiance_along(self, directions: np.ndarray) -> np.ndarray:
        """(N, 3) radiance along world directions."""
        if self.image is None:
            return np.broadcast_to(self.radiance, (len(directions), 3)).copy()
        row, col, _ = self._pixel(directions)
        return self.radiance * self.image[row, col].astype(np.float64)

    def sample(self, points, u, v, normals=None):
        """wi (N, 3), L_i / pdf (N, 3), distance (N,) = inf."""
        n = len(points)
        if self.image is None:
            if normals is not None:  # cosine-weighted: value * cos is exactly pi L
                wi = cosine_directions(np.asarray(normals, np.float64), u, v)
                cos = np.einsum("ij,ij->i", wi, normals)
                value = np.where((cos > 0)[:, None], self.radiance * np.pi / np.where(cos > 0, cos, 1.0)[:, None], 0.0)
                return wi, value, np.where(cos > 0, np.inf, 0.0)
            z = 1.0 - 2.0 * u
            wi = _around(np.array([0.0, 0.0, 1.0]), z, np.sqrt(np.maximum(0.0, 1.0 - z * z)), TWO_PI * v)
            return wi, np.broadcast_to(self.radiance * FOUR_PI, (n, 3)).copy(), np.full(n, np.inf)
        h, w = self.image.shape[:2]
        row = np.clip(np.searchsorted(self._row_cdf, u, side="right") - 1, 0, h - 1)
        dv = (u - self._row_cdf[row]) / np.maximum(self._row_pdf[row], 1e-300)
        k = np.searchsorted(self._flat_cdf, row + v, side="right") - 1
        col = np.clip(k - row * (w + 1), 0, w - 1)
        c0, c1 = self._cond_cdf[row, col], self._cond_cdf[row, col + 1]
        du = (v - c0) / np.maximum(c1 - c0, 1e-300)
        wi, sin_t = self._direction((col + np.clip(du, 0.0, 1.0)) / w, (row + np.clip(dv, 0.0, 1.0)) / h)
        # pdf_solid_angle = pdf_uv / (2 pi^2 sin(theta)): the Jacobian of (u, v) -> direction.
        pdf_uv = self._pdf_uv[row, col]
        good = (sin_t > 0) & (pdf_uv > 0)
        scale = np.where(good, 2.0 * np.pi**2 * sin_t / np.where(good, pdf_uv, 1.0), 0.0)
        value = self.radiance * self.image[row, col].astype(np.float64) * scale[:, None]
        return wi, value, np.where(good, np.inf, 0.0)

    def pdf(self, points, directions, normals=None) -> np.ndarray:
        """(N,) solid-angle pdf of `sample` producing the directions (pass the same normals)."""
        if self.image is None:
            if normals is not None:
                return np.maximum(0.0, np.einsum("ij,ij->i", directions, normals)) / np.pi
            return np.full(len(directions), 1.0 / FOUR_PI)
        row, col, sin_t = self._pixel(directions)
        return np.where(sin_t > 0, self._pdf_uv[row, col] / (2.0 * np.pi**2 * np.where(sin_t > 0, sin_t, 1.0)), 0.0)


def is_constant_dome(light) -> bool:
    """A dome of one radiance in every direction (no image)."""
    return isinstance(light, DomeLight) and light.image is None


# -- the set of lights -----------------------------------------------------------------------

SELECTIONS = ("irradiance", "uniform")


class LightSet:
    """All lights of a scene, sampled one light per shading point.

    Parameters
    ----------
    lights : DistantLight, SphereLight and DomeLight objects, in any order.
    selection : how `sample` picks the light of each point.
        "irradiance" (the default): with probability proportional to the luminance of the
        unoccluded irradiance each light gives a surface at that point facing it (distant:
        E; sphere: pi L sin^2 of its cone, 0 inside it; point: I / d^2; dome: pi x its mean
        luminance). A light whose weight is 0 at a point gives that point no light, so the
        choice stays unbiased, and a 50000 lux sun next to a 1 nit sky gets its share.
        "uniform": every light with the same probability.
    """

    def __init__(self, lights: list, selection: str = "irradiance"):
        if selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
        self.lights = list(lights)
        for light in self.lights:
            if not isinstance(light, (DistantLight, SphereLight, DomeLight)):
                raise TypeError(f"not a light: {light!r}")
        self.selection = selection
        self.distant = [x for x in self.lights if isinstance(x, DistantLight)]
        self.spheres = [x for x in self.lights if isinstance(x, SphereLight)]
        self.domes = [x for x in self.lights if isinstance(x, DomeLight)]

    def __len__(self) -> int:
        return len(self.lights)

    def __iter__(self):
        return iter(self.lights)

    def choice_probabilities(self, points: np.ndarray) -> np.ndarray:
        """(N, K) probability of picking each of the K lights at each point; rows sum to 1, or are
        all 0 where no light can give the point any light."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        if not self.lights:
            return np.zeros((len(points), 0))
        if self.selection == "uniform":
            return np.full((len(points), len(self.lights)), 1.0 / len(self.lights))
        w = np.stack([light.choice_weight(points) for light in self.lights], axis=1)
        total = w.sum(axis=1, keepdims=True)
        return np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)

    def sample(self, points: np.ndarray, xi: np.ndarray, normals: np.ndarray | None = None):
        """One light sample per point.

        Parameters
        ----------
        points : (N, 3) float64 world positions.
        xi : (N, 3) uniform numbers in [0, 1): xi[:, 0] picks the light, xi[:, 1:] the point on it.
        normals : optional (N, 3) unit surface normals. Only a constant dome uses them (cosine-
            weighted directions); pass the same to `pdf`.

        Returns
        -------
        wi : (N, 3) unit directions toward the light.
        value : (N, 3) L_i / pdf_solid_angle / P(choice); for a delta light E / P(choice); 0 where
            the sample is invalid.
        distance : (N,) to the light's sampled point; np.inf for distant and dome lights; 0 where
            the sample is invalid.
        """
        points = np.asarray(points, np.float64).reshape(-1, 3)
        xi = np.asarray(xi, np.float64).reshape(-1, 3)
        n = len(points)
        wi = np.tile([0.0, 0.0, 1.0], (n, 1))
        value = np.zeros((n, 3))
        distance = np.zeros(n)
        if not self.lights or n == 0:
            return wi, value, distance
        if normals is not None:
            normals = np.asarray(normals, np.float64).reshape(-1, 3)
        probs = self.choice_probabilities(points)
        cdf = np.cumsum(probs, axis=1)
        cdf[:, -1] = np.where(cdf[:, -1] > 0, 1.0, 0.0)  # rounding must not leave a gap below 1
        choice = (xi[:, :1] >= cdf).sum(axis=1)  # K where no light can contribute
        for k, light in enumerate(self.lights):
            m = np.flatnonzero(choice == k)
            if m.size == 0:
                continue
            w, val, d = light.sample(points[m], xi[m, 1], xi[m, 2], None if normals is None else normals[m])
            wi[m] = w
            value[m] = val / probs[m, k][:, None]
            distance[m] = d
        return wi, value, distance

    def for_mis(self) -> tuple["LightSet", list]:
        """The lights split for multiple importance sampling with a BRDF: (those only light
        sampling finds, delta and sphere lights, as a LightSet that picks one of them a point;
        the domes and distant lights with an angle, which a BRDF-sampled ray also finds as it
        leaves the scene: each gets a light sample of its own at every point, weighed against the
        BRDF's density, and `escaped_radiance` weighs the other way). One sample for both kinds
        would spend its share on a dome that the BRDF samples as well, and leave the sun out."""
        escaping = [light for light in self.lights if _found_by_escaping_rays(light)]
        others = [light for light in self.lights if not _found_by_escaping_rays(light)]
        return LightSet(others, self.selection), escaping

    def escaped_radiance(
        self,
        points: np.ndarray,
        directions: np.ndarray,
        normals: np.ndarray | None,
        brdf_density: np.ndarray,
        dome_control: np.ndarray | None = None,
    ) -> np.ndarray:
        """(N, 3) what BRDF-sampled rays from `points` that leave the scene along unit `directions`
        bring back from the domes and the distant lights with an angle, each weighed against its
        own light sample at the point (`for_mis`; the power heuristic). normals: those the light
        samples at the points were drawn with. dome_control (N,): the share s of the constant
        domes' light that the rays bring back unweighed, as the light sample of a control variate
        (a BTF hit's); the rest, 1 - s, is weighed as above."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        directions = np.asarray(directions, np.float64).reshape(-1, 3)
        out = np.zeros((len(points), 3))
        for light in self.lights:
            if _found_by_escaping_rays(light) and len(points):
                light_density = light.pdf(points, directions, normals)
                weight = power_heuristic(brdf_density, light_density)
                if dome_control is not None and is_constant_dome(light):
                    weight = dome_control + (1.0 - dome_control) * weight
                out += light.radiance_along(directions) * weight[:, None]
        return out

    def pdf(self, points: np.ndarray, directions: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
        """(N,) solid-angle density of `sample` producing the unit directions at the points, the
        choice of light included (delta lights add nothing): what multiple importance sampling
        weighs a BSDF-sampled direction against."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        directions = np.asarray(directions, np.float64).reshape(-1, 3)
        if normals is not None:
            normals = np.asarray(normals, np.float64).reshape(-1, 3)
        total = np.zeros(len(points))
        if not self.lights:
            return total
        probs = self.choice_probabilities(points)
        for k, light in enumerate(self.lights):
            total += probs[:, k] * light.pdf(points, directions, normals)
        return total

    def dome_radiance(self, directions: np.ndarray) -> np.ndarray:
        """(N, 3) radiance of all dome lights along world directions (what a ray that escapes the
        scene sees); 0 without a dome."""
        directions = np.asarray(directions, np.float64).reshape(-1, 3)
        out = np.zeros((len(directions), 3))
        for dome in self.domes:
            out += dome.radiance_along(directions)
        return out

    def distant_radiance(self, directions: np.ndarray) -> np.ndarray:
        """(N, 3) radiance of the distant lights with a non-zero angle along world directions: what
        an escaping ray inside a sun's cone sees (for MIS only; delta lights add nothing)."""
        directions = np.asarray(directions, np.float64).reshape(-1, 3)
        out = np.zeros((len(directions), 3))
        for light in self.distant:
            out += light.radiance_along(directions)
        return out

    def sphere_hit(self, origins: np.ndarray, directions: np.ndarray):
        """Nearest sphere light along unit rays: distance (N,) (np.inf: none) and the radiance it
        emits toward the ray's origin (N, 3)."""
        origins = np.asarray(origins, np.float64).reshape(-1, 3)
        directions = np.asarray(directions, np.float64).reshape(-1, 3)
        t = np.full(len(origins), np.inf)
        radiance = np.zeros((len(origins), 3))
        for light in self.spheres:
            tk = light.intersect(origins, directions)
            nearer = tk < t
            t = np.where(nearer, tk, t)
            radiance[nearer] = light.radiance
        return t, radiance


def _found_by_escaping_rays(light) -> bool:
    """Lights a ray that leaves the scene sees: domes, and distant lights with an angle."""
    return isinstance(light, DomeLight) or (isinstance(light, DistantLight) and not light.is_delta)
