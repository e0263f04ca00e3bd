"""Materials as plain data and their evaluation at surface points (docs/DESIGN.md section 2).

A material is either a UsdPreviewSurface (inputs constant or from a UsdUVTexture) or, for meshes
with no bound material, a pure Lambertian whose albedo is the mesh's displayColor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdbtf.core.scene_arrays import interpolate_corners

PREVIEW_SURFACE_DEFAULTS = {
    "diffuseColor": (0.18, 0.18, 0.18),
    "specularColor": (0.0, 0.0, 0.0),
    "metallic": 0.0,
    "roughness": 0.5,
    "opacity": 1.0,
}

# Dielectric reflectance at normal incidence in the metallic workflow (UsdPreviewSurface spec).
DIELECTRIC_F0 = 0.04

# Roughness is clamped from below so that the GGX lobe stays finite on a perfectly smooth surface.
MIN_ROUGHNESS = 0.02


@dataclass
class TextureInput:
    """A UsdUVTexture feeding one input.

    image : (h, w, c) float32, linear values, row 0 at the top (as image files store it).
    channels : which image channels feed the input (e.g. (0, 1, 2) for rgb, (3,) for a).
    """

    image: np.ndarray
    channels: tuple[int, ...]
    wrap_s: str = "repeat"
    wrap_t: str = "repeat"
    scale: np.ndarray = field(default_factory=lambda: np.ones(4, np.float32))
    bias: np.ndarray = field(default_factory=lambda: np.zeros(4, np.float32))
    fallback: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0, 1], np.float32))
    path: str = ""
    # A UsdTransform2d between the st primvar and the texture: st' = st @ st_matrix + st_offset.
    st_matrix: np.ndarray = field(default_factory=lambda: np.eye(2))
    st_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def sample(self, st: np.ndarray) -> np.ndarray:
        """Bilinear lookup at (N, 2) texture coordinates -> (N, len(channels))."""
        st = np.asarray(st, np.float64) @ self.st_matrix + self.st_offset
        img = self.image
        h, w = img.shape[:2]
        x = st[:, 0] * w - 0.5
        y = (1.0 - st[:, 1]) * h - 0.5  # st (0, 0) is the bottom-left corner of the image
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        x0 = x0.astype(np.int64)
        y0 = y0.astype(np.int64)
        result = 0.0
        for dy, wy in ((0, 1.0 - fy), (1, fy)):
            for dx, wx in ((0, 1.0 - fx), (1, fx)):
                ix, inside_x = _wrap_index(x0 + dx, w, self.wrap_s)
                iy, inside_y = _wrap_index(y0 + dy, h, self.wrap_t)
                texel = _channels(img[iy, ix], self.channels)
                texel = np.where((inside_x & inside_y)[:, None], texel, 0.0)
                result = result + wx * wy * texel
        ch = list(self.channels)
        return result * self.scale[ch] + self.bias[ch]


def _channels(pixels: np.ndarray, channels: tuple[int, ...]) -> np.ndarray:
    c = pixels.shape[1]
    cols = []
    for k in channels:
        if k < c:
            cols.append(pixels[:, k])
        elif k == 3:
            cols.append(np.ones(len(pixels), pixels.dtype))  # no alpha channel: opaque
        else:
            cols.append(pixels[:, 0])  # a grey image feeds every colour channel
    return np.stack(cols, axis=1)


def _wrap_index(i: np.ndarray, n: int, mode: str):
    if mode == "repeat":
        return np.mod(i, n), np.ones(len(i), bool)
    if mode == "mirror":
        period = np.mod(i, 2 * n)
        return np.where(period < n, period, 2 * n - 1 - period), np.ones(len(i), bool)
    inside = (i >= 0) & (i < n)
    clamped = np.clip(i, 0, n - 1)
    if mode == "black":
        return clamped, inside
    return clamped, np.ones(len(i), bool)  # clamp (and useMetadata, which we treat as clamp)


@dataclass
class Material:
    """One material of the tile.

    Inputs hold a constant (np.ndarray) or a TextureInput. `lambertian` marks a mesh without a
    bound material: albedo from its displayColor, no specular lobe.
    """

    name: str
    diffuse: object = None
    specular: object = None
    metallic: object = None
    roughness: object = None
    opacity: object = None
    # A tangent-space normal map (a TextureInput, decoded by its scale and bias), or None.
    normal: object = None
    use_specular_workflow: bool = False
    opacity_threshold: float = 0.0
    lambertian: bool = False

    def __post_init__(self):
        for key, attr in (
            ("diffuseColor", "diffuse"),
            ("specularColor", "specular"),
            ("metallic", "metallic"),
            ("roughness", "roughness"),
            ("opacity", "opacity"),
        ):
            if getattr(self, attr) is None:
                setattr(self, attr, np.atleast_1d(np.asarray(PREVIEW_SURFACE_DEFAULTS[key], np.float32)))

    @property
    def has_cutout(self) -> bool:
        return self.opacity_threshold > 0.0

    @property
    def cutout_is_constant(self) -> bool:
        return not isinstance(self.opacity, TextureInput)


def texture_files(materials: list[Material]) -> list[str]:
    """The image files the materials' textures were read from, sorted."""
    return sorted(
        {value.path for m in materials for value in vars(m).values() if isinstance(value, TextureInput) and value.path}
    )


@dataclass
class ShadingInputs:
    """BRDF parameters at N surface points (docs/DESIGN.md section 2), ready for the kernels.

    diffuse : (N, 3) float32, (1 - metallic) * kd
    f0 : (N, 3) float32, Schlick reflectance at normal incidence (0 where there is no lobe)
    alpha : (N,) float32, GGX alpha = roughness^2
    specular : (N,) bool, whether the point has a specular lobe at all
    """

    diffuse: np.ndarray
    f0: np.ndarray
    alpha: np.ndarray
    specular: np.ndarray


