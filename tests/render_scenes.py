"""Small scenes for the renderer's tests, built with pxr: a quad, a UV sphere or a backdrop, bound to
a BTF material referenced from a tile-form bake, with a camera and lights."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade


def new_stage(path, up: str = "Z", meters_per_unit: float = 1.0) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    return stage


def btf_material(stage, bake: str, name: str = "BTF", repeat=None) -> UsdShade.Material:
    """A material referencing the BTF material of a tile-form bake (its default prim)."""
    prim = stage.DefinePrim(f"/World/Looks/{name}")
    prim.GetReferences().AddReference(str(bake))
    if repeat is not None:
        prim.CreateAttribute("btf:bake:tileSize", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*repeat))
    return UsdShade.Material(prim)


def preview_material(stage, name: str, color) -> UsdShade.Material:
    mat = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
    shader = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*color))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
    shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


def glossy_material(stage, name: str, color, roughness: float, metallic: float) -> UsdShade.Material:
    """A UsdPreviewSurface in the metallic workflow (a GGX lobe over a diffuse base)."""
    mat = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
    shader = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*color))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(float(metallic))
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


def mesh(stage, path: str, points, faces, normals=None, st=None, material=None) -> UsdGeom.Mesh:
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    m.CreateFaceVertexCountsAttr([len(f) for f in faces])
    m.CreateFaceVertexIndicesAttr([int(i) for f in faces for i in f])
    if normals is not None:
        m.CreateNormalsAttr([Gf.Vec3f(*map(float, n)) for n in normals])
        m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if st is not None:
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        pv.Set([Gf.Vec2f(*map(float, s)) for s in st])
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(material)
    return m


def quad(stage, path: str, size: float, z: float = 0.0, material=None, st=True) -> UsdGeom.Mesh:
    """A size x size quad in the XY plane from (0, 0), st = (x, y) in scene units."""
    pts = [(0, 0, z), (size, 0, z), (size, size, z), (0, size, z)]
    return mesh(
        stage,
        path,
        pts,
        [[0, 1, 2, 3]],
        normals=[(0, 0, 1)] * 4,
        st=[(p[0], p[1]) for p in pts] if st else None,
        material=material,
    )


def uv_sphere(stage, path: str, radius: float, n_u: int = 96, n_v: int = 48, material=None, st=True):
    """A UV sphere about the origin, st = (radius * longitude, radius * latitude) in scene units."""
    pts, nrm, sts, faces = [], [], [], []
    for j in range(n_v + 1):
        lat = -np.pi / 2 + np.pi * j / n_v
        for i in range(n_u + 1):
            lon = 2 * np.pi * i / n_u
            n = (np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat))
            pts.append(tuple(radius * np.array(n)))
            nrm.append(n)
            sts.append((radius * lon, radius * lat))
    for j in range(n_v):
        for i in range(n_u):
            a = j * (n_u + 1) + i
            faces.append([a, a + 1, a + n_u + 2, a + n_u + 1])
    return mesh(stage, path, pts, faces, normals=nrm, st=sts if st else None, material=material)


def ortho_camera(
    stage,
    path: str,
    view: np.ndarray,
    centre,
    width: float,
    height: float,
    distance: float = 2.0,
    image_x=(1.0, 0.0, 0.0),
):
    """An orthographic camera looking along -view at `centre`, +X of its image along image_x
    (projected; view must not be parallel to it), width x height scene units across."""
    z = np.asarray(view, float) / np.linalg.norm(view)
    x = np.asarray(image_x, float)
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    eye = np.asarray(centre, float) + distance * z
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    cam.CreateHorizontalApertureAttr(float(width * 10))
    cam.CreateVerticalApertureAttr(float(height * 10))
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 10 * distance))
    m = Gf.Matrix4d(*x, 0, *y, 0, *z, 0, *eye, 1)
    cam.AddTransformOp().Set(m)
    return cam


def quad_scene(path, bake, size, view, light=None, intensity=2.0, dome=None, span=None, sun_angle=0.0):
    """A size x size quad carrying the bake's BTF, an orthographic camera along `view` whose view
    (span across, default 0.6 size) stays on it, and a distant light from `light` (sun_angle
    degrees wide) and a dome."""
    stage = new_stage(path)
    quad(stage, "/World/Quad", size, material=btf_material(stage, bake))
    span = span or 0.6 * size
    ortho_camera(stage, "/World/Cam", view, (size / 2, size / 2, 0.0), span, span)
    if light is not None:
        distant_light(stage, "/World/Sun", light, intensity, sun_angle)
    if dome is not None:
        dome_light(stage, "/World/Sky", dome)
    stage.Save()
    return path


def quad_points(size: float, up: str = "Z", scale: float = 1.0):
    """The quad's corners, normal and st for a stage of that up axis, in units of 1 / scale
    metres (tile frame x = X, y = -Z, z = Y on a Y-up stage)."""
    tile = [(0, 0), (size, 0), (size, size), (0, size)]
    if up == "Y":
        return [(x * scale, 0.0, -y * scale) for x, y in tile], (0, 1, 0), [(x * scale, y * scale) for x, y in tile]
    return [(x * scale, y * scale, 0.0) for x, y in tile], (0, 0, 1), [(x * scale, y * scale) for x, y in tile]


def to_stage(v, up: str = "Z", scale: float = 1.0) -> np.ndarray:
    """A tile-frame vector (metres) in a stage's axes and units."""
    x, y, z = (float(c) * scale for c in v)
    return np.array([x, z, -y]) if up == "Y" else np.array([x, y, z])


