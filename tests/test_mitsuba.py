"""Independent-renderer check of the direct-light bake (--bounces 0) against Mitsuba 3.

What is compared
----------------
Slices BTF[:, :, o, i] = usdbtf's ``image(o, i)`` of small periodic tiles, baked with
``BakeSettings(directions=grid_directions(4, 8), resolution=(16, 16), spp=4, bounces=0)``, against the same
quantity pi * L(x, wo) / E_perp(wi) (docs/DESIGN.md section 4) rendered by Mitsuba 3 (scalar_rgb):
the tile's triangles (rebuilt from the TileSpec, see mitsuba_scene.py) replicated over enough
periodic copies, a `directional` emitter of irradiance E from wi, the `direct` integrator, and
one hand-built ray per sample from the reference plane along -wo.

Tiles: (a) a Lambertian block on a ground plane (cast shadows, self-shadowing, occlusion at
grazing views); (b) a Lambertian 90-degree periodic V-groove (shadow from the neighbouring ridge,
faces turned away from the light); (c) a flat GGX plane, kd = 0, F0 = 1, roughness 0.5, which
Mitsuba's `roughconductor` (GGX, alpha = roughness^2, material 'none' so F = 1, separable Smith
G -- checked in test_mitsuba_twin_brdfs_match_design) reproduces exactly.

Noise and tolerances
--------------------
With a delta light each ray's value is deterministic in both renderers; the only randomness is
where a texel's samples fall. usdbtf takes one uniformly jittered sample in each cell of an
spp x spp grid over the texel (docs/DESIGN.md section 6: "spp x spp jittered samples per texel"); Mitsuba here
takes PER_STRATUM = 8 uniform samples in each of the same cells (64 rays per texel). For a texel
whose cells k have within-cell variance s_k^2 of the value,

    Var[usdbtf texel] = sum_k s_k^2 / spp^4,   Var[Mitsuba texel] = sum_k s_k^2 / (PER_STRATUM spp^4),

and the mean of n texels (a BLOCK x BLOCK = 4 x 4 block, or the whole image) has variance
sigma^2 = sum(Var_usdbtf + Var_Mitsuba) / n^2. s_k^2 is estimated from Mitsuba's samples of cell
k (ddof = 1) and then replaced by its maximum over the cells within one texel of cell k, so that
a thin sliver of an edge that Mitsuba's samples missed in one cell (an edge lying just past a cell
boundary) still counts where the same edge was caught a texel away. This only ever enlarges sigma,
and only next to discontinuities: it is an upper bound, measured |z| stayed below 0.7.

Checks, per (view, light) pair:

- every block mean and the image mean: |usdbtf - Mitsuba| <= Z_MAX sigma + ATOL, Z_MAX = 4;
- every texel with no discontinuity within one texel (all of Mitsuba's samples over the texel's
  3 x 3 neighbourhood equal): |usdbtf - Mitsuba| <= ATOL = 1e-6. Both renderers work in float32
  (values <= 1, measured differences <= 1e-7), so a bias in flat regions -- wrong kd, cosine,
  normal, face side, light unit, texel orientation -- cannot hide. Texels at edges are left to
  the block and image means, because a per-texel sigma estimated from a few samples is not
  reliable there. Measured sensitivity: shifting the baked image by half a texel, by one texel in
  u or v, transposing it, or scaling it by 1.005 fails every pair whose image is not symmetric
  under that change.

VSM shadows (--shadows vsm) are an approximation by design. They are compared per texel where
no discontinuity of Mitsuba's value lies within VSM_CLEARANCE = 2 texels, within
ATOL + VSM_RTOL |value|, VSM_RTOL = 1 %: the Chebyshev bound darkens lit points on a concave crease
(the filtered depth there is shallower than the point's own), measured 0.58 % on the groove's
valley with the light along the groove; everywhere else the compared VSM values agree to 1e-7.

Runtime: about 20 s on 2 cores (5 small bakes; 0.4 M Mitsuba rays at ~8 us each, ~3 s).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mitsuba")

import mitsuba_scene as ms  # noqa: E402
from mitsuba_scene import MitsubaTile, copies_needed, dr, footprint, mi  # noqa: E402
from test_known_answers import cell_stratum_centres  # noqa: E402

import usdbtf  # noqa: E402
from usdbtf.core.directions import grid_directions  # noqa: E402
from usdbtf.core.settings import BakeSettings  # noqa: E402
from usdbtf.core.tilespec import MaterialSpec, MeshSpec, TileSpec  # noqa: E402
from usdbtf.usd.tile_writer import write_tile_stage  # noqa: E402

N_THETA, N_PHI = 4, 8  # theta = 11.25, 33.75, 56.25, 78.75 deg; phi = 0, 45, ..., 315 deg
DIRS = grid_directions(N_THETA, N_PHI)
RES = (16, 16)
SPP = 4
BLOCK = 4
PER_STRATUM = 8
Z_MAX = 4.0
ATOL = 1e-6
CONSTANT_VARIANCE = 1e-10  # below this a cell's sample variance is float rounding, not an edge
FLAT = 1e-5  # samples spread less than this: no discontinuity
VSM_CLEARANCE = 2  # texels between a VSM-compared texel and the nearest discontinuity
VSM_RTOL = 0.01


def d(k: int, j: int) -> int:
    """Direction index of theta ring k, azimuth j (docs/DESIGN.md section 3)."""
    return k * N_PHI + j


# -- tiles ------------------------------------------------------------------------------------


def quads(name: str, faces, **kwargs) -> MeshSpec:
    """A mesh of separate quads (each a list of 4 corners, counter-clockwise seen from outside)."""
    pts = np.asarray(faces, np.float64).reshape(-1, 3)
    return MeshSpec(name, pts, np.full(len(faces), 4), np.arange(len(pts)), **kwargs)


def block_tile() -> TileSpec:
    """A 0.5 x 0.5 x 0.3 block centred on the unit ground square (12 triangles)."""
    a, b, h = 0.25, 0.75, 0.3
    ground = quads("ground", [[(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]], display_color=(0.7, 0.5, 0.3))
    block = quads(
        "block",
        [
            [(a, a, h), (b, a, h), (b, b, h), (a, b, h)],
            [(a, a, 0), (b, a, 0), (b, a, h), (a, a, h)],
            [(b, a, 0), (b, b, 0), (b, b, h), (b, a, h)],
            [(b, b, 0), (a, b, 0), (a, b, h), (b, b, h)],
            [(a, b, 0), (a, a, 0), (a, a, h), (a, b, h)],
        ],
        display_color=(0.2, 0.6, 0.9),
    )
    return TileSpec([ground, block], tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0), name="Block")


def vgroove_tile() -> TileSpec:
    """A periodic 90-degree V-groove along y: z = |x - 1/2| over the unit square (4 triangles)."""
    groove = quads(
        "groove",
        [[(0, 0, 0.5), (0.5, 0, 0), (0.5, 1, 0), (0, 1, 0.5)], [(0.5, 0, 0), (1, 0, 0.5), (1, 1, 0.5), (0.5, 1, 0)]],
        display_color=(0.8, 0.4, 0.6),
    )
    return TileSpec([groove], tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0), name="Groove")


GGX_ROUGHNESS = 0.5


def ggx_plane_tile() -> TileSpec:
    mat = MaterialSpec(
        "ggx", diffuse=(0.0, 0.0, 0.0), specular=(1.0, 1.0, 1.0), roughness=GGX_ROUGHNESS, use_specular_workflow=True
    )
    plane = quads("plane", [[(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]], material="ggx")
    return TileSpec([plane], [mat], tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0), name="Plane")


TILES = {"block": block_tile, "groove": vgroove_tile}

# (view, light) pairs: (theta ring, azimuth) of each. Every list has a theta = 56.25 deg pair
# and pairs with visible shadows.
PAIRS = {
    "block": [
        ((0, 0), (1, 2)),  # near-normal view, light from +y at 33.75: shadow on the ground at -y
        ((2, 1), (2, 5)),  # view and light opposite at 56.25: shadows on the visible side
        ((1, 4), (2, 4)),  # light behind the viewer: shadows mostly hidden behind the block
        ((2, 6), (3, 0)),  # grazing light from +x (78.75): long shadow, seen from -y
        ((3, 3), (2, 2)),  # grazing view (78.75): only block tops and walls visible
        ((2, 0), (2, 0)),  # view = light (56.25): no visible shadow, hot-spot geometry
    ],
    "groove": [
        ((0, 0), (2, 0)),  # light from +x at 56.25: ridge shadow on the +x-facing face, the other dark
        ((2, 4), (1, 0)),  # view 56.25 from -x, light 33.75 from +x
        ((3, 0), (3, 1)),  # grazing view from +x (only the top of the +x-facing face), grazing light
        ((1, 0), (2, 4)),  # light 56.25 from -x: ridge shadow on the -x-facing face, seen from +x
        ((1, 2), (3, 1)),  # view along the groove, grazing light at 45 deg azimuth
        ((2, 1), (2, 2)),  # light along the groove: both faces lit, no shadow
    ],
}


# -- bakes and Mitsuba estimates (module-scoped: each computed once) --------------------------


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    """{(tile, shadows): BTF}, baked lazily."""
    root = tmp_path_factory.mktemp("mitsuba")
    cache = {}

    def get(tile: str, shadows: str, light_footprint: str = "cell"):
        key = (tile, shadows, light_footprint)
        if key not in cache:
            spec = {"plane": ggx_plane_tile, **TILES}[tile]()
            stage = write_tile_stage(root / f"{tile}.usda", spec)
            out = root / f"{tile}_{shadows}_btf.usda"
            usdbtf.bake(
                str(stage),
                out,
                BakeSettings(
                    directions=DIRS,
                    resolution=RES,
                    spp=SPP,
                    bounces=0,
                    shadows=shadows,
                    light_footprint=light_footprint,
                    keep_raw=True,
                ),
            )
            btf = usdbtf.open_btf(out)
            origin, size, z_ref, _ = footprint(spec)
            np.testing.assert_allclose(btf.record.tile_origin, origin, atol=1e-6)
            np.testing.assert_allclose(btf.record.tile_size, size, atol=1e-6)
            np.testing.assert_allclose(btf.record.reference_height, z_ref, atol=1e-6)
            np.testing.assert_allclose(btf.directions, DIRS.vectors, atol=1e-12)
            cache[key] = btf
        return cache[key]

    return get


class Estimate:
    """Mitsuba's texel means of one (view, light) pair and the variances of both renderers."""

    def __init__(self, samples: np.ndarray):
        # samples: (H, W, SPP, SPP, PER_STRATUM, 3)
        h, w = samples.shape[:2]
        self.mean = samples.mean(axis=(2, 3, 4))  # (H, W, 3)
        cell_var = samples.var(axis=4, ddof=1)  # (H, W, SPP, SPP, 3)
        self.low = samples.min(axis=(2, 3, 4))  # (H, W, 3)
        self.high = samples.max(axis=(2, 3, 4))
        # Cell grid of the whole image (rows = v, periodic), widened by one texel of cells.
        grid = cell_var.transpose(0, 2, 1, 3, 4).reshape(h * SPP, w * SPP, 3)
        grid = np.where(grid < CONSTANT_VARIANCE, 0.0, grid)
        widened = grid
        for axis in (0, 1):  # separable maximum over a (2 SPP + 1)^2 window of cells
            widened = np.max([np.roll(widened, k, axis=axis) for k in range(-SPP, SPP + 1)], axis=0)
        per_texel = widened.reshape(h, SPP, w, SPP, 3).sum(axis=(1, 3)) / SPP**4
        self.var_texel = per_texel * (1.0 + 1.0 / PER_STRATUM)  # usdbtf + Mitsuba, (H, W, 3)

    def flat(self, radius: int) -> np.ndarray:
        """(H, W) bool: all of Mitsuba's samples in the texel's (2 radius + 1)^2 neighbourhood
        (periodic) have the same value: no edge of any kind near the texel."""
        high, low = self.high, self.low
        for axis in (0, 1):
            high = np.max([np.roll(high, k, axis=axis) for k in range(-radius, radius + 1)], axis=0)
            low = np.min([np.roll(low, k, axis=axis) for k in range(-radius, radius + 1)], axis=0)
        return (high - low).max(axis=-1) < FLAT


