"""Known answers of the direct-light bake (docs/DESIGN.md sections 2-5)."""

from __future__ import annotations

import numpy as np
import pytest

import usdbtf
from usdbtf.core.directions import explicit_directions, grid_directions
from usdbtf.core.settings import BakeSettings
from usdbtf.core.tilespec import MaterialSpec, MeshSpec, TileSpec, grid_mesh
from usdbtf.usd.tile_writer import write_tile_stage

# direct light only; the simulation is checked on the raw values (keep_raw, raw_image), not the codec
SMALL = dict(directions=grid_directions(4, 8), resolution=(8, 8), spp=2, bounces=0, keep_raw=True)


def box_mesh(name, lo, hi, **kwargs) -> MeshSpec:
    """Closed axis-aligned box from corner lo to corner hi (6 quads)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    p = np.array(
        [
            [x0, y0, z0],
            [x1, y0, z0],
            [x1, y1, z0],
            [x0, y1, z0],
            [x0, y0, z1],
            [x1, y0, z1],
            [x1, y1, z1],
            [x0, y1, z1],
        ],
        float,
    )
    quads = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    return MeshSpec(name, p, np.full(6, 4), np.array(quads).ravel(), **kwargs)


def block_tile(height=0.25, width=0.3, kd=0.8) -> TileSpec:
    lo, hi = 0.5 - width / 2, 0.5 + width / 2
    return TileSpec(
        [
            grid_mesh("ground", 4, 4, display_color=(kd, kd, kd)),
            box_mesh("block", (lo, lo, 0.0), (hi, hi, height), display_color=(kd, kd, kd)),
        ],
        tile_size=(1.0, 1.0),
        tile_origin=(0.0, 0.0),
    )


def bake_spec(tmp_path, spec, name="tile", stage_kwargs=None, **settings):
    stage = write_tile_stage(tmp_path / f"{name}.usda", spec, **(stage_kwargs or {}))
    opts = dict(SMALL)
    opts.update(settings)
    usdbtf.bake(str(stage), tmp_path / f"{name}_btf.usda", BakeSettings(**opts))
    return usdbtf.open_btf(tmp_path / f"{name}_btf.usda")


def all_images(btf):
    d = len(btf.directions)
    return np.array([[btf.raw_image(o, i) for i in range(d)] for o in range(d)])  # (Do, Di, H, W, 3)


@pytest.mark.parametrize("shadows", ["vsm", "exact"])
def test_flat_lambertian_plane_gives_kd_cos_theta_i(tmp_path, shadows):
    kd = (0.5, 0.25, 1.0)
    spec = TileSpec([grid_mesh("plane", 1, 1, display_color=kd)])
    btf = bake_spec(tmp_path, spec, shadows=shadows)
    images = all_images(btf)
    cos_i = btf.directions[:, 2]
    expected = cos_i[None, :, None, None, None] * np.asarray(kd)
    np.testing.assert_allclose(images, np.broadcast_to(expected, images.shape), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("spp, resolution", [(9, (8, 8)), (64, (2, 1))])
def test_flat_plane_at_many_samples_per_texel(tmp_path, spp, resolution):
    """Past 8x8 samples the kernel's blocks hold fewer texels (one at the 64x64 maximum)."""
    kd = (0.5, 0.25, 1.0)
    spec = TileSpec([grid_mesh("plane", 1, 1, display_color=kd)])
    btf = bake_spec(tmp_path, spec, spp=spp, resolution=resolution, directions=grid_directions(2, 4))
    images = all_images(btf)
    expected = btf.directions[:, 2][None, :, None, None, None] * np.asarray(kd)
    np.testing.assert_allclose(images, np.broadcast_to(expected, images.shape), rtol=1e-5, atol=1e-6)


