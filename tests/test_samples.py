"""The procedural sample tiles: triangle targets, exact periodicity, reference plane, USD output."""

from __future__ import annotations

import numpy as np
import pytest

from usdbtf.samples import SAMPLES, generate
from usdbtf.samples import block, brick, plane, vgroove
from usdbtf.tilespec import TileSpec

TOLERANCE = 0.25  # the promised accuracy of a triangle target
# Reference-plane height of each sample at its default parameters (block: its height).
Z_REF = {"plane": 0.0, "vgroove": 0.0, "block": 0.25, "brick": 0.0}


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
}


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("target", [1000, 2000, 50000])
def test_triangle_target(name, target):
    spec = CASES[name](target)
    assert abs(spec.triangle_count - target) <= TOLERANCE * target, spec.triangle_count


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("target", [None, 2000, 20000])
def test_periodic_and_below_reference(name, target):
    spec = CASES[name](target)  # None: the coarsest mesh (brick: its default target)
    _assert_periodic(spec)
    z_max = max(float(np.asarray(m.points)[:, 2].max()) for m in spec.meshes)
    assert z_max == Z_REF[name]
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
    assert set(SAMPLES) == {"plane", "vgroove", "block", "brick"}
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

    spec = generate(name, triangles=2000 if name == "brick" else None)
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