@pytest.fixture(scope="module")
def mitsuba_estimates():
    """{(tile, o, i): Estimate}, rendered lazily; also collects ray counts and timings."""
    cache = {}
    tiles = {}
    stats = {"rays": 0, "seconds": 0.0}

    def get(tile: str, o: int, i: int) -> Estimate:
        key = (tile, o, i)
        if key not in cache:
            if tile not in tiles:
                spec = TILES[tile]()
                used = [DIRS.vectors[d(*v)] for v, _ in PAIRS[tile]] + [DIRS.vectors[d(*lt)] for _, lt in PAIRS[tile]]
                tiles[tile] = MitsubaTile(spec, copies_needed(spec, used))
            t0 = time.perf_counter()
            mt = tiles[tile]
            rays0 = mt.rays
            scene = mt.scene(DIRS.vectors[i])
            rng = np.random.default_rng(np.random.SeedSequence([7, o, i]))
            samples = mt.stratum_samples(scene, DIRS.vectors[o], RES, SPP, PER_STRATUM, rng)
            cache[key] = Estimate(samples)
            stats["rays"] += mt.rays - rays0
            stats["seconds"] += time.perf_counter() - t0
        return cache[key]

    yield get
    print(f"\nmitsuba: {stats['rays']} rays in {stats['seconds']:.2f} s for {len(cache)} (view, light) pairs")


