"""Write the sample scenes: shapes under BTF materials (usdbtf's scene form), each with a camera and
lights, for `usdbtf bake SCENE.usda -o OUT.usda` and then `usdbtf render`.

    python sample_stages/scenes/make_scenes.py [FOLDER]

writes the scenes into FOLDER (default: this script's folder, where the committed copies live).
write_scenes(folder) does the same from Python. The output depends on nothing but this file:
coordinates are rounded to 1 um (normals, st to 1e-6), so that last-bit differences between maths
libraries do not reach the text.
Each material's btf:bake:tile is authored as "../TILE.usda" whatever the folder, so only scenes
written into sample_stages/scenes/ find their tiles.

Every scene is Z-up in metres, with /World its default prim, one camera (/World/Camera), a distant
light and a constant dome light for fill (/World/Lights). Meshes carry smooth vertex normals (the
renderer extrudes the BTF's shell along them) and, but for the vase, primvars:st in scene units of
surface length (the tile repeats every btf:bake:tileSize st units).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

HERE = Path(__file__).resolve().parent

POSITION_DECIMALS = 6  # 1 um: far below any feature, and the same text on every machine
UNIT_DECIMALS = 6  # normals and st
ANGLE_DECIMALS = 4  # degrees, in the camera and light rotations

FILM_WIDTH = 36.0  # horizontalAperture; only its ratio to focalLength sets the field of view
CLIPPING_RANGE = (0.05, 50.0)  # metres

SUN_INTENSITY = 3.0
SUN_ANGLE = 1.0  # degrees subtended: nearly a point light, crisp shadows
DOME_INTENSITY = 0.3  # constant fill, so shadowed sides are not black
DOME_COLOR = (1.0, 1.0, 1.0)

GROUND_ALBEDO = (0.5, 0.5, 0.5)
GROUND_HALF_SIZE = 4.0  # metres: reaches past every camera's view of the floor
BACKDROP_ALBEDO = (0.12, 0.28, 0.55)  # a blue that the brown braid and leather stand out from


# ---------------------------------------------------------------------------- meshes as arrays


@dataclass
class MeshData:
    points: np.ndarray  # (N, 3)
    counts: np.ndarray  # faceVertexCounts
    indices: np.ndarray  # faceVertexIndices, counter-clockwise seen from the normal's side
    normals: np.ndarray  # (N, 3), per vertex
    st: np.ndarray | None = None  # (N, 2) per vertex, or values indexed by st_indices
    st_indices: np.ndarray | None = None  # per face corner (faceVarying), None: st is per vertex


def grid_quads(rows: int, cols: int) -> np.ndarray:
    """Quads of a rows x cols vertex grid numbered r * cols + c, counter-clockwise when r runs
    along the first tangent and c along the second (the normal is their cross product)."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    v = r * cols + c
    return np.stack([v, v + cols, v + cols + 1, v + 1], axis=-1).reshape(-1, 4)


def area_weighted_normals(points: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Smooth vertex normals: the sum of the adjacent quads' (area-scaled) normals, normalised."""
    p = points[quads]
    face = np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1])  # twice the area, along the normal
    acc = np.zeros_like(points)
    for k in range(4):
        np.add.at(acc, quads[:, k], face)
    return acc / np.linalg.norm(acc, axis=1, keepdims=True)


def quad_mesh(points, quads, normals, st=None, st_indices=None) -> MeshData:
    return MeshData(points, np.full(len(quads), 4), quads.reshape(-1), normals, st, st_indices)


