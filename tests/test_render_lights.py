"""The renderer's lights: known answers and statistics for every sampler (pbrt / Mitsuba style),
and read_lights on small in-memory stages.

A light sample's value is L_i / pdf (E for a delta light), so mean(value * max(0, n . wi)) over
many samples is the irradiance of a surface of normal n; each test compares that with an
analytic value or a brute-force quadrature, within a few standard errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux
from scipy import stats

from usdbtf.core.lights import DistantLight, DomeLight, LightSet, SphereLight
from usdbtf.errors import InputError
from usdbtf.formats.images import write_texture
from usdbtf.usd.lights import blackbody_rgb, read_lights

N = 200_000  # samples per Monte Carlo estimate: about 0.2 % standard error for these lights
Z_SIGMA = 5.0  # Monte Carlo tolerance in standard errors (with a fixed seed: a safe margin)


def rng(seed=0):
    return np.random.default_rng(seed)


def irradiance(lights: LightSet, point, normal, n=N, seed=0, normals=False):
    """Monte Carlo irradiance (3,) at a point of the given normal, and its standard error (3,)."""
    pts = np.broadcast_to(np.asarray(point, float), (n, 3))
    nrm = np.broadcast_to(np.asarray(normal, float) / np.linalg.norm(normal), (n, 3))
    wi, value, dist = lights.sample(pts, rng(seed).random((n, 3)), nrm if normals else None)
    assert np.allclose(np.linalg.norm(wi, axis=1), 1.0)
    terms = value * np.maximum(0.0, np.einsum("ij,ij->i", wi, nrm))[:, None]
    return terms.mean(axis=0), terms.std(axis=0) / math.sqrt(n) + 1e-12


def assert_mc(estimate, expected, rel_floor=1e-3):
    mean, err = estimate
    expected = np.broadcast_to(np.asarray(expected, float), mean.shape)
    tol = Z_SIGMA * err + rel_floor * np.abs(expected)
    assert np.all(np.abs(mean - expected) <= tol), (mean, expected, err)


def tilted(axis, degrees):
    """A unit vector at `degrees` from the unit `axis`."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    other = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = np.cross(axis, other)
    t /= np.linalg.norm(t)
    a = math.radians(degrees)
    return math.cos(a) * axis + math.sin(a) * t


