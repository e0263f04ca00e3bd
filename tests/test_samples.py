"""The procedural sample tiles: triangle targets, exact periodicity, reference plane, USD output."""

from __future__ import annotations

import numpy as np
import pytest

from usdbtf.core.tilespec import TileSpec
from usdbtf.tools.samples import (
    SAMPLE_DESCRIPTIONS,
    SAMPLES,
    block,
    braid,
    brick,
    ceiling,
    colored_bumps,
    generate,
    leather,
    plane,
    spheres,
    vgroove,
)

TOLERANCE = 0.25  # the promised accuracy of a triangle target
# Reference-plane height of each sample at its default parameters (block: its height; bumps: the
# tallest bump; spheres: the top of the green spheres, centred at 3 r, r = 6 mm).
Z_REF = {
    "plane": 0.0,
    "vgroove": 0.0,
    "block": 0.25,
    "brick": 0.0,
    "ceiling": 0.0,
    "braid": 0.0,
    "colored_bumps": 0.0015,
    "leather": 0.0,
    "spheres": 3 * 0.006 + 0.006,
}


def _footprint(spec: TileSpec):
    return np.asarray(spec.tile_origin, np.float64), np.asarray(spec.tile_size, np.float64)


def _edges(mesh):
    """(E, 2) vertex index pairs of every polygon edge of `mesh`."""
    counts = np.asarray(mesh.face_counts)
    idx = np.asarray(mesh.face_indices)
    starts = np.repeat(np.cumsum(counts) - counts, counts)
    k = np.arange(len(idx)) - starts
    nxt = starts + (k + 1) % np.repeat(counts, counts)
    return np.stack([idx, idx[nxt]], axis=1)


def _border_edges(spec: TileSpec, axis: int, value: float) -> np.ndarray:
    """Sorted rows (a, b, c, d): edges lying on the plane x_axis = value, as the other two
    coordinates of both endpoints (endpoints ordered), over all meshes."""
    rows = []
    keep = [k for k in range(3) if k != axis]
    for m in spec.meshes:
        e = _edges(m)
        p = np.asarray(m.points)
        on = (p[e[:, 0], axis] == value) & (p[e[:, 1], axis] == value)
        a, b = p[e[on, 0]][:, keep], p[e[on, 1]][:, keep]
        swap = (a[:, 0] > b[:, 0]) | ((a[:, 0] == b[:, 0]) & (a[:, 1] > b[:, 1]))
        a[swap], b[swap] = b[swap].copy(), a[swap].copy()
        rows.append(np.concatenate([a, b], axis=1))
    rows = np.unique(np.concatenate(rows), axis=0)
    return rows


def _border_vertices(spec: TileSpec, axis: int, value: float) -> np.ndarray:
    """Sorted unique rows of the other coordinates (and normals, where authored) of the
    referenced vertices on x_axis = value."""
    rows = []
    keep = [k for k in range(3) if k != axis]
    for m in spec.meshes:
        p = np.asarray(m.points)
        used = np.unique(np.asarray(m.face_indices))
        on = used[p[used, axis] == value]
        cols = [p[on][:, keep]]
        if m.normals is not None:
            cols.append(np.asarray(m.normals)[on])
        rows.append(np.concatenate(cols, axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1])), constant_values=np.nan) for r in rows]
    return np.unique(np.concatenate(rows), axis=0)


def _assert_periodic(spec: TileSpec):
    origin, size = _footprint(spec)
    for axis in (0, 1):
        lo, hi = origin[axis], origin[axis] + size[axis]
        for m in spec.meshes:
            coord = np.asarray(m.points)[np.unique(m.face_indices), axis]
            assert coord.min() >= lo and coord.max() <= hi, f"{m.name} leaves the footprint along axis {axis}"
        e_lo, e_hi = _border_edges(spec, axis, lo), _border_edges(spec, axis, hi)
        assert len(e_lo) > 0
        np.testing.assert_array_equal(e_lo, e_hi, err_msg=f"border edges differ along axis {axis}")
        v_lo, v_hi = _border_vertices(spec, axis, lo), _border_vertices(spec, axis, hi)
        np.testing.assert_array_equal(v_lo, v_hi, err_msg=f"border vertices differ along axis {axis}")