def plane(origin, u_axis, v_axis, u_size: float, v_size: float, u_cells: int, v_cells: int) -> MeshData:
    """A flat rectangle from origin along the unit vectors u_axis and v_axis (normal u x v), with
    st = the distance along (u, v)."""
    o, u, v = (np.asarray(a, float) for a in (origin, u_axis, v_axis))
    su, sv = np.meshgrid(np.linspace(0, u_size, u_cells + 1), np.linspace(0, v_size, v_cells + 1), indexing="ij")
    points = o + su[..., None] * u + sv[..., None] * v
    normal = np.cross(u, v)
    st = np.stack([su, sv], axis=-1)
    return quad_mesh(
        points.reshape(-1, 3),
        grid_quads(u_cells + 1, v_cells + 1),
        np.tile(normal, (points.size // 3, 1)),
        st.reshape(-1, 2),
    )


def cylinder_section(
    radius: float, arc_deg: float, length: float, arc_cells: int, length_cells: int, lift: float
) -> MeshData:
    """The outside of a cylinder of the given radius, its axis along X at height lift, over the arc
    of arc_deg centred on the top: s runs along the axis, t along the arc (both arc lengths)."""
    half = math.radians(arc_deg) / 2
    x = np.linspace(-length / 2, length / 2, length_cells + 1)
    phi = np.linspace(-half, half, arc_cells + 1)
    X, PHI = np.meshgrid(x, phi, indexing="ij")
    normals = np.stack([np.zeros_like(X), np.sin(PHI), np.cos(PHI)], axis=-1)
    points = np.stack([X, radius * np.sin(PHI), lift + radius * np.cos(PHI)], axis=-1)
    st = np.stack([X + length / 2, radius * (PHI + half)], axis=-1)
    # d/ds = +X and d/dt = (0, cos phi, -sin phi): their cross product is the outward normal
    return quad_mesh(
        points.reshape(-1, 3), grid_quads(length_cells + 1, arc_cells + 1), normals.reshape(-1, 3), st.reshape(-1, 2)
    )


def superellipse(theta: np.ndarray, exponent: float) -> tuple[np.ndarray, np.ndarray]:
    """(sin-like, cos-like) of |x|^e + |y|^e = 1 at the parameter theta."""
    s, c = np.sin(theta), np.cos(theta)
    return np.sign(s) * np.abs(s) ** (2 / exponent), np.sign(c) * np.abs(c) ** (2 / exponent)


def middle_lengths(line: np.ndarray) -> np.ndarray:
    """Arc length along a polyline (n, 3), n odd, from its middle point (negative before it)."""
    run = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    return run - run[len(line) // 2]


def pillow(half_size: float, half_thickness: float, exponent: float, cells: int) -> MeshData:
    """A closed pillow: two sheets z = +-h f(x) f(y) over a square, f a superellipse, sewn along its
    edges, where both meet vertically so that the surface is smooth there. Local frame: the square
    in XY, thickness along Z.

    st (faceVarying): s is the arc length along the middle grid line across x, t along the one
    across y, from the middle, and st is their product grid. So st has unit speed along those two
    lines and its axes are nearly orthogonal everywhere. Towards the edges, which are shorter than
    the middle lines, more st fits into less surface (the pattern gathers there, as a real pillow's
    fabric does), but st never folds. The back sheet's t is negated so that (s, t, normal) stays
    right-handed, which makes the edges y = +-half_size texture seams."""
    n = cells + 1
    assert n % 2 == 1, "an odd number of cells leaves no grid line through the middle"
    u, fu = superellipse(np.linspace(-math.pi / 2, math.pi / 2, n), exponent)
    u[[0, -1]], fu[[0, -1]] = (-1.0, 1.0), 0.0  # the edges exactly, not cos(pi / 2) = 6e-17
    X, Y = np.meshgrid(half_size * u, half_size * u, indexing="ij")
    height = half_thickness * np.outer(fu, fu)
    front = np.stack([X, Y, height], axis=-1)
    back = np.stack([X, Y, -height], axis=-1)

    # vertices: the whole front grid, then the back grid's interior (its rim is the front's)
    ids_front = np.arange(n * n).reshape(n, n)
    ids_back = ids_front.copy()
    interior = np.zeros((n, n), bool)
    interior[1:-1, 1:-1] = True
    ids_back[interior] = n * n + np.arange(interior.sum())
    points = np.concatenate([front.reshape(-1, 3), back[interior]])

    grid = grid_quads(n, n)  # counter-clockwise about +Z in grid numbering
    quads_front = ids_front.reshape(-1)[grid]
    quads_back = ids_back.reshape(-1)[grid[:, ::-1]]  # reversed: the back sheet faces -Z
    quads = np.concatenate([quads_front, quads_back])

    mid = n // 2
    S, T = np.meshgrid(middle_lengths(front[:, mid]), middle_lengths(front[mid, :]), indexing="ij")
    # the back's middle lines are the front's mirrored: the same lengths
    st = np.concatenate([np.stack([S, T], axis=-1).reshape(-1, 2), np.stack([S, -T], axis=-1).reshape(-1, 2)])
    st_indices = np.concatenate([grid, n * n + grid[:, ::-1]]).reshape(-1)  # per face corner
    return quad_mesh(points, quads, area_weighted_normals(points, quads), st, st_indices)


def revolve(profile_rz: np.ndarray, profile_normals: np.ndarray, segments: int) -> MeshData:
    """The surface of revolution about Z of a profile (r, z) that starts and ends on the axis
    (r = 0: one vertex each, closed by triangle fans). Its normals are the profile's, which face
    right of its direction of travel. No st."""
    phi = 2 * math.pi * np.arange(segments) / segments

    def around(rz):  # (m, 2) -> (m, segments, 3): each (r, z) swept round the axis
        r, z = rz[:, :1], rz[:, 1:]
        return np.stack([r * np.cos(phi), r * np.sin(phi), np.broadcast_to(z, (len(rz), segments))], axis=-1)

    inner = profile_rz[1:-1]
    ring, ring_n = around(inner), around(profile_normals[1:-1])
    first, last = 0, 1 + len(inner) * segments
    points = np.concatenate([[[0.0, 0.0, profile_rz[0, 1]]], ring.reshape(-1, 3), [[0.0, 0.0, profile_rz[-1, 1]]]])
    normals = np.concatenate(
        [[[0.0, 0.0, profile_normals[0, 1]]], ring_n.reshape(-1, 3), [[0.0, 0.0, profile_normals[-1, 1]]]]
    )

    k = np.arange(segments)
    k1 = (k + 1) % segments
    ring_id = lambda i, kk: 1 + i * segments + kk  # noqa: E731
    # each face: first along phi, then along the profile, so the normal is d/dphi x d/dprofile
    faces = [[first, ring_id(0, k1[j]), ring_id(0, k[j])] for j in k]
    for i in range(len(inner) - 1):
        faces += [[ring_id(i, k[j]), ring_id(i, k1[j]), ring_id(i + 1, k1[j]), ring_id(i + 1, k[j])] for j in k]
    faces += [[ring_id(len(inner) - 1, k[j]), ring_id(len(inner) - 1, k1[j]), last] for j in k]
    counts = np.array([len(f) for f in faces])
    return MeshData(points, counts, np.concatenate(faces), normals)


def transformed(mesh: MeshData, rotation: np.ndarray, translation) -> MeshData:
    """The mesh moved rigidly (st, in surface lengths, stays valid)."""
    return MeshData(
        mesh.points @ rotation.T + np.asarray(translation),
        mesh.counts,
        mesh.indices,
        mesh.normals @ rotation.T,
        mesh.st,
        mesh.st_indices,
    )


def rotation_x(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


# ---------------------------------------------------------------------------- the vase's profile

VASE_HEIGHT = 0.45
VASE_WALL = 0.008  # wall thickness: the rim is a half circle of this diameter
VASE_FLOOR = 0.02  # inside floor height
VASE_FILLET = 0.012  # radius of the rounded edges where the walls meet the bottoms
# outer radius at heights along the vase: foot, belly, neck and a flared lip
VASE_RADII = ((0.0, 0.075), (0.06, 0.118), (0.15, 0.148), (0.24, 0.125), (0.33, 0.072), (0.39, 0.062), (0.45, 0.09))
VASE_SAMPLES = 64  # profile vertices
VASE_SEGMENTS = 48  # around the axis
VASE_TURN_WEIGHT = 0.06  # metres of profile that a radian of turning counts for when sampling


def vase_profile() -> tuple[np.ndarray, np.ndarray]:
    """The vase's closed profile (r, z), from the axis under the foot, out along the bottom, up the
    outside, over the rim, down the inside and in along the inside floor to the axis, resampled
    so that curved parts (the rim, the fillets) get their share of vertices; and its normals."""
    from scipy.interpolate import PchipInterpolator  # shape-preserving: no overshoot at the neck

    z_keys, r_keys = np.array(VASE_RADII).T
    outer = PchipInterpolator(z_keys, r_keys)
    f, w = VASE_FILLET, VASE_WALL

    def arc(centre, radius, a0, a1, n=16):
        a = np.linspace(math.radians(a0), math.radians(a1), n)
        return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=-1)

    z_out = np.linspace(f, VASE_HEIGHT, 200)
    z_in = np.linspace(VASE_HEIGHT, VASE_FLOOR + f, 200)
    r_top = outer(VASE_HEIGHT) - w / 2  # the rim's centre
    r_foot, r_floor = outer(f), outer(VASE_FLOOR + f) - w
    pieces = [
        np.stack([np.linspace(0, r_foot - f, 20), np.zeros(20)], axis=-1),  # underside
        arc((r_foot - f, f), f, -90, 0),  # outer fillet
        np.stack([outer(z_out), z_out], axis=-1),  # outside
        arc((r_top, VASE_HEIGHT), w / 2, 0, 180),  # rim
        np.stack([outer(z_in) - w, z_in], axis=-1),  # inside
        arc((r_floor - f, VASE_FLOOR + f), f, 0, -90),  # inner fillet
        np.stack([np.linspace(r_floor - f, 0, 20), np.full(20, VASE_FLOOR)], axis=-1),  # inside floor
    ]
    dense = np.concatenate(pieces)
    dense = dense[np.r_[True, np.linalg.norm(np.diff(dense, axis=0), axis=1) > 1e-9]]  # joins
    seg = np.diff(dense, axis=0)
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    # sample evenly in length plus weighted turning, so tight bends are not cut across
    turn = np.abs(np.diff(heading, prepend=heading[0]))
    measure = np.concatenate([[0], np.cumsum(np.linalg.norm(seg, axis=1) + VASE_TURN_WEIGHT * turn)])
    at = np.linspace(0, measure[-1], VASE_SAMPLES)
    profile = np.stack([np.interp(at, measure, dense[:, 0]), np.interp(at, measure, dense[:, 1])], axis=-1)
    profile[[0, -1], 0] = 0.0  # on the axis exactly

    tangent = np.gradient(profile, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normals = np.stack([tangent[:, 1], -tangent[:, 0]], axis=-1)  # right of travel: out of the clay
    normals[[0, -1]] = [[0.0, -1.0], [0.0, 1.0]]  # down under the foot, up from the floor
    return profile, normals


# ---------------------------------------------------------------------------- USD authoring


def rounded(a, decimals):
    return np.round(np.asarray(a, float), decimals) + 0.0  # + 0.0: no "-0" in the text


def new_stage() -> Usd.Stage:
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    UsdGeom.Scope.Define(stage, "/World/Looks")
    return stage


def aim_rotation(direction) -> Gf.Vec3f:
    """rotateXYZ (degrees) that turns a camera's or light's view axis (-Z, +Y up) to look along
    direction, keeping the image upright: X tilts from looking down to the pitch, Z turns the
    heading."""
    dx, dy, dz = direction
    pitch = math.degrees(math.atan2(dz, math.hypot(dx, dy)))
    heading = math.degrees(math.atan2(-dx, dy))  # from +Y, counter-clockwise
    return Gf.Vec3f(*(float(v) for v in rounded([90.0 + pitch, 0.0, heading], ANGLE_DECIMALS)))


def add_camera(stage, eye, target, focal_length: float, aspect: float) -> None:
    """A perspective camera at eye looking at target; aspect = image width / height."""
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    eye = rounded(eye, POSITION_DECIMALS)
    cam.AddTranslateOp().Set(Gf.Vec3d(*eye))
    cam.AddRotateXYZOp().Set(aim_rotation(np.asarray(target, float) - eye))
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    cam.CreateFocalLengthAttr(focal_length)
    cam.CreateHorizontalApertureAttr(FILM_WIDTH)
    cam.CreateVerticalApertureAttr(round(FILM_WIDTH / aspect, 4))
    cam.CreateClippingRangeAttr(Gf.Vec2f(*CLIPPING_RANGE))


def sky_direction(elevation: float, azimuth: float) -> np.ndarray:
    """Unit vector at elevation above the ground and azimuth from +X towards +Y, in degrees."""
    e, a = math.radians(elevation), math.radians(azimuth)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def add_lights(stage, towards_sun) -> None:
    """A small distant light shining from the direction towards_sun, and a constant white dome
    for fill."""
    UsdGeom.Scope.Define(stage, "/World/Lights")
    sun = UsdLux.DistantLight.Define(stage, "/World/Lights/Sun")
    sun.AddRotateXYZOp().Set(aim_rotation([-c for c in towards_sun]))  # it shines along its -Z
    sun.CreateIntensityAttr(SUN_INTENSITY)
    sun.CreateAngleAttr(SUN_ANGLE)
    # UsdLux: without normalize a distant light's intensity is its disc's radiance (3 over a
    # 1-degree disc lights next to nothing); with it, the illuminance of a surface facing it.
    sun.CreateNormalizeAttr(True)
    dome = UsdLux.DomeLight.Define(stage, "/World/Lights/Fill")
    dome.CreateIntensityAttr(DOME_INTENSITY)
    dome.CreateColorAttr(Gf.Vec3f(*DOME_COLOR))


def add_preview_material(stage, path: str, albedo, roughness: float = 0.7) -> UsdShade.Material:
    """A Material whose outputs:surface is a plain UsdPreviewSurface."""
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*albedo))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def add_btf_material(stage, path: str, tile: str, tile_size, albedo, **settings) -> UsdShade.Material:
    """A Material carrying BtfBakeSettingsAPI (what `usdbtf assign` authors, plus bake settings:
    directionGrid, resolution, spp, bounces, ... as in usdbtf.usd.scene_form.SETTING_ATTRIBUTES),
    and a UsdPreviewSurface of the tile's rough colour for viewers without usdbtf."""
    material = add_preview_material(stage, path, albedo)
    prim = material.GetPrim()
    prim.AddAppliedSchema("BtfBakeSettingsAPI")  # codeless schema: known to USD through usdbtf's plugInfo

    def uniform(name, type_name, value):
        prim.CreateAttribute(f"btf:bake:{name}", type_name, False, Sdf.VariabilityUniform).Set(value)

    uniform("tile", Sdf.ValueTypeNames.Asset, Sdf.AssetPath(f"../{tile}"))
    uniform("tileSize", Sdf.ValueTypeNames.Float2, Gf.Vec2f(*tile_size))
    for name, value in settings.items():
        if isinstance(value, tuple):
            uniform(name, Sdf.ValueTypeNames.Int2, Gf.Vec2i(*value))
        elif isinstance(value, float):
            uniform(name, Sdf.ValueTypeNames.Float, value)
        else:
            uniform(name, Sdf.ValueTypeNames.Int, value)
    return material


def add_mesh(stage, path: str, mesh: MeshData, material: UsdShade.Material) -> None:
    m = UsdGeom.Mesh.Define(stage, path)
    points = rounded(mesh.points, POSITION_DECIMALS)
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(mesh.counts.astype(np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.indices.astype(np.int32)))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # polygons as they are: no Catmull-Clark
    m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(rounded(mesh.normals, UNIT_DECIMALS).astype(np.float32)))
    m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    m.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*points.min(axis=0)), Gf.Vec3f(*points.max(axis=0))]))
    if mesh.st is not None:
        interpolation = UsdGeom.Tokens.vertex if mesh.st_indices is None else UsdGeom.Tokens.faceVarying
        st = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
        st.Set(Vt.Vec2fArray.FromNumpy(rounded(mesh.st, UNIT_DECIMALS).astype(np.float32)))
        if mesh.st_indices is not None:
            st.SetIndices(Vt.IntArray.FromNumpy(mesh.st_indices.astype(np.int32)))
    UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(material)