def reference_ggx_pi_f_cos(wo, wi, kd, f0, roughness):
    """pi * f * cos_i on a flat plane with normal +z, from the textbook GGX formulas."""
    a2 = roughness**4
    h = wo + wi
    h /= np.linalg.norm(h)
    cos_o, cos_i, cos_h = wo[2], wi[2], h[2]
    d = a2 / (np.pi * (cos_h**2 * (a2 - 1) + 1) ** 2)

    def g1(c):
        tan2 = (1 - c * c) / (c * c)
        return 2 / (1 + np.sqrt(1 + a2 * tan2))

    f = f0 + (1 - f0) * (1 - wi @ h) ** 5
    brdf = kd / np.pi + f * d * g1(cos_i) * g1(cos_o) / (4 * cos_i * cos_o)
    return np.pi * brdf * cos_i


def cell_stratum_centres(n_theta, n_phi, k, j, m):
    """The m x m equal-solid-angle strata centres of grid direction (k, j)'s cell (docs/DESIGN.md
    section 4), written out here from the contract: uniform in cos theta over the ring, in phi
    over the sector."""
    c0, c1 = np.cos(k * np.pi / 2 / n_theta), np.cos((k + 1) * np.pi / 2 / n_theta)
    out = []
    for a in range(m):
        cos_t = c0 - (a + 0.5) / m * (c0 - c1)
        for b in range(m):
            phi = (j - 0.5 + (b + 0.5) / m) * 2 * np.pi / n_phi
            s = np.sqrt(1 - cos_t**2)
            out.append([s * np.cos(phi), s * np.sin(phi), cos_t])
    return np.array(out)


@pytest.mark.parametrize("footprint", ["point", "cell"])
def test_flat_ggx_plane_gives_pi_f_cos_theta_i(tmp_path, footprint):
    """At the light itself (point), or with the lobe averaged over the light's cell (cell: the 2 x
    2 samples of a texel take the cell's 4 strata) and the diffuse term at the light."""
    kd, f0, rough = np.array([0.2, 0.1, 0.05]), np.array([0.3, 0.5, 0.9]), 0.5
    mat = MaterialSpec("ggx", diffuse=tuple(kd), specular=tuple(f0), roughness=rough, use_specular_workflow=True)
    spec = TileSpec([grid_mesh("plane", 1, 1, material="ggx")], [mat])
    btf = bake_spec(tmp_path, spec, light_footprint=footprint)
    dirs = btf.directions
    black = np.zeros(3)
    for o in range(len(dirs)):
        for i in range(len(dirs)):
            if footprint == "point":
                expected = reference_ggx_pi_f_cos(dirs[o], dirs[i], kd, f0, rough)
            else:
                lobe = [
                    reference_ggx_pi_f_cos(dirs[o], w, black, f0, rough)
                    for w in cell_stratum_centres(4, 8, *divmod(i, 8), 2)
                ]
                expected = kd * dirs[i, 2] + np.mean(lobe, axis=0)
            np.testing.assert_allclose(btf.raw_image(o, i), np.broadcast_to(expected, (8, 8, 3)), rtol=2e-5, atol=1e-6)


