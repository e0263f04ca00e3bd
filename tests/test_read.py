"""The stage reader honours every input feature of docs/DESIGN.md section 1 (and the material inputs of
section 2): each test builds a stage with pxr, reads it with `read_tile` and, where the feature
changes what is baked, bakes it tiny and checks BTF / VMF values against a known answer.
"""

from __future__ import annotations

import math

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

import usdbtf
from usdbtf.core.directions import explicit_directions
from usdbtf.core.materials import evaluate_materials
from usdbtf.core.settings import BakeSettings
from usdbtf.usd.read import read_tile

# Normal, tilted toward +x, tilted toward -x (the mirror of the second about the normal).
C30 = math.cos(math.radians(30.0))
DIRS = explicit_directions([[0.0, 0.0, 1.0], [0.5, 0.0, C30], [-0.5, 0.0, C30]])
GREY = 0.18


# -- stage building ------------------------------------------------------------------------------


def new_stage(path, up="Z", mpu=1.0, tile="/Tile"):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    root = UsdGeom.Xform.Define(stage, tile)
    stage.SetDefaultPrim(root.GetPrim())
    return stage


def add_mesh(stage, path, points, counts, indices, *, st=None, color=None, color_interp="constant", orientation=None):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32).reshape(-1, 3)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(list(map(int, counts))))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(list(map(int, indices))))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if orientation is not None:
        mesh.CreateOrientationAttr(orientation)
    if st is not None:
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec2fArray.FromNumpy(np.asarray(st, np.float32)))
    if color is not None:
        colors = np.asarray(color, np.float32).reshape(-1, 3)
        mesh.CreateDisplayColorPrimvar(color_interp).Set(Vt.Vec3fArray.FromNumpy(colors))
    return mesh


def grid(x0, x1, y0, y1, z=0.0, nx=1, ny=1):
    """Points, counts, indices and st (= tile fractions of a [0,1]^2 tile) of an nx x ny quad grid,
    counter-clockwise seen from +z."""
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    x, y = np.meshgrid(xs, ys)
    pts = np.stack([x, y, np.full_like(x, z)], -1).reshape(-1, 3)
    idx = np.arange(len(pts)).reshape(ny + 1, nx + 1)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1)
    return pts, np.full(nx * ny, 4), quads, pts[:, :2].copy()


def add_grid(stage, path, x0=0.0, x1=1.0, y0=0.0, y1=1.0, z=0.0, nx=1, ny=1, **kwargs):
    pts, counts, quads, st = grid(x0, x1, y0, y1, z, nx, ny)
    return add_mesh(stage, path, pts, counts, quads, st=st, **kwargs)


BOX_QUADS = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]  # outward, CCW


def box_points(lo, hi):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    return np.array(
        [
            [x0, y0, z0],
            [x1, y0, z0],
            [x1, y1, z0],
            [x0, y1, z0],
            [x0, y0, z1],
            [x1, y0, z1],
            [x1, y1, z1],
            [x0, y1, z1],
        ],
        float,
    )


def set_tile(stage, size=None, origin=None, ref=None, tile="/Tile"):
    prim = stage.GetPrimAtPath(tile)
    if size is not None:
        prim.CreateAttribute("usdbtf:tileSize", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*size))
    if origin is not None:
        prim.CreateAttribute("usdbtf:tileOrigin", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*origin))
    if ref is not None:
        prim.CreateAttribute("usdbtf:referenceHeight", Sdf.ValueTypeNames.Float).Set(float(ref))


_TYPES = {
    "diffuseColor": Sdf.ValueTypeNames.Color3f,
    "specularColor": Sdf.ValueTypeNames.Color3f,
    "useSpecularWorkflow": Sdf.ValueTypeNames.Int,
}


def preview_material(stage, path, **inputs):
    """A Material with a UsdPreviewSurface whose inputs are the given constants."""
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    for name, value in inputs.items():
        kind = _TYPES.get(name, Sdf.ValueTypeNames.Float)
        shader.CreateInput(name, kind).Set(Gf.Vec3f(*value) if kind == Sdf.ValueTypeNames.Color3f else value)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat, shader


def matte(stage, path, kd, **inputs):
    """A UsdPreviewSurface without a visible specular lobe when the view or the light is the normal:
    specular workflow with F0 = 0, so only Schlick's (1 - wi.h)^5 < 1e-7 remains (15 degrees
    between wi and h). The mirror pair of DIRS (30 degrees) keeps a ~1e-5 specular term."""
    return preview_material(
        stage, path, diffuseColor=kd, useSpecularWorkflow=1, specularColor=(0, 0, 0), roughness=1.0, **inputs
    )


def connect_texture(stage, mat_path, shader, input_name, file, output="rgb", color_space="raw"):
    reader = UsdShade.Shader.Define(stage, f"{mat_path}/{input_name}StReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex = UsdShade.Shader.Define(stage, f"{mat_path}/{input_name}Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(file)))
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("repeat")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    out_type = Sdf.ValueTypeNames.Float3 if output == "rgb" else Sdf.ValueTypeNames.Float
    tex.CreateOutput(output, out_type)
    kind = Sdf.ValueTypeNames.Color3f if output == "rgb" else Sdf.ValueTypeNames.Float
    inp = shader.GetInput(input_name) or shader.CreateInput(input_name, kind)
    inp.ConnectToSource(tex.ConnectableAPI(), output)


def bind(prim_or_schema, material):
    prim = prim_or_schema.GetPrim() if hasattr(prim_or_schema, "GetPrim") else prim_or_schema
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def write_image(path, pixels):
    """Write (h, w, c) float pixels, row 0 at the top; EXR as float, PNG as 8 bit."""
    pixels = np.ascontiguousarray(pixels)
    h, w, c = pixels.shape
    fmt = oiio.UINT8 if pixels.dtype == np.uint8 else oiio.FLOAT
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), oiio.ImageSpec(w, h, c, fmt)), out.geterror()
    assert out.write_image(pixels), out.geterror()
    out.close()
    return path


def bake(tmp_path, stage, name="o", spp=2, **settings):
    """Save `stage` (a Usd.Stage) and bake it at 8x8 texels over DIRS."""
    stage.GetRootLayer().Save()
    out = tmp_path / f"{name}_btf.usda"
    opts = dict(directions=DIRS, resolution=(8, 8), spp=spp, bounces=0, keep_raw=True)  # raw values: no codec
    opts.update(settings)
    usdbtf.bake(stage.GetRootLayer().realPath, out, BakeSettings(**opts))
    return usdbtf.open_btf(out)


def read(stage, **kwargs):
    stage.GetRootLayer().Save()
    return read_tile(stage.GetRootLayer().realPath, **kwargs)


def cos_i(btf):
    return btf.directions[:, 2]


def canonical_triangles(corners, decimals=5):
    """Triangles as sorted tuples of rounded corners: order- and winding-free, for set comparisons."""
    out = []
    for tri in np.round(np.asarray(corners, np.float64), decimals) + 0.0:
        out.append(tuple(sorted(tuple(c) for c in tri)))
    return sorted(out)