def add_ground(stage) -> None:
    """A grey floor plane at z = 0 with a plain UsdPreviewSurface, to catch shadows."""
    material = add_preview_material(stage, "/World/Looks/Ground", GROUND_ALBEDO, roughness=0.9)
    h = GROUND_HALF_SIZE
    add_mesh(stage, "/World/Ground", plane((-h, -h, 0), (1, 0, 0), (0, 1, 0), 2 * h, 2 * h, 4, 4), material)


# ---------------------------------------------------------------------------- the scenes

CYLINDER_RADIUS = 1.0
CYLINDER_ARC = 75.0  # degrees
CYLINDER_LENGTH = 0.6
SPHERES_REPEAT = 0.06  # 1.5 x the 40 mm tile: about 22 repeats round the arc, 10 along the axis


def cylinder_spheres(stage) -> None:
    """Figure 13: floating spheres on a section of a large cylinder, lying on the floor with its
    axis along X. The camera is a little below the top, so its view grazes the surface there and
    the spheres stand out along the outline against the sky; the open ends stay out of its view.
    Its BTF bakes the 3 bounces of the ground truth's default (at 2 the BTF held 3 % less light
    than the ground truth in the tile: validate-bake --explain's interreflection depth)."""
    spheres = add_btf_material(
        stage,
        "/World/Looks/Spheres",
        "spheres.usda",
        (SPHERES_REPEAT, SPHERES_REPEAT),
        (0.4, 0.35, 0.3),
        directionGrid=(8, 16),
        resolution=(32, 32),
        spp=3,
        bounces=3,
    )
    lift = -CYLINDER_RADIUS * math.cos(math.radians(CYLINDER_ARC / 2))  # the arc's edges on the floor
    section = cylinder_section(CYLINDER_RADIUS, CYLINDER_ARC, CYLINDER_LENGTH, 60, 12, lift)
    add_mesh(stage, "/World/Cylinder", section, spheres)
    add_ground(stage)
    add_camera(stage, eye=(-0.15, -1.5, 0.11), target=(0.05, 0.0, 0.1), focal_length=50.0, aspect=16 / 9)
    add_lights(stage, sky_direction(35.0, 215.0))