def block_mean(a: np.ndarray, b: int) -> np.ndarray:
    h, w = a.shape[:2]
    return a.reshape(h // b, b, w // b, b, *a.shape[2:]).mean(axis=(1, 3))


def check(
    got: np.ndarray, est: Estimate, label: str, texels: np.ndarray, blocks: bool = True, texel_rtol: float = 0.0
) -> dict:
    """Compare usdbtf's image with Mitsuba's estimate: per texel where `texels` (H, W) is true,
    within Z_MAX sigma + ATOL + texel_rtol * |Mitsuba|; per BLOCK x BLOCK block and over the whole image
    (if `blocks`) within Z_MAX sigma + ATOL. Returns the statistics; raises AssertionError
    listing every failing comparison."""
    failures = []
    diff = got.astype(np.float64) - est.mean
    sigma_t = np.sqrt(est.var_texel)
    bad = (np.abs(diff) > Z_MAX * sigma_t + ATOL + texel_rtol * np.abs(est.mean)) & texels[..., None]
    for iv, iu, c in zip(*np.nonzero(bad)):
        failures.append(
            f"texel iv={iv} iu={iu} c={c}: usdbtf {got[iv, iu, c]:.6f} mitsuba {est.mean[iv, iu, c]:.6f}"
            f" (sigma {sigma_t[iv, iu, c]:.2e})"
        )
    sel = np.abs(diff[texels])
    stats = {
        "texels": int(texels.sum()),
        "texel_max_abs": float(sel.max(initial=0.0)),
        "texel_max_rel": float((sel / np.maximum(est.mean[texels], 1e-3)).max(initial=0.0)),
        "all_texels_max_abs": float(np.abs(diff).max()),
    }
    if blocks:
        # blocks: variance of a mean of n texels = sum of variances / n^2 = mean of variances / n
        db = block_mean(diff, BLOCK)
        sb = np.sqrt(block_mean(est.var_texel, BLOCK) / BLOCK**2)
        for bv, bu, c in zip(*np.nonzero(np.abs(db) > Z_MAX * sb + ATOL)):
            failures.append(
                f"block v={bv} u={bu} c={c}: usdbtf-mitsuba {db[bv, bu, c]:+.6f} (sigma {sb[bv, bu, c]:.2e})"
            )
        dg = diff.mean(axis=(0, 1))
        sg = np.sqrt(est.var_texel.mean(axis=(0, 1)) / diff[..., 0].size)
        for c in np.nonzero(np.abs(dg) > Z_MAX * sg + ATOL)[0]:
            failures.append(f"image mean c={c}: usdbtf-mitsuba {dg[c]:+.6f} (sigma {sg[c]:.2e})")
        stats.update(
            block_max_abs=float(np.abs(db).max()),
            block_max_sigma=float(sb.max()),
            block_max_z=float((np.abs(db) / (sb + ATOL)).max()),
            image_mean_diff=float(np.abs(dg).max()),
            image_sigma=float(sg.max()),
            image_z=float((np.abs(dg) / (sg + ATOL)).max()),
        )
    print(f"{label}: " + ", ".join(f"{k} {v:.3g}" for k, v in stats.items()))
    assert not failures, f"{label}: usdbtf differs from Mitsuba at {len(failures)} places:\n  " + "\n  ".join(
        failures[:30]
    )
    return stats


def pair_ids(tile):
    return [f"{tile}-o{v[0]}{v[1]}-i{lt[0]}{lt[1]}" for v, lt in PAIRS[tile]]


ALL_PAIRS = [(t, v, lt) for t in TILES for v, lt in PAIRS[t]]
ALL_IDS = [i for t in TILES for i in pair_ids(t)]


# -- the Mitsuba twin itself -----------------------------------------------------------------


def test_mitsuba_twin_brdfs_match_design():
    """Mitsuba's BSDFs used here equal docs/DESIGN.md section 2's pi f cos_i: twosided diffuse = kd cos_i;
    GGX roughconductor 'none' = pi D G1(wi) G1(wo) / (4 cos_o), separable Smith G and F = 1."""
    a = GGX_ROUGHNESS**2
    a2 = a * a
    ggx = mi.load_dict(
        {"type": "twosided", "bsdf": {"type": "roughconductor", "distribution": "ggx", "alpha": a, "material": "none"}}
    )
    lam = mi.load_dict(
        {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}}
    )
    g1 = lambda c: 2 * c / (c + math.sqrt(a2 + (1 - a2) * c * c))  # noqa: E731
    for o in range(len(DIRS)):
        for i in range(len(DIRS)):
            wo, wi = DIRS.vectors[o], DIRS.vectors[i]
            si = mi.SurfaceInteraction3f()
            si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
            si.n = mi.Normal3f(0, 0, 1)
            si.wi = mi.Vector3f(*wo)
            h = (wo + wi) / np.linalg.norm(wo + wi)
            dist = a2 / (math.pi * (h[2] ** 2 * (a2 - 1) + 1) ** 2)
            expected = math.pi * dist * g1(wi[2]) * g1(wo[2]) / (4 * wo[2])
            got = math.pi * ggx.eval(mi.BSDFContext(), si, mi.Vector3f(*wi))[0]
            assert got == pytest.approx(expected, rel=2e-5, abs=1e-7), (o, i)
            got = math.pi * np.array(lam.eval(mi.BSDFContext(), si, mi.Vector3f(*wi)))
            np.testing.assert_allclose(got, np.array([0.7, 0.5, 0.3]) * wi[2], rtol=2e-6)