CASES = {
    "plane": lambda t: plane(triangles=t),
    "vgroove": lambda t: vgroove(triangles=t),
    "block": lambda t: block(triangles=t),
    "brick": lambda t: brick(triangles=t, seed=3),
    "ceiling": lambda t: ceiling(triangles=t),
    "braid": lambda t: braid(triangles=t),
    "colored_bumps": lambda t: colored_bumps(triangles=t, seed=3),
    "leather": lambda t: leather(triangles=t, seed=3),
    "spheres": lambda t: spheres(triangles=t),
}


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("target", [1000, 2000, 50000])
def test_triangle_target(name, target):
    spec = CASES[name](target)
    assert abs(spec.triangle_count - target) <= TOLERANCE * target, spec.triangle_count


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("target", [None, 2000, 20000])
def test_periodic_and_below_reference(name, target):
    spec = CASES[name](target)  # None: the coarsest mesh (brick and the paper's tiles: their default target)
    _assert_periodic(spec)
    z_max = max(float(np.asarray(m.points)[:, 2].max()) for m in spec.meshes)
    assert z_max == Z_REF[name]
    assert spec.reference_height is None  # so the reference plane is the highest point: nothing above it
    for m in spec.meshes:
        assert np.all(np.isfinite(m.points))
        assert int(np.asarray(m.face_indices).max()) < len(m.points)
        if m.normals is not None:
            np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-6)


def test_minimal_meshes():
    assert plane().triangle_count == 2
    assert vgroove().triangle_count == 4
    assert block().triangle_count == 26


def test_vgroove_geometry():
    for angle in (60.0, 90.0, 120.0):
        spec = vgroove(angle, triangles=1000)
        p = spec.meshes[0].points
        depth = 0.5 / np.tan(np.radians(angle) / 2)
        assert np.isclose(p[:, 2].min(), -depth)
        # Every vertex on one of the two facets z = depth (|2x - 1| - 1).
        np.testing.assert_allclose(p[:, 2], depth * (np.abs(2 * p[:, 0] - 1) - 1), atol=1e-12)
    assert spec.tile_size == (1.0, 1.0) and spec.tile_origin == (0.0, 0.0)


def test_brick_is_seeded_and_faces_face_up():
    a, b, c = brick(triangles=3000, seed=1), brick(triangles=3000, seed=1), brick(triangles=3000, seed=2)
    np.testing.assert_array_equal(a.meshes[0].points, b.meshes[0].points)
    assert not np.array_equal(a.meshes[0].points, c.meshes[0].points)
    assert [m.name for m in a.materials] == ["Brick", "Mortar"]
    assert {m.material for m in a.meshes} == {"Brick", "Mortar"}
    # Mortar is recessed below every brick face, and all height-field triangles face +Z.
    bricks, mortar = a.meshes
    assert mortar.points[:, 2].max() < -0.004
    tri = mortar.face_indices.reshape(-1, 3)
    p = mortar.points[tri]
    assert np.all(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] > 0)


def test_generate_and_registry():
    assert set(SAMPLES) == {
        "plane",
        "vgroove",
        "block",
        "brick",
        "ceiling",
        "braid",
        "colored_bumps",
        "leather",
        "spheres",
    }
    assert list(SAMPLE_DESCRIPTIONS) == list(SAMPLES)
    assert all(text and "\n" not in text for text in SAMPLE_DESCRIPTIONS.values())
    assert generate("plane").triangle_count == 2
    spec = generate("brick", triangles=2000, seed=5)
    np.testing.assert_array_equal(spec.meshes[0].points, brick(triangles=2000, seed=5).meshes[0].points)
    with pytest.raises(ValueError):
        generate("teapot")
    with pytest.raises(ValueError):
        plane(triangles=0)
    with pytest.raises(ValueError):
        brick(rows=3)


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_stage_round_trip(name, tmp_path):
    from pxr import Usd, UsdGeom

    from usdbtf.usd.read import read_tile
    from usdbtf.usd.tile_writer import write_tile_stage

    spec = generate(name, triangles=None if name in ("plane", "vgroove", "block") else 2000)
    path = write_tile_stage(tmp_path / f"{name}.usda", spec)
    stage = Usd.Stage.Open(str(path))
    root = stage.GetDefaultPrim()
    assert root and root.GetName() == spec.name
    assert np.allclose(root.GetAttribute("usdbtf:tileSize").Get(), spec.tile_size)
    meshes = [p for p in Usd.PrimRange(root) if p.IsA(UsdGeom.Mesh)]
    assert len(meshes) == len(spec.meshes)

    scene = read_tile(str(path))
    assert scene.triangle_count == spec.triangle_count
    np.testing.assert_allclose(scene.size, spec.tile_size, rtol=1e-6)
    np.testing.assert_allclose(scene.origin, spec.tile_origin, atol=1e-9)
    assert scene.z_ref == pytest.approx(Z_REF[name], abs=1e-6)
    assert not scene.warnings