PILLOW_HALF_SIZE = 0.25
PILLOW_HALF_THICKNESS = 0.1
PILLOW_EXPONENT = 2.2  # a little over 2: a face a little flatter, sides a little fuller than an ellipse's
PILLOW_CELLS = 32
PILLOW_RECLINE = 12.0  # degrees back from upright
BACKDROP_DISTANCE = 0.45  # from the pillow's centre, behind it


def pillow_scene(stage, tile: str, repeat: float, albedo, settings: dict) -> None:
    """A pillow standing on its edge, leaning back a little, in front of a coloured backdrop."""
    material = add_btf_material(stage, "/World/Looks/Pillow", tile, (repeat, repeat), albedo, **settings)
    local = pillow(PILLOW_HALF_SIZE, PILLOW_HALF_THICKNESS, PILLOW_EXPONENT, PILLOW_CELLS)
    # upright: its local Z (the front) towards -Y, the camera; local Y up; then recline about X
    upright = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    rotation = rotation_x(-PILLOW_RECLINE) @ upright  # negative: the top away from the camera
    lowest = (local.points @ rotation.T)[:, 2].min()
    add_mesh(stage, "/World/Pillow", transformed(local, rotation, (0, 0, -lowest)), material)
    add_ground(stage)
    backdrop = add_preview_material(stage, "/World/Looks/Backdrop", BACKDROP_ALBEDO, roughness=0.9)
    w, h = 2.4, 1.5
    add_mesh(
        stage, "/World/Backdrop", plane((-w / 2, BACKDROP_DISTANCE, 0), (1, 0, 0), (0, 0, 1), w, h, 4, 2), backdrop
    )  # X x Z: faces -Y
    add_camera(stage, eye=(0.55, -1.45, 0.62), target=(0.0, 0.0, 0.24), focal_length=80.0, aspect=1.0)
    add_lights(stage, sky_direction(50.0, 240.0))