def sphere_grid(n_theta=400, n_phi=800):
    """World directions (M, 3) of a (theta, phi) midpoint grid and their solid angles (M,)."""
    theta = (np.arange(n_theta) + 0.5) * math.pi / n_theta
    phi = (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    t, p = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    edges = np.arange(n_theta + 1) * math.pi / n_theta
    ring = (np.cos(edges[:-1]) - np.cos(edges[1:])) * 2 * math.pi / n_phi
    return d, np.repeat(ring, n_phi)


# -- stages ------------------------------------------------------------------------------------


def stage(up="Y"):
    s = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(s, UsdGeom.Tokens.y if up == "Y" else UsdGeom.Tokens.z)
    return s


def emission(light, color=(1, 1, 1), intensity=1.0, exposure=0.0, normalize=None):
    light.CreateColorAttr(Gf.Vec3f(*color))
    light.CreateIntensityAttr(intensity)
    light.CreateExposureAttr(exposure)
    if normalize is not None:
        light.CreateNormalizeAttr(normalize)
    return light


def only(lights):
    ls, warnings = lights
    assert len(ls) == 1, warnings
    return ls.lights[0], warnings


# -- DistantLight -------------------------------------------------------------------------------


@pytest.mark.parametrize("normalize", [False, True])
def test_delta_distant_light_comes_from_its_plus_z_with_its_emission(normalize):
    s = stage()
    sun = emission(UsdLux.DistantLight.Define(s, "/Sun"), (1, 0.5, 0.25), 3.0, 1.0, normalize)
    sun.CreateAngleAttr(0.0)
    UsdGeom.Xformable(sun).AddRotateYOp().Set(90.0)  # +Z turns to +X
    light, warnings = only(read_lights(s, Usd.TimeCode.Default()))
    assert warnings == [] and light.cos_half_angle == 1.0
    wi, value, dist = LightSet([light]).sample(np.zeros((5, 3)), rng().random((5, 3)))
    assert np.allclose(wi, [1, 0, 0])
    assert np.allclose(value, np.array([1, 0.5, 0.25]) * 3 * 2)  # angle 0: intensity is E either way
    assert np.all(np.isinf(dist))


def test_delta_direction_follows_the_whole_transform():
    s = stage()
    parent = UsdGeom.Xform.Define(s, "/Rig")
    parent.AddRotateXOp().Set(-90.0)  # +Z -> +Y
    parent.AddScaleOp().Set(Gf.Vec3f(3, 3, 3))  # scale does not change a direction
    UsdLux.DistantLight.Define(s, "/Rig/Sun").CreateAngleAttr(0.0)
    light, _ = only(read_lights(s))
    assert np.allclose(light.direction, [0, 1, 0])
    assert np.allclose(light.irradiance, 50000.0)  # DistantLight's own fallback intensity


@pytest.mark.parametrize("normalize", [False, True])
def test_distant_cone_gives_the_documented_irradiance(normalize):
    s = stage()
    sun = emission(UsdLux.DistantLight.Define(s, "/Sun"), (1, 1, 1), 2.0, 0.0, normalize)
    sun.CreateAngleAttr(10.0)
    light, _ = only(read_lights(s))
    half = math.radians(5.0)
    # UsdLux: intensity is the cone's radiance; normalize divides it by pi sin^2(half angle),
    # which makes the illuminance of a facing surface equal the intensity.
    e_perp = 2.0 if normalize else 2.0 * math.pi * math.sin(half) ** 2
    ls = LightSet([light])
    wi, _, _ = ls.sample(np.zeros((N, 3)), rng().random((N, 3)))
    assert np.all(wi @ light.direction >= math.cos(half) - 1e-12)
    assert_mc(irradiance(ls, [0, 0, 0], light.direction), e_perp)
    # The whole cone is above a surface tilted by 30 degrees: E = E_perp cos(30).
    assert_mc(irradiance(ls, [0, 0, 0], tilted(light.direction, 30.0), seed=1), e_perp * math.cos(math.radians(30)))


def test_distant_cone_wider_than_a_hemisphere_normalizes_by_the_two_sided_size_factor():
    s = stage()
    sun = emission(UsdLux.DistantLight.Define(s, "/Sun"), intensity=3.0, normalize=True)
    sun.CreateAngleAttr(270.0)  # half angle 135 degrees
    light, _ = only(read_lights(s))
    radiance = 3.0 / (math.pi * (2.0 - math.sin(math.radians(135)) ** 2))
    assert np.allclose(light.radiance, radiance)
    # A surface facing it sees the whole front hemisphere of the cone: E = pi L.
    assert_mc(irradiance(LightSet([light]), [0, 0, 0], light.direction), math.pi * radiance)


def test_distant_cone_pdf_matches_its_samples():
    light = DistantLight(direction=[0, 0, 1], irradiance=[1, 1, 1], cos_half_angle=math.cos(0.3))
    ls = LightSet([light])
    wi, value, _ = ls.sample(np.zeros((1000, 3)), rng().random((1000, 3)))
    pdf = ls.pdf(np.zeros((1000, 3)), wi)
    assert np.allclose(value * pdf[:, None], light.radiance)
    assert np.allclose(ls.distant_radiance(wi), light.radiance)
    assert np.all(ls.distant_radiance(np.array([[1.0, 0, 0]])) == 0)


# -- SphereLight --------------------------------------------------------------------------------


def test_sphere_light_irradiance_is_pi_l_r2_over_d2():
    radiance = np.array([1.0, 2.0, 3.0])
    light = SphereLight(position=[0, 0, 5], radius=1.0, radiance=radiance)
    ls = LightSet([light])
    expected = math.pi * radiance * (1.0 / 5.0) ** 2
    assert_mc(irradiance(ls, [0, 0, 0], [0, 0, 1]), expected)
    # Fully above the horizon of a surface tilted by 40 degrees: E = pi L (r/d)^2 cos(40).
    assert_mc(irradiance(ls, [0, 0, 0], tilted([0, 0, 1], 40.0), seed=2), expected * math.cos(math.radians(40)))


def test_sphere_light_samples_land_on_its_surface_and_match_its_pdf():
    light = SphereLight(position=[1, -2, 3], radius=0.7, radiance=[1, 1, 1])
    pts = rng(3).normal(size=(2000, 3)) * 0.5
    wi, value, dist = light.sample(pts, *rng(4).random((2, 2000)))
    assert np.allclose(np.linalg.norm(pts + dist[:, None] * wi - light.position, axis=1), 0.7)
    assert np.allclose(value * light.pdf(pts, wi)[:, None], 1.0)
    hit = light.intersect(pts, wi)
    assert np.allclose(hit, dist)
    t, rad = LightSet([light]).sphere_hit(pts, wi)
    assert np.allclose(t, dist) and np.allclose(rad, 1.0)


def test_points_inside_a_one_sided_sphere_light_get_no_light():
    light = SphereLight(position=[0, 0, 0], radius=2.0, radiance=[5, 5, 5])
    pts = np.array([[0.0, 0, 0], [1.0, 0.5, 0], [0, 0, 1.99]])
    wi, value, dist = LightSet([light]).sample(pts, rng().random((3, 3)))
    assert np.all(value == 0) and np.allclose(np.linalg.norm(wi, axis=1), 1.0)
    assert np.all(light.intersect(pts, wi) == np.inf)


def test_far_tiny_sphere_keeps_its_precision():
    light = SphereLight(position=[0, 0, 1e6], radius=1e-3, radiance=[1, 1, 1])
    assert_mc(irradiance(LightSet([light]), [0, 0, 0], [0, 0, 1], n=1000), math.pi * 1e-18, rel_floor=1e-9)


def test_sphere_light_from_stage_radius_scale_normalize_and_point():
    s = stage()
    bulb = emission(UsdLux.SphereLight.Define(s, "/Bulb"), intensity=8.0)
    bulb.CreateRadiusAttr(0.5)
    xf = UsdGeom.Xformable(bulb)
    xf.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    xf.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    light, warnings = only(read_lights(s))
    assert warnings == []
    assert np.allclose(light.position, [0, 0, 10]) and light.radius == pytest.approx(1.0)
    assert np.allclose(light.radiance, 8.0)
    # normalize: radiance / world surface area, so the far-field irradiance no longer depends on r.
    bulb.CreateNormalizeAttr(True)
    light, _ = only(read_lights(s))
    assert np.allclose(light.radiance, 8.0 / (4 * math.pi))
    e_sphere = irradiance(LightSet([light]), [0, 0, 0], [0, 0, 1])
    # treatAsPoint: the sphere's far field, intensity = L pi r^2 (= emission / 4 normalized).
    bulb.CreateTreatAsPointAttr(True)
    point, _ = only(read_lights(s))
    assert point.radius == 0.0 and np.allclose(point.intensity, 2.0)
    wi, value, dist = LightSet([point]).sample(np.zeros((3, 3)), rng().random((3, 3)))
    assert np.allclose(wi, [0, 0, 1]) and np.allclose(dist, 10.0) and np.allclose(value, 2.0 / 100)
    assert_mc(e_sphere, 2.0 / 100)
    bulb.CreateNormalizeAttr(False)
    point, _ = only(read_lights(s))
    assert np.allclose(point.intensity, 8.0 * math.pi * 1.0**2)


def test_sphere_light_non_uniform_scale_uses_the_mean_and_says_so():
    s = stage()
    bulb = UsdLux.SphereLight.Define(s, "/Bulb")
    bulb.CreateRadiusAttr(1.0)
    UsdGeom.Xformable(bulb).AddScaleOp().Set(Gf.Vec3f(1, 2, 3))
    light, warnings = only(read_lights(s))
    assert light.radius == pytest.approx(2.0)
    assert len(warnings) == 1 and "/Bulb" in warnings[0] and "mean" in warnings[0]


# -- DomeLight ----------------------------------------------------------------------------------


def test_constant_dome_furnace_is_pi_l():
    ls = LightSet([DomeLight(radiance=[0.5, 1.0, 2.0])])
    normal = tilted([0, 0, 1], 70.0)
    assert_mc(irradiance(ls, [1, 2, 3], normal), math.pi * np.array([0.5, 1.0, 2.0]))
    # Cosine-weighted about given normals: every sample is exactly pi L.
    mean, err = irradiance(ls, [1, 2, 3], normal, n=1000, normals=True)
    assert np.allclose(mean, math.pi * np.array([0.5, 1.0, 2.0])) and np.all(err < 1e-9)


def random_rotation(seed):
    q, r = np.linalg.qr(rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def hdr_image(h=8, w=16, seed=5):
    img = np.exp(rng(seed).normal(size=(h, w, 3)) * 1.5).astype(np.float32)
    img[2, 5] *= 50  # a sun-like hot spot
    img[h // 2 :, : w // 4] = 0  # a black region
    return img


def test_textured_dome_irradiance_matches_brute_force_quadrature():
    dome = DomeLight(radiance=[1.0, 0.8, 0.6], image=hdr_image(), to_light=random_rotation(7))
    ls = LightSet([dome])
    dirs, solid = sphere_grid()
    for k, normal in enumerate([[0, 0, 1], tilted([1, 1, 0], 20.0)]):
        normal = np.asarray(normal, float) / np.linalg.norm(normal)
        cos = np.maximum(0.0, dirs @ normal)
        quadrature = (ls.dome_radiance(dirs) * (cos * solid)[:, None]).sum(axis=0)
        assert_mc(irradiance(ls, [0, 0, 0], normal, seed=10 + k), quadrature, rel_floor=5e-3)


def test_textured_dome_directions_follow_its_pdf():
    img = hdr_image()
    dome = DomeLight(radiance=[1, 1, 1], image=img, to_light=random_rotation(8))
    n = 100_000
    wi, value, _ = dome.sample(np.zeros((n, 3)), *rng(9).random((2, n)))
    row, col, _ = dome._pixel(wi)
    counts = np.bincount(row * img.shape[1] + col, minlength=img.shape[0] * img.shape[1])
    # Probability of each pixel: luminance * sin(theta at its centre), normalised.
    lum = img @ np.array([0.2126, 0.7152, 0.0722])
    p = (lum * np.sin(np.pi * (np.arange(img.shape[0]) + 0.5) / img.shape[0])[:, None]).ravel()
    p /= p.sum()
    assert np.all(counts[p == 0] == 0)
    keep = p > 0
    chi2 = stats.chisquare(counts[keep], n * p[keep] / p[keep].sum())
    assert chi2.pvalue > 1e-3, chi2
    # The samples' values are radiance / pdf, and the pdf integrates to 1 over the sphere.
    assert np.allclose(value * dome.pdf(None, wi)[:, None], dome.radiance_along(wi), rtol=1e-6)
    dirs, solid = sphere_grid()
    assert (dome.pdf(None, dirs) * solid).sum() == pytest.approx(1.0, rel=2e-3)


def test_dome_orientation_follows_the_latlong_convention():
    h, w = 4, 8
    eps = 0.1
    # Just off +Z toward +X and up: longitude +0.1 (u = 0.48, left of centre), latitude +0.1.
    ahead_left = np.array([math.sin(eps) * math.cos(eps), math.sin(eps), math.cos(eps) * math.cos(eps)])
    ahead_right = ahead_left * [-1, 1, 1]
    img = np.zeros((h, w, 3), np.float32)
    img[1, 3] = [1, 2, 3]  # left of centre, just above the equator
    img[0, :] = 7.0  # the top row: the +Y pole
    img[:, 1] = 5.0  # u in [1/8, 2/8): longitude from 3pi/4 down to pi/2, around +X
    ls = LightSet([DomeLight(radiance=[1, 1, 1], image=img)])
    along = ls.dome_radiance(np.array([ahead_left, ahead_right, [0, 1, 0], [0, -1, 0], [0.8, 0.0, -0.6]]))
    assert np.allclose(along[0], [1, 2, 3])  # image centre is +Z, +X to the left of it
    assert np.all(along[1] == 0)
    assert np.allclose(along[2], 7.0) and np.all(along[3] == 0)  # image top is +Y
    assert np.allclose(along[4], 5.0)  # longitude atan2(0.8, -0.6) = 127 degrees: column 1
    # Importance sampling a single bright pixel puts every sample in it.
    one = np.zeros((h, w, 3), np.float32)
    one[1, 3] = 1.0
    dome = DomeLight(radiance=[1, 1, 1], image=one)
    wi, value, _ = dome.sample(np.zeros((500, 3)), *rng().random((2, 500)))
    assert np.all(dome.radiance_along(wi) == 1.0) and np.all(value > 0)


def test_dome_light_1_pole_axis_and_transform_turn_the_image():
    img = np.zeros((4, 8, 3), np.float32)
    img[0, :] = 1.0  # the pole
    img[1:3, 3:5] = 2.0  # the centre
    s = stage(up="Z")

    def dome_seen(prim_type, **attrs):
        s.RemovePrim("/Dome")
        dome = prim_type.Define(s, "/Dome")
        for name, value in attrs.items():
            if name == "rotateY":
                UsdGeom.Xformable(dome).AddRotateYOp().Set(value)
            else:
                dome.GetPrim().GetAttribute(name).Set(value)
        light, _ = only(read_lights(s))
        light = DomeLight(light.radiance, img, light.to_light, light.name)  # the image, without a file
        return LightSet([light]).dome_radiance(np.eye(3)), LightSet([light]).dome_radiance(-np.eye(3))

    plus, minus = dome_seen(UsdLux.DomeLight_1)  # poleAxis "scene" on a Z-up stage: pole on +Z
    assert np.allclose(plus[2], 1.0) and np.allclose(minus[1], 2.0)  # centre (+Z) turned to -Y
    plus, minus = dome_seen(UsdLux.DomeLight_1, poleAxis="Y")
    assert np.allclose(plus[1], 1.0) and np.allclose(plus[2], 2.0)
    plus, minus = dome_seen(UsdLux.DomeLight)  # DomeLight: pole on +Y whatever the up axis
    assert np.allclose(plus[1], 1.0) and np.allclose(plus[2], 2.0)
    plus, minus = dome_seen(UsdLux.DomeLight, rotateY=90.0)  # the centre turns from +Z to +X
    assert np.allclose(plus[0], 2.0) and np.allclose(plus[1], 1.0)


def test_dome_texture_from_file(tmp_path):
    img = hdr_image(4, 8)
    write_texture(str(tmp_path / "sky.exr"), img)
    s = stage()
    dome = emission(UsdLux.DomeLight.Define(s, "/Sky"), intensity=2.0, exposure=-1.0, normalize=True)
    dome.CreateTextureFileAttr(Sdf.AssetPath(str(tmp_path / "sky.exr")))
    dome.CreateTextureFormatAttr("latlong")
    light, warnings = only(read_lights(s))
    assert warnings == []
    assert np.allclose(light.radiance, 1.0)  # normalize is ignored for domes
    assert np.allclose(light.image, img, rtol=1e-3)  # half floats


# -- LightSet -----------------------------------------------------------------------------------


@pytest.mark.parametrize("selection", ["irradiance", "uniform"])
def test_a_set_of_lights_adds_their_irradiances(selection):
    sun = DistantLight(direction=tilted([0, 0, 1], 30), irradiance=[3.0, 2.0, 1.0], cos_half_angle=math.cos(0.05))
    bulb = SphereLight(position=[0.5, 0, 4], radius=0.5, radiance=[10, 10, 10])
    sky = DomeLight(radiance=[0.2, 0.3, 0.4])
    point = SphereLight(position=[-1, 0, 2], radius=0.0, radiance=[0, 0, 0], intensity=[1, 1, 1])
    ls = LightSet([sun, bulb, sky, point], selection=selection)
    assert len(ls) == 4 and ls.distant == [sun] and ls.spheres == [bulb, point] and ls.domes == [sky]
    d = np.linalg.norm(bulb.position)
    expected = (
        np.array([3.0, 2.0, 1.0]) * math.cos(math.radians(30))
        + math.pi * 10 * (0.5 / d) ** 2 * (4 / d)
        + math.pi * np.array([0.2, 0.3, 0.4])
        + 1.0 / 5.0 * (2 / math.sqrt(5))
    )
    assert_mc(irradiance(ls, [0, 0, 0], [0, 0, 1], n=400_000), expected, rel_floor=2e-3)


def test_set_pdf_integrates_to_one():
    ls = LightSet(
        [
            SphereLight(position=[0, 0, 2], radius=1.0, radiance=[1, 1, 1]),
            DomeLight(radiance=[0.1, 0.1, 0.1], image=hdr_image()),
            DistantLight(direction=[1, 0, 0], irradiance=[1, 1, 1], cos_half_angle=math.cos(0.4)),
        ]
    )
    dirs, solid = sphere_grid()
    pdf = ls.pdf(np.zeros((len(dirs), 3)), dirs)
    assert (pdf * solid).sum() == pytest.approx(1.0, rel=3e-3)


def test_no_light_samples_zero():
    wi, value, dist = LightSet([]).sample(np.zeros((4, 3)), rng().random((4, 3)))
    assert np.all(value == 0) and np.allclose(np.linalg.norm(wi, axis=1), 1.0) and dist.shape == (4,)
    assert np.all(LightSet([]).dome_radiance(np.eye(3)) == 0)
    ls, warnings = read_lights(stage())
    assert len(ls) == 0 and warnings == []


# -- read_lights --------------------------------------------------------------------------------


def test_time_samples_are_read_at_the_given_time():
    s = stage()
    bulb = UsdLux.SphereLight.Define(s, "/Bulb")
    bulb.CreateIntensityAttr().Set(1.0, 1.0)
    bulb.GetIntensityAttr().Set(4.0, 2.0)
    op = UsdGeom.Xformable(bulb).AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 1), 1.0)
    op.Set(Gf.Vec3d(0, 0, 3), 2.0)
    light, _ = only(read_lights(s, 2.0))
    assert np.allclose(light.radiance, 4.0) and np.allclose(light.position, [0, 0, 3])
    light, _ = only(read_lights(s, Usd.TimeCode(1.5)))
    assert np.allclose(light.radiance, 2.5) and np.allclose(light.position, [0, 0, 2])


def test_invisible_inactive_and_guide_lights_give_no_light():
    s = stage()
    UsdLux.SphereLight.Define(s, "/On")
    UsdLux.SphereLight.Define(s, "/Hidden").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    UsdGeom.Xform.Define(s, "/Off")
    UsdLux.DistantLight.Define(s, "/Off/Sun")
    s.GetPrimAtPath("/Off").SetActive(False)
    UsdGeom.Xform.Define(s, "/HiddenRig").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    UsdLux.DomeLight.Define(s, "/HiddenRig/Sky")
    UsdLux.DomeLight.Define(s, "/Guide").CreatePurposeAttr(UsdGeom.Tokens.guide)
    light, warnings = only(read_lights(s))
    assert light.name == "/On" and warnings == []


def test_unsupported_light_types_are_skipped_with_one_warning_each():
    s = stage()
    for kind, name in [
        (UsdLux.RectLight, "Rect"),
        (UsdLux.DiskLight, "Disk"),
        (UsdLux.CylinderLight, "Tube"),
        (UsdLux.PortalLight, "Portal"),
        (UsdLux.GeometryLight, "Geo"),
    ]:
        kind.Define(s, f"/{name}")
    mesh = UsdGeom.Mesh.Define(s, "/Glow")
    UsdLux.MeshLightAPI.Apply(mesh.GetPrim())
    UsdLux.DistantLight.Define(s, "/Sun")
    ls, warnings = read_lights(s)
    assert len(ls) == 1 and len(warnings) == 6
    for name in ["Rect", "Disk", "Tube", "Portal", "Geo", "Glow"]:
        assert sum(f"/{name}:" in w for w in warnings) == 1, warnings
    assert all("\n" not in w for w in warnings)


def test_ignored_controls_are_reported():
    s = stage()
    spot = UsdLux.SphereLight.Define(s, "/Spot")
    UsdLux.ShapingAPI.Apply(spot.GetPrim()).CreateShapingConeAngleAttr(30.0)
    spot.CreateSpecularAttr(0.0)
    _, warnings = only(read_lights(s))
    assert len(warnings) == 1 and "ShapingAPI" in warnings[0] and "inputs:specular" in warnings[0]


def test_color_temperature_multiplies_the_color():
    s = stage()
    sun = UsdLux.DistantLight.Define(s, "/Sun")
    sun.CreateAngleAttr(0.0)
    sun.CreateIntensityAttr(1.0)
    sun.CreateColorAttr(Gf.Vec3f(0.5, 1, 1))
    sun.CreateEnableColorTemperatureAttr(True)
    sun.CreateColorTemperatureAttr(6500.0)
    light, _ = only(read_lights(s))
    assert np.allclose(light.irradiance, [0.5, 1, 1], atol=1e-6)  # 6500 K is white (UsdLux)
    sun.GetColorTemperatureAttr().Set(3000.0)
    light, _ = only(read_lights(s))
    warm = blackbody_rgb(3000.0)
    assert warm[0] > warm[1] > warm[2]
    assert np.allclose(light.irradiance, np.array([0.5, 1, 1]) * warm)


@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf")])
def test_bad_intensity_is_an_input_error_naming_the_prim(value):
    s = stage()
    UsdLux.SphereLight.Define(s, "/Lights/Bulb").CreateIntensityAttr(value)
    with pytest.raises(InputError, match=r"^/Lights/Bulb: inputs:intensity"):
        read_lights(s)


def test_bad_dome_textures_are_input_errors_naming_the_prim(tmp_path):
    s = stage()
    dome = UsdLux.DomeLight.Define(s, "/Sky")
    dome.CreateTextureFileAttr(Sdf.AssetPath(str(tmp_path / "missing.exr")))
    with pytest.raises(InputError, match=r"^/Sky: dome texture .*missing\.exr.* not found$"):
        read_lights(s)
    (tmp_path / "corrupt.exr").write_bytes(b"not an image at all")
    dome.GetTextureFileAttr().Set(Sdf.AssetPath(str(tmp_path / "corrupt.exr")))
    with pytest.raises(InputError, match=r"^/Sky: cannot read texture") as exc:
        read_lights(s)
    assert "\n" not in str(exc.value)
    write_texture(str(tmp_path / "ball.exr"), np.ones((4, 4, 3), np.float32))
    dome.GetTextureFileAttr().Set(Sdf.AssetPath(str(tmp_path / "ball.exr")))
    dome.CreateTextureFormatAttr("mirroredBall")
    with pytest.raises(InputError, match=r"^/Sky: inputs:texture:format 'mirroredBall'"):
        read_lights(s)
