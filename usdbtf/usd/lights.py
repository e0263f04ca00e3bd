"""UsdLux lights of a stage as the renderer's lights (usdbtf.core.lights).

Followed (OpenUSD's UsdLux schema and its user documentation, pxr/usd/usdLux/schema.usda and
userDoc/schemaUserDoc.usda, openusd.org/release/user_guides/schemas/usdLux/):
- emission: L = color * intensity * 2^exposure (* the blackbody colour when
  enableColorTemperature), in nits; intensity 1, exposure 0 seen head-on is 1 nit;
- normalize: L is divided by a size factor: the world-space surface area for a SphereLight;
  for a DistantLight pi sin^2(theta_max) (pi (2 - sin^2) beyond a hemisphere, 1 at angle 0),
  which makes intensity its illuminance; ignored for DomeLights;
- DistantLight: light travels along its -Z axis; inputs:angle is the angular diameter in degrees,
  clipped to [0, 360);
- SphereLight: one-sided (nothing is emitted inside it); treatAsPoint: a zero-radius sphere;
- DomeLight: OpenEXR's lat-long convention with the top pole on +Y; DomeLight_1: the top pole on
  poleAxis (scene: the stage's up axis), a +90 degree turn about X for Z (as usdImaging's
  domeLight_1Adapter applies it, to the dome only);
- invisible lights, lights under invisible or inactive prims and guide / proxy purposes give
  no light.

Everything is in world space and stage units: no up-axis or metersPerUnit conversion.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from usdbtf.core.lights import DistantLight, DomeLight, LightSet, SphereLight
from usdbtf.errors import InputError
from usdbtf.formats.images import read_texture
from usdbtf.usd.diagnostics import usd_diagnostics
from usdbtf.usd.stage import renders

# Texture layouts the renderer reads: 'automatic' is taken to be lat-long (the only layout an
# image file can carry without extra metadata, and what every common HDRI is).
LATLONG_FORMATS = ("automatic", "latlong")
# Relative spread of the three axis scales above which a SphereLight's scale counts as non-uniform.
UNIFORM_SCALE_TOLERANCE = 1e-6
# The white point of UsdLux colour temperature: it maps to RGB (1, 1, 1).
WHITE_POINT_KELVIN = 6500.0
# UsdLux's valid colour temperature range, in kelvin.
KELVIN_RANGE = (1000.0, 10000.0)
# The turn that takes a Y-up dome to a Z-up pole (row vectors: x -> x, y -> z, z -> -y).
Z_POLE_OFFSET = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _time_code(time) -> Usd.TimeCode:
    if time is None:
        return Usd.TimeCode.Default()
    if isinstance(time, Usd.TimeCode):
        return time
    return Usd.TimeCode(float(time))


def read_lights(stage: Usd.Stage, time=None) -> tuple[LightSet, list[str]]:
    """The lights of a stage at a time, and warning lines for what the renderer leaves out.

    Parameters
    ----------
    stage : the open stage.
    time : a Usd.TimeCode, a time in stage time codes, or None for the default time.

    Returns
    -------
    (LightSet, warnings): DistantLight, SphereLight, DomeLight and DomeLight_1 prims; each other
    light (RectLight, DiskLight, CylinderLight, PortalLight, GeometryLight, mesh lights, plugin
    lights) is skipped with one warning line, as are controls the renderer ignores.

    Raises
    ------
    InputError : one line naming the prim: a non-finite or negative intensity (or colour,
    radius, angle), a degenerate transform, a dome texture that is missing, unreadable or in a
    layout other than lat-long.
    """
    reader = _LightReader(stage, _time_code(time))
    with usd_diagnostics() as usd_warnings:
        lights = reader.read()
    return LightSet(lights), usd_warnings + reader.warnings


def distant_light_irradiance(emission: np.ndarray, angle_deg: float, normalize: bool) -> tuple[np.ndarray, float]:
    """The irradiance (3,) a DistantLight gives a surface facing it, and cos of its half angle.

    UsdLux: intensity is the radiance L of the cone (nits); with normalize, L is divided by
    sizeFactor = pi sin^2(theta_max) (pi (2 - sin^2 theta_max) beyond a hemisphere) so that
    intensity becomes the illuminance, in lux, of a surface normal to the light. At angle 0
    sizeFactor is 1 and there is no cone to integrate: intensity is the illuminance.
    """
    theta_max = min(max(math.radians(angle_deg) / 2.0, 0.0), math.pi)
    emission = np.asarray(emission, np.float64)
    if theta_max == 0.0:
        return emission.copy(), 1.0
    s2 = math.sin(theta_max) ** 2
    hemisphere = theta_max <= math.pi / 2
    size_factor = math.pi * s2 if hemisphere else math.pi * (2.0 - s2)
    front = math.pi * s2 if hemisphere else math.pi  # integral of max(0, cos) over the cone
    radiance = emission / size_factor if normalize else emission
    return radiance * front, math.cos(theta_max)


def sphere_light_emission(
    emission: np.ndarray, radius: float, normalize: bool, treat_as_point: bool
) -> tuple[float, np.ndarray, np.ndarray | None]:
    """(radius, radiance, intensity) of a SphereLight of world radius `radius`.

    With normalize the radiance is divided by the surface area 4 pi r^2. treatAsPoint (and a
    zero radius) give a point light with the sphere's far field, intensity = L pi r^2, so that it
    lights the scene as a renderer that ignores the hint would (normalized: emission / 4).
    """
    emission = np.asarray(emission, np.float64)
    if treat_as_point or radius == 0.0:
        intensity = emission / 4.0 if normalize else emission * math.pi * radius**2
        return 0.0, np.zeros(3), intensity
    radiance = emission / (4.0 * math.pi * radius**2) if normalize else emission
    return radius, radiance, None


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """(3,) linear Rec.709 colour of a blackbody, white (1, 1, 1) at 6500 K (UsdLux)."""
    k = min(max(float(kelvin), KELVIN_RANGE[0]), KELVIN_RANGE[1])
    rgb = np.array(UsdLux.BlackbodyTemperatureAsRgb(k), np.float64)
    return rgb / np.array(UsdLux.BlackbodyTemperatureAsRgb(WHITE_POINT_KELVIN), np.float64)


class _LightReader:
    def __init__(self, stage: Usd.Stage, time: Usd.TimeCode):
        self.stage = stage
        self.time = time
        self.xforms = UsdGeom.XformCache(time)
        self.warnings: list[str] = []

    def read(self) -> list:
        lights = []
        predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)  # active, loaded, defined
        it = iter(Usd.PrimRange.Stage(self.stage, predicate))
        for prim in it:
            if not renders(prim, self.time):
                it.PruneChildren()
                continue
            if not prim.HasAPI(UsdLux.LightAPI):
                continue
            if prim.IsA(UsdLux.DistantLight):
                light = self._distant(prim)
            elif prim.IsA(UsdLux.SphereLight):
                light = self._sphere(prim)
            elif prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1):
                light = self._dome(prim)
            else:
                kind = prim.GetTypeName() or "a prim with LightAPI"
                self.warnings.append(f"{prim.GetPath()}: {kind} is not a light the renderer supports; skipped")
                continue
            if light is not None:
                self._note_ignored_controls(prim)
                lights.append(light)
        return lights

    # -- values ------------------------------------------------------------------------------

    def _get(self, attr, default=None):
        v = attr.Get(self.time) if attr else None
        return default if v is None else v

    def _number(self, prim, attr, name: str, default: float, *, non_negative: bool = False) -> float:
        v = float(self._get(attr, default))
        if not math.isfinite(v) or (non_negative and v < 0):
            need = "finite and >= 0" if non_negative else "finite"
            raise InputError(f"{prim.GetPath()}: {name} must be {need}, got {v}")
        return v

    def _emission(self, prim) -> np.ndarray:
        """(3,) color * intensity * 2^exposure (* blackbody colour), nits."""
        api = UsdLux.LightAPI(prim)
        intensity = self._number(prim, api.GetIntensityAttr(), "inputs:intensity", 1.0, non_negative=True)
        exposure = self._number(prim, api.GetExposureAttr(), "inputs:exposure", 0.0)
        color = np.array(self._get(api.GetColorAttr(), (1.0, 1.0, 1.0)), np.float64)
        if color.shape != (3,) or not np.all(np.isfinite(color)) or np.any(color < 0):
            raise InputError(f"{prim.GetPath()}: inputs:color must be finite and >= 0, got {color.tolist()}")
        if self._get(api.GetEnableColorTemperatureAttr(), False):
            kelvin = self._number(prim, api.GetColorTemperatureAttr(), "inputs:colorTemperature", WHITE_POINT_KELVIN)
            color = color * blackbody_rgb(kelvin)
        with np.errstate(over="ignore"):
            emission = color * intensity * 2.0**exposure
        if not np.all(np.isfinite(emission)):
            raise InputError(f"{prim.GetPath()}: intensity * 2^exposure is not finite (exposure {exposure})")
        return emission

    def _normalize(self, prim) -> bool:
        return bool(self._get(UsdLux.LightAPI(prim).GetNormalizeAttr(), False))

    def _linear(self, prim) -> tuple[np.ndarray, np.ndarray]:
        """The (3, 3) linear part (row vectors: world = local @ M) and (3,) origin of the prim's
        local-to-world transform."""
        m = np.array(self.xforms.GetLocalToWorldTransform(prim), np.float64).reshape(4, 4)
        if not np.all(np.isfinite(m)):
            raise InputError(f"{prim.GetPath()}: the transform is not finite")
        return m[:3, :3], m[3, :3]

    # -- light types -------------------------------------------------------------------------

    def _distant(self, prim) -> DistantLight | None:
        lin, _ = self._linear(prim)
        z = lin[2]  # the image of local +Z: light comes from there
        if np.linalg.norm(z) == 0:
            raise InputError(f"{prim.GetPath()}: the transform is degenerate (scales +Z to 0)")
        angle = self._number(prim, UsdLux.DistantLight(prim).GetAngleAttr(), "inputs:angle", 0.53)
        irradiance, cos_half = distant_light_irradiance(self._emission(prim), angle, self._normalize(prim))
        return DistantLight(
            direction=z / np.linalg.norm(z), irradiance=irradiance, cos_half_angle=cos_half, name=str(prim.GetPath())
        )

    def _sphere(self, prim) -> SphereLight | None:
        light = UsdLux.SphereLight(prim)
        lin, origin = self._linear(prim)
        radius = self._number(prim, light.GetRadiusAttr(), "inputs:radius", 0.5, non_negative=True)
        scales = np.linalg.norm(lin, axis=1)
        scale = float(scales.mean())
        if scales.max() - scales.min() > UNIFORM_SCALE_TOLERANCE * max(scale, 1e-300):
            self.warnings.append(
                f"{prim.GetPath()}: non-uniform scale {np.round(scales, 6).tolist()}; "
                f"the sphere light's radius uses their mean {scale:g}"
            )
        treat = bool(self._get(light.GetTreatAsPointAttr(), False))
        r, radiance, intensity = sphere_light_emission(
            self._emission(prim), radius * scale, self._normalize(prim), treat
        )
        if r == 0.0 and not np.any(intensity > 0):
            self.warnings.append(
                f"{prim.GetPath()}: a sphere light of radius 0 without normalize emits nothing; skipped"
            )
            return None
        return SphereLight(position=origin, radius=r, radiance=radiance, name=str(prim.GetPath()), intensity=intensity)

    def _dome(self, prim) -> DomeLight:
        path = prim.GetPath()
        dome = UsdLux.DomeLight_1(prim) if prim.IsA(UsdLux.DomeLight_1) else UsdLux.DomeLight(prim)
        radiance = self._emission(prim)  # UsdLux: normalize is ignored for dome lights
        image = None
        asset = self._get(dome.GetTextureFileAttr())
        if asset is not None and asset.path:
            fmt = str(self._get(dome.GetTextureFormatAttr(), "automatic"))
            if fmt not in LATLONG_FORMATS:
                raise InputError(f"{path}: inputs:texture:format {fmt!r} is not supported (latlong or automatic)")
            image = self._dome_image(prim, asset)
        return DomeLight(radiance=radiance, image=image, to_light=self._dome_rotation(prim), name=str(path))

    def _dome_image(self, prim, asset) -> np.ndarray:
        path = prim.GetPath()
        if not asset.resolvedPath:
            raise InputError(f"{path}: dome texture {asset.path!r} not found")
        try:
            img = read_texture(asset.resolvedPath, color_space="auto", is_color=True)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None
        if img.shape[2] >= 3:
            img = img[..., :3]
        else:  # grey, or grey + alpha
            img = np.repeat(img[..., :1], 3, axis=2)
        if np.any(img < 0):
            self.warnings.append(f"{path}: dome texture {asset.path!r} has negative values; clamped to 0")
            img = np.maximum(img, 0.0)
        h, w = img.shape[:2]
        if w != 2 * h:
            self.warnings.append(f"{path}: dome texture {asset.path!r} is {w}x{h}, not 2:1 as a lat-long map should be")
        return np.ascontiguousarray(img, np.float32)

    def _dome_rotation(self, prim) -> np.ndarray:
        """to_light: the rotation taking world directions into the dome's lat-long frame."""
        lin, _ = self._linear(prim)
        offset = np.eye(3)
        if prim.IsA(UsdLux.DomeLight_1):
            pole = str(self._get(UsdLux.DomeLight_1(prim).GetPoleAxisAttr(), "scene"))
            if pole == "Z" or (pole == "scene" and UsdGeom.GetStageUpAxis(self.stage) == UsdGeom.Tokens.z):
                offset = Z_POLE_OFFSET
        m = offset @ lin  # row vectors: world = light @ offset @ transform
        u, s, vt = np.linalg.svd(m)
        if s[-1] <= 1e-12 * max(s[0], 1e-300):
            raise InputError(f"{prim.GetPath()}: the transform is degenerate")
        # The nearest rotation (scale and shear dropped): world = light @ R, so light = R @ world.
        return u @ vt

    # -- what the renderer leaves out ----------------------------------------------------------

    def _note_ignored_controls(self, prim) -> None:
        api = UsdLux.LightAPI(prim)
        ignored = []
        for name, attr in (("inputs:diffuse", api.GetDiffuseAttr()), ("inputs:specular", api.GetSpecularAttr())):
            if float(self._get(attr, 1.0)) != 1.0:
                ignored.append(name)
        if api.GetFiltersRel().GetTargets():
            ignored.append("light:filters")
        if prim.HasAPI(UsdLux.ShapingAPI):
            ignored.append("ShapingAPI")
        if prim.HasAPI(UsdLux.ShadowAPI):
            ignored.append("ShadowAPI")
        if ignored:
            self.warnings.append(f"{prim.GetPath()}: the renderer ignores {', '.join(ignored)}")