def test_the_cell_footprint_keeps_a_glossy_planes_energy_at_grazing_views():
    """A flat glossy plane (kd 0.2, F0 0.3, roughness 0.3) seen from every ring of the 8x16 grid:
    the light it reflects, as the renderer integrates it from the grid lights (sum of BTF x the
    cell's solid angle / pi), against the integral of its BRDF (a 256 x 512 quadrature of the
    vectorised BRDF, itself checked against the textbook above). With the lobe at the lights
    (point) the sum overshoots wherever the lobe is narrower than a cell: measured 1.3x at 51 deg,
    1.8x at 62, 2.9x at 73, 7.3x at 84 (the mirror direction falls on a grid light). With the lobe
    averaged over the cell at 6 x 6 samples: within 0.3 % up to 62 deg, 2.6 % low at 73, and 26 %
    low at 84 deg, where the lobe is narrower than a stratum (it converges there with more
    samples: 0.995 at 24 x 24)."""
    from usdbtf.core.brdf import evaluate_pi_f_cos, view_specular_factor
    from usdbtf.core.light_cells import direction_solid_angles
    from usdbtf.core.materials import ShadingInputs
    from usdbtf.shade.direct import ViewSamples, light_strata, shade_view
    from usdbtf.shade.visibility import MapFrame

    grid, n = (8, 16), 36
    kd, f0, roughness = 0.2, 0.3, 0.3
    alpha2 = roughness**4
    dirs = grid_directions(*grid)
    fine = grid_directions(256, 512).vectors
    fine_omega = direction_solid_angles((256, 512))
    frame = MapFrame(0.0, 0.0, 1.0, 1.0, 0.0, 1, 1)
    up = np.tile([0.0, 0.0, 1.0], (n, 1))
    ratios = {}
    for k in range(grid[0]):
        wo = dirs.vectors[k * grid[1]]
        m = len(fine)
        inputs = ShadingInputs(np.full((m, 3), kd), np.full((m, 3), f0), np.full(m, roughness**2), np.ones(m, bool))
        exact = (
            evaluate_pi_f_cos(np.tile([0.0, 0.0, 1.0], (m, 1)), np.tile(wo, (m, 1)), fine, inputs)[:, 0] @ fine_omega
        )
        view = ViewSamples(
            np.ones(n, bool), np.zeros((n, 3)), up, up, np.full(n, wo[2]),
            np.full(n, float(view_specular_factor(wo[2], alpha2))), np.full((n, 3), kd), np.full((n, 3), f0),
            np.full(n, alpha2), np.ones(n, bool),
        )  # fmt: skip
        for footprint in ("point", "cell"):
            strata = light_strata(dirs, n, footprint)
            ones = np.ones((len(dirs), n), np.float32)
            values = shade_view(view, wo, dirs.vectors, n, frame, visibility=ones, strata=strata)[0, :, 0]
            ratios[footprint, k] = values @ direction_solid_angles(grid) / exact
    assert ratios["point", 7] > 5.0 and ratios["point", 6] > 2.5
    for k in range(6):
        assert abs(ratios["cell", k] - 1) < 0.01, (k, ratios["cell", k])
    assert abs(ratios["cell", 6] - 1) < 0.05 and 0.6 < ratios["cell", 7] < 1.0


@pytest.mark.parametrize("shadows", ["vsm", "exact"])
@pytest.mark.parametrize("theta_deg", [30.0, 60.0])
def test_block_casts_shadow_of_analytic_length(tmp_path, shadows, theta_deg):
    height, width, kd = 0.2, 0.3, 0.8
    t = np.radians(theta_deg)
    view = np.array([0.0, 0.0, 1.0])
    light = np.array([np.sin(t), 0.0, np.cos(t)])  # light from +x: the shadow falls toward -x
    btf = bake_spec(
        tmp_path,
        block_tile(height, width, kd),
        shadows=shadows,
        directions=explicit_directions([view, light]),
        resolution=(64, 64),
        spp=3,
    )
    img = btf.raw_image(0, 1)[..., 0]
    x = (np.arange(64) + 0.5) / 64
    rows = np.abs(x - 0.5) < width / 2 - 0.03  # rows crossing the block, away from its sides
    ground = x < 0.5 - width / 2  # texels on the -x side of the block
    lit = kd * np.cos(t)
    shadowed_fraction = 1.0 - img[np.ix_(rows, ground)] / lit
    length = shadowed_fraction.sum(axis=1) / 64  # metres of shadow along each row
    np.testing.assert_allclose(length, height * np.tan(t), atol=1.5 / 64)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_grazing_ray_crosses_thirty_cells_to_the_block_it_must_hit(tmp_path, threads):
    from usdbtf.core.trace import PeriodicTracer
    from usdbtf.usd.read import read_tile

    # Level at z = 0.1 beside the blocks (y = 0.05), drifting 0.01 in y per tile in x: it reaches
    # the -y face of a block (y = 0.35) after 30 tiles, at x = 30.5, inside that block's x range.
    scene = read_tile(str(write_tile_stage(tmp_path / "block.usda", block_tile(height=0.25, width=0.3))))
    tracer = PeriodicTracer(scene, threads=threads)
    direction = np.array([1.0, 0.01, 0.0]) / np.hypot(1.0, 0.01)
    n = 50000  # enough rays for every thread
    origins = np.tile([0.5, 0.05, 0.1], (n, 1)) + np.c_[np.zeros(n), np.zeros(n), np.linspace(0, 0.1, n)]
    hits = tracer.intersect(origins, np.tile(direction, (n, 1)))
    assert np.all(hits.tri >= 0)
    np.testing.assert_allclose(hits.t, 30.0 * np.hypot(1.0, 0.01), rtol=1e-6)
    corners = scene.corners[hits.tri]
    assert np.allclose(corners[..., 1], 0.35)  # the -y face
    short = np.where(np.arange(n) % 2 == 0, 29.0, 31.0)
    assert np.array_equal(tracer.occluded(origins, np.tile(direction, (n, 1)), short), np.arange(n) % 2 == 1)
    # Exactly along x it never reaches a block: given up after the crossing limit, as escaped.
    assert np.all(tracer.intersect(origins[:10], np.tile([1.0, 0.0, 0.0], (10, 1))).tri < 0)


