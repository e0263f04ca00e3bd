"""st for meshes that have none (usdbtf.core.uv) and the layer that authors it (usdbtf.usd.uv_layer)."""

from __future__ import annotations

import hashlib
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

import usdbtf
from usdbtf.cli import main as cli_main
from usdbtf.core import uv
from usdbtf.core.directions import grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.core.tilespec import TileSpec, grid_mesh
from usdbtf.errors import InputError
from usdbtf.usd.checks import validate
from usdbtf.usd.tile_writer import write_tile_stage
from usdbtf.usd.uv_layer import btf_material_of, write_uv_layer

TINY = BakeSettings(directions=grid_directions(4, 8), resolution=(8, 8), spp=2, bounces=0)
# float32 st of a few scene units: about 1e-7 relative, so 1e-5 leaves room and still catches
# any real distortion.
ISOMETRY_RTOL = 1e-5


# -- meshes --------------------------------------------------------------------------------------


def grid(nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """(points (V, 3) on the unit square at z = 0, triangles (T, 3)) of an nx x ny grid of quads."""
    x, y = np.meshgrid(np.arange(nx + 1) / nx, np.arange(ny + 1) / ny)
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    cell = np.arange(nx * ny)
    v = cell // nx * (nx + 1) + cell % nx
    tri = np.concatenate([np.stack([v, v + 1, v + nx + 2], 1), np.stack([v, v + nx + 2, v + nx + 1], 1)])
    return points, tri


def uv_sphere(n_lon: int, n_lat: int, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed UV sphere: 2 * n_lon * (n_lat - 1) triangles, outward winding."""
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    ring_points = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    points = np.concatenate([[[0, 0, 1]], ring_points, [[0, 0, -1]]]) * radius
    south = len(points) - 1

    def ring(i):
        return 1 + i * n_lon + np.arange(n_lon)

    tris = [np.stack([np.zeros(n_lon, int), ring(0), np.roll(ring(0), -1)], 1)]
    for i in range(n_lat - 2):
        a, b = ring(i), ring(i + 1)
        tris += [np.stack([a, b, np.roll(b, -1)], 1), np.stack([a, np.roll(b, -1), np.roll(a, -1)], 1)]
    last = ring(n_lat - 2)
    tris.append(np.stack([np.full(n_lon, south), np.roll(last, -1), last], 1))
    return points, np.concatenate(tris)


def tube(segments: int, rings: int, height: float, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """A unit-radius tube around z; open: a grid rolled up (its seam points doubled, not welded);
    closed: welded around and capped at both ends."""
    if not closed:
        points, tri = grid(segments, rings)
        angle = points[:, 0] * 2 * np.pi
        return np.stack([np.cos(angle), np.sin(angle), points[:, 1] * height], 1), tri
    angle = np.arange(segments) / segments * 2 * np.pi
    points = np.concatenate(
        [np.stack([np.cos(angle), np.sin(angle), np.full(segments, z * height / rings)], 1) for z in range(rings + 1)]
        + [[[0, 0, 0], [0, 0, height]]]
    )
    a = np.arange(segments)
    a1 = (a + 1) % segments
    tris = []
    for z in range(rings):
        lo, lo1 = z * segments + a, z * segments + a1
        tris += [np.stack([lo, lo1, lo1 + segments], 1), np.stack([lo, lo1 + segments, lo + segments], 1)]
    bottom, top = len(points) - 2, len(points) - 1
    tris += [
        np.stack([np.full(segments, bottom), a1, a], 1),
        np.stack([np.full(segments, top), rings * segments + a, rings * segments + a1], 1),
    ]
    return points, np.concatenate(tris)


def edge_lengths(corners: np.ndarray) -> np.ndarray:
    """(T, 3) lengths of the edges 01, 12, 20 of (T, 3, D) corners."""
    return np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2)


def assert_isometric(points, tri, result: uv.Charts) -> None:
    np.testing.assert_allclose(uv.chart_area_ratios(points, tri, result.st, result.chart), 1, rtol=1e-4)
    np.testing.assert_allclose(
        edge_lengths(result.st),
        edge_lengths(points[tri]),
        rtol=ISOMETRY_RTOL,
        atol=ISOMETRY_RTOL * edge_lengths(points[tri]).max(),
    )
    assert np.all(uv.st_areas(result.st) > 0)  # the winding's orientation: no mirrored charts


# -- known answers -------------------------------------------------------------------------------


def test_a_plane_is_mapped_isometrically_in_scene_units():
    points = np.array([[0, 0, 0], [2, 0, 0], [2, 3, 0], [0, 3, 0]], float) + [100, -50, 7]
    tri = np.array([[0, 1, 2], [0, 2, 3]])
    result = uv.charts(points, tri)
    assert result.st.dtype == np.float32 and result.st.shape == (2, 3, 2)
    assert result.count == 1
    assert_isometric(points, tri, result)
    assert result.st.min() == 0  # the chart starts at 0, however far from the origin the plane is
    np.testing.assert_allclose(np.abs(uv.st_areas(result.st)).sum(), 6, rtol=1e-6)


def test_the_tile_stands_upright_on_walls_and_follows_x_on_floors():
    # A wall in the x-z plane facing +y (up = z), the same four points as a floor facing +z, and
    # as a wall facing +z in a Y-up scene.
    wall = np.array([[0, 0, 0], [3, 0, 0], [3, 0, 2], [0, 0, 2]], float) + [5, 1, 1]
    tri = np.array([[0, 2, 1], [0, 3, 2]])
    st = uv.parameterize(wall, tri)
    np.testing.assert_allclose(st[:, :, 1], wall[tri][:, :, 2] - 1, atol=1e-6)  # t = height
    np.testing.assert_allclose(st[:, :, 0], 8 - wall[tri][:, :, 0], atol=1e-6)  # seen from +y, s runs to -x
    floor = wall[:, [0, 2, 1]]  # y and z swapped: z = 1
    st = uv.parameterize(floor, tri[:, ::-1])
    np.testing.assert_allclose(st[:, :, 0], floor[tri[:, ::-1]][:, :, 0] - 5, atol=1e-6)  # s = x
    y_up = floor  # with up = +y, the plane z = 1 is a wall
    st = uv.parameterize(y_up, tri[:, ::-1], up=(0, 1, 0))
    np.testing.assert_allclose(st[:, :, 1], y_up[tri[:, ::-1]][:, :, 1] - 1, atol=1e-6)


def test_a_cylinder_patch_unrolls_isometrically():
    # 60 degrees of a radius-2 cylinder: developable, so the map must keep every length.
    points, tri = grid(24, 6)
    angle = points[:, 0] * np.pi / 3
    points = np.stack([2 * np.cos(angle), 2 * np.sin(angle), 1.5 * points[:, 1]], 1)
    assert_isometric(points, tri, uv.charts(points, tri))


def test_a_fine_open_tube_that_xatlas_calls_planar_still_unrolls_isometrically():
    # Adjacent faces of a 500-segment tube differ by 0.7 degrees: xatlas chains them into one
    # 'planar' chart and projects it flat (folding it); the float64 LSCM unrolls it exactly.
    points, tri = tube(500, 4, 0.2, closed=False)
    assert_isometric(points, tri, uv.charts(points, tri))


def test_a_closed_fine_tube_falls_back_to_charts_split_by_normal():
    points, tri = tube(500, 4, 0.2, closed=True)  # xatlas: one 'planar' annulus, which LSCM folds
    result = uv.charts(points, tri)
    assert result.count > 6
    assert_isometric(points, tri, result)  # the side's pieces and the caps are developable


def test_a_sphere_has_scene_unit_charts_little_stretch_and_is_deterministic():
    points, tri = uv_sphere(48, 33)  # 3072 triangles
    result = uv.charts(points, tri)
    assert np.isfinite(result.st).all() and np.all(result.chart >= 0)
    np.testing.assert_allclose(uv.chart_area_ratios(points, tri, result.st, result.chart), 1, rtol=1e-4)
    sigma = uv.stretch(points, tri, result.st)
    assert np.all(sigma[:, 1] > 0)  # no fold-overs, no mirrored triangles
    area_ratio = sigma[:, 0] * sigma[:, 1]
    # measured: area ratio 0.975 .. 1.022 (MAX_AREA_DISTORTION: 1.1), mean |log| 0.0074;
    # anisotropy (sigma1 / sigma2) mean 1.004, max 1.012; 86 charts.
    assert area_ratio.min() > 1 / uv.MAX_AREA_DISTORTION and area_ratio.max() < uv.MAX_AREA_DISTORTION
    assert np.mean(np.abs(np.log(area_ratio))) < 0.01
    assert np.mean(sigma[:, 0] / sigma[:, 1]) < 1.01
    again = uv.parameterize(points, tri)
    assert hashlib.sha256(again.tobytes()).digest() == hashlib.sha256(result.st.tobytes()).digest()


def test_charts_start_near_zero_and_keep_the_winding():
    points, tri = uv_sphere(24, 13)
    result = uv.charts(points, tri)
    lo = np.full((result.count, 2), np.inf)
    np.minimum.at(lo, np.repeat(result.chart, 3), result.st.reshape(-1, 2))
    assert np.all(lo == 0)
    assert np.all(uv.st_areas(result.st) > 0)


def test_degenerate_triangles_do_not_crash_and_get_zeros():
    points, tri = grid(4, 4)
    points = np.concatenate([points, [[0.5, 0.5, 0], [2, 2, 0]]])
    extra = np.array([[0, 1, 2], [3, 3, 4], [len(points) - 2, len(points) - 2, len(points) - 1]])  # collinear, repeated
    tri = np.concatenate([tri, extra])
    result = uv.charts(points, tri)
    assert np.isfinite(result.st).all()
    assert np.all(result.chart[-3:] == -1) and np.all(result.chart[:-3] >= 0)
    assert np.all(result.st[-3:] == 0)
    assert_isometric(points, tri[:-3], uv.Charts(result.st[:-3], result.chart[:-3]))
    all_flat = uv.charts(np.zeros((3, 3)), np.array([[0, 1, 2]]))  # nothing but a point
    assert np.all(all_flat.st == 0) and all_flat.count == 0


def test_polygon_corners_agree_so_that_st_can_be_face_varying():
    # Quads (two fan triangles each) on a sphere, paired across the meridians so that xatlas's
    # charts (which follow the rings and meridians) cut through many of them, and one quad whose
    # first fan triangle is degenerate (three collinear corners).
    points, tri = uv_sphere(32, 17)
    # uv_sphere lists each ring as two blocks of 32: (a, b, b1) of cell j, then (a, b1, a1) of
    # cell j; polygon j pairs the second triangle of cell j - 1 with the first of cell j.
    i = np.arange(len(tri) - 64)
    cell = i % 32
    faces = np.arange(len(tri))
    faces[32:-32] = 10_000 + i // 64 * 32 + np.where(i % 64 >= 32, (cell + 1) % 32, cell)
    xatlas_chart = uv.charts(points, tri).chart
    split = [len(set(xatlas_chart[faces == f])) > 1 for f in np.unique(faces[32:-32])]
    assert sum(split) > 50  # measured: 134 of 480
    flat = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0.0]]) + [0, 0, 5]
    points = np.concatenate([points, flat])
    k = len(points) - 4
    tri = np.concatenate([tri, [[k, k + 1, k + 2], [k, k + 2, k + 3]]])
    faces = np.concatenate([faces, [-1, -1]])
    result = uv.charts(points, tri, faces)
    key = faces[:, None] * len(points) + tri
    order = np.argsort(key.reshape(-1), kind="stable")
    st = result.st.reshape(-1, 2)[order]
    same = key.reshape(-1)[order][1:] == key.reshape(-1)[order][:-1]
    assert np.array_equal(st[1:][same], st[:-1][same])
    assert np.all(uv.st_areas(result.st[:-2]) > 0)
    np.testing.assert_allclose(np.abs(uv.st_areas(result.st[-1:])), 1.0, rtol=1e-5)  # the live half
    # The degenerate triangle's lonely corner (the middle one) takes a neighbouring corner's st.
    assert np.array_equal(result.st[-2, 1], result.st[-2, 0])
    assert result.chart[-2] == -1 and result.chart[-1] >= 0


def test_stretch_and_areas_known_answers():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    tri = np.array([[0, 1, 2]])
    np.testing.assert_allclose(uv.stretch(points, tri, 2 * points[None, :, :2]), [[2, 2]])
    np.testing.assert_allclose(uv.stretch(points, tri, points[None, :, :2] * [3, 1]), [[3, 1]])
    mirrored = uv.stretch(points, tri, points[None, :, :2] * [-1, 1])
    np.testing.assert_allclose(mirrored, [[1, -1]])
    assert uv.st_areas(points[None, :, :2])[0] == 0.5
    assert uv.triangle_areas(points * 2, tri)[0] == 2.0


def test_fan_triangulation_matches_a_plain_loop():
    counts = [3, 4, 5, 4]
    holes = [2]
    for flip in (False, True):
        corner, face = uv.fan_triangulate(counts, holes, flip)
        expected, expected_face, start = [], [], 0
        for f, c in enumerate(counts):
            if f not in holes:
                for k in range(1, c - 1):
                    expected.append([start, start + k + 1, start + k] if flip else [start, start + k, start + k + 1])
                    expected_face.append(f)
            start += c
        assert corner.tolist() == expected and face.tolist() == expected_face


def test_bad_points_and_indices_are_input_errors():
    tri = np.array([[0, 1, 2]])
    with pytest.raises(InputError, match="NaN"):
        uv.parameterize(np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]]), tri)
    with pytest.raises(InputError, match="out of range"):
        uv.parameterize(np.eye(3), np.array([[0, 1, 3]]))
    with pytest.raises(InputError, match=r"\(V, 3\)"):
        uv.parameterize(np.zeros((3, 2)), tri)
    assert uv.parameterize(np.zeros((0, 3)), np.zeros((0, 3), int)).shape == (0, 3, 2)


# -- the USD layer -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def btf_bake(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("uv_bake")
    write_tile_stage(root / "tile.usda", TileSpec([grid_mesh("Ramp", 2, 2, height=lambda x, y: 0.1 * x)], name="Ramp"))
    usdbtf.bake(str(root / "tile.usda"), root / "tiny_btf.usda", TINY)
    return root / "tiny_btf.usda"


def _mesh(stage, path, points, counts, indices, **attrs) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    mesh.CreateFaceVertexCountsAttr(list(map(int, counts)))
    mesh.CreateFaceVertexIndicesAttr(list(map(int, indices)))
    for name, value in attrs.items():
        getattr(mesh, f"Create{name}Attr")(value)
    return mesh


def _box(stage, path, n=2) -> UsdGeom.Mesh:
    """A unit cube of 6 n x n quads (shared points welded), outward winding."""
    points, counts, indices, index = [], [], [], {}
    for axis in range(3):
        for sign in (-1, 1):
            u_axis, v_axis = (axis + 1) % 3, (axis + 2) % 3
            if sign < 0:
                u_axis, v_axis = v_axis, u_axis
            quad = []
            for i in range(n + 1):
                row = []
                for j in range(n + 1):
                    p = [0.0, 0.0, 0.0]
                    p[axis] = sign * 0.5
                    p[u_axis], p[v_axis] = i / n - 0.5, j / n - 0.5
                    key = tuple(np.round(p, 9))
                    if key not in index:
                        index[key] = len(points)
                        points.append(p)
                    row.append(index[key])
                quad.append(row)
            for i in range(n):
                for j in range(n):
                    counts.append(4)
                    indices += [quad[i][j], quad[i + 1][j], quad[i + 1][j + 1], quad[i][j + 1]]
    return _mesh(stage, path, points, counts, indices)


def _bind(prim, material) -> None:
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def build_scene(path: Path, btf_bake: Path, nan: bool = False) -> None:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetTimeCodesPerSecond(30)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    world.AddTranslateOp().Set(Gf.Vec3d(10, 0, 0))
    world.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))  # st must follow world lengths, not local ones
    UsdGeom.Scope.Define(stage, "/World/Looks")
    brick = UsdShade.Material.Define(stage, "/World/Looks/Brick")
    brick.GetPrim().GetReferences().AddReference(f"./{btf_bake.name}", "/Ramp_BTF")
    plain = UsdShade.Material.Define(stage, "/World/Looks/Plain")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/Plain/Surface")
    surface.SetShaderId("UsdPreviewSurface")
    plain.CreateSurfaceOutput().ConnectToSource(surface.CreateOutput("surface", Sdf.ValueTypeNames.Token))

    box = _box(stage, "/World/Box")
    _bind(box.GetPrim(), brick)
    if nan:
        box.GetPointsAttr().Set(Vt.Vec3fArray([(np.nan, 0, 0)] * len(box.GetPointsAttr().Get())))
    _bind(_box(stage, "/World/Plain").GetPrim(), plain)  # no BTF: left alone
    textured = _box(stage, "/World/Textured")
    _bind(textured.GetPrim(), brick)  # has st: left alone
    n_fv = len(textured.GetFaceVertexIndicesAttr().Get())
    UsdGeom.PrimvarsAPI(textured).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
    ).Set([(0.5, 0.5)] * n_fv)
    # Left-handed, a pentagon, a hole, and BTF on a GeomSubset only.
    mixed = _mesh(
        stage,
        "/World/Mixed",
        [[0, 0, 0], [1, 0, 0], [2, 0.5, 0], [1.5, 1.5, 0.2], [0, 1, 0], [0, 2, 0], [1, 2, 0.3]],
        [5, 3, 4],
        [0, 1, 2, 3, 4, 4, 3, 6, 4, 6, 5, 4],
        Orientation=UsdGeom.Tokens.leftHanded,
        HoleIndices=[2],
    )
    subset = UsdShade.MaterialBindingAPI.Apply(mixed.GetPrim()).CreateMaterialBindSubset("Bricks", Vt.IntArray([1]))
    _bind(subset.GetPrim(), brick)
    # An instance: its mesh cannot be overridden from outside.
    protos = stage.CreateClassPrim("/Protos")
    asset = UsdGeom.Xform.Define(stage, "/Protos/Asset")
    _bind(_box(stage, "/Protos/Asset/Rock").GetPrim(), brick)
    inst = stage.DefinePrim("/World/Rock", "Xform")
    inst.GetReferences().AddInternalReference(asset.GetPath())
    inst.SetInstanceable(True)
    assert protos
    # A PointInstancer: st goes on the prototype mesh.
    scatter = UsdGeom.PointInstancer.Define(stage, "/World/Scatter")
    pebble = _box(stage, "/World/Scatter/Protos/Pebble")
    _bind(pebble.GetPrim(), brick)
    scatter.CreatePrototypesRel().SetTargets([pebble.GetPath()])
    scatter.CreateProtoIndicesAttr([0, 0])
    scatter.CreatePositionsAttr([(0, 3, 0), (0, 6, 0)])
    stage.GetRootLayer().Save()


@pytest.fixture()
def scene(tmp_path, btf_bake) -> Path:
    # The bake beside the scene, which references it by a relative path.
    shutil.copy(btf_bake, tmp_path / btf_bake.name)
    shutil.copytree(btf_bake.with_suffix(".btf"), tmp_path / btf_bake.with_suffix(".btf").name)
    path = tmp_path / "scene.usda"
    build_scene(path, btf_bake)
    return path


def read_back_st(stage: Usd.Stage, path: str, time=Usd.TimeCode.Default()) -> tuple[np.ndarray, ...]:
    """(world points, triangles, faces, st per triangle corner) of a mesh, by a plain loop over
    its polygons (independent of usdbtf's own triangulation)."""
    prim = stage.GetPrimAtPath(path)
    mesh = UsdGeom.Mesh(prim)
    if "Scatter" in path:  # a prototype: the instancer's space (the prototype has no transform)
        prim_for_space = stage.GetPrimAtPath("/World/Scatter")
    else:
        prim_for_space = prim
    world = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(prim_for_space)).reshape(4, 4)
    points = np.asarray(mesh.GetPointsAttr().Get(time), np.float64) @ world[:3, :3] + world[3, :3]
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert pv.GetInterpolation() == UsdGeom.Tokens.faceVarying and pv.IsIndexed()
    assert pv.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
    fv_st = np.asarray(pv.ComputeFlattened(), np.float32)
    counts, indices = mesh.GetFaceVertexCountsAttr().Get(), mesh.GetFaceVertexIndicesAttr().Get()
    holes = set(mesh.GetHoleIndicesAttr().Get() or [])
    flip = (mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded) != (np.linalg.det(world[:3, :3]) < 0)
    tris, faces, st, start = [], [], [], 0
    for f, c in enumerate(counts):
        if f not in holes:
            for k in range(1, c - 1):
                fv = [start, start + k + 1, start + k] if flip else [start, start + k, start + k + 1]
                tris.append([indices[i] for i in fv])
                faces.append(f)
                st.append(fv_st[fv])
        start += c
    return points, np.array(tris), np.array(faces), np.array(st, np.float32)


def test_write_uv_layer_gives_btf_meshes_scene_unit_st_over_the_untouched_scene(scene, caplog, capsys):
    before = scene.read_bytes()
    out = scene.parent / "scene_st.usda"
    with caplog.at_level(logging.WARNING, logger="usdbtf"):
        done = write_uv_layer(str(scene), str(out))
    assert done == ["/World/Box", "/World/Mixed", "/World/Scatter/Protos/Pebble"]
    assert scene.read_bytes() == before
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "/World/Rock/Rock: inside an instance" in warnings[0]

    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["./scene.usda"]
    assert set(p.pathString for p in _specs_with_st(layer)) == set(done)
    assert all(layer.GetPrimAtPath(p).specifier == Sdf.SpecifierOver for p in done)
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert stage.GetTimeCodesPerSecond() == 30 and stage.GetDefaultPrim().GetPath() == "/World"
    for path in done:
        points, tri, faces, st = read_back_st(stage, path)
        assert np.array_equal(st, uv.parameterize(points, tri, faces)), path  # the scene is Z-up
        result = uv.charts(points, tri, faces)
        np.testing.assert_allclose(uv.chart_area_ratios(points, tri, result.st, result.chart), 1, rtol=1e-4)
    # The box is scaled by 2: each face of its (world) 2 x 2 x 2 cube unrolls to 4 st units squared.
    points, tri, faces, st = read_back_st(stage, "/World/Box")
    np.testing.assert_allclose(np.abs(uv.st_areas(st)).sum(), 24, rtol=1e-5)
    np.testing.assert_allclose(edge_lengths(st), edge_lengths(points[tri]), rtol=ISOMETRY_RTOL)
    side = np.abs(uv.st_areas(st)) > 0  # on the box's sides, t rises with z exactly
    normal = np.cross(points[tri[:, 1]] - points[tri[:, 0]], points[tri[:, 2]] - points[tri[:, 0]])
    side &= np.abs(normal[:, 2]) < 1e-9
    z, t = points[tri][side][:, :, 2], st[side][:, :, 1].astype(np.float64)
    np.testing.assert_allclose(t - t.min(axis=1, keepdims=True), z - z.min(axis=1, keepdims=True), atol=1e-6)
    for path in ("/World/Plain", "/World/Textured"):
        assert not layer.GetPrimAtPath(path)
    assert np.all(np.asarray(UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Textured")).GetPrimvar("st").Get()) == 0.5)

    assert [f.line() for f in validate(str(out)) if f.severity == "Error"] == []
    assert cli_main(["validate", str(out)]) == 0
    assert capsys.readouterr().out.strip().endswith("Success!")


def _specs_with_st(layer: Sdf.Layer) -> list[Sdf.Path]:
    found = []
    layer.Traverse(
        "/", lambda p: found.append(p.GetPrimPath()) if p.IsPropertyPath() and p.name == "primvars:st" else None
    )
    return found


def test_btf_material_of_follows_all_purpose_and_subset_bindings(scene):
    stage = Usd.Stage.Open(str(scene))
    brick = "/World/Looks/Brick"
    assert btf_material_of(stage.GetPrimAtPath("/World/Box")).GetPath() == brick
    assert btf_material_of(stage.GetPrimAtPath("/World/Mixed"), 0.0).GetPath() == brick
    assert btf_material_of(stage.GetPrimAtPath("/World/Plain")) is None
    assert btf_material_of(stage.GetPrimAtPath("/World/Looks")) is None


def test_animated_points_are_read_at_the_first_sample_or_at_the_time_asked(scene):
    stage = Usd.Stage.Open(str(scene))
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Box")).GetPointsAttr()
    cube = np.asarray(points.Get(), np.float32)
    points.Clear()
    points.Set(Vt.Vec3fArray.FromNumpy(cube), 5.0)
    points.Set(Vt.Vec3fArray.FromNumpy(3 * cube), 10.0)  # 3 x larger: 9 x the st area
    stage.GetRootLayer().Save()
    areas = []
    for time in (None, 10.0):
        out = scene.parent / f"st_{time}.usda"
        assert "/World/Box" in write_uv_layer(str(scene), str(out), time=time)
        st = read_back_st(Usd.Stage.Open(str(out)), "/World/Box", 5.0)[3]
        areas.append(np.abs(uv.st_areas(st)).sum())
    np.testing.assert_allclose(areas, [24, 24 * 9], rtol=1e-5)  # world scale 2: 6 faces of 2 x 2


def test_a_scene_without_btf_meshes_gets_a_layer_that_only_sublayers(tmp_path):
    scene = tmp_path / "plain.usda"
    stage = Usd.Stage.CreateNew(str(scene))
    _box(stage, "/Box")
    stage.GetRootLayer().Save()
    out = tmp_path / "sub" / "plain_st.usda"
    out.parent.mkdir()
    assert write_uv_layer(str(scene), str(out)) == []
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["../plain.usda"] and not layer.rootPrims


def test_bad_scenes_are_one_line_input_errors(tmp_path, btf_bake, scene):
    with pytest.raises(InputError, match="no such file"):
        write_uv_layer(str(tmp_path / "missing.usda"), str(tmp_path / "out.usda"))
    junk = tmp_path / "junk.usda"
    junk.write_text("this is not USD\n")
    with pytest.raises(InputError) as err:
        write_uv_layer(str(junk), str(tmp_path / "out.usda"))
    assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="layer of the scene"):
        write_uv_layer(str(scene), str(scene))
    bad = scene.parent / "nan.usda"
    build_scene(bad, btf_bake, nan=True)
    with pytest.raises(InputError, match="/World/Box: points contain NaN"):
        write_uv_layer(str(bad), str(tmp_path / "out.usda"))
    assert not (tmp_path / "out.usda").exists()


def test_a_sheet_and_its_reverse_get_finite_charts_without_numpy_warnings():
    """Found by tests/test_fuzz_commands.py: two faces that cancel (one triangle and the same one
    reversed) have no mean normal; the projection and the distortion check divided by zero."""
    import warnings

    points = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, 0.09375]])
    triangles = np.array([[0, 1, 2], [0, 2, 1]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        st = uv.parameterize(points, triangles, np.array([0, 0]))
    assert st.shape == (2, 3, 2) and np.all(np.isfinite(st))