# -- the comparisons ---------------------------------------------------------------------------


@pytest.mark.parametrize("tile, view, light", ALL_PAIRS, ids=ALL_IDS)
def test_exact_shadows_match_mitsuba(bakes, mitsuba_estimates, tile, view, light):
    """usdbtf (--shadows exact) equals Mitsuba per 4 x 4 block and over the image within
    Z_MAX sigma + ATOL, and to ATOL per texel wherever no edge lies within one texel."""
    o, i = d(*view), d(*light)
    est = mitsuba_estimates(tile, o, i)
    check(bakes(tile, "exact").raw_image(o, i), est, f"{tile} exact o={view} i={light}", est.flat(1))


@pytest.mark.parametrize("tile, view, light", ALL_PAIRS, ids=ALL_IDS)
def test_vsm_shadows_match_mitsuba_away_from_edges(bakes, mitsuba_estimates, tile, view, light):
    """usdbtf (--shadows vsm) equals Mitsuba per texel wherever no edge lies within
    VSM_CLEARANCE texels, within VSM_RTOL of the value (module docstring)."""
    o, i = d(*view), d(*light)
    est = mitsuba_estimates(tile, o, i)
    check(
        bakes(tile, "vsm").raw_image(o, i),
        est,
        f"{tile} vsm o={view} i={light}",
        est.flat(VSM_CLEARANCE),
        blocks=False,
        texel_rtol=VSM_RTOL,
    )