def assert_same_triangles(a, b, atol=1e-5):
    """The two (T, 3, 3) corner sets hold the same triangles, in any order and winding."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape
    ca, cb = a.mean(axis=1), b.mean(axis=1)
    match = np.argmin(np.linalg.norm(ca[:, None] - cb[None], axis=2), axis=1)
    assert len(set(match.tolist())) == len(a), "triangles do not pair up one to one"
    for ta, tb in zip(a, b[match]):
        # Each corner of one triangle has a corner of the other within atol.
        dist = np.linalg.norm(ta[:, None] - tb[None], axis=2)
        assert dist.min(axis=1).max() <= atol and dist.min(axis=0).max() <= atol, (ta, tb)


def shading_inputs(scene, tri):
    tri = np.asarray(tri, np.int64)
    third = np.full(len(tri), 1.0 / 3.0, np.float32)
    return evaluate_materials(scene.materials, scene.material, scene.st, scene.color, tri, third, third)


# -- 1. polygons, holes, orientation -------------------------------------------------------------


def test_polygons_of_any_size_are_fan_triangulated(tmp_path):
    stage = new_stage(tmp_path / "poly.usda")
    angles = np.radians(90 + 72 * np.arange(5))
    penta = np.c_[0.3 + 0.25 * np.cos(angles), 0.5 + 0.25 * np.sin(angles), np.zeros(5)]
    quad = np.array([[0.6, 0.2, 0.0], [0.95, 0.25, 0.0], [0.9, 0.8, 0.1], [0.65, 0.7, 0.0]])
    pts = np.vstack([penta, quad])
    add_mesh(stage, "/Tile/m", pts, [5, 4], [0, 1, 2, 3, 4, 5, 6, 7, 8])
    scene = read(stage)
    assert scene.triangle_count == 3 + 2
    fan = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (5, 6, 7), (5, 7, 8)]
    assert canonical_triangles(scene.corners) == canonical_triangles(pts[np.array(fan)])
    # Winding kept: every triangle of these counter-clockwise polygons faces +z.
    assert np.all(scene.face_normals()[:, 2] > 0)
    # The pentagon's triangles tile it exactly (a regular pentagon of circumradius 0.25).
    area = (
        0.5
        * np.linalg.norm(
            np.cross(scene.corners[:3, 1] - scene.corners[:3, 0], scene.corners[:3, 2] - scene.corners[:3, 0]), axis=1
        ).sum()
    )
    assert area == pytest.approx(2.5 * 0.25**2 * math.sin(math.radians(72)), rel=1e-5)


def test_hole_indices_remove_faces(tmp_path):
    stage = new_stage(tmp_path / "hole.usda")
    mesh = add_grid(stage, "/Tile/plane", nx=2, color=[0.5, 0.5, 0.5])
    mesh.CreateHoleIndicesAttr([1])  # the right half (x in [0.5, 1])
    set_tile(stage, size=(1, 1), origin=(0, 0))
    scene = read(stage)
    assert scene.triangle_count == 2
    assert scene.corners[..., 0].max() == pytest.approx(0.5)
    btf = bake(tmp_path, stage)
    vmf = btf.vmf(0)
    np.testing.assert_allclose(vmf[:, :4], 0.0, atol=1e-6)
    assert np.all(np.isinf(vmf[:, 4:]))  # rays escape through the hole
    img = btf.raw_image(0, 0)
    np.testing.assert_allclose(img[:, :4], 0.5, atol=1e-5)
    np.testing.assert_array_equal(img[:, 4:], 0.0)


def test_left_handed_orientation_flips_the_winding(tmp_path):
    stage = new_stage(tmp_path / "orient.usda")
    add_grid(stage, "/Tile/right", 0.0, 0.5, orientation=UsdGeom.Tokens.rightHanded)
    add_grid(stage, "/Tile/left", 0.5, 1.0, orientation=UsdGeom.Tokens.leftHanded)
    scene = read(stage)
    right = scene.corners[:, :, 0].mean(axis=1) < 0.5
    fn = scene.face_normals()
    np.testing.assert_allclose(fn[right], [[0, 0, 1]] * 2, atol=1e-6)
    np.testing.assert_allclose(fn[~right], [[0, 0, -1]] * 2, atol=1e-6)
    # Without authored normals the shading normal is the (oriented) face normal.
    np.testing.assert_allclose(scene.normals[~right].reshape(-1, 3), [[0, 0, -1]] * 6, atol=1e-6)

    # A closed box: counter-clockwise quads with rightHanded and the reversed quads with leftHanded
    # both give outward normals.
    stage = new_stage(tmp_path / "boxes.usda")
    lo, hi = np.array([0.2, 0.2, 0.0]), np.array([0.4, 0.6, 0.3])
    add_mesh(stage, "/Tile/rh", box_points(lo, hi), [4] * 6, np.ravel(BOX_QUADS))
    add_mesh(
        stage,
        "/Tile/lh",
        box_points(lo + [0.4, 0, 0], hi + [0.4, 0, 0]),
        [4] * 6,
        np.ravel([q[::-1] for q in BOX_QUADS]),
        orientation=UsdGeom.Tokens.leftHanded,
    )
    scene = read(stage)
    assert scene.triangle_count == 24
    _assert_outward(scene, [0.3, 0.4, 0.15], [0.7, 0.4, 0.15])


def _assert_outward(scene, *centres):
    centroid = scene.corners.mean(axis=1)
    centres = np.asarray(centres)
    owner = np.argmin(np.linalg.norm(centroid[:, None, :] - centres[None], axis=2), axis=1)
    outward = np.einsum("ij,ij->i", scene.face_normals(), centroid - centres[owner])
    assert np.all(outward > 0), outward


# -- 2. transforms -------------------------------------------------------------------------------


def _rot_z(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def _rot_x(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def _translate(t):
    m = np.eye(4)
    m[:3, 3] = t
    return m


def _scale(s):
    return np.diag([*s, 1.0])


def _apply(m, pts):
    """Column-vector 4x4 matrix applied to (N, 3) points."""
    return (np.c_[pts, np.ones(len(pts))] @ m.T)[:, :3]


def test_nested_transforms_are_applied(tmp_path):
    stage = new_stage(tmp_path / "xf.usda")
    a = UsdGeom.Xform.Define(stage, "/Tile/A")
    a.AddTranslateOp().Set(Gf.Vec3d(0.5, 0.25, -0.5))
    a.AddRotateZOp().Set(90.0)
    b = UsdGeom.Xform.Define(stage, "/Tile/A/B")
    b.AddScaleOp().Set(Gf.Vec3f(2.0, 1.0, 0.5))
    b.AddRotateXOp().Set(30.0)
    tri = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.1, 0.05]], np.float32)
    m = add_mesh(stage, "/Tile/A/B/m", tri, [3], [0, 1, 2])
    m.AddTranslateOp().Set(Gf.Vec3d(0.1, 0.0, 0.0))
    add_grid(stage, "/Tile/ground", -1, 1, -1, 1, z=-1.0)
    scene = read(stage)
    # xformOpOrder [op1, op2]: p' = op1 . op2 . p (the last op applies first).
    world = _translate([0.5, 0.25, -0.5]) @ _rot_z(90) @ _scale([2, 1, 0.5]) @ _rot_x(30) @ _translate([0.1, 0, 0])
    expected = _apply(world, tri.astype(np.float64))
    assert scene.triangle_count == 3
    got = [t for t in canonical_triangles(scene.corners) if min(c[2] for c in t) > -0.9]
    assert got == canonical_triangles(expected[None])
    # The face normal follows the transform (inverse transpose), still facing "up" through it.
    n_expected = np.linalg.inv(world[:3, :3]).T @ np.cross(tri[1] - tri[0], tri[2] - tri[0])
    k = int(np.argmax(scene.corners[:, :, 2].min(axis=1)))
    np.testing.assert_allclose(scene.face_normals()[k], n_expected / np.linalg.norm(n_expected), atol=1e-5)


def test_negative_scale_keeps_outward_normals(tmp_path):
    stage = new_stage(tmp_path / "mirror.usda")
    x = UsdGeom.Xform.Define(stage, "/Tile/Mirror")
    x.AddTranslateOp().Set(Gf.Vec3d(1.0, 0.0, 0.0))
    x.AddScaleOp().Set(Gf.Vec3f(-1.0, 1.0, 1.0))
    add_mesh(stage, "/Tile/Mirror/box", box_points([0.1, 0.2, 0.0], [0.3, 0.6, 0.3]), [4] * 6, np.ravel(BOX_QUADS))
    # A plane with an authored normal under a mirror in z: the normal is mirrored too.
    y = UsdGeom.Xform.Define(stage, "/Tile/Flip")
    y.AddScaleOp().Set(Gf.Vec3f(1.0, 1.0, -1.0))
    plane = add_grid(stage, "/Tile/Flip/plane", 0.0, 1.0, 0.0, 1.0, z=0.5)
    plane.CreateNormalsAttr([Gf.Vec3f(0, 0, 1)] * 4)
    plane.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    # Non-uniform scale: normals transform with the inverse transpose.
    s = UsdGeom.Xform.Define(stage, "/Tile/Stretch")
    s.AddScaleOp().Set(Gf.Vec3f(2.0, 1.0, 1.0))
    tilted = add_grid(stage, "/Tile/Stretch/plane", 0.0, 0.5, 0.0, 1.0, z=-0.8)
    tilted.CreateNormalsAttr([Gf.Vec3f(1, 0, 1)] * 4)
    tilted.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    scene = read(stage)
    z = scene.corners[:, :, 2]
    box = z.min(axis=1) > -0.01
    assert box.sum() == 12
    # x in [0.1, 0.3] mirrored about x = 0.5.
    assert scene.corners[box, :, 0].min() == pytest.approx(0.7) and scene.corners[box, :, 0].max() == pytest.approx(0.9)
    centroid = scene.corners[box].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", scene.face_normals()[box], centroid - [0.8, 0.4, 0.15]) > 0)
    flip = np.all(np.isclose(z, -0.5), axis=1)
    assert flip.sum() == 2
    np.testing.assert_allclose(scene.normals[flip].reshape(-1, 3), [[0, 0, -1]] * 6, atol=1e-6)
    np.testing.assert_allclose(scene.face_normals()[flip], [[0, 0, -1]] * 2, atol=1e-6)
    stretch = np.all(np.isclose(z, -0.8), axis=1)
    n = np.array([0.5, 0.0, 1.0]) / math.hypot(0.5, 1.0)
    np.testing.assert_allclose(scene.normals[stretch].reshape(-1, 3), [n] * 6, atol=1e-6)
    assert scene.corners[stretch, :, 0].max() == pytest.approx(1.0)


# -- 3. instance proxies -------------------------------------------------------------------------


def test_instance_proxies_are_baked_with_their_instance_transform(tmp_path):
    stage = new_stage(tmp_path / "inst.usda")
    add_grid(stage, "/Tile/ground", color=[0.5, 0.5, 0.5])
    # Prototype 1: a class with a quad; prototype 2: a plain prim outside the tile, whose mesh has a
    # transform of its own.
    stage.CreateClassPrim("/_bump")
    quad = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0.05], [0, 0.1, 0.05]], np.float32)
    add_mesh(stage, "/_bump/quad", quad, [4], [0, 1, 2, 3], color=[1, 0, 0])
    UsdGeom.Xform.Define(stage, "/Library/Rock")
    tri = np.array([[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0.1]], np.float32)
    rock = add_mesh(stage, "/Library/Rock/m", tri, [3], [0, 1, 2], color=[0, 0, 1])
    rock.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 0.05))
    placements = {
        "/Tile/i1": ("/_bump", (0.2, 0.1, 0.0)),
        "/Tile/i2": ("/_bump", (0.6, 0.6, 0.0)),
        "/Tile/r1": ("/Library/Rock", (0.5, 0.1, 0.0)),
        "/Tile/r2": ("/Library/Rock", (0.1, 0.5, 0.0)),
    }
    for path, (proto, offset) in placements.items():
        x = UsdGeom.Xform.Define(stage, path)
        x.GetPrim().GetReferences().AddInternalReference(proto)
        x.GetPrim().SetInstanceable(True)
        x.AddTranslateOp().Set(Gf.Vec3d(*offset))
    assert stage.GetPrimAtPath("/Tile/i1/quad").IsInstanceProxy()
    assert stage.GetPrimAtPath("/Tile/r2/m").IsInstanceProxy()
    scene = read(stage)
    assert scene.triangle_count == 2 + 2 * 2 + 2 * 1
    expected = [quad[list(fan)] + placements[i][1] for i in ("/Tile/i1", "/Tile/i2") for fan in ((0, 1, 2), (0, 2, 3))]
    expected += [tri + [0, 0, 0.05] + placements[r][1] for r in ("/Tile/r1", "/Tile/r2")]
    raised = scene.corners[:, :, 2].max(axis=1) > 0.01
    assert canonical_triangles(scene.corners[raised]) == canonical_triangles(np.array(expected))
    # The prototypes' own primvars come along.
    red = np.all(np.isclose(scene.color[:, 0], [1, 0, 0]), axis=1)
    blue = np.all(np.isclose(scene.color[:, 0], [0, 0, 1]), axis=1)
    assert red.sum() == 4 and blue.sum() == 2
    assert scene.z_ref == pytest.approx(0.15)


# -- 4. PointInstancer ---------------------------------------------------------------------------

INSTANCES = dict(
    indices=[0, 1, 1, 0, 1],
    positions=[(0.2, 0.2, 0.1), (0.7, 0.3, 0.0), (0.3, 0.7, 0.05), (0.75, 0.75, 0.0), (0.5, 0.5, 0.02)],
    # Unit quaternions (real, i, j, k) that half precision holds exactly: 120 degrees about
    # (1, 1, 1), 180 about z, 120 about (-1, -1, 1), none, 180 about y.
    quats=[(0.5, 0.5, 0.5, 0.5), (0, 0, 0, 1), (0.5, -0.5, -0.5, 0.5), (1, 0, 0, 0), (0, 0, 1, 0)],
    scales=[(1, 1, 1), (0.5, 0.5, 0.5), (1.5, 1.0, 0.5), (1, 2, 1), (0.8, 0.8, 1.2)],
)


def _quat(q):
    return Gf.Quath(float(q[0]), Gf.Vec3h(*map(float, q[1:])))


def _prototype(stage, root, k):
    """Prototype 0: a quad mesh with a translate of its own; prototype 1: an Xform with a scale whose
    child mesh (a triangle) has its own translate."""
    if k == 0:
        mesh = add_mesh(
            stage,
            root,
            [[-0.05, -0.05, 0], [0.05, -0.05, 0], [0.05, 0.05, 0.02], [-0.05, 0.05, 0.0]],
            [4],
            [0, 1, 2, 3],
            color=[1, 0, 0],
        )
        mesh.AddTranslateOp().Set(Gf.Vec3d(0.01, 0.0, 0.0))
        return mesh.GetPrim()
    x = UsdGeom.Xform.Define(stage, root)
    x.AddScaleOp().Set(Gf.Vec3f(1.0, 1.0, 2.0))
    mesh = add_mesh(stage, f"{root}/tri", [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0.03]], [3], [0, 1, 2], color=[0, 1, 0])
    mesh.AddTranslateOp().Set(Gf.Vec3d(-0.02, 0.0, 0.01))
    return x.GetPrim()


def _instancer_stage(path, container="def", hide=(), deactivate=()):
    stage = new_stage(path)
    add_grid(stage, "/Tile/ground", z=-0.2)
    inst = UsdGeom.PointInstancer.Define(stage, "/Tile/inst")
    inst.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, -0.1))
    if container == "outside":
        base = "/Protos"
        stage.CreateClassPrim(base)
    else:
        base = "/Tile/inst/Protos"
        {
            "def": lambda: UsdGeom.Scope.Define(stage, base),
            "over": lambda: stage.OverridePrim(base),
            "class": lambda: stage.CreateClassPrim(base),
        }[container]()
    protos = [_prototype(stage, f"{base}/p{k}", k).GetPath() for k in range(2)]
    inst.CreatePrototypesRel().SetTargets(protos)
    inst.CreateProtoIndicesAttr(INSTANCES["indices"])
    inst.CreatePositionsAttr([Gf.Vec3f(*p) for p in INSTANCES["positions"]])
    inst.CreateOrientationsAttr([_quat(q) for q in INSTANCES["quats"]])
    inst.CreateScalesAttr([Gf.Vec3f(*s) for s in INSTANCES["scales"]])
    if hide:
        inst.CreateInvisibleIdsAttr(list(hide))
    for k in deactivate:
        inst.DeactivateId(k)
    return stage


def _explicit_stage(path, hide=(), deactivate=()):
    """The same tile with one Xform per instance: translate . orient . scale, then the prototype."""
    stage = new_stage(path)
    add_grid(stage, "/Tile/ground", z=-0.2)
    top = UsdGeom.Xform.Define(stage, "/Tile/explicit")
    top.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, -0.1))
    for k, proto in enumerate(INSTANCES["indices"]):
        x = UsdGeom.Xform.Define(stage, f"/Tile/explicit/e{k}")
        x.AddTranslateOp().Set(Gf.Vec3d(*INSTANCES["positions"][k]))
        x.AddOrientOp(UsdGeom.XformOp.PrecisionHalf).Set(_quat(INSTANCES["quats"][k]))
        x.AddScaleOp().Set(Gf.Vec3f(*INSTANCES["scales"][k]))
        _prototype(stage, f"/Tile/explicit/e{k}/proto", proto)
        if k in hide:
            x.MakeInvisible()
        if k in deactivate:
            x.GetPrim().SetActive(False)
    return stage


@pytest.mark.parametrize("container", ["def", "over", "class", "outside"])
def test_point_instancer_matches_explicit_meshes(tmp_path, container):
    scene = read(_instancer_stage(tmp_path / "pi.usda", container))
    reference = read(_explicit_stage(tmp_path / "explicit.usda"))
    counts = {0: 2, 1: 1}
    # Prototypes are baked once per instance, never on their own.
    assert scene.triangle_count == 2 + sum(counts[k] for k in INSTANCES["indices"])
    assert reference.triangle_count == scene.triangle_count
    assert_same_triangles(scene.corners, reference.corners)
    np.testing.assert_allclose(
        np.sort(scene.face_normals(), axis=0), np.sort(reference.face_normals(), axis=0), atol=1e-5
    )
    assert sorted(map(tuple, np.round(scene.color[:, 0], 3))) == sorted(map(tuple, np.round(reference.color[:, 0], 3)))


def test_point_instancer_honours_invisible_and_inactive_ids(tmp_path):
    scene = read(_instancer_stage(tmp_path / "pi.usda", hide=[1], deactivate=[3]))
    reference = read(_explicit_stage(tmp_path / "explicit.usda", hide=[1], deactivate=[3]))
    assert scene.triangle_count == 2 + 2 + 1 + 1  # instances 0, 2, 4 remain
    assert_same_triangles(scene.corners, reference.corners)


def test_point_instancer_prototype_guides_and_hidden_parts_are_not_baked(tmp_path):
    stage = _instancer_stage(tmp_path / "pi.usda")
    guide = add_mesh(stage, "/Tile/inst/Protos/p1/guide", [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [3], [0, 1, 2])
    guide.CreatePurposeAttr(UsdGeom.Tokens.guide)
    hidden = add_mesh(stage, "/Tile/inst/Protos/p1/hidden", [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [3], [0, 1, 2])
    hidden.MakeInvisible()
    scene = read(stage)
    assert scene.triangle_count == 2 + sum({0: 2, 1: 1}[k] for k in INSTANCES["indices"])


# -- 5. time samples -----------------------------------------------------------------------------


def _plane_points(width):
    return [Gf.Vec3f(0, 0, 0), Gf.Vec3f(width, 0, 0), Gf.Vec3f(width, 1, 0), Gf.Vec3f(0, 1, 0)]


def _animated_stage(path, default_width=None):
    stage = new_stage(path)
    mesh = UsdGeom.Mesh.Define(stage, "/Tile/plane")
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    points = mesh.CreatePointsAttr()
    if default_width is not None:
        points.Set(_plane_points(default_width))
    points.Set(_plane_points(1.0), Usd.TimeCode(1.0))
    points.Set(_plane_points(2.0), Usd.TimeCode(2.0))
    return stage


def test_time_samples_first_sample_by_default_and_time_picks_another(tmp_path):
    stage = _animated_stage(tmp_path / "anim.usda")
    scene = read(stage)
    assert scene.size == pytest.approx((1.0, 1.0))
    assert scene.time == 1.0
    assert read(stage, time=2.0).size == pytest.approx((2.0, 1.0))
    assert read(stage, time=1.5).size == pytest.approx((1.5, 1.0))  # USD's linear interpolation
    btf = bake(tmp_path, stage, time=2.0, spp=1)
    assert tuple(btf.record.tile_size) == pytest.approx((2.0, 1.0))


def test_default_value_wins_over_time_samples(tmp_path):
    scene = read(_animated_stage(tmp_path / "anim.usda", default_width=3.0))
    assert scene.size == pytest.approx((3.0, 1.0))
    assert scene.time is None


def test_animated_transform_uses_the_first_sample(tmp_path):
    stage = new_stage(tmp_path / "xanim.usda")
    add_grid(stage, "/Tile/ground")
    x = UsdGeom.Xform.Define(stage, "/Tile/lift")
    op = x.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, -0.3), Usd.TimeCode(5.0))
    op.Set(Gf.Vec3d(0, 0, -0.6), Usd.TimeCode(7.0))
    add_grid(stage, "/Tile/lift/plane")
    assert read(stage).z_min == pytest.approx(-0.3)
    assert read(stage, time=7.0).z_min == pytest.approx(-0.6)


# -- 6. up axis, units, tile attributes ----------------------------------------------------------


def test_y_up_centimetre_stage_maps_to_the_tile_frame_in_metres(tmp_path):
    stage = new_stage(tmp_path / "yup.usda", up="Y", mpu=0.01)
    # A floor at Y = 5 cm (normal +Y) over X in [-50, 50], Z in [-100, 0] cm.
    add_mesh(stage, "/Tile/floor", [[-50, 5, 0], [50, 5, 0], [50, 5, -100], [-50, 5, -100]], [4], [0, 1, 2, 3])
    # A triangle at Y = 7 cm with tile-frame corners (0.05, 0.15), (0.3, 0.15), (0.05, 0.4) m.
    add_mesh(stage, "/Tile/tri", [[5, 7, -15], [30, 7, -15], [5, 7, -40]], [3], [0, 1, 2])
    set_tile(stage, size=(100, 100), origin=(-50, 0), ref=10)
    scene = read(stage)
    assert scene.meters_per_unit == pytest.approx(0.01)
    assert scene.origin == pytest.approx((-0.5, 0.0))
    assert scene.size == pytest.approx((1.0, 1.0))
    assert scene.z_ref == pytest.approx(0.10)
    tri = np.all(np.isclose(scene.corners[:, :, 2], 0.07), axis=1)
    assert canonical_triangles(scene.corners[tri]) == canonical_triangles(
        [[[0.05, 0.15, 0.07], [0.3, 0.15, 0.07], [0.05, 0.4, 0.07]]]
    )
    floor = np.all(np.isclose(scene.corners[:, :, 2], 0.05), axis=1)
    assert floor.sum() == 2
    np.testing.assert_allclose(scene.corners[floor][..., :2].min(axis=(0, 1)), [-0.5, 0.0], atol=1e-7)
    np.testing.assert_allclose(scene.corners[floor][..., :2].max(axis=(0, 1)), [0.5, 1.0], atol=1e-7)
    np.testing.assert_allclose(scene.face_normals(), [[0, 0, 1]] * 3, atol=1e-6)  # +Y -> +z, winding kept

    btf = bake(tmp_path, stage, spp=1)
    assert tuple(btf.record.tile_origin) == pytest.approx((-0.5, 0.0))
    assert btf.record.reference_height == pytest.approx(0.10)
    # Texel centres (-0.5 + (iu + 0.5) / 8, (iv + 0.5) / 8) inside the triangle see it 3 cm down.
    expected = np.full((8, 8), 0.05)
    expected[1, 4] = expected[1, 5] = expected[2, 4] = 0.03
    np.testing.assert_allclose(btf.vmf(0), expected, rtol=1e-4)
    for d, w in enumerate(btf.directions):  # rows v >= 0.5 never meet the triangle (rays move in x)
        np.testing.assert_allclose(btf.vmf(d)[4:], 0.05 / w[2], rtol=1e-4)


# -- 7. materials --------------------------------------------------------------------------------


def ggx_btf(wo, wi, diffuse, f0, alpha):
    """pi * f * cos_i on a flat plane with normal +z (docs/DESIGN.md section 2), textbook formulas."""
    wo, wi = np.asarray(wo, float), np.asarray(wi, float)
    h = (wo + wi) / np.linalg.norm(wo + wi)
    a2 = alpha * alpha
    d = a2 / (np.pi * (h[2] ** 2 * (a2 - 1.0) + 1.0) ** 2)

    def g1(c):
        return 2.0 * c / (c + math.sqrt(a2 + (1.0 - a2) * c * c))

    f = np.asarray(f0) + (1.0 - np.asarray(f0)) * (1.0 - wi @ h) ** 5
    return np.pi * (np.asarray(diffuse) / np.pi + f * d * g1(wi[2]) * g1(wo[2]) / (4.0 * wi[2] * wo[2])) * wi[2]


def test_preview_surface_constants_reach_the_material_and_the_btf(tmp_path):
    stage = new_stage(tmp_path / "mats.usda")
    kd1, m1, r1 = np.array([0.8, 0.4, 0.2]), 0.25, 0.6
    kd2, ks2, r2 = np.array([0.1, 0.2, 0.3]), np.array([0.5, 0.6, 0.7]), 0.7
    metal, _ = preview_material(stage, "/Tile/Looks/metal", diffuseColor=tuple(kd1), metallic=m1, roughness=r1)
    spec, _ = preview_material(
        stage,
        "/Tile/Looks/spec",
        diffuseColor=tuple(kd2),
        useSpecularWorkflow=1,
        specularColor=tuple(ks2),
        roughness=r2,
        metallic=1.0,
    )  # metallic is ignored
    plain, _ = preview_material(stage, "/Tile/Looks/plain")
    bind(add_grid(stage, "/Tile/a", 0.0, 0.5, 0.0, 0.5, color=[1, 0, 1]), metal)  # material wins
    bind(add_grid(stage, "/Tile/b", 0.5, 1.0, 0.0, 0.5), spec)
    bind(add_grid(stage, "/Tile/c", 0.0, 1.0, 0.5, 1.0), plain)
    scene = read(stage)
    by_name = {m.name: m for m in scene.materials}
    m = by_name["/Tile/Looks/metal"]
    np.testing.assert_allclose(m.diffuse, kd1, rtol=1e-6)
    assert float(m.metallic[0]) == pytest.approx(m1) and float(m.roughness[0]) == pytest.approx(r1)
    assert not m.use_specular_workflow and not m.lambertian
    s = by_name["/Tile/Looks/spec"]
    assert s.use_specular_workflow
    np.testing.assert_allclose(s.specular, ks2, rtol=1e-6)

    # BRDF parameters per triangle (docs/DESIGN.md section 2).
    tri_of = {
        name: np.nonzero(np.array([scene.materials[k].name for k in scene.material]) == name)[0] for name in by_name
    }
    expected = {
        "/Tile/Looks/metal": ((1 - m1) * kd1, 0.04 * (1 - m1) + m1 * kd1, r1**2),
        "/Tile/Looks/spec": (kd2, ks2, r2**2),
        "/Tile/Looks/plain": (np.full(3, 0.18), np.full(3, 0.04), 0.25),
    }
    for name, (diffuse, f0, alpha) in expected.items():
        inputs = shading_inputs(scene, tri_of[name])
        np.testing.assert_allclose(inputs.diffuse, np.broadcast_to(diffuse, inputs.diffuse.shape), rtol=1e-5)
        np.testing.assert_allclose(inputs.f0, np.broadcast_to(f0, inputs.f0.shape), rtol=1e-5)
        np.testing.assert_allclose(inputs.alpha, alpha, rtol=1e-5)
        assert inputs.specular.all()

    btf = bake(tmp_path, stage)
    dirs = btf.directions
    quadrant = {
        "/Tile/Looks/metal": (slice(0, 4), slice(0, 4)),
        "/Tile/Looks/spec": (slice(0, 4), slice(4, 8)),
        "/Tile/Looks/plain": (slice(4, 8), slice(0, 8)),
    }
    for o in range(len(dirs)):
        for i in range(len(dirs)):
            img = btf.raw_image(o, i)
            for name, (diffuse, f0, alpha) in expected.items():
                want = ggx_btf(dirs[o], dirs[i], diffuse, f0, alpha)
                region = img[quadrant[name]].reshape(-1, 3)
                np.testing.assert_allclose(
                    region, np.broadcast_to(want, region.shape), rtol=2e-4, err_msg=f"{name} o={o} i={i}"
                )


def test_material_interface_inputs_and_preview_purpose_binding(tmp_path):
    stage = new_stage(tmp_path / "iface.usda")
    # Inputs connected to the Material's interface take the interface's values, textures included
    # (here through a NodeGraph output).
    mat, shader = preview_material(stage, "/Tile/Looks/iface", roughness=0.4)
    base = mat.CreateInput("baseColor", Sdf.ValueTypeNames.Color3f)
    base.Set(Gf.Vec3f(0.7, 0.2, 0.1))
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(base)
    workflow = mat.CreateInput("specular", Sdf.ValueTypeNames.Int)
    workflow.Set(1)
    shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).ConnectToSource(workflow)
    write_image(tmp_path / "rough.exr", np.full((2, 2, 3), 0.3, np.float32))
    graph = UsdShade.NodeGraph.Define(stage, "/Tile/Looks/iface/graph")
    probe, _ = preview_material(stage, "/Tile/Looks/probe")  # a scratch shader to build the texture on
    connect_texture(
        stage,
        "/Tile/Looks/iface/graph",
        UsdShade.Shader(probe.GetPrim().GetChild("Surface")),
        "roughness",
        "./rough.exr",
        output="r",
    )
    graph_out = graph.CreateOutput("rough", Sdf.ValueTypeNames.Float)
    graph_out.ConnectToSource(
        UsdShade.Shader(stage.GetPrimAtPath("/Tile/Looks/iface/graph/roughnessTexture")).GetOutput("r")
    )
    shader.GetInput("roughness").ConnectToSource(graph_out)
    bind(add_grid(stage, "/Tile/a", 0.0, 0.5), mat)
    # A binding for the `preview` purpose only.
    green, _ = preview_material(stage, "/Tile/Looks/green", diffuseColor=(0.1, 0.8, 0.1))
    b = add_grid(stage, "/Tile/b", 0.5, 1.0)
    UsdShade.MaterialBindingAPI.Apply(b.GetPrim()).Bind(green, materialPurpose=UsdShade.Tokens.preview)
    scene = read(stage)
    assert not scene.warnings
    by_name = {m.name: m for m in scene.materials}
    m = by_name["/Tile/Looks/iface"]
    np.testing.assert_allclose(m.diffuse, [0.7, 0.2, 0.1], rtol=1e-6)
    assert m.use_specular_workflow
    assert m.roughness.channels == (0,)
    np.testing.assert_allclose(m.roughness.image, 0.3)
    right = scene.corners[:, :, 0].mean(axis=1) > 0.5
    assert {scene.materials[k].name for k in scene.material[right]} == {"/Tile/Looks/green"}
    np.testing.assert_allclose(shading_inputs(scene, np.nonzero(right)[0]).diffuse, [[0.1, 0.8, 0.1]] * 2, rtol=1e-6)


def _box_filtered_bilinear(tex):
    """Mean of the bilinear (repeat-wrapped) lookup of `tex` over each texel's footprint, in BTF
    order (row 0 = v low, i.e. the image's bottom row): weights 1/8, 3/4, 1/8 along each axis."""
    img = tex[::-1].astype(np.float64)
    k = {-1: 0.125, 0: 0.75, 1: 0.125}
    out = sum(k[dy] * k[dx] * np.roll(np.roll(img, -dy, axis=0), -dx, axis=1) for dy in k for dx in k)
    return out


def test_diffuse_texture_is_reproduced_in_the_btf(tmp_path):
    rng = np.random.default_rng(7)
    tex = rng.uniform(0.05, 0.95, (8, 8, 3)).astype(np.float32)
    write_image(tmp_path / "kd.exr", tex)
    stage = new_stage(tmp_path / "tex.usda")
    mat, shader = matte(stage, "/Tile/Looks/tex", (0.5, 0.5, 0.5))
    connect_texture(stage, "/Tile/Looks/tex", shader, "diffuseColor", "./kd.exr")
    bind(add_grid(stage, "/Tile/plane"), mat)
    scene = read(stage)
    np.testing.assert_array_equal(scene.materials[0].diffuse.image, tex)  # raw: values as stored
    btf = bake(tmp_path, stage, spp=6)
    expected = _box_filtered_bilinear(tex)
    # Nearest-texel alignment: each BTF texel is closest to its own texture texel.
    img = btf.raw_image(0, 0)
    np.testing.assert_allclose(img, expected, atol=0.02)
    assert np.abs(img - tex[::-1]).mean() < np.abs(img - tex).mean() / 2  # v runs up the image
    for i in range(len(btf.directions)):
        np.testing.assert_allclose(btf.raw_image(0, i), expected * cos_i(btf)[i], atol=0.02)


@pytest.mark.parametrize("color_space", ["raw", "sRGB", "auto"])
def test_png_texture_colour_space(tmp_path, color_space):
    values = np.arange(48, dtype=np.uint8).reshape(4, 4, 3) * 5
    write_image(tmp_path / "kd.png", values)
    stage = new_stage(tmp_path / "png.usda")
    mat, shader = matte(stage, "/Tile/Looks/tex", (0.5, 0.5, 0.5))
    connect_texture(stage, "/Tile/Looks/tex", shader, "diffuseColor", "./kd.png", color_space=color_space)
    bind(add_grid(stage, "/Tile/plane"), mat)
    image = read(stage).materials[0].diffuse.image
    v = values / 255.0
    srgb = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(image, v if color_space == "raw" else srgb, atol=1e-6)


def test_subset_and_collection_bindings(tmp_path):
    stage = new_stage(tmp_path / "bind.usda")
    red, _ = matte(stage, "/Tile/Looks/red", (0.8, 0.1, 0.1))
    green, _ = matte(stage, "/Tile/Looks/green", (0.1, 0.7, 0.2))
    blue, _ = matte(stage, "/Tile/Looks/blue", (0.1, 0.2, 0.9))
    # Lower half: one mesh of two faces, bound to red, with a GeomSubset binding its right face green.
    split = add_grid(stage, "/Tile/split", 0.0, 1.0, 0.0, 0.5, nx=2, color=[1, 1, 1])
    bind(split, red)
    subset = UsdGeom.Subset.CreateGeomSubset(
        split, "right", UsdGeom.Tokens.face, Vt.IntArray([1]), UsdShade.Tokens.materialBind
    )
    bind(subset, green)
    # Upper half: a mesh bound to blue through a collection on the tile prim; its sibling is not in it.
    coll = add_grid(stage, "/Tile/coll", 0.0, 0.5, 0.5, 1.0, color=[1, 1, 1])
    add_grid(stage, "/Tile/other", 0.5, 1.0, 0.5, 1.0, color=[0.3, 0.3, 0.3])
    collection = Usd.CollectionAPI.Apply(stage.GetPrimAtPath("/Tile"), "blueOnes")
    collection.CreateIncludesRel().AddTarget(coll.GetPath())
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath("/Tile")).Bind(collection, blue, "blueBinding")
    scene = read(stage)
    names = np.array([scene.materials[k].name for k in scene.material])
    cx = scene.corners[:, :, 0].mean(axis=1)
    cy = scene.corners[:, :, 1].mean(axis=1)
    np.testing.assert_array_equal(names[(cy < 0.5) & (cx < 0.5)], ["/Tile/Looks/red"] * 2)
    np.testing.assert_array_equal(names[(cy < 0.5) & (cx > 0.5)], ["/Tile/Looks/green"] * 2)
    np.testing.assert_array_equal(names[(cy > 0.5) & (cx < 0.5)], ["/Tile/Looks/blue"] * 2)
    assert all(scene.materials[k].lambertian for k in scene.material[(cy > 0.5) & (cx > 0.5)])

    btf = bake(tmp_path, stage)
    for i in range(len(btf.directions)):
        img = btf.raw_image(0, i) / cos_i(btf)[i]
        np.testing.assert_allclose(img[:4, :4], np.broadcast_to([0.8, 0.1, 0.1], (4, 4, 3)), rtol=1e-4)
        np.testing.assert_allclose(img[:4, 4:], np.broadcast_to([0.1, 0.7, 0.2], (4, 4, 3)), rtol=1e-4)
        np.testing.assert_allclose(img[4:, :4], np.broadcast_to([0.1, 0.2, 0.9], (4, 4, 3)), rtol=1e-4)
        np.testing.assert_allclose(img[4:, 4:], 0.3, rtol=1e-4)