def pillow_leather(stage) -> None:
    """Figures 7 and 12: the leather tile on the pillow."""
    pillow_scene(
        stage,
        "leather.usda",
        0.04,
        (0.2, 0.095, 0.045),
        dict(directionGrid=(8, 16), resolution=(64, 64), spp=3, bounces=2),
    )


def pillow_braid(stage) -> None:
    """Figures 7 and 12: the open braid on the pillow; the backdrop shows through its holes."""
    pillow_scene(
        stage,
        "braid.usda",
        0.05,
        (0.46, 0.31, 0.15),
        dict(directionGrid=(8, 16), resolution=(64, 64), spp=3, bounces=2),
    )


CEILING_REPEAT = 0.08  # a 64 mm coffer between 16 mm beams: about 12 round the belly


def vase_ceiling(stage) -> None:
    """Figure 1: the coffered-ceiling tile on a vase, a thick-walled surface of revolution. The
    vase has no st on purpose: the renderer parameterises it (xatlas)."""
    material = add_btf_material(
        stage,
        "/World/Looks/Ceiling",
        "ceiling.usda",
        (CEILING_REPEAT, CEILING_REPEAT),
        (0.8, 0.76, 0.64),
        directionGrid=(8, 16),
        resolution=(64, 64),
        spp=3,
        bounces=2,
    )
    profile, normals = vase_profile()
    add_mesh(stage, "/World/Vase", revolve(profile, normals, VASE_SEGMENTS), material)
    add_ground(stage)
    add_camera(stage, eye=(0.3, -0.95, 0.48), target=(0.0, 0.0, 0.215), focal_length=80.0, aspect=2 / 3)
    add_lights(stage, sky_direction(40.0, 200.0))