def test_vmf_of_a_plane_below_the_reference_plane_is_h_over_cos_theta(tmp_path):
    h = 0.3
    spec = TileSpec(
        [grid_mesh("plane", 2, 2, display_color=(1, 1, 1))],
        tile_size=(1.0, 1.0),
        tile_origin=(0.0, 0.0),
        reference_height=h,
    )
    btf = bake_spec(tmp_path, spec)
    for d, w in enumerate(btf.directions):
        np.testing.assert_allclose(btf.vmf(d), h / w[2], rtol=1e-5)
    # The plane is still lit everywhere: the BTF is cos(theta_i) as for a plane at the reference.
    np.testing.assert_allclose(btf.raw_image(3, 20), btf.directions[20, 2], rtol=1e-5)


def test_see_through_tile_has_infinite_vmf_and_zero_btf(tmp_path):
    # A strip covering half the footprint: the other half is a hole at normal view.
    strip = grid_mesh("strip", 2, 2, size=(0.5, 1.0), display_color=(1, 1, 1))
    spec = TileSpec([strip], tile_size=(1.0, 1.0), tile_origin=(0.0, 0.0))
    btf = bake_spec(tmp_path, spec, directions=explicit_directions([[0, 0, 1]]))
    vmf, img = btf.vmf(0), btf.raw_image(0, 0)
    assert np.all(np.isinf(vmf[:, 4:])) and np.all(vmf[:, :4] == 0)
    assert np.all(img[:, 4:] == 0) and np.allclose(img[:, :4], 1.0)


def test_shifting_by_half_a_tile_rolls_every_image(tmp_path):
    spec = block_tile()
    base = bake_spec(tmp_path, spec, name="base", resolution=(16, 16), spp=3)
    # The same geometry moved by half a tile in x, with the footprint left in place: the block now
    # straddles the border and the ground overhangs it, so periodic copies must fill the tile.
    moved = block_tile()
    moved.tile_origin = (-0.5, 0.0)  # the writer moves the origin with the offset: keep it at 0
    shifted = bake_spec(
        tmp_path, moved, name="shifted", resolution=(16, 16), spp=3, stage_kwargs=dict(offset=(0.5, 0.0, 0.0))
    )
    assert shifted.record.tile_origin == pytest.approx((0.0, 0.0))
    reseeded = bake_spec(tmp_path, spec, name="reseeded", resolution=(16, 16), spp=3, seed=1)
    a = all_images(base)
    rolled = np.roll(a, 8, axis=3)
    b = all_images(shifted)
    # The jitter pattern stays with the footprint, so the shifted bake differs from the rolled one
    # by sampling noise at edges: no more than the same bake with another seed differs from it.
    shift_error = np.abs(rolled - b).mean()
    noise = np.abs(a - all_images(reseeded)).mean()
    assert 0 < noise and shift_error < 1.25 * noise
    for d in range(len(base.directions)):
        np.testing.assert_allclose(np.roll(base.vmf(d), 8, axis=1), shifted.vmf(d), rtol=1e-5, atol=1e-6)