# -- 8. displayColor and the grey fallback -------------------------------------------------------


def test_display_color_interpolations_and_grey_fallback(tmp_path):
    stage = new_stage(tmp_path / "dc.usda")
    add_grid(stage, "/Tile/constant", 0, 1, 0.0, 0.25, color=[0.9, 0.5, 0.1])
    add_grid(
        stage, "/Tile/uniform", 0, 1, 0.25, 0.5, nx=2, color=[[0.2, 0.4, 0.8], [0.7, 0.7, 0.2]], color_interp="uniform"
    )
    # Vertex colours at x = 0, 0.5, 1 (two rows of three points), linear in x within each face.
    vcol = np.array([[0.1, 0.9, 0.5], [0.5, 0.3, 0.9], [0.9, 0.6, 0.1]])
    add_grid(stage, "/Tile/vertex", 0, 1, 0.5, 0.75, nx=2, color=np.vstack([vcol, vcol]), color_interp="vertex")
    add_grid(stage, "/Tile/none", 0, 1, 0.75, 1.0)
    scene = read(stage)
    assert all(scene.materials[k].lambertian for k in scene.material)
    none = scene.corners[:, :, 1].mean(axis=1) > 0.75
    np.testing.assert_allclose(scene.color[none], GREY)
    inputs = shading_inputs(scene, np.arange(scene.triangle_count))
    assert not inputs.specular.any()

    x = (np.arange(8) + 0.5) / 8
    vertex_row = np.where(
        (x < 0.5)[:, None],
        vcol[0] + (vcol[1] - vcol[0]) * (x / 0.5)[:, None],
        vcol[1] + (vcol[2] - vcol[1]) * ((x - 0.5) / 0.5)[:, None],
    )
    albedo = np.empty((8, 8, 3))
    albedo[0:2] = [0.9, 0.5, 0.1]
    albedo[2:4, :4], albedo[2:4, 4:] = [0.2, 0.4, 0.8], [0.7, 0.7, 0.2]
    albedo[4:6] = vertex_row
    albedo[6:8] = GREY
    btf = bake(tmp_path, stage, spp=6)
    for o in range(len(btf.directions)):  # includes the mirror pairs: no specular lobe anywhere
        for i in range(len(btf.directions)):
            np.testing.assert_allclose(btf.raw_image(o, i), albedo * cos_i(btf)[i], atol=0.01, err_msg=f"o={o} i={i}")