def _evaluate_input(value, st: np.ndarray, n: int, width: int) -> np.ndarray:
    if isinstance(value, TextureInput):
        out = value.sample(st).astype(np.float32)
    else:
        out = np.broadcast_to(np.asarray(value, np.float32).reshape(1, -1), (n, np.size(value)))
    if out.shape[1] != width:
        out = np.broadcast_to(out[:, :1], (n, width))
    return np.asarray(out, np.float32)


def evaluate_materials(
    materials: list[Material],
    material_of_tri: np.ndarray,
    st_corners: np.ndarray,
    color_corners: np.ndarray,
    tri: np.ndarray,
    b1: np.ndarray,
    b2: np.ndarray,
) -> ShadingInputs:
    """Evaluate every material input at N surface points (tri, b1, b2)."""
    n = len(tri)
    diffuse = np.zeros((n, 3), np.float32)
    f0 = np.zeros((n, 3), np.float32)
    alpha = np.ones(n, np.float32)
    specular = np.zeros(n, bool)
    mat = material_of_tri[tri]
    for m_index in np.unique(mat):
        sel = np.nonzero(mat == m_index)[0]
        m = materials[m_index]
        st = interpolate_corners(st_corners[tri[sel]], b1[sel], b2[sel]) if n else np.zeros((0, 2))
        if m.lambertian:
            diffuse[sel] = interpolate_corners(color_corners[tri[sel]], b1[sel], b2[sel])
            continue
        kd = _evaluate_input(m.diffuse, st, len(sel), 3)
        rough = np.clip(_evaluate_input(m.roughness, st, len(sel), 1)[:, 0], MIN_ROUGHNESS, 1.0)
        if m.use_specular_workflow:
            # UsdPreviewSurface: metallic is an input of the metallic workflow only; with
            # useSpecularWorkflow = 1 it is ignored (kd is not darkened by an authored metallic).
            diffuse[sel] = kd
            f0[sel] = _evaluate_input(m.specular, st, len(sel), 3)
        else:
            metallic = np.clip(_evaluate_input(m.metallic, st, len(sel), 1)[:, 0], 0.0, 1.0)
            diffuse[sel] = (1.0 - metallic)[:, None] * kd
            f0[sel] = DIELECTRIC_F0 * (1.0 - metallic)[:, None] + kd * metallic[:, None]
        alpha[sel] = rough * rough
        specular[sel] = True
    np.clip(diffuse, 0.0, None, out=diffuse)
    np.clip(f0, 0.0, 1.0, out=f0)
    return ShadingInputs(diffuse, f0, alpha, specular)


def shading_normals(
    materials: list[Material],
    material_of_tri: np.ndarray,
    corners: np.ndarray,
    normals: np.ndarray,
    st_corners: np.ndarray,
    tri: np.ndarray,
    b1: np.ndarray,
    b2: np.ndarray,
) -> np.ndarray:
    """(N, 3) float64 unit shading normals at (tri, b1, b2): the interpolated vertex normals, bent by
    the material's normal map where it has one. The map is in the tangent frame +X = dp/ds,
    +Y = dp/dt (per triangle), orthonormalised against the interpolated normal, which is +Z."""
    ns = interpolate_corners(normals[tri].astype(np.float64), b1, b2)
    ns /= np.maximum(np.linalg.norm(ns, axis=1, keepdims=True), 1e-30)
    mapped = [k for k, m in enumerate(materials) if m.normal is not None]
    if not mapped or not len(tri):
        return ns
    for k in mapped:
        sel = np.nonzero(material_of_tri[tri] == k)[0]
        if not len(sel):
            continue
        t_sel = tri[sel]
        st = interpolate_corners(st_corners[t_sel], b1[sel], b2[sel])
        local = np.asarray(materials[k].normal.sample(st), np.float64)[:, :3]
        p, uv = corners[t_sel].astype(np.float64), st_corners[t_sel].astype(np.float64)
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        ok = np.abs(det) > 1e-30  # a triangle without st area has no tangent frame: left unmapped
        det = np.where(ok, det, 1.0)[:, None]
        dp_ds = (e1 * d2[:, 1:] - e2 * d1[:, 1:]) / det
        dp_dt = (e2 * d1[:, :1] - e1 * d2[:, :1]) / det
        n = ns[sel]
        t = dp_ds - n * np.einsum("ij,ij->i", dp_ds, n)[:, None]
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
        b = np.cross(n, t)
        b *= np.where(np.einsum("ij,ij->i", b, dp_dt) < 0.0, -1.0, 1.0)[:, None]  # mirrored st
        bent = t * local[:, :1] + b * local[:, 1:2] + n * local[:, 2:3]
        length = np.linalg.norm(bent, axis=1, keepdims=True)
        ok &= length[:, 0] > 1e-12
        ns[sel[ok]] = bent[ok] / length[ok]
    return ns


def cutout_mask(
    materials: list[Material],
    material_of_tri: np.ndarray,
    st_corners: np.ndarray,
    tri: np.ndarray,
    b1: np.ndarray,
    b2: np.ndarray,
) -> np.ndarray:
    """(N,) bool: True where the surface is cut out (opacity < opacityThreshold)."""
    cut = np.zeros(len(tri), bool)
    mat = material_of_tri[tri]
    for m_index in np.unique(mat):
        m = materials[m_index]
        if not m.has_cutout:
            continue
        sel = np.nonzero(mat == m_index)[0]
        st = interpolate_corners(st_corners[tri[sel]], b1[sel], b2[sel])
        cut[sel] = _evaluate_input(m.opacity, st, len(sel), 1)[:, 0] < m.opacity_threshold
    return cut