# -- the paper's meso-geometries -----------------------------------------------------------------

PAPER_SAMPLES = ("ceiling", "braid", "colored_bumps", "leather", "spheres")


def _triangles(mesh) -> np.ndarray:
    """(T, 3, 3) corners of `mesh`, every polygon fanned from its first vertex."""
    counts = np.asarray(mesh.face_counts)
    idx = np.asarray(mesh.face_indices)
    starts = np.cumsum(counts) - counts
    tris = []
    for c in np.unique(counts):
        s = starts[counts == c]
        tris += [np.stack([idx[s], idx[s + k], idx[s + k + 1]], axis=1) for k in range(1, c - 1)]
    return np.asarray(mesh.points)[np.concatenate(tris)]


def _open_edges(spec: TileSpec, meshes=None) -> np.ndarray:
    """(E, 2, 3) edges used by one polygon only, after merging vertices at equal positions."""
    meshes = spec.meshes if meshes is None else meshes
    ends = np.concatenate([np.asarray(m.points)[_edges(m)] for m in meshes])  # (E, 2, 3)
    _, inverse = np.unique(ends.reshape(-1, 3), axis=0, return_inverse=True)
    pairs = np.sort(inverse.reshape(-1, 2), axis=1)
    keys, counts = np.unique(pairs, axis=0, return_counts=True)
    assert counts.max() <= 2, "an edge is shared by more than two polygons"
    once = {tuple(k) for k in keys[counts == 1]}
    return ends[[tuple(p) in once for p in pairs]]


def _assert_closed_but_border(spec: TileSpec, meshes=None):
    """The surface is closed except on the tile's border planes (where the next tile goes on)."""
    origin, size = _footprint(spec)
    edges = _open_edges(spec, meshes)
    on_border = np.zeros(len(edges), bool)
    for axis in (0, 1):
        for value in (origin[axis], origin[axis] + size[axis]):
            on_border |= np.all(edges[:, :, axis] == value, axis=1)
    assert on_border.all(), f"{int((~on_border).sum())} open edges inside the tile"


@pytest.mark.parametrize("name", PAPER_SAMPLES)
def test_paper_samples_face_their_normals_and_materials(name):
    spec = CASES[name](3000)
    names = {m.name for m in spec.materials}
    assert names, "UsdPreviewSurface materials expected"
    for m in spec.meshes:
        assert m.material in names and m.normals is not None
        counts = np.asarray(m.face_counts)
        f = np.asarray(m.face_indices).reshape(-1, counts[0])  # one arity per mesh
        assert np.all(counts == counts[0])
        fans = np.concatenate([f[:, [0, k, k + 1]] for k in range(1, counts[0] - 1)])
        tri = np.asarray(m.points)[fans]
        geometric = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        assert np.all(np.linalg.norm(geometric, axis=1) > 0), f"{m.name}: degenerate triangles"
        # Authored normals agree with the winding (each triangle's corner normals, summed).
        assert np.all(np.sum(geometric * np.asarray(m.normals)[fans].sum(axis=1), axis=1) > 0), m.name
    origin, size = _footprint(spec)
    assert np.all(size > 0) and np.all(origin == 0)