# -- 9. authored normals -------------------------------------------------------------------------

TILT_X = np.array([0.5, 0.0, C30])  # 30 degrees toward +x
TILT_MX = np.array([-0.5, 0.0, C30])


def test_authored_normals_shade_the_btf(tmp_path):
    stage = new_stage(tmp_path / "normals.usda")
    # Rows 0-1: `normals` attribute, vertex interpolation, all tilted toward +x.
    a = add_grid(stage, "/Tile/vertex", 0, 1, 0.0, 0.25, nx=2, color=[1, 1, 1])
    a.CreateNormalsAttr([Gf.Vec3f(*TILT_X)] * 6)
    a.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    # Rows 2-3: indexed faceVarying primvars:normals, left face toward +x, right face toward -x.
    b = add_grid(stage, "/Tile/facevarying", 0, 1, 0.25, 0.5, nx=2, color=[1, 1, 1])
    pv = UsdGeom.PrimvarsAPI(b).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.faceVarying)
    pv.Set([Gf.Vec3f(*TILT_X), Gf.Vec3f(*TILT_MX)])
    pv.SetIndices(Vt.IntArray([0, 0, 0, 0, 1, 1, 1, 1]))
    b.CreateNormalsAttr([Gf.Vec3f(0, 0, 1)] * 6)  # primvars:normals wins over normals
    b.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    # Rows 4-5: uniform normals, left face toward -x, right face straight up.
    c = add_grid(stage, "/Tile/uniform", 0, 1, 0.5, 0.75, nx=2, color=[1, 1, 1])
    c.CreateNormalsAttr([Gf.Vec3f(*TILT_MX), Gf.Vec3f(0, 0, 1)])
    c.SetNormalsInterpolation(UsdGeom.Tokens.uniform)
    # Rows 6-7: no normals (the face normal).
    add_grid(stage, "/Tile/none", 0, 1, 0.75, 1.0, nx=2, color=[1, 1, 1])
    scene = read(stage)
    rows = {
        "vertex": (TILT_X, TILT_X),
        "facevarying": (TILT_X, TILT_MX),
        "uniform": (TILT_MX, [0, 0, 1]),
        "none": ([0, 0, 1], [0, 0, 1]),
    }
    btf = bake(tmp_path, stage, spp=1)
    dirs = btf.directions
    for band, (name, (left, right)) in enumerate(rows.items()):
        for o in range(len(dirs)):
            for i in range(len(dirs)):
                img = btf.raw_image(o, i)[2 * band : 2 * band + 2]
                for cols, n in ((slice(0, 4), left), (slice(4, 8), right)):
                    n = np.asarray(n, float) * (1 if np.dot(n, dirs[o]) >= 0 else -1)  # flipped toward the view
                    want = max(float(np.dot(n, dirs[i])), 0.0)
                    np.testing.assert_allclose(img[:, cols], want, atol=1e-5, err_msg=f"{name} o={o} i={i}")
    assert scene.triangle_count == 16