def _flat_5x5(a, tol):
    """(..., H, W) bool: the periodic 5x5 neighbourhood of each texel varies by less than tol."""
    pad = np.pad(a, [(0, 0)] * (a.ndim - 2) + [(2, 2), (2, 2)], mode="wrap")
    windows = np.lib.stride_tricks.sliding_window_view(pad, (5, 5), axis=(-2, -1))
    return windows.max(axis=(-1, -2)) - windows.min(axis=(-1, -2)) < tol


def test_exact_and_vsm_agree_away_from_shadow_edges(tmp_path):
    spec = block_tile()
    opts = dict(resolution=(32, 32), spp=2)
    vsm_bake = bake_spec(tmp_path, spec, name="vsm", shadows="vsm", **opts)
    vsm = all_images(vsm_bake)[..., 0]
    exact = all_images(bake_spec(tmp_path, spec, name="exact", shadows="exact", **opts))[..., 0]
    # Away from edges: the exact image is uniform around the texel (no shadow or occlusion edge),
    # and so is the view's depth (a filtered shadow map blurs across depth discontinuities).
    depth = np.array([vsm_bake.vmf(o) for o in range(len(vsm_bake.directions))])
    away = _flat_5x5(exact, 1e-3) & _flat_5x5(depth, 0.02)[:, None]
    assert away.mean() > 0.5
    np.testing.assert_allclose(vsm[away], exact[away], atol=0.02)


def test_y_up_centimetre_copy_bakes_like_z_up_metre_original(tmp_path):
    spec = block_tile()
    z_up = bake_spec(tmp_path, spec, name="zup")
    y_up = bake_spec(tmp_path, spec, name="yup", stage_kwargs=dict(up_axis="Y", meters_per_unit=0.01))
    assert y_up.record.tile_size == pytest.approx(z_up.record.tile_size)
    a, b = all_images(z_up), all_images(y_up)
    assert np.mean(np.abs(a - b) > 1e-3) < 0.002
    for d in range(len(z_up.directions)):
        np.testing.assert_allclose(y_up.vmf(d), z_up.vmf(d), rtol=1e-4)


def test_same_seed_same_numbers_other_seed_other_jitter(tmp_path):
    spec = block_tile()
    a = all_images(bake_spec(tmp_path, spec, name="a", seed=7))
    b = all_images(bake_spec(tmp_path, spec, name="b", seed=7))
    c = all_images(bake_spec(tmp_path, spec, name="c", seed=8))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_eval_at_texel_centres_and_grid_directions_equals_image(tmp_path):
    btf = bake_spec(tmp_path, block_tile())
    w, h = btf.resolution
    iv, iu = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    u, v = (iu.ravel() + 0.5) / w, (iv.ravel() + 0.5) / h
    for o, i in [(0, 0), (5, 17), (30, 9)]:
        n = len(u)
        got = btf.eval(u, v, np.tile(btf.directions[o], (n, 1)), np.tile(btf.directions[i], (n, 1)))
        np.testing.assert_allclose(got.reshape(h, w, 3), btf.image(o, i), rtol=1e-5, atol=1e-6)


def test_vectorised_brdf_matches_textbook_ggx():
    from usdbtf.core.brdf import evaluate_pi_f_cos
    from usdbtf.core.materials import ShadingInputs

    dirs = grid_directions(4, 8).vectors
    wo, wi = np.repeat(dirs, len(dirs), axis=0), np.tile(dirs, (len(dirs), 1))
    kd, f0, rough = np.array([0.2, 0.1, 0.05]), np.array([0.3, 0.5, 0.9]), 0.5
    n = len(wo)
    inputs = ShadingInputs(np.tile(kd, (n, 1)), np.tile(f0, (n, 1)), np.full(n, rough**2), np.ones(n, bool))
    got = evaluate_pi_f_cos(np.tile([0.0, 0.0, 1.0], (n, 1)), wo, wi, inputs)
    expected = np.array([reference_ggx_pi_f_cos(a, b, kd, f0, rough) for a, b in zip(wo, wi)])
    np.testing.assert_allclose(got, expected, rtol=2e-6)


