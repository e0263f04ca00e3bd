"""Read a USD scene for rendering: meshes with their materials (BTF or UsdPreviewSurface), cameras
and lights, into usdbtf.core.render_scene's plain arrays (world space, stage units).

Meshes are read as the tile reader reads them (any polygon counts, instancing, PointInstancers,
time samples); a material whose `outputs:usdbtf:surface` leads to a BTF shader carries that bake,
in either form (a tile-form layer referenced or sublayered into the scene, or the scene form).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom

from usdbtf.core.render_scene import Camera, MeshPart, RenderScene, SurfaceMaterial
from usdbtf.core.scene import TileScene
from usdbtf.core.uv import parameterize
from usdbtf.errors import InputError
from usdbtf.usd.bake_layer import btf_shader, read_btf_prim
from usdbtf.usd.diagnostics import usd_diagnostics
from usdbtf.usd.geometry import GeometryReader, MeshTriangles, unit_normals
from usdbtf.usd.lights import read_lights
from usdbtf.usd.materials import MaterialReader
from usdbtf.usd.read import read_tile
from usdbtf.usd.stage import choose_time, open_stage
from usdbtf.usd.uv_layer import btf_material_of, triangulate_mesh

log = logging.getLogger("usdbtf")

# Triangles whose area is below this fraction of the scene's squared size are dropped.
ZERO_AREA_FRACTION = 1e-16
# A tile whose footprint or reference height moved by more than this fraction since its bake is
# not the tile its BTF shows.
TILE_MATCH_FRACTION = 1e-5


def read_render_scene(path, time: float | None = None, tiles: bool = False) -> RenderScene:
    """Everything `usdbtf render` needs from the scene at `path` (a file, or an open Usd.Stage), at
    `time` (default: the default time, or the first time sample where an attribute has samples only).
    tiles: also read the meso-geometry tile each BTF was baked from (for the ground truth)."""
    with usd_diagnostics() as usd_warnings:
        if isinstance(path, Usd.Stage):
            stage = path
            path = stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
        else:
            stage = open_stage(str(path))
        warnings: list[str] = []
        at = choose_time(stage.GetPseudoRoot(), time, warnings)
        reader = MaterialReader(at, warnings)
        charted: list[str] = []
        parts = GeometryReader(
            stage,
            stage.GetPseudoRoot(),
            at,
            reader,
            warnings,
            on_mesh=_chart_btf_meshes(_up_vector(stage), at, charted),
        ).parts()
        mpu = UsdGeom.GetStageMetersPerUnit(stage)
        if not np.isfinite(mpu) or mpu <= 0:
            raise InputError(f"{path}: metersPerUnit must be positive, got {mpu}")
        materials = [_surface_material(m, prim, path, mpu, at) for m, prim in zip(reader.materials, reader.prims)]
        if tiles:
            for m, prim in zip(materials, reader.prims):
                if m.btf is not None:
                    m.tile = _baked_tile(prim, m)
        cameras = [_camera(UsdGeom.Camera(p), at) for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
        lights, light_warnings = read_lights(stage, at)
        up = "Y" if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y else "Z"
    meshes = [m for m in (_mesh_part(p) for p in parts) if m is not None]
    if not meshes:
        raise InputError(f"{path}: the scene has no renderable mesh")
    warnings = list(usd_warnings) + warnings + light_warnings
    for w in warnings:
        log.warning(w)
    return RenderScene(
        meshes=meshes,
        materials=materials,
        cameras=cameras,
        lights=lights,
        meters_per_unit=float(mpu),
        up_axis=up,
        source=str(path),
        warnings=warnings,
        charted=charted,
    )


def _up_vector(stage: Usd.Stage) -> tuple[float, float, float]:
    return (0.0, 1.0, 0.0) if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y else (0.0, 0.0, 1.0)


def _chart_btf_meshes(up: tuple[float, float, float], time: Usd.TimeCode, charted: list[str]):
    """A BTF-mapped mesh without st gets xatlas charts in memory: the same st, from the same
    triangles and world points, as `usdbtf uv` writes (so both render the same)."""

    def chart(part: MeshTriangles, mesh: UsdGeom.Mesh, world: np.ndarray) -> None:
        if not part.has_st and btf_material_of(mesh.GetPrim(), time) is not None:
            tm = triangulate_mesh(mesh, time, world)
            part.st = parameterize(tm.points, tm.triangles, tm.face, up).astype(np.float64)
            part.has_st = True
            charted.append(part.source)

    return chart


def _mesh_part(part: MeshTriangles) -> MeshPart | None:
    corners = part.corners
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    extent = float(np.ptp(corners.reshape(-1, 3), axis=0).max()) if len(corners) else 0.0
    keep = area > ZERO_AREA_FRACTION * extent * extent
    if not keep.any():
        return None
    corners = corners[keep]
    return MeshPart(
        name=part.source,
        corners=corners,
        normals=unit_normals(corners, part.normals[keep]).astype(np.float32),
        st=np.asarray(part.st[keep], np.float64) if part.has_st else None,
        color=np.asarray(part.color[keep], np.float32),
        material=part.material[keep].astype(np.int32),
    )


def _surface_material(preview, prim: Usd.Prim | None, path: str, mpu: float, time) -> SurfaceMaterial:
    shader = btf_shader(prim) if prim is not None else None
    if shader is None:
        return SurfaceMaterial(name=preview.name, preview=preview, meters_per_unit=mpu)
    record = read_btf_prim(shader, path)
    repeat = _authored_repeat(prim, time)
    if repeat is None:  # the tile's own size, in scene units
        repeat = (record.tile_size[0] / mpu, record.tile_size[1] / mpu)
    return SurfaceMaterial(name=str(prim.GetPath()), preview=preview, btf=record, repeat=repeat, meters_per_unit=mpu)


def _baked_tile(prim: Usd.Prim, material: SurfaceMaterial) -> TileScene:
    """The tile a BTF material was baked from: the scene form's btf:bake:tile where authored, else
    the bake's btf:source. InputError when it is gone or no longer the tile the BTF was baked from."""
    attr = prim.GetAttribute("btf:bake:tile")
    asset = attr.Get() if attr and attr.HasAuthoredValue() else None
    record = material.btf
    if asset is not None and asset.path:
        path = asset.resolvedPath
        tile_prim = prim.GetAttribute("btf:bake:tilePrim").Get() if prim.HasAttribute("btf:bake:tilePrim") else None
        if not path:
            raise InputError(f"material {prim.GetPath()}: the ground truth needs its tile {asset.path}, not found")
    else:
        path, tile_prim = record.source, record.source_prim or None
        if not path or not Path(path).is_file():
            raise InputError(
                f"material {prim.GetPath()}: the ground truth needs the tile the BTF was baked from, "
                f"{path or '(not recorded)'}, not found"
            )
    tile = read_tile(path, tile_prim or None)
    baked = (*record.tile_origin, *record.tile_size, record.reference_height)
    now = (*tile.origin, *tile.size, tile.z_ref)
    scale = max(max(abs(x) for x in baked), 1e-30)
    if any(abs(a - b) > TILE_MATCH_FRACTION * scale for a, b in zip(baked, now)):
        raise InputError(
            f"material {prim.GetPath()}: tile {path} has changed since it was baked (footprint and "
            f"reference height {' '.join(f'{x:.6g}' for x in now)} m, baked with "
            f"{' '.join(f'{x:.6g}' for x in baked)} m): bake it again"
        )
    return tile