# -- 10. opacity cut-outs ------------------------------------------------------------------------

LOWER = np.array([0.2, 0.6, 0.3])
UPPER = np.array([0.9, 0.1, 0.1])


def _two_planes(tmp_path, name):
    stage = new_stage(tmp_path / f"{name}.usda")
    add_grid(stage, "/Tile/lower", z=0.0, color=LOWER)
    upper = add_grid(stage, "/Tile/upper", z=0.5)
    return stage, upper


def test_constant_opacity_cutout_lets_rays_through(tmp_path):
    stage, upper = _two_planes(tmp_path, "cut")
    mat, _ = matte(stage, "/Tile/Looks/glass", tuple(UPPER), opacity=0.0, opacityThreshold=0.5)
    bind(upper, mat)
    scene = read(stage)
    assert scene.z_ref == pytest.approx(0.5)
    btf = bake(tmp_path, stage)
    for d, w in enumerate(btf.directions):
        np.testing.assert_allclose(btf.vmf(d), 0.5 / w[2], rtol=1e-5)
    for o in range(len(btf.directions)):
        for i in range(len(btf.directions)):
            np.testing.assert_allclose(
                btf.raw_image(o, i),
                np.broadcast_to(LOWER * cos_i(btf)[i], (8, 8, 3)),
                rtol=1e-4,
                err_msg=f"o={o} i={i}",
            )