def test_a_glossy_point_lit_from_behind_its_shading_normal_is_black_not_nan():
    """The direct kernel floors n.wi at 1e-6 for a light behind the shading normal (whose
    visibility is then 0). That floor can push the GGX term's n.h past 1, onto D's pole, and
    infinity times a visibility of 0 was NaN: a colored_bumps bake at 64x64 texels, 2x2 samples
    and 16x32 directions was refused for it. These are the four samples of its texel (35, 19) in
    view 420, bit for bit, lit by light 308 (the normals tilt away from it: n.wi = -0.15)."""
    from usdbtf.core.brdf import evaluate_pi_f_cos
    from usdbtf.core.materials import ShadingInputs
    from usdbtf.shade.direct import ViewSamples, shade_view
    from usdbtf.shade.visibility import MapFrame

    dirs = grid_directions(16, 32).vectors
    wo, wi = dirs[420], dirs[308]
    normal = np.array(
        [
            [float.fromhex(x) for x in n]
            for n in [
                ("0x1.dcc186p-2", "0x1.19c670p-1", "0x1.62db1cp-1"),
                ("0x1.fc560cp-2", "0x1.0a6fdcp-1", "0x1.63be84p-1"),
                ("0x1.a16b7cp-2", "0x1.2b6b8ap-1", "0x1.67121ap-1"),
                ("0x1.e9c572p-2", "0x1.0e1caep-1", "0x1.6776d6p-1"),
            ]
        ]
    )
    n_dot_wo = np.array(
        [float.fromhex(x) for x in ("0x1.bb010ep-1", "0x1.bb87aap-1", "0x1.b3c80ap-1", "0x1.b89670p-1")]
    )
    spec_o = np.array([float.fromhex(x) for x in ("0x1.273ce0p-2", "0x1.26e4cap-2", "0x1.2c0bc4p-2", "0x1.28d450p-2")])
    alpha2 = np.full(4, float.fromhex("0x1.a36e32p-6"))  # roughness 0.4
    kd, f0 = np.array([0.7, 0.55, 0.06]), np.full(3, 0.04)
    view = ViewSamples(
        valid=np.ones(4, bool),
        position=np.zeros((4, 3)),
        normal=normal,
        geometric_normal=normal,
        n_dot_wo=n_dot_wo,
        spec_o=spec_o,
        diffuse=np.tile(kd, (4, 1)),
        f0=np.tile(f0, (4, 1)),
        alpha2=alpha2,
        specular=np.ones(4, bool),
    )
    frame = MapFrame(0.0, 0.0, 1.0, 1.0, 0.0, 1, 1)
    lights = np.stack([wi, wo])  # from behind, and from the viewer (in front of every sample)
    got = shade_view(view, wo, lights, 4, frame, visibility=np.ones((2, 4), np.float32))[0]
    assert (normal @ wi < 0).all() and np.array_equal(got[0], np.zeros(3, np.float32))
    inputs = ShadingInputs(view.diffuse, view.f0, np.sqrt(alpha2), np.ones(4, bool))
    expected = evaluate_pi_f_cos(normal, np.tile(wo, (4, 1)), np.tile(wo, (4, 1)), inputs).mean(axis=0)
    np.testing.assert_allclose(got[1], expected, rtol=1e-5)


