"""render(): scene -> shell and BTF samplers -> tracer -> pixels, one function per step."""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdbtf.core.camera import framing_camera, image_size
from usdbtf.core.render_scene import RenderScene
from usdbtf.errors import InputError, UsageError
from usdbtf.formats.btf import BTF
from usdbtf.renderer.btf_eval import BtfLookups, BtfSampler, default_table_budget
from usdbtf.renderer.instancing import BYTES_PER_TRIANGLE, Instanced, instance_tile, memory_limit_bytes
from usdbtf.renderer.integrator import Integrator, Solids, render_pixels
from usdbtf.renderer.shell import build_shell
from usdbtf.renderer.tracer import SceneTracer

METHODS = ("btf", "preview", "ground-truth")
# Indirect bounces when none are asked for: the ground truth's include the tile's own
# interreflections, which a BTF has baked in.
DEFAULT_BOUNCES = {"btf": 1, "preview": 1, "ground-truth": 3}


@dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 4) float32 linear RGBA
    camera: str
    # (H, W, K) float32: per BTF material (btf_materials, their prim paths) the fraction of a
    # pixel's camera samples whose first hit is on it (the shell's meso-geometry, the instanced
    # ground truth, or the preview's base mesh)
    btf_coverage: np.ndarray | None = None
    btf_materials: list[str] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


class BtfCache:
    """The BTFs of renders of one scene, read and decoded once for all of them: pass the same
    BtfCache to each render_scene call (validate-bake's renders do). Decoding a BTF's values can
    take longer than rendering it (docs/RENDERING.md); the cache holds them until it is dropped."""

    def __init__(self) -> None:
        self._samplers: dict[tuple, BtfSampler] = {}

    def sampler(self, scene: RenderScene, material: str, raw: bool, budget: int) -> BtfSampler:
        key = (str(scene.source), material, raw, budget)
        if key not in self._samplers:
            btf = BTF(Path(scene.source), scene.materials[material].btf)
            self._samplers[key] = BtfSampler(btf, raw=raw, table_budget=budget)
        return self._samplers[key]


