"""An array of floating spheres over a ground plane: meso-geometry that is not a height field.

After the paper's Figure 13: red spheres with their centres at twice their radius above the
ground, green ones at three times, on a checkerboard. The tile [0, 2 s)^2 (s = `spacing`) holds
four spheres of radius r: red at (s/2, s/2) and (3s/2, 3s/2), green at (3s/2, s/2) and (s/2, 3s/2),
so a vertical line through a sphere meets it twice before reaching the ground. No sphere reaches
the tile border; the ground is a flat grid at z = 0 whose border nodes repeat exactly.

Materials are UsdPreviewSurface in the specular workflow, diffuse 0.7 and specular 0.3 as in the
paper (`specular_heavy`: 0.3 and 0.7). Spheres are UV spheres with radial normals. The top of the
green spheres (4 r) is the reference plane.
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.tilespec import MaterialSpec, TileSpec
from usdbtf.tools.samples._geometry import (
    MeshBuilder,
    check_target,
    divisions,
    fit_cell_size,
    grid_quads,
    rectilinear_points,
)

# Base colours, scaled by the diffuse coefficient.
RED, GREEN, GROUND = (1.0, 0.06, 0.05), (0.07, 1.0, 0.08), (1.0, 1.0, 1.0)
ROUGHNESS = 0.3
# Sphere centre heights in radii (the paper's values).
RED_HEIGHT, GREEN_HEIGHT = 2.0, 3.0
# Fewest nodes round a sphere's equator and bands from pole to pole.
MIN_LONGITUDES, MIN_BANDS = 8, 4


def spheres(
    triangles: int | None = 20000, *, spacing: float = 0.02, radius: float = 0.006, specular_heavy: bool = False
) -> TileSpec:
    """A periodic tile of red and green spheres floating over a ground (see the module docstring).

    spacing (centre distance of neighbouring spheres) and radius in metres, radius < spacing / 2.
    specular_heavy swaps the coefficients: diffuse 0.3, specular 0.7. About `triangles` triangles.
    """
    target = check_target(triangles) or 20000
    if not (spacing > 0 and 0 < radius < 0.5 * spacing):
        raise ValueError("spacing must be positive and radius in (0, spacing / 2)")
    s, r = float(spacing), float(radius)
    kd, ks = (0.3, 0.7) if specular_heavy else (0.7, 0.3)
    mats = {
        name: MaterialSpec(
            name,
            diffuse=tuple(kd * c for c in base),
            specular=(ks, ks, ks),
            roughness=ROUGHNESS,
            use_specular_workflow=True,
        )
        for name, base in (("Red", RED), ("Green", GREEN), ("Ground", GROUND))
    }
    size = 2.0 * s
    layout = [
        ("Red", (0.5 * s, 0.5 * s, RED_HEIGHT * r)),
        ("Red", (1.5 * s, 1.5 * s, RED_HEIGHT * r)),
        ("Green", (1.5 * s, 0.5 * s, GREEN_HEIGHT * r)),
        ("Green", (0.5 * s, 1.5 * s, GREEN_HEIGHT * r)),
    ]

    def counts(c):
        lon = max(MIN_LONGITUDES, int(round(2 * np.pi * r / c)))
        bands = max(MIN_BANDS, int(round(np.pi * r / c)))
        return lon, bands, divisions(size, c)

    def count(c):
        lon, bands, m = counts(c)
        return len(layout) * 2 * lon * (bands - 1) + 2 * m * m

    area = size * size + len(layout) * 4 * np.pi * r * r
    lon, bands, m = counts(fit_cell_size(count, target, np.sqrt(2.0 * area / target)))

    ground = MeshBuilder()
    xs = size * np.arange(m + 1) / m
    xs[-1] = size
    pts = rectilinear_points(xs, xs)
    ground.add(pts, grid_quads(m, m), np.broadcast_to((0.0, 0.0, 1.0), pts.shape))
    balls = {"Red": MeshBuilder(), "Green": MeshBuilder()}
    for name, centre in layout:
        pts, tris, nrm = _uv_sphere(np.asarray(centre), r, lon, bands)
        balls[name].add(pts, tris, nrm)
    meshes = [
        ground.build("Ground", material="Ground"),
        balls["Red"].build("RedSpheres", material="Red"),
        balls["Green"].build("GreenSpheres", material="Green"),
    ]
    doc = (
        f"Red (centre at {RED_HEIGHT:g} r) and green ({GREEN_HEIGHT:g} r) spheres of radius {r * 1000:g} mm, "
        f"{s * 1000:g} mm apart, over a ground; diffuse {kd:g}, specular {ks:g}."
    )
    return TileSpec(
        meshes,
        materials=[mats["Red"], mats["Green"], mats["Ground"]],
        tile_size=(size, size),
        tile_origin=(0.0, 0.0),
        name="Spheres",
        doc=doc,
    )


def _uv_sphere(centre: np.ndarray, r: float, lon: int, bands: int):
    """Points, outward triangles and radial normals of a UV sphere: two poles and bands - 1 rings
    of `lon` nodes, 2 lon (bands - 1) triangles."""
    theta = np.pi * np.arange(1, bands) / bands  # polar angle of the rings
    phi = 2.0 * np.pi * np.arange(lon) / lon
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (bands - 1, lon))], axis=-1)
    unit = np.concatenate([[[0.0, 0.0, 1.0]], ring.reshape(-1, 3), [[0.0, 0.0, -1.0]]])
    pts = centre + r * unit
    south = len(unit) - 1
    k = np.arange(lon)
    k1 = (k + 1) % lon
    faces = [np.stack([np.zeros(lon, int), 1 + k, 1 + k1], axis=1)]  # north cap
    for j in range(bands - 2):
        a, b = 1 + j * lon, 1 + (j + 1) * lon
        faces += [np.stack([a + k, b + k, b + k1], axis=1), np.stack([a + k, b + k1, a + k1], axis=1)]
    last = 1 + (bands - 2) * lon
    faces.append(np.stack([last + k, np.full(lon, south), last + k1], axis=1))  # south cap
    return pts, np.concatenate(faces), unit