def test_direction_weights_are_continuous_through_the_pole_and_agree_with_the_renderers():
    """On the grid, inside the first ring the weights blend toward the pole (docs/FORMAT.md section
    3): at the zenith they no longer depend on which phi atan2 gives (+0 and -0 gave directions
    11 degrees apart on the 8 x 16 grid, the first ring's 0 and 180 degrees), they are continuous
    as a direction crosses the pole along a meridian (the zenith itself, whose phi is undefined,
    takes the meridian of phi 0), and at a first-ring direction they pick it alone. The
    renderer's kernel (usdbtf.renderer.lookup.direction_weights) gives the same weights."""
    from usdbtf.renderer.lookup import direction_weights

    directions = grid_directions(8, 16)

    def dense(w):
        idx, wts = directions.interpolation(np.asarray(w, float))
        out = np.zeros((len(idx), len(directions.vectors)))
        np.add.at(out, (np.arange(len(idx))[:, None], idx), wts)
        return out

    zenith = dense([[0.0, 0.0, 1.0], [-0.0, -0.0, 1.0], [0.0, -0.0, 1.0]])
    np.testing.assert_allclose(zenith[1], zenith[0], atol=1e-12)
    np.testing.assert_allclose(zenith[2], zenith[0], atol=1e-12)
    # A path across the pole, along phi = 30 degrees and on through 210.
    t = np.linspace(-0.2, 0.2, 400)  # not through the zenith itself
    path = np.column_stack([np.sin(t) * np.cos(np.radians(30)), np.sin(t) * np.sin(np.radians(30)), np.cos(t)])
    steps = np.abs(np.diff(dense(path), axis=0)).sum(axis=1)
    assert steps.max() < 0.05, steps.max()  # 1 milliradian steps: no jump
    np.testing.assert_allclose(dense(directions.vectors[:16]), np.eye(len(directions.vectors))[:16], atol=1e-9)
    rng = np.random.default_rng(2)
    w = rng.normal(size=(300, 3))
    w[:, 2] = np.abs(w[:, 2]) * 30  # many inside the first ring
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    idx, wts = directions.interpolation(w)
    vectors = np.ascontiguousarray(directions.vectors, np.float64)
    for n in range(len(w)):
        ki, kw = np.empty(4, np.int64), np.empty(4)
        direction_weights(w[n, 0], w[n, 1], w[n, 2], 8, 16, vectors, ki, kw)
        np.testing.assert_array_equal(ki, idx[n])
        np.testing.assert_allclose(kw, wts[n], atol=1e-12)


def test_cell_strata_tile_each_cell_and_every_texel_takes_each_stratum_once():
    """cell_strata's strata lie inside their direction's cell and have equal solid angle (their cos
    theta are evenly spaced across the ring); light_strata gives a texel's spp^2 samples each
    stratum once, and under `point`, off the grid or at one sample the light itself."""
    from usdbtf.core.directions import cell_strata
    from usdbtf.shade.direct import light_strata

    dirs = grid_directions(4, 8)
    strata = cell_strata(dirs, 3)
    theta = np.degrees(np.arccos(strata[..., 2]))
    phi = np.degrees(np.arctan2(strata[..., 1], strata[..., 0]))
    k, j = np.divmod(np.arange(32), 8)
    assert ((theta >= 22.5 * k[:, None]) & (theta <= 22.5 * (k[:, None] + 1))).all()
    off = (phi - 45.0 * j[:, None] + 180.0) % 360.0 - 180.0
    assert (np.abs(off) <= 22.5).all()
    steps = np.diff(strata[..., 2].reshape(32, 3, 3)[:, :, 0], axis=1)
    np.testing.assert_allclose(steps, steps[:, :1].repeat(2, axis=1))
    per_sample = light_strata(dirs, 9, "cell")
    for i in range(32):
        assert sorted(map(tuple, per_sample[i])) == sorted(map(tuple, strata[i]))
    assert len({tuple(r) for r in per_sample[5, :3]}) == 3  # a sample row does not keep one stratum row
    listed = explicit_directions(dirs.vectors)
    for d, same in (
        (dirs, light_strata(dirs, 9, "point")),
        (dirs, light_strata(dirs, 1, "cell")),
        (listed, light_strata(listed, 9, "cell")),
    ):
        np.testing.assert_array_equal(same, np.repeat(d.vectors[:, None], same.shape[1], axis=1))


def test_bakes_recorded_before_the_light_footprint_read_as_point():
    old = {k: v for k, v in BakeSettings().to_full_json().items() if k != "light_footprint"}
    assert BakeSettings.from_full_json(old).light_footprint == "point"
    assert BakeSettings.from_full_json(BakeSettings().to_full_json()).light_footprint == "cell"