def test_opacity_below_one_without_threshold_is_not_cut(tmp_path):
    stage, upper = _two_planes(tmp_path, "nocut")
    mat, _ = matte(stage, "/Tile/Looks/solid", tuple(UPPER), opacity=0.2)
    bind(upper, mat)
    btf = bake(tmp_path, stage, spp=1)
    np.testing.assert_allclose(btf.vmf(0), 0.0, atol=1e-6)
    np.testing.assert_allclose(btf.raw_image(0, 0), np.broadcast_to(UPPER, (8, 8, 3)), rtol=1e-4)


@pytest.mark.parametrize("channel", ["r", "a"])
def test_textured_opacity_cuts_where_the_map_is_below_threshold(tmp_path, channel):
    step = np.zeros((8, 8), np.float32)
    step[:, 4:] = 1.0  # u >= 0.5 opaque; the bilinear lookup crosses 0.5 exactly at u = 0 and u = 0.5
    if channel == "r":  # G and B hold the opposite, so reading the wrong channel would show
        pixels = np.stack([step, 1 - step, 1 - step], axis=-1)
    else:
        pixels = np.stack([np.ones_like(step), 1 - step, np.zeros_like(step), step], axis=-1)
    write_image(tmp_path / "opacity.exr", pixels)
    stage, upper = _two_planes(tmp_path, "texcut")
    mat, shader = matte(stage, "/Tile/Looks/mask", tuple(UPPER), opacityThreshold=0.5)
    connect_texture(stage, "/Tile/Looks/mask", shader, "opacity", "./opacity.exr", output=channel)
    bind(upper, mat)
    # Exact shadow rays: the known answers below are about the cut-out, not the shadow-map filter.
    btf = bake(tmp_path, stage, shadows="exact")
    dirs = btf.directions
    vmf0 = btf.vmf(0)
    np.testing.assert_allclose(vmf0[:, :4], 0.5, rtol=1e-5)
    np.testing.assert_allclose(vmf0[:, 4:], 0.0, atol=1e-6)
    # Tilted views descend toward -x: from the cut half they reach the lower plane.
    vmf1 = btf.vmf(1)
    np.testing.assert_allclose(vmf1[:, :4], 0.5 / dirs[1][2], rtol=1e-5)
    np.testing.assert_allclose(vmf1[:, 4:], 0.0, atol=1e-6)
    img = btf.raw_image(0, 0)
    np.testing.assert_allclose(img[:, :4], np.broadcast_to(LOWER, (8, 4, 3)), rtol=1e-4)
    np.testing.assert_allclose(img[:, 4:], np.broadcast_to(UPPER, (8, 4, 3)), rtol=1e-4)
    # Light through the hole: texel column 0 lit from +x (its light rays cross z = 0.5 at
    # u in [0.29, 0.42], cut), column 3 lit from -x (u in [0.09, 0.21], cut) ...
    np.testing.assert_allclose(btf.raw_image(0, 1)[:, 0], np.broadcast_to(LOWER * dirs[1][2], (8, 3)), rtol=1e-4)
    np.testing.assert_allclose(btf.raw_image(0, 2)[:, 3], np.broadcast_to(LOWER * dirs[2][2], (8, 3)), rtol=1e-4)
    # ... and column 2 from +x is shadowed by the opaque half (its rays cross at u in [0.54, 0.66]).
    np.testing.assert_allclose(btf.raw_image(0, 1)[:, 2], 0.0, atol=1e-6)

    # With shadow maps too, the cut-out bakes exactly as the equivalent geometry (the opaque half
    # only) does, for every view and light.
    mapped = bake(tmp_path, stage, name="vsm")
    ref = new_stage(tmp_path / "halfplane.usda")
    add_grid(ref, "/Tile/lower", z=0.0, color=LOWER)
    ref_mat, _ = matte(ref, "/Tile/Looks/plain", tuple(UPPER))
    bind(add_grid(ref, "/Tile/upper", 0.5, 1.0, z=0.5), ref_mat)
    set_tile(ref, size=(1, 1), origin=(0, 0))
    reference = bake(tmp_path, ref, name="halfplane")
    for d in range(len(dirs)):
        np.testing.assert_allclose(mapped.vmf(d), reference.vmf(d), atol=1e-6)
        for i in range(len(dirs)):
            np.testing.assert_allclose(
                mapped.raw_image(d, i), reference.raw_image(d, i), atol=1e-5, err_msg=f"o={d} i={i}"
            )