BRICK_SIZE = (0.45, 0.3)  # the tile's own size: life-size bricks
BRICK_TEXELS = (64, 43)  # square texels of 7 mm: each 10 mm joint spans more than one
WALL_WIDTH = 2.4
WALL_HEIGHT = 1.2
RAKE = 78.0  # degrees between the sun and the wall's normal: the joints cast long shadows
RAKE_RISE = 35.0  # degrees above level, within the wall's plane


def wall_scene(stage, bounces: int) -> None:
    """A flat brick wall in light raking from the left, its BTF baked with the given bounces. The
    two brick scenes differ only in that, so that their renders compare side by side (one wall
    mesh each: two BTF meshes meeting edge to edge would each end their shell there)."""
    material = add_btf_material(
        stage,
        "/World/Looks/Brick",
        "brick.usda",
        BRICK_SIZE,
        (0.3, 0.12, 0.07),
        directionGrid=(8, 16),
        resolution=BRICK_TEXELS,
        spp=3,
        bounces=bounces,
    )
    # the face is the plane y = 0, seen from -Y: s along +X, t up, normal X x Z = -Y
    wall = plane((-WALL_WIDTH / 2, 0, 0), (1, 0, 0), (0, 0, 1), WALL_WIDTH, WALL_HEIGHT, 16, 8)
    add_mesh(stage, "/World/Wall", wall, material)
    add_ground(stage)
    add_camera(stage, eye=(0.9, -3.3, 0.95), target=(0.0, 0.0, 0.6), focal_length=40.0, aspect=3 / 2)
    # raking: RAKE degrees off the wall's normal, from the left and RAKE_RISE degrees above level
    normal, left, up = np.array([0, -1, 0]), np.array([-1, 0, 0]), np.array([0, 0, 1])
    rake, rise = math.radians(RAKE), math.radians(RAKE_RISE)
    add_lights(stage, math.cos(rake) * normal + math.sin(rake) * (math.cos(rise) * left + math.sin(rise) * up))