@pytest.mark.parametrize("name", ["ceiling", "braid", "leather"])
def test_paper_samples_closed_inside_the_tile(name):
    _assert_closed_but_border(CASES[name](3000))


def test_ceiling_profile():
    spec = ceiling(triangles=5000, depth=0.07)
    p = spec.meshes[0].points
    assert p[:, 2].min() == pytest.approx(-0.07) and p[:, 2].max() == 0.0
    n = spec.meshes[0].normals
    # Stepped mouldings: vertical walls (horizontal normals), flats, and bevels in between.
    assert np.sum(np.abs(n[:, 2]) < 1e-9) > 0 and np.sum(n[:, 2] == 1.0) > 0
    assert np.sum((np.abs(n[:, 2]) > 0.1) & (np.abs(n[:, 2]) < 0.99)) > 0
    assert len(np.unique(np.round(p[:, 2], 9))) >= 6  # several levels: beam, steps, floor, panel
    # Four-fold symmetric about the coffer's centre.
    q = np.unique(np.round(p, 12), axis=0)
    r = np.unique(np.round(np.stack([0.5 - p[:, 1] + 0.0, p[:, 0], p[:, 2]], axis=1), 12), axis=0)
    np.testing.assert_allclose(q, r, atol=1e-9)
    with pytest.raises(ValueError):
        ceiling(size=0.2, beam_width=0.1)  # no room for the mouldings


def test_braid_weave_and_gaps():
    spec = braid(triangles=4000, strands=2, pitch=0.01)
    assert spec.tile_size == (0.02, 0.02) and spec.tile_origin == (0.0, 0.0)
    assert [m.name for m in spec.meshes] == ["Warp", "Weft"]
    assert not any("ground" in m.name.lower() for m in spec.meshes)
    # The holes between strands: no triangle covers points near the gap centres (multiples of the
    # pitch) in projection, so a vertical ray passes there; the crossings are covered by both strands.
    for gap in [(0.0003, 0.0002), (0.0101, 0.0098), (0.0099, 0.0197), (0.0197, 0.0102)]:
        assert _vertical_crossings(spec, *gap) == 0, gap
    assert _vertical_crossings(spec, 0.0051, 0.0052) == 4
    # Over and under: at a crossing the warp is above the weft, at the next one below it.
    warp, weft = spec.meshes
    for x, y, warp_on_top in [(0.005, 0.005, True), (0.015, 0.005, False), (0.005, 0.015, False)]:
        near_w = (np.abs(warp.points[:, 0] - x) < 1e-3) & (np.abs(warp.points[:, 1] - y) < 1e-3)
        near_f = (np.abs(weft.points[:, 0] - x) < 1e-3) & (np.abs(weft.points[:, 1] - y) < 1e-3)
        assert (warp.points[near_w, 2].mean() > weft.points[near_f, 2].mean()) == warp_on_top
    # Each strand is a closed tube that wraps across the border.
    _assert_closed_but_border(spec)
    with pytest.raises(ValueError):
        braid(strands=3)
    with pytest.raises(ValueError):
        braid(amplitude=0.02)  # strands would pass through each other


def test_colored_bumps_colours_and_seed():
    a, b, c = (
        colored_bumps(triangles=3000, seed=1),
        colored_bumps(triangles=3000, seed=1),
        colored_bumps(triangles=3000, seed=2),
    )
    for m, n in zip(a.meshes, b.meshes):
        np.testing.assert_array_equal(m.points, n.points)
    assert not np.array_equal(a.meshes[1].points, c.meshes[1].points)
    colours = {m.name: m.diffuse for m in a.materials}
    assert len(colours) == 5 and len(set(colours.values())) == 5  # ground + 4 distinct bump colours
    ground = a.meshes[0]
    assert ground.name == "Ground" and np.all(ground.points[:, 2] == 0.0)
    for m in a.meshes[1:]:
        assert m.material != "Ground" and m.points[:, 2].min() == 0.0 and m.points[:, 2].max() > 0.0
    # The bumps stay inside the tile, so the ground alone carries the border.
    for m in a.meshes[1:]:
        assert m.points[:, :2].min() > 0.0 and m.points[:, :2].max() < a.tile_size[0]