# -- 11. invisible and guide prims ---------------------------------------------------------------


def test_invisible_and_guide_prims_are_not_baked(tmp_path):
    stage = new_stage(tmp_path / "vis.usda")
    add_grid(stage, "/Tile/ground", color=[0.4, 0.4, 0.4])
    add_grid(stage, "/Tile/hidden", z=0.5, color=[1, 0, 0]).MakeInvisible()
    add_grid(stage, "/Tile/guide", z=0.3, color=[0, 1, 0]).CreatePurposeAttr(UsdGeom.Tokens.guide)
    add_grid(stage, "/Tile/proxy", z=0.2, color=[0, 1, 0]).CreatePurposeAttr(UsdGeom.Tokens.proxy)
    group = UsdGeom.Xform.Define(stage, "/Tile/group")
    group.MakeInvisible()
    add_grid(stage, "/Tile/group/child", z=0.4, color=[0, 0, 1])  # inherits invisibility
    guides = UsdGeom.Scope.Define(stage, "/Tile/guides")
    guides.CreatePurposeAttr(UsdGeom.Tokens.guide)
    add_grid(stage, "/Tile/guides/child", z=0.45, color=[0, 0, 1])  # inherits the guide purpose
    add_grid(stage, "/Tile/render", z=-0.1, color=[0, 0, 1]).CreatePurposeAttr(UsdGeom.Tokens.render)
    scene = read(stage)
    assert scene.triangle_count == 4  # the ground and the render-purpose plane
    assert scene.z_ref == pytest.approx(0.0)
    btf = bake(tmp_path, stage, spp=1)
    np.testing.assert_allclose(btf.vmf(0), 0.0, atol=1e-6)
    np.testing.assert_allclose(btf.raw_image(0, 0), 0.4, rtol=1e-5)


def test_a_subdivision_surface_is_read_as_its_cage_with_one_warning(tmp_path):
    """docs/DESIGN.md: subdivision surfaces are baked as their control cage; the user is told, once for
    every such mesh, and not for meshes that leave the scheme unauthored (USD's fallback)."""
    stage = new_stage(tmp_path / "t.usda")
    for k, scheme in enumerate(("catmullClark", "loop", None)):
        m = add_grid(stage, f"/Tile/m{k}", k / 3, (k + 1) / 3)
        if scheme:
            m.GetSubdivisionSchemeAttr().Set(scheme)
    scene = read(stage)
    assert len(scene.corners) == 6  # the cages' triangles, untouched
    subdivision = [w for w in scene.warnings if "subdivision" in w]
    assert subdivision == [
        "/Tile/m0 and 1 more: a subdivision surface is read as its control cage, not its limit "
        'surface (subdivide it before export, or author subdivisionScheme = "none")'
    ]