def _authored_repeat(prim: Usd.Prim, time) -> tuple[float, float] | None:
    """btf:bake:tileSize in scene units, None when unset or (0, 0)."""
    attr = prim.GetAttribute("btf:bake:tileSize")
    value = attr.Get(time) if attr and attr.HasAuthoredValue() else None
    if value is None:
        return None
    size = tuple(float(x) for x in value)
    if size == (0.0, 0.0):
        return None
    if len(size) != 2 or not all(np.isfinite(size)) or min(size) <= 0:
        raise InputError(
            f"{prim.GetPath()}.btf:bake:tileSize must be two positive numbers, got {' '.join(f'{x:g}' for x in size)}"
        )
    return size


def _camera(cam: UsdGeom.Camera, time) -> Camera:
    gf = cam.GetCamera(time)
    name = str(cam.GetPath())
    values = {
        "focalLength": gf.focalLength,
        "horizontalAperture": gf.horizontalAperture,
        "verticalAperture": gf.verticalAperture,
    }
    for key, value in values.items():
        if not np.isfinite(value) or value <= 0:
            raise InputError(f"camera {name}: {key} must be positive, got {value:g}")
    to_world = np.array(gf.transform, np.float64).reshape(4, 4)
    if not np.all(np.isfinite(to_world)) or abs(np.linalg.det(to_world[:3, :3])) < 1e-300:
        raise InputError(f"camera {name}: its transform is not invertible")
    clip = gf.clippingRange
    near, far = float(clip.min), float(clip.max)
    if not (np.isfinite(near) and near >= 0 and far > near):
        raise InputError(f"camera {name}: clippingRange must satisfy 0 <= near < far, got {near:g} {far:g}")
    projection = "orthographic" if gf.projection == Gf.Camera.Orthographic else "perspective"
    return Camera(
        name=name,
        projection=projection,
        focal_length=float(gf.focalLength),
        horizontal_aperture=float(gf.horizontalAperture),
        vertical_aperture=float(gf.verticalAperture),
        horizontal_offset=float(gf.horizontalApertureOffset),
        vertical_offset=float(gf.verticalApertureOffset),
        clipping=(near, far),
        to_world=to_world,
    )