def test_leather_grain_and_texture():
    spec = leather(triangles=20000, seed=4)
    (mesh,), (mat,) = spec.meshes, spec.materials
    assert mat.diffuse_texture in spec.textures and mat.roughness == pytest.approx(0.5)
    assert max(mat.specular) > 0
    tex = spec.textures[mat.diffuse_texture]
    assert tex.shape == (64, 64, 3) and np.all(np.isfinite(tex)) and tex.min() > 0
    assert tex[..., 0].mean() > tex[..., 1].mean() > tex[..., 2].mean()  # brown
    assert tex.std() > 0.01  # colour variation
    assert mesh.st is not None and mesh.st.min() == 0.0 and mesh.st.max() == 1.0
    # The texture is registered with the grain (row 0 is v = 1): darker in the creases.
    from usdbtf.core.materials import TextureInput

    red = TextureInput(image=tex, channels=(0,)).sample(mesh.st)[:, 0]
    assert np.corrcoef(red, mesh.points[:, 2])[0, 1] > 0.4
    # Pebbled grain: the relief is a few tenths of a millimetre, with many local maxima.
    n = int(round(np.sqrt(len(mesh.points))))
    z = mesh.points[:, 2].reshape(n, n)[:-1, :-1]
    assert 0.0001 < -z.min() < 0.001
    peaks = np.ones_like(z, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                peaks &= z > np.roll(np.roll(z, dy, 0), dx, 1)
    assert peaks.sum() > 50
    other = leather(triangles=20000, seed=5)
    assert not np.array_equal(other.meshes[0].points, mesh.points)


def test_spheres_heights_materials_and_variant():
    r = 0.006
    spec = spheres(triangles=4000, radius=r)
    meshes = {m.name: m for m in spec.meshes}
    for name, height in (("RedSpheres", 2 * r), ("GreenSpheres", 3 * r)):
        p = meshes[name].points
        np.testing.assert_allclose(np.linalg.norm(meshes[name].normals, axis=1), 1.0)
        # Two spheres per colour: split them by their centre and check each centre's height.
        for group in (p[:, 0] < 0.02, p[:, 0] >= 0.02):
            centre = 0.5 * (p[group].min(axis=0) + p[group].max(axis=0))
            assert centre[2] == pytest.approx(height)
            np.testing.assert_allclose(np.linalg.norm(p[group] - centre, axis=1), r, rtol=1e-12)
    assert np.all(meshes["Ground"].points[:, 2] == 0.0)
    for heavy, (kd, ks) in ((False, (0.7, 0.3)), (True, (0.3, 0.7))):
        mats = spheres(triangles=2000, specular_heavy=heavy).materials
        for m in mats:
            assert m.use_specular_workflow and m.specular == (ks, ks, ks)
            assert max(m.diffuse) == pytest.approx(kd)


def test_spheres_are_not_a_height_field():
    spec = spheres(triangles=4000)
    # A vertical line just off a sphere's centre meets that sphere twice and the ground once.
    assert _vertical_crossings(spec, 0.01 + 0.0011, 0.01 + 0.0007) == 3
    assert _vertical_crossings(spec, 0.03 - 0.0011, 0.01 + 0.0007) == 3  # a green one
    assert _vertical_crossings(spec, 0.02 + 0.0011, 0.0007) == 1  # between the spheres: the ground


def _vertical_crossings(spec: TileSpec, x: float, y: float) -> int:
    """How many triangles a vertical line through (x, y) crosses (none may pass through an edge)."""
    crossings = 0
    for m in spec.meshes:
        tri = _triangles(m)
        a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]

        def side(p, q):
            return (q[:, 0] - p[:, 0]) * (y - p[:, 1]) - (q[:, 1] - p[:, 1]) * (x - p[:, 0])

        s = np.stack([side(a, b), side(b, c), side(c, a)], axis=1)
        on_edge = np.any(s == 0, axis=1) & (np.all(s >= 0, axis=1) | np.all(s <= 0, axis=1))
        assert not on_edge.any(), "the line passes through an edge: move it"
        crossings += int(np.sum(np.all(s > 0, axis=1) | np.all(s < 0, axis=1)))
    return crossings