def test_flat_ggx_plane_matches_mitsuba_for_every_pair(bakes):
    """A flat GGX plane (kd 0, F0 1, roughness 0.5) with the lobe at the light itself
    (`--light-footprint point`): every texel of every (view, light) image equals Mitsuba's
    roughconductor. The value is the same at every point, so Mitsuba needs only a few rays per
    pair and there is no sampling noise: rtol 2e-5 (float32 in both; measured 2.4e-6)."""
    btf = bakes("plane", "exact", "point")
    spec = ggx_plane_tile()
    mt = MitsubaTile(spec, copies=1)
    rng = np.random.default_rng(3)
    worst = 0.0
    for i in range(len(DIRS)):
        scene = mt.scene(DIRS.vectors[i])
        for o in range(len(DIRS)):
            values = mt.sample_values(scene, DIRS.vectors[o], rng.random((3, 2)))
            assert np.ptp(values, axis=0).max() <= 1e-6 * max(1.0, values.max())
            img = btf.raw_image(o, i)
            np.testing.assert_allclose(
                img, np.broadcast_to(values[0], img.shape), rtol=2e-5, atol=1e-6, err_msg=f"view {o} light {i}"
            )
            worst = max(worst, float((np.abs(img - values[0]) / np.maximum(values[0], 1e-6)).max()))
    print(f"GGX plane: {len(DIRS) ** 2} pairs, max relative difference {worst:.2e}, {mt.rays} rays")