def _integer(value, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise UsageError(f"{name} must be an integer of at least {minimum}, got {value!r}")
    return int(value)


def check_options(resolution, spp, bounces, method, seed=0, noise=None) -> None:
    """UsageError unless the render options are what render() documents."""
    if noise is not None and (isinstance(noise, bool) or not isinstance(noise, (int, float)) or not 0 < noise <= 1):
        raise UsageError(f"noise must be a number in (0, 1], got {noise!r}")
    if resolution is not None:
        if not isinstance(resolution, (tuple, list)) or len(resolution) != 2:
            raise UsageError(f"resolution must be (width, height), got {resolution!r}")
        for x in resolution:
            _integer(x, "resolution", 1)
    _integer(spp, "spp", 1)
    if bounces is not None:
        _integer(bounces, "bounces", 0)
    _integer(seed, "seed", 0)
    if method not in METHODS:
        raise UsageError(f"method must be one of {', '.join(METHODS)}, got {method!r}")


def render_scene(
    scene: RenderScene,
    *,
    camera: str | None = None,
    resolution: tuple[int, int] | None = None,
    spp: int = 16,
    seed: int = 0,
    bounces: int | None = None,
    method: str = "btf",
    raw: bool = False,
    light_at_hit: bool = False,
    jitter: bool = True,
    progress=None,
    brdf_sampling: str = "mis",
    lookups: BtfLookups = BtfLookups(),
    dome_control: bool = True,
    noise: float | None = None,
    cache: BtfCache | None = None,
    pixel_sampling: str = "sobol",
) -> RenderResult:
    """Render a scene read by usdbtf.usd.render_scene.read_render_scene (see usdbtf.render; the
    ground truth needs it read with tiles=True). brdf_sampling: "mis" (the default) or "cosine",
    how plain surfaces bounce; lookups: how BTF lookups interpolate (BtfLookups); dome_control:
    constant domes at BTF hits by their control variate (Integrator._btf_dome), else light
    samples weighed against the bounces as other lights are (to compare the two). noise: render
    until the image's estimated relative noise is at most this
    (usdbtf.renderer.integrator.image_noise), spp samples at most; the stats' "spp" says how many
    were taken. cache: a BtfCache shared by renders of this scene, so that each BTF is read and
    decoded once. pixel_sampling: where samples lie in their pixels (render_pixels)."""
    check_options(resolution, spp, bounces, method, seed, noise)
    bounces = DEFAULT_BOUNCES[method] if bounces is None else bounces
    timings = {}
    notes = []
    t = time.perf_counter()
    cam = scene.find_camera(camera)
    width, height = image_size(cam, None if resolution is None else tuple(int(x) for x in resolution))
    if cam is None:
        lo, hi = scene.bounds()
        cam = framing_camera(lo, hi, scene.up_axis, width / height)
        notes.append(
            f"{scene.source} has no camera: framing its bounds from "
            f"({', '.join(f'{x:.3g}' for x in cam.to_world[3, :3])})"
        )
    if len(scene.lights) == 0:
        notes.append(
            f"{scene.source} has no lights the renderer supports (UsdLux DistantLight, SphereLight, "
            "DomeLight): its surfaces render black"
        )
    used = _used_previews(scene)
    if method == "ground-truth":
        used += [
            m
            for k in scene.btf_materials
            if scene.materials[k].tile is not None
            for m in scene.materials[k].tile.materials
        ]
    cut_out = sorted({m.name for m in used if m.has_cutout})
    if cut_out:
        notes.append(f"opacityThreshold cut-outs render opaque in this renderer ({', '.join(cut_out[:3])})")
    use_btf = method == "btf"
    btf_ids = scene.btf_materials if use_btf else []
    cache = BtfCache() if cache is None else cache
    budget = default_table_budget(len(btf_ids))
    samplers = [cache.sampler(scene, m, raw, budget) for m in btf_ids]
    vmfs = {m: s.vmf for m, s in zip(btf_ids, samplers)}
    if scene.charted:
        notes.append(
            f"parameterised {len(scene.charted)} BTF-mapped mesh(es) without st with xatlas "
            f"(usdbtf uv writes the same st into a layer)"
        )
    timings["read"] = time.perf_counter() - t

    t = time.perf_counter()
    shell = build_shell(scene, vmfs)
    if method == "ground-truth":
        solids = ground_truth_solids(scene)
    else:
        solids = _solids(scene, set(btf_ids), mapped=method == "preview")
    lo, hi = scene.bounds()
    tracer = SceneTracer(solids.corners, shell, extent=max(float(np.max(hi - lo)), 1e-9), centre=0.5 * (lo + hi))
    integrator = Integrator(
        tracer,
        solids,
        shell,
        samplers,
        scene.lights,
        bounces,
        light_at_hit,
        stochastic=jitter,
        brdf_sampling=brdf_sampling,
        lookups=lookups,
        dome_control=dome_control,
        up=np.array([0.0, 1.0, 0.0]) if scene.up_axis == "Y" else np.array([0.0, 0.0, 1.0]),
    )
    timings["setup"] = time.perf_counter() - t

    image, coverage = render_pixels(
        integrator,
        cam,
        width,
        height,
        spp,
        seed,
        jitter=jitter,
        progress=progress,
        btf_count=len(scene.btf_materials),
        noise=noise,
        pixel_sampling=pixel_sampling,
    )
    timings["trace"] = integrator.stats.seconds["trace"]
    taken = integrator.stats.samples
    samples = width * height * taken
    stats = {
        "seconds": timings,
        "resolution": [width, height],
        "spp": taken,
        **({} if noise is None else {"noise_target": noise, "noise": integrator.stats.noise, "spp_limit": spp}),
        "camera_samples": samples,
        "rays": tracer.rays + tracer.marches,
        "embree_rays": tracer.rays,
        "shell_marches": tracer.marches,
        "btf_evaluations": integrator.stats.btf_evaluations,
        "samples_per_second": samples / max(timings["trace"], 1e-9),
        "rays_per_second": (tracer.rays + tracer.marches) / max(timings["trace"], 1e-9),
        "btf_evaluations_per_second": integrator.stats.btf_evaluations / max(timings["trace"], 1e-9),
        "lost_rays": tracer.lost + integrator.stats.lost_rays,
        "slabs": len(shell),
        "solid_triangles": len(solids.corners),
        "bounces": bounces,
        "btf_bytes": int(sum(s.nbytes for s in samplers)),
        "btf_lookups": [s.form for s in samplers],  # what each BTF's lookups read: BtfSampler.FORMS or "raw"
        "peak_memory_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    if stats["lost_rays"]:
        notes.append(
            f"{stats['lost_rays']} of {stats['rays']} rays found no way through the shell and were counted "
            "as misses (a sign of a folded or self-intersecting shell)"
        )
    if noise is not None and (integrator.stats.noise or 0.0) > noise:
        notes.append(
            f"the {method} render did not reach the noise target {noise:g} in {spp} samples a pixel (estimated "
            f"{integrator.stats.noise:.3g}): raise the samples"
        )
    if method == "ground-truth":
        stats["instanced_triangles"] = int((solids.mapped >= 0).sum())
    return RenderResult(
        image=image,
        camera=cam.name,
        btf_coverage=coverage,
        btf_materials=[scene.materials[k].name for k in scene.btf_materials],
        stats=stats,
        notes=notes,
    )


def _used_previews(scene: RenderScene) -> list:
    """The UsdPreviewSurface materials the scene's meshes use."""
    used = np.unique(np.concatenate([m.material for m in scene.meshes]))
    return [scene.materials[int(k)].preview for k in used]


def _solids(scene: RenderScene, btf_ids: set[int], mapped: bool = False) -> Solids:
    """The scene's triangles but those rendered as a BTF (btf_ids); mapped: mark the triangles
    whose material has a BTF (the preview's BTF-mapped surfaces)."""
    corners, normals, st, color, material = [], [], [], [], []
    for mesh in scene.meshes:
        keep = ~np.isin(mesh.material, list(btf_ids)) if btf_ids else np.ones(len(mesh.material), bool)
        corners.append(mesh.corners[keep])
        normals.append(mesh.normals[keep])
        st.append(mesh.st[keep] if mesh.st is not None else np.zeros((keep.sum(), 3, 2)))
        color.append(mesh.color[keep])
        material.append(mesh.material[keep])
    material = np.concatenate(material).astype(np.int64)
    slot = np.full(len(scene.materials), -1, np.int64)
    if mapped:
        slot[scene.btf_materials] = np.arange(len(scene.btf_materials))
    return Solids(
        corners=np.concatenate(corners),
        normals=np.concatenate(normals).astype(np.float64),
        st=np.concatenate(st).astype(np.float32),
        color=np.concatenate(color),
        material=material,
        materials=[m.preview for m in scene.materials],
        mapped=slot[material],
    )


@dataclass
class InstancedPart:
    """One BTF material's tile instanced on one mesh's triangles of that material."""

    slot: int  # the BTF material's index in RenderScene.btf_materials
    material: int  # its index in RenderScene.materials
    mesh: str  # the base mesh's prim path
    geometry: Instanced


def instanced_tiles(scene: RenderScene) -> list[InstancedPart]:
    """Every BTF material's tile instanced on the triangles it covers (usdbtf.renderer.instancing),
    within one memory budget for the whole scene. The scene must be read with its tiles."""
    budget = memory_limit_bytes()
    parts = []
    for slot, k in enumerate(scene.btf_materials):
        surface = scene.materials[k]
        if surface.tile is None:
            raise UsageError("the ground truth needs the scene read with its tiles (read_render_scene(tiles=True))")
        for mesh in scene.meshes:
            sel = np.nonzero(mesh.material == k)[0]
            if len(sel) == 0:
                continue
            if mesh.st is None:
                raise InputError(f"{mesh.name}: a BTF-mapped mesh has no st")
            inst = instance_tile(
                mesh.corners[sel], mesh.normals[sel], mesh.st[sel], surface, surface.tile, mesh.name, limit_bytes=budget
            )
            budget -= len(inst.material) * BYTES_PER_TRIANGLE
            parts.append(InstancedPart(slot, k, mesh.name, inst))
    return parts


def ground_truth_solids(scene: RenderScene) -> Solids:
    """The scene's plain triangles and every BTF material's tile instanced on its triangles
    (instanced_tiles), shaded with the tile's own materials (after the scene's)."""
    solids = _solids(scene, set(scene.btf_materials))
    parts = [solids]
    materials = list(solids.materials)
    offsets = {}  # a BTF material's first index among `materials`
    for k in scene.btf_materials:
        offsets[k] = len(materials)
        materials += scene.materials[k].tile.materials if scene.materials[k].tile is not None else []
    for part in instanced_tiles(scene):
        inst = part.geometry
        parts.append(
            Solids(
                corners=inst.corners,
                normals=inst.normals.astype(np.float64),
                st=inst.st,
                color=inst.color,
                material=inst.material + offsets[part.material],
                materials=[],
                mapped=np.full(len(inst.material), part.slot, np.int64),
            )
        )
    return Solids(
        **{
            name: np.concatenate([getattr(p, name) for p in parts])
            for name in ("corners", "normals", "st", "color", "material", "mapped")
        },
        materials=materials,
    )