def brick_wall(stage) -> None:
    """Figure 9: the brick tile on a wall in raking light, with interreflections (3 bounces, the
    default); brick_wall_direct is the same with direct light only."""
    wall_scene(stage, bounces=3)


def brick_wall_direct(stage) -> None:
    """Figure 9: the brick tile on a wall in raking light, direct light only (bounces 0);
    brick_wall is the same with interreflections."""
    wall_scene(stage, bounces=0)


SCENES = {
    "cylinder_spheres": cylinder_spheres,
    "pillow_leather": pillow_leather,
    "pillow_braid": pillow_braid,
    "vase_ceiling": vase_ceiling,
    "brick_wall": brick_wall,
    "brick_wall_direct": brick_wall_direct,
}


def write_scenes(folder) -> list[Path]:
    """Write every scene as folder/NAME.usda; returns the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, build in SCENES.items():
        stage = new_stage()
        stage.GetDefaultPrim().SetDocumentation(" ".join(build.__doc__.split()))  # what usdview shows
        build(stage)
        path = folder / f"{name}.usda"
        stage.GetRootLayer().Export(str(path))
        paths.append(path)
    return paths


if __name__ == "__main__":
    for p in write_scenes(sys.argv[1] if len(sys.argv) > 1 else HERE):
        print(f"{p.name}: {p.stat().st_size / 1024:.0f} KiB")