def test_flat_ggx_plane_with_the_cell_footprint_is_mitsubas_lobe_averaged_over_the_cell(bakes):
    """The same plane under the default `--light-footprint cell` (docs/DESIGN.md section 4): each
    image equals the mean of Mitsuba's roughconductor lit from each of the light's SPP x SPP
    strata in turn (written out from the contract in test_known_answers, not taken from usdbtf), for
    every light and a quarter of the views; same tolerance as the point test."""
    btf = bakes("plane", "exact")
    mt = MitsubaTile(ggx_plane_tile(), copies=1)
    rng = np.random.default_rng(4)
    views = range(0, len(DIRS), 4)
    scene = mt.scene(DIRS.vectors[0])
    for i in range(len(DIRS)):
        sums = np.zeros((len(views), 3))
        for w in cell_stratum_centres(*DIRS.grid, *divmod(i, DIRS.grid[1]), SPP):
            mt.set_light(scene, w)
            for n, o in enumerate(views):
                sums[n] += mt.sample_values(scene, DIRS.vectors[o], rng.random((1, 2)))[0]
        for n, o in enumerate(views):
            img = btf.raw_image(o, i)
            np.testing.assert_allclose(
                img, np.broadcast_to(sums[n] / SPP**2, img.shape), rtol=2e-5, atol=1e-6, err_msg=f"view {o} light {i}"
            )


