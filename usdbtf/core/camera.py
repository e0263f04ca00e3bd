"""Camera rays of a UsdGeom.Camera (perspective or orthographic), and a camera that frames a scene
that has none.

USD's camera looks down its local -Z with +Y up; apertures and their offsets are in tenths of a
scene unit (they give the orthographic view's size; only their ratio to the focal length matters
in perspective). An image whose aspect differs from the apertures' keeps the horizontal aperture
and fits the vertical one to the image.
"""

from __future__ import annotations

import numpy as np

from usdbtf.core.render_scene import Camera

# USD's camera unit: apertures, offsets and focal length are in tenths of a scene unit.
APERTURE_UNIT = 0.1
# The framing camera: a 50 mm lens on a 36 mm wide film (about 40 degrees across).
FRAMING_FOCAL_LENGTH = 50.0
FRAMING_APERTURE = 36.0
# ... looking at the scene's centre from above and in front (Z-up components), from far enough
# that the bounding sphere fits the narrower field of view with this margin.
FRAMING_VIEW = np.array([0.45, -1.0, 0.75])
FRAMING_MARGIN = 1.1


def image_size(camera: Camera | None, resolution: tuple[int, int] | None, default: int = 512) -> tuple[int, int]:
    """(width, height): the one asked for, else `default` wide at the camera's aspect."""
    if resolution is not None:
        return resolution
    if camera is None:
        return default, default
    return default, max(1, int(round(default / camera.aspect)))


def generate_rays(camera: Camera, width: int, height: int, px: np.ndarray, py: np.ndarray):
    """World rays through image positions (px, py) (N,), in pixels from the top-left corner.

    Returns (origins (N, 3), directions (N, 3) unit, t_max (N,)) with the origins moved to the near
    clipping plane and t_max at the far one.
    """
    sx = 2.0 * px / width - 1.0
    sy = 1.0 - 2.0 * py / height
    h_ap = camera.horizontal_aperture
    v_ap = h_ap * height / width  # fitted to the image's aspect
    x = sx * 0.5 * h_ap + camera.horizontal_offset
    y = sy * 0.5 * v_ap + camera.vertical_offset
    n = len(px)
    if camera.projection == "orthographic":
        o_cam = np.stack([x * APERTURE_UNIT, y * APERTURE_UNIT, np.zeros(n)], axis=1)
        d_cam = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 3))
    else:
        o_cam = np.zeros((n, 3))
        d_cam = np.stack([x, y, np.full(n, -camera.focal_length)], axis=1)
        d_cam = d_cam / np.linalg.norm(d_cam, axis=1, keepdims=True)
    near, far = camera.clipping
    along = -d_cam[:, 2]  # the clipping planes are distances along -Z
    t_near = near / along
    t_far = far / along
    m = camera.to_world
    origins = (o_cam + d_cam * t_near[:, None]) @ m[:3, :3] + m[3, :3]
    d_world = d_cam @ m[:3, :3]
    length = np.linalg.norm(d_world, axis=1)
    directions = d_world / length[:, None]
    # A scaled camera transform scales distances along the ray too.
    return origins, directions, (t_far - t_near) * length


def pixel_cone(camera: Camera, width: int) -> tuple[float, float]:
    """(width at the ray's origin, growth per unit of distance along it) of a pixel's footprint
    across the ray, in scene units: a cone around each camera ray (the image centre's pixel size,
    for the BTF lookups' footprint filter; the origins are on the near plane)."""
    scale = float(np.linalg.norm(camera.to_world[0, :3]))  # a scaled camera scales its apertures
    if camera.projection == "orthographic":
        return camera.horizontal_aperture * APERTURE_UNIT * scale / width, 0.0
    spread = camera.horizontal_aperture / (camera.focal_length * width)
    return spread * camera.clipping[0] * scale, spread


def framing_camera(lo: np.ndarray, hi: np.ndarray, up_axis: str, aspect: float) -> Camera:
    """A perspective camera that frames the box (lo, hi), from above and in front."""
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
    view = FRAMING_VIEW if up_axis == "Z" else FRAMING_VIEW[[0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    view = view / np.linalg.norm(view)
    up = np.array([0.0, 0.0, 1.0]) if up_axis == "Z" else np.array([0.0, 1.0, 0.0])
    v_ap = FRAMING_APERTURE / aspect
    half_fov = np.arctan(0.5 * min(FRAMING_APERTURE, v_ap) / FRAMING_FOCAL_LENGTH)
    distance = FRAMING_MARGIN * radius / np.sin(half_fov)
    eye = centre + view * distance
    z = view  # the camera looks down its -Z, toward the centre
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    to_world = np.eye(4)
    to_world[0, :3], to_world[1, :3], to_world[2, :3], to_world[3, :3] = x, y, z, eye
    return Camera(
        name="<framing>",
        projection="perspective",
        focal_length=FRAMING_FOCAL_LENGTH,
        horizontal_aperture=FRAMING_APERTURE,
        vertical_aperture=v_ap,
        horizontal_offset=0.0,
        vertical_offset=0.0,
        clipping=(1e-3 * radius, distance + 4 * radius),
        to_world=to_world,
    )
