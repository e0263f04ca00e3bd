"""Mitsuba 3 (scalar_rgb) twin of a usdbtf tile, for the independent-renderer check of test_mitsuba
and the brute-force comparison of benchmarks/bench_brute_force.py.

The tile is rebuilt from its TileSpec arrays (not from usdbtf's reader), replicated over enough
periodic copies that every ray through the central tile -- the view ray down to its first hit and
the shadow ray from there back up through the reference plane -- only ever meets tile copies.
Materials follow docs/DESIGN.md section 2:

- a mesh with a displayColor and no material: two-sided Lambertian `diffuse`, kd = displayColor;
- a UsdPreviewSurface with diffuseColor 0, useSpecularWorkflow 1 and specularColor 1: two-sided
  GGX `roughconductor`, alpha = roughness^2, material 'none' (F = 1, which is Schlick with F0 = 1).
  Mitsuba's GGX uses the separable Smith G1(wi) G1(wo) (checked numerically in test_mitsuba).
Anything else raises NotImplementedError rather than being approximated (Mitsuba has no
diffuse + Schlick-GGX layer that equals docs/DESIGN.md's sum exactly). Meshes with normals carry them as
vertex normals (docs/DESIGN.md's interpolated shading normals); without, the face normal shades.

One `directional` emitter with irradiance E (perpendicular to its direction) lights the tile from
wi; Mitsuba's `direction` is the direction light travels, -wi. The `direct` integrator with a delta
emitter is noise-free per ray: the only randomness of the estimate is where the rays start inside
a texel. Two ways to estimate texels: hand-built rays one at a time (`sample_values`, any point
set), or whole images through Mitsuba's own threaded render loop (`texel_image`, uniformly random
rays over each texel), whose orthographic sensor is sheared so that its pixels are the texels.
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np

mi.set_variant("scalar_rgb")
import drjit as dr  # noqa: E402  (after the variant is chosen)

# Rays start this far (metres, along +wo) above their point on the reference plane, so that they
# pass the plane exactly at the sample point and still meet geometry lying on the plane.
RAY_START_OFFSET = 1e-4


def fan_corners(face_counts, face_indices) -> np.ndarray:
    """(T, 3) point indices of the corners of the fan triangulation of a polygon mesh."""
    tris = []
    start = 0
    for n in np.asarray(face_counts, int):
        face = np.asarray(face_indices[start : start + n], int)
        for k in range(1, n - 1):
            tris.append((face[0], face[k], face[k + 1]))
        start += n
    return np.array(tris, np.int64).reshape(-1, 3)


def footprint(spec):
    """(origin (2,), size (2,), z_ref, z_min) of a TileSpec (docs/DESIGN.md section 1)."""
    pts = np.concatenate([np.asarray(m.points, np.float64) for m in spec.meshes])
    lo, hi = pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)
    origin = np.asarray(spec.tile_origin if spec.tile_origin is not None else lo, np.float64)
    size = np.asarray(spec.tile_size if spec.tile_size is not None else hi - lo, np.float64)
    return origin, size, float(pts[:, 2].max()), float(pts[:, 2].min())


def bsdf_for(mesh, materials) -> dict:
    """Mitsuba BSDF dict of one MeshSpec (see the module docstring for what is supported)."""
    if mesh.material is None:
        kd = mesh.display_color if mesh.display_color is not None else (0.18, 0.18, 0.18)
        return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(kd)}}}
    m = {mat.name: mat for mat in materials}[mesh.material]
    if m.metallic != 0.0 or m.opacity < 1.0 or m.diffuse_texture:
        raise NotImplementedError("only metallic = 0, opaque, untextured materials are modelled")
    if m.use_specular_workflow and tuple(m.specular) == (1.0, 1.0, 1.0) and tuple(m.diffuse) == (0.0, 0.0, 0.0):
        return {
            "type": "twosided",
            "bsdf": {
                "type": "roughconductor",
                "distribution": "ggx",
                "alpha": float(m.roughness) ** 2,
                "material": "none",
            },
        }
    raise NotImplementedError(f"material {m.name} has no exact Mitsuba twin here")


def _mi_mesh(name: str, corners: np.ndarray, bsdf: dict, normals: np.ndarray | None = None):
    """A Mitsuba mesh of separate triangles (T, 3, 3); normals (T, 3, 3) at the corners are the
    interpolated shading normals (docs/DESIGN.md section 2), without them it is the face normal."""
    t = len(corners)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh(name, 3 * t, t, props=props, has_vertex_normals=normals is not None)
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.scalar.ArrayXf(np.ascontiguousarray(corners, np.float32).ravel())
    params["faces"] = dr.scalar.ArrayXu(np.arange(3 * t, dtype=np.uint32))
    if normals is not None:
        params["vertex_normals"] = dr.scalar.ArrayXf(np.ascontiguousarray(normals, np.float32).ravel())
    params.update()
    return mesh


def copies_needed(spec, directions) -> int:
    """Periodic copies on each side of the central tile so that a view ray and then a shadow ray,
    each crossing the slab between z_min and z_ref at the given directions, stay on copies."""
    _, size, z_ref, z_min = footprint(spec)
    tan_max = max(math.sqrt(max(1.0 - w[2] ** 2, 0.0)) / w[2] for w in np.asarray(directions, np.float64))
    reach = 2.0 * (z_ref - z_min) * tan_max  # view ray down + shadow ray up
    return int(math.ceil(reach / float(min(size)))) + 1


class MitsubaTile:
    """Mitsuba scenes of one TileSpec, one per light direction, and the texel estimates."""

    def __init__(self, spec, copies: int, irradiance: float = 1.0, integrator: dict | None = None):
        self.spec = spec
        self.integrator = integrator or {"type": "direct"}
        self.origin, self.size, self.z_ref, self.z_min = footprint(spec)
        self.irradiance = float(irradiance)
        offsets = [
            (i * self.size[0], j * self.size[1], 0.0)
            for i in range(-copies, copies + 1)
            for j in range(-copies, copies + 1)
        ]
        self._shapes = {}
        for k, m in enumerate(spec.meshes):
            tris = fan_corners(m.face_counts, m.face_indices)
            base = np.asarray(m.points, np.float64)[tris]
            tiled = np.concatenate([base + np.asarray(off) for off in offsets])
            normals = (
                None if m.normals is None else np.tile(np.asarray(m.normals, np.float64)[tris], (len(offsets), 1, 1))
            )
            self._shapes[f"mesh{k}"] = (tiled, bsdf_for(m, spec.materials), normals)
        self.triangles = sum(len(c) for c, _, _ in self._shapes.values())
        self.rays = 0

    def scene(self, wi):
        """A Mitsuba scene lit from unit direction wi (tile frame) with irradiance E."""
        d = {
            "type": "scene",
            "integrator": self.integrator,
            "sun": {
                "type": "directional",
                "direction": [-float(c) for c in wi],
                "irradiance": {"type": "rgb", "value": [self.irradiance] * 3},
            },
        }
        for name, (corners, bsdf, normals) in self._shapes.items():
            d[name] = _mi_mesh(name, corners, bsdf, normals)
        return mi.load_dict(d)

    @staticmethod
    def set_light(scene, wi) -> None:
        """Light the scene from unit direction wi instead (the emitter's travel direction is -wi,
        its local +Z), without rebuilding the scene."""
        params = mi.traverse(scene)
        up = [1.0, 0.0, 0.0] if abs(wi[2]) > 0.9 else [0.0, 0.0, 1.0]
        params["sun.to_world"] = mi.ScalarTransform4f().look_at(
            origin=[0.0, 0.0, 0.0], target=[-float(c) for c in wi], up=up
        )
        params.update()

    def sensor(self, wo, resolution, spp: int):
        """An orthographic sensor whose film's pixels are the texels: its camera-to-world map is
        sheared so that pixel (column iu, row counted from the bottom iv) starts its rays, along
        -wo, on texel (iu, iv)'s square of the reference plane (moved RAY_START_OFFSET up along wo),
        and a box filter averages each pixel's rays over that square, as a BTF value does."""
        wo = np.asarray(wo, np.float64)
        centre = np.array([*(self.origin + self.size / 2), self.z_ref]) + RAY_START_OFFSET * wo
        m = np.eye(4)
        m[:3, 0] = [-self.size[0] / 2, 0.0, 0.0]  # camera +x is the film's left
        m[:3, 1] = [0.0, self.size[1] / 2, 0.0]
        m[:3, 2] = -wo
        m[:3, 3] = centre
        w, h = resolution
        return mi.load_dict(
            {
                "type": "orthographic",
                "to_world": mi.ScalarTransform4f(m.tolist()),
                "near_clip": 1e-7,
                "far_clip": 1e4,
                "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                "sampler": {"type": "independent", "sample_count": spp},
            }
        )

    def texel_image(self, scene, sensor, spp: int, seed: int) -> np.ndarray:
        """(H, W, 3) pi L / E per texel, [iv, iu] (rows counted from the bottom), from spp rays
        uniformly at random over each texel's square (mi.render: Mitsuba's own threaded loop)."""
        image = np.array(mi.render(scene, sensor=sensor, spp=spp, seed=seed), np.float64)[::-1, :, :3]
        self.rays += image.shape[0] * image.shape[1] * spp
        return image * (math.pi / self.irradiance)

    def sample_values(self, scene, wo, points: np.ndarray) -> np.ndarray:
        """pi L(x, wo) / E (N, 3) of the parallel rays through reference-plane points x (N, 2),
        travelling along -wo."""
        integrator = scene.integrator()
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(0)
        wo = np.asarray(wo, np.float64)
        d = mi.Vector3f(*(-wo))
        start = RAY_START_OFFSET * wo
        out = np.empty((len(points), 3))
        for n, (x, y) in enumerate(points):
            ray = mi.Ray3f(mi.Point3f(x + start[0], y + start[1], self.z_ref + start[2]), d)
            spec, _, _ = integrator.sample(scene, sampler, ray)
            out[n] = (spec[0], spec[1], spec[2])
        self.rays += len(points)
        return out * (math.pi / self.irradiance)

    def stratum_samples(
        self, scene, wo, resolution, strata: int, per_stratum: int, rng: np.random.Generator
    ) -> np.ndarray:
        """(H, W, strata, strata, per_stratum, 3) values at uniformly random points of every
        stratum [sv, su] of an strata x strata grid over every texel [iv, iu]."""
        w, h = resolution
        iv, iu, sv, su, _ = np.meshgrid(
            np.arange(h), np.arange(w), np.arange(strata), np.arange(strata), np.arange(per_stratum), indexing="ij"
        )
        jitter = rng.random(iv.shape + (2,))
        x = self.origin[0] + (iu * strata + su + jitter[..., 0]) * self.size[0] / (w * strata)
        y = self.origin[1] + (iv * strata + sv + jitter[..., 1]) * self.size[1] / (h * strata)
        values = self.sample_values(scene, wo, np.stack([x.ravel(), y.ravel()], axis=1))
        return values.reshape(iv.shape + (3,))