def distant_light(stage, path: str, direction, intensity: float, angle: float = 0.0):
    """A DistantLight whose light comes from `direction` (its +Z), irradiance `intensity`."""
    light = UsdLux.DistantLight.Define(stage, path)
    light.CreateIntensityAttr(float(intensity))
    light.CreateAngleAttr(float(angle))
    light.CreateNormalizeAttr(True)
    z = np.asarray(direction, float) / np.linalg.norm(direction)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    light.AddTransformOp().Set(Gf.Matrix4d(*x, 0, *y, 0, *z, 0, 0, 0, 0, 1))
    return light


def dome_light(stage, path: str, radiance: float):
    light = UsdLux.DomeLight.Define(stage, path)
    light.CreateIntensityAttr(float(radiance))
    return light


def torus(stage, path: str, major: float, minor: float, n_u: int, n_v: int, st_size=(1.0, 1.0), material=None):
    """A closed torus about the Z axis, its st running once round each circle over st_size (so st is
    continuous but for the wrap from st_size back to 0)."""
    pts, nrm = [], []
    for j in range(n_v):
        v = 2 * np.pi * j / n_v
        for i in range(n_u):
            u = 2 * np.pi * i / n_u
            n = np.array([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)])
            centre = np.array([major * np.cos(u), major * np.sin(u), 0.0])
            pts.append(tuple(centre + minor * n))
            nrm.append(tuple(n))
    faces, corner_st = [], []
    for j in range(n_v):
        for i in range(n_u):
            a, b = j * n_u + i, j * n_u + (i + 1) % n_u
            c, d = ((j + 1) % n_v) * n_u + (i + 1) % n_u, ((j + 1) % n_v) * n_u + i
            faces.append([a, b, c, d])
            s0, s1 = st_size[0] * i / n_u, st_size[0] * (i + 1) / n_u
            t0, t1 = st_size[1] * j / n_v, st_size[1] * (j + 1) / n_v
            corner_st += [(s0, t0), (s1, t0), (s1, t1), (s0, t1)]
    m = mesh(stage, path, pts, faces, normals=nrm, material=material)
    # st is faceVarying: the wrap's seam gets st_size on one side and 0 on the other.
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    pv.Set([Gf.Vec2f(*map(float, s)) for s in corner_st])
    return m


def agree_blockwise(images: dict) -> dict:
    """Two sets of renders (name -> (8 seeds, 48, 48, 3)) agree: 8 x 8-pixel blocks within 5 sigma
    (eight seeds each: with four, sigma itself is too uncertain) and the means within 1 %. Returns
    each set's noise: the RMS difference of its first two seeds over sqrt(2)."""
    means, sigmas, noise = {}, {}, {}
    for name, stack in images.items():
        blocks = stack.reshape(8, 6, 8, 6, 8, 3).mean(axis=(2, 4))
        means[name], sigmas[name] = blocks.mean(axis=0), blocks.std(axis=0, ddof=1) / np.sqrt(8)
        noise[name] = float(np.sqrt(((stack[0] - stack[1]) ** 2).mean() / 2))
    a, b = images
    z = np.abs(means[a] - means[b]) / np.sqrt(sigmas[a] ** 2 + sigmas[b] ** 2 + 1e-12)
    assert z.max() < 5.0, z.max()
    assert means[a].mean() == pytest.approx(means[b].mean(), rel=0.01)
    return noise