# -- the ground truth's geometry, rendered by Mitsuba from `usdbtf instance`'s layer -----------


def _mitsuba_meshes_of(layer: Path) -> list:
    """Every active mesh of a USD layer as a Mitsuba mesh (read here with pxr alone, not usdbtf's
    reader): triangles in world space, their displayColor as a two-sided diffuse reflectance."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(layer))
    xforms = UsdGeom.XformCache()
    meshes = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
        assert (counts == 3).all()  # the instanced layer writes triangles
        world = np.array(xforms.GetLocalToWorldTransform(prim), np.float64).reshape(4, 4)
        points = np.asarray(mesh.GetPointsAttr().Get(), np.float64) @ world[:3, :3] + world[3, :3]
        corners = points[np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)]
        color = np.asarray(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayColor").Get(), np.float32)
        bsdf = {
            "type": "twosided",
            "bsdf": {"type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}},
        }
        m = ms._mi_mesh(str(prim.GetPath()), corners, bsdf)
        m.add_attribute("vertex_color", 3, dr.scalar.ArrayXf(color.reshape(-1, 3).ravel()))
        meshes.append(m)
    return meshes


def test_the_ground_truths_geometry_renders_in_mitsuba_as_in_usdbtf(tmp_path):
    """The block tile instanced on a quad (`usdbtf instance`), seen straight down in an orthographic
    view that stays on the quad, under a delta sun and a constant dome with 2 bounces: Mitsuba's
    path tracer (max_depth 4) on the written layer's triangles and usdbtf's `--method
    ground-truth` agree in the image's mean within 1.5 % (measured: 0.3 %), in the spread of its
    pixels (the block's shadows and faces) within 5 % (0.3 %), and in every one of 4 x 4 blocks
    within 4 % of the mean (1.4 %)."""
    import render_scenes as rs

    from usdbtf.tools.instance import instance_scene
    from usdbtf.tools.render import render

    tile = write_tile_stage(tmp_path / "block.usda", block_tile())
    bake = tmp_path / "block_btf.usda"
    usdbtf.bake(str(tile), bake, BakeSettings(directions=grid_directions(4, 8), resolution=(4, 4), spp=2, bounces=0))
    light, intensity, dome, span = np.array([0.3, -0.4, 0.85]), 2.0, 0.2, 2.0
    scene = rs.quad_scene(tmp_path / "scene.usda", bake, 3.0, (0.0, 0.0, 1.0), light, intensity, dome, span)
    layer = tmp_path / "instanced.usda"
    instance_scene(str(scene), str(layer))
    ours = np.mean(
        [render(scene, method="ground-truth", resolution=(32, 32), spp=64, bounces=2, seed=s)[..., :3] for s in (0, 1)],
        axis=0,
    )
    centre = np.array([1.5, 1.5, 0.0])
    mi_scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 4, "rr_depth": 100},
            "sensor": {
                "type": "orthographic",
                "to_world": mi.ScalarTransform4f().look_at(
                    origin=list(centre + [0, 0, 2.0]), target=list(centre), up=[0, 1, 0]
                )
                @ mi.ScalarTransform4f().scale([span / 2, span / 2, 1.0]),
                "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": 256},
            },
            "sun": {"type": "directional", "direction": list(-light / np.linalg.norm(light)), "irradiance": intensity},
            "sky": {"type": "constant", "radiance": dome},
            **{f"mesh{k}": m for k, m in enumerate(_mitsuba_meshes_of(layer))},
        }
    )
    theirs = np.array(mi.render(mi_scene, seed=3), np.float64)[..., :3]
    assert ours.mean() == pytest.approx(theirs.mean(), rel=0.015)
    assert ours.std() == pytest.approx(theirs.std(), rel=0.05)
    blocks = lambda a: a.reshape(4, 8, 4, 8, 3).mean(axis=(1, 3, 4))  # noqa: E731
    assert np.abs(blocks(ours) - blocks(theirs)).max() < 0.04 * ours.mean()
