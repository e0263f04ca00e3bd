"""Ray marching through the shell against the VMF (paper 3.3, Figure 6): the renderer's hot loop.

A ray walks from slab to slab through their shared side faces, in object space and in texture
space together. In each slab its entry and exit points map to texture points T1, T2 (tile metres,
z = 0 on the reference plane, see usdbtf.renderer.shell); the texture-space segment gives the
direction, its extension to z = 0 the texel t0 where the VMF is read, and the VMF distance tells
whether the (absent) meso-geometry is met within the segment.

VMF lookups interpolate between texels and directions the way the BTF does, but a distance that is
+inf (a ray through a hole) cannot be averaged: the kernel interpolates the *hit test* instead. The
weights of the neighbours whose VMF says "hit within the segment" add up to a coverage c, and the
ray hits when a random number is below c (at the weighted mean of those neighbours' distances).
Edges of silhouettes and holes are thereby anti-aliased like the BTF's own texel averages.

Modes:
- VIEW: camera and indirect rays entering from outside. Segments that go down in texture space
  hit the surface the BTF describes, seen from above; a hit ends the march. A ray that entered
  through the base (from inside a closed mesh, from behind an open one) meets the meso-geometry
  where its segment's line does, as OCCLUDE finds it (a line meets the geometry or not whichever
  way it is travelled): HIT_BELOW, the underside, which the BTF does not describe. Each downward
  segment is searched step by step for the point where it first lies behind the surface of every grid
  view neighbour of its direction, each read along its own line through the point (the depth
  maps' consensus, exact for a convex occluder; _first_inside), so that the point seen is one
  those views see; near the horizon, the directions up to 22.5 degrees steeper at the
  neighbours' azimuths carve the open space that both neighbours miss. A segment that reaches
  the base meets it as the coverage test says. A ray that enters through a border wall (an open
  mesh's edge) comes from beyond the edge, where the periodic VMF still shows tiles the surface
  does not carry: its segments count only what they meet themselves, and where the VMF's line is
  blocked before the segment, the ray takes the base point it reaches, shaded as seen from above.
- OCCLUDE: shadow rays through a shell they did not start in: any segment, either way, occludes
  where its line meets the meso-geometry.
- LIGHT: a shadow ray leaving a BTF hit. The slab of the hit is skipped (the BTF holds its own
  shadows); the direction there is the default light direction. A later slab whose segment's line
  meets the meso-geometry (as in OCCLUDE) between the reference plane and the segment's entry, or
  in which the ray heads down into the surface, decides the light direction instead (the paper's
  rule), and the march stops there (DECIDED).
- EXIT: a ray leaving a BTF hit that only needs its way out: indirect rays, and the light
  direction taken at the hit slab only (Figure 11, right), which it reports like LIGHT.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from usdbtf.renderer.lookup import direction_weights, hash_uniform, steeper_rings, texel_weights

VIEW, OCCLUDE, LIGHT, EXIT = 0, 1, 2, 3
# How a march ended (HIT_BELOW: a VIEW ray from below the surface met the meso-geometry).
LEFT_TOP, LEFT_BOTTOM, LEFT_SIDE, HIT, TMAX, LOST, DECIDED, HIT_BELOW = 0, 1, 2, 3, 4, 5, 6, 7
# Slabs a ray may cross before it is given up (LOST): a ray parallel to the surface would walk on.
MAX_SLABS = 4096
# Barycentric tolerance of a point on a face (edges and corners belong to both faces).
INSIDE_EPS = 1e-9
# A texture-space segment shorter than this (metres) gives no direction.
MIN_SEGMENT = 1e-12
# LIGHT mode: an occluder within this fraction of the tile depth of a slab's entry point, along the
# segment's line, is taken for the surface the ray just left, not for a shadow.
LIGHT_BIAS = 0.02
# A hit is kept this fraction of its segment away from the slab's faces.
HIT_INSET = 1e-4
# Exit faces are searched beyond the entry by this fraction of the slab's size.
EXIT_EPS = 1e-9
# VIEW mode's search for the point where a segment enters the geometry (_first_inside): steps of
# at most a texel across and a sixteenth of the tile's depth down, at most this many per segment, a
# step counting as inside once this fraction of the tile's depth behind every view neighbour's
# surface, then halved this often towards the entry.
VIEW_DEPTH_STEPS = 16
VIEW_MAX_STEPS = 96
VIEW_TOLERANCE = 0.02
VIEW_BISECTIONS = 6
# Neighbours of less weight than this take no part in it: a direction a rounding error off a grid
# meridian gives a neighbour a weight of 1e-15, which must not veto the others.
VIEW_MIN_WEIGHT = 1e-9
# Only view neighbours this near the horizon (cos theta at most this: 75 degrees) are carved by
# the steeper directions of their azimuth (_behind_every_view); at steeper views the space the
# neighbours jointly miss is small, and carving there moved the points seen (Figure 13's middle
# rows worse, docs/RENDERING.md).
CARVING_COS = 0.2588


@njit(inline="always", cache=True)
def _ray_triangle_plane(o, d, v, i0, i1, i2):
    """(t, b1, b2) where the ray o + t d crosses the plane of triangle v[i0] v[i1] v[i2] (v: (6, 3)
    slab corners), barycentrics unbounded; t = inf when the ray is parallel to it."""
    e1x = v[i1, 0] - v[i0, 0]
    e1y = v[i1, 1] - v[i0, 1]
    e1z = v[i1, 2] - v[i0, 2]
    e2x = v[i2, 0] - v[i0, 0]
    e2y = v[i2, 1] - v[i0, 1]
    e2z = v[i2, 2] - v[i0, 2]
    px = d[1] * e2z - d[2] * e2y
    py = d[2] * e2x - d[0] * e2z
    pz = d[0] * e2y - d[1] * e2x
    det = e1x * px + e1y * py + e1z * pz
    if det == 0.0:
        return np.inf, 0.0, 0.0
    inv = 1.0 / det
    sx = o[0] - v[i0, 0]
    sy = o[1] - v[i0, 1]
    sz = o[2] - v[i0, 2]
    b1 = (sx * px + sy * py + sz * pz) * inv
    qx = sy * e1z - sz * e1y
    qy = sz * e1x - sx * e1z
    qz = sx * e1y - sy * e1x
    b2 = (d[0] * qx + d[1] * qy + d[2] * qz) * inv
    t = (e2x * qx + e2y * qy + e2z * qz) * inv
    return t, b1, b2


@njit(inline="always", cache=True)
def _ray_triangle(o, d, v, i0, i1, i2):
    """Moller-Trumbore, both sides: (t, b1, b2) of the ray o + t d against triangle v[i0] v[i1] v[i2]
    (v: (6, 3) slab corners); t = inf when it misses."""
    t, b1, b2 = _ray_triangle_plane(o, d, v, i0, i1, i2)
    if b1 < -INSIDE_EPS or b2 < -INSIDE_EPS or b1 + b2 > 1.0 + INSIDE_EPS:
        return np.inf, b1, b2
    return t, b1, b2


@njit(inline="always", cache=True)
def _face_corners(diag, p, face, out):
    """Local corners (0..2 base, 3..5 top) of a slab face, written to out (3,)."""
    if face == 0:
        out[0], out[1], out[2] = 0, 1, 2
        return
    if face == 1:
        out[0], out[1], out[2] = 3, 4, 5
        return
    e = (face - 2) // 2
    j = (face - 2) % 2
    a = e
    b = (e + 1) % 3
    if diag[p, e]:
        if j == 0:
            out[0], out[1], out[2] = a, b, 3 + b
        else:
            out[0], out[1], out[2] = a, 3 + b, 3 + a
    else:
        if j == 0:
            out[0], out[1], out[2] = a, b, 3 + a
        else:
            out[0], out[1], out[2] = b, 3 + b, 3 + a


@njit(inline="always", cache=True)
def _load_slab(bottom, top, p, v):
    for k in range(3):
        for c in range(3):
            v[k, c] = bottom[p, k, c]
            v[3 + k, c] = top[p, k, c]


@njit(inline="always", cache=True)
def _tex_point(tex, depth, p, corners, b1, b2, remap, out):
    """Texture point (x, y, z) of the face point with barycentrics (1 - b1 - b2, b1, b2) over local
    corners `corners`; remap (3,) maps the corners' slab-corner indices (0..2) to those of slab p."""
    b = (1.0 - b1 - b2, b1, b2)
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for k in range(3):
        c = corners[k]
        kk = remap[c % 3]
        out[0] += b[k] * tex[p, kk, 0]
        out[1] += b[k] * tex[p, kk, 1]
        out[2] += b[k] * ((c // 3) - 1.0) * depth


@njit(inline="always", cache=True)
def _coverage(
    table_vmf,
    off,
    width,
    height,
    n_theta,
    n_phi,
    dirs,
    sx,
    sy,
    t0x,
    t0y,
    wx,
    wy,
    wz,
    lo,
    hi,
    through_base,
    iu,
    iv,
    wt,
    di,
    dw,
):
    """(c, mean distance): the interpolation weight of the VMF neighbours at texel t0 and direction
    w whose distance lies in [lo, hi] (any finite one from lo on when through_base), and the
    weighted mean of those distances. A neighbour direction's distance is taken at its depth: the
    point it meets lies v cos(theta_a) below the reference plane, which w reaches after
    v cos(theta_a) / cos(theta_w) (exact for a level surface; between rings the two differ little,
    but past the last ring, where w is clamped to it, a grazing w travels far longer than the
    ring's direction before it gets as deep)."""
    texel_weights(t0x / sx, t0y / sy, width, height, iu, iv, wt)
    direction_weights(wx, wy, wz, n_theta, n_phi, dirs, di, dw)
    cov = 0.0
    dist = 0.0
    plane = width * height
    for a in range(4):
        if dw[a] == 0.0:
            continue
        base = off + di[a] * plane
        to_w = dirs[di[a], 2] / wz
        for k in range(4):
            w = dw[a] * wt[k]
            if w == 0.0:
                continue
            v = table_vmf[base + iv[k] * width + iu[k]] * to_w
            if v >= lo and (v <= hi or (through_base and v < np.inf)):
                cov += w
                dist += w * v
    return cov, (dist / cov if cov > 0 else 0.0)


@njit(inline="always", cache=True)
def _hidden_share(table_vmf, off, width, height, dirs, a, sx, sy, qx, qy, qz, tol, iu, iv, wt):
    """The bilinear weight of grid direction a's texels that have the point (qx, qy, qz) (tile
    metres, z <= 0) behind their surface, each read where a's line through the point enters the
    reference plane; by tol to 2 tol behind, a ramp, so that the point found moves continuously
    with the ray."""
    up = max(-qz, 0.0) / dirs[a, 2]
    texel_weights((qx + dirs[a, 0] * up) / sx, (qy + dirs[a, 1] * up) / sy, width, height, iu, iv, wt)
    base = off + a * width * height
    hidden = 0.0
    for k in range(4):
        hidden += wt[k] * min(max((up - table_vmf[base + iv[k] * width + iu[k]]) / tol - 1.0, 0.0), 1.0)
    return hidden


@njit(inline="always", cache=True)
def _behind_every_view(table_vmf, off, width, height, n_phi, dirs, di, dw, sx, sy, qx, qy, qz, tol, xi, iu, iv, wt):
    """Whether the point (qx, qy, qz) (tile metres, z <= 0) lies behind the first surface of every
    grid direction di[a] of weight dw[a] >= VIEW_MIN_WEIGHT: inside the geometry, not merely hidden
    from one of them. A direction's hidden share (_hidden_share) must exceed xi, so that, as in
    _coverage, an edge between texels is anti-aliased by the rays' numbers rather than snapped to
    a texel's border. A point behind all of them may still lie in space that none of them sees
    (between floating spheres, from near the horizon): for a neighbour past CARVING_COS it counts
    as inside only if the grid directions of its azimuth up to STEEPER_DEGREES steeper (lookup.py)
    have it behind their surface too."""
    for a in range(4):
        if dw[a] < VIEW_MIN_WEIGHT:
            continue
        if _hidden_share(table_vmf, off, width, height, dirs, di[a], sx, sy, qx, qy, qz, tol, iu, iv, wt) <= xi:
            return False
    for a in range(4):
        if n_phi == 0 or dw[a] < VIEW_MIN_WEIGHT or dirs[di[a], 2] > CARVING_COS:
            continue  # (an explicit direction set has no rings)
        ring, azimuth = divmod(di[a], n_phi)
        for r in range(max(ring - steeper_rings(len(dirs) // n_phi), 0), ring):
            b = r * n_phi + azimuth
            if _hidden_share(table_vmf, off, width, height, dirs, b, sx, sy, qx, qy, qz, tol, iu, iv, wt) <= xi:
                return False
    return True


@njit(inline="always", cache=True)
def _first_inside(
    table_vmf, off, width, height, n_theta, n_phi, dirs, sx, sy, dep,
    thx, thy, thz, ux, uy, uz, length, xi, iu, iv, wt, di, dw,
):  # fmt: skip
    """Distance along the segment from its upper end (thx, thy, thz) down along (ux, uy, uz)
    (uz < 0) to where it first enters the geometry as the VMFs of the view's grid neighbours
    see it (_behind_every_view), refined by bisection; -1 where it does not within length. The
    neighbours' depth maps are read along each one's own line through the point, so the point
    found is one the neighbours see, not a blend of what each sees at the segment's texel."""
    direction_weights(-ux, -uy, -uz, n_theta, n_phi, dirs, di, dw)
    texel = min(sx / width, sy / height)
    across = math.sqrt(ux * ux + uy * uy)
    step = min(texel / max(across, 1e-12), dep / VIEW_DEPTH_STEPS / max(-uz, 1e-12))
    # (A segment across the slab's whole depth is exactly VIEW_DEPTH_STEPS steps long: rounding must
    # not add one, or the same ray in other units would be stepped elsewhere.)
    steps = min(max(int(math.ceil(length / max(step, 1e-12) - 1e-6)), 1), VIEW_MAX_STEPS)
    tol = VIEW_TOLERANCE * dep
    prev = 0.0
    for k in range(1, steps + 1):
        t = length * k / steps
        qx, qy, qz = thx + ux * t, thy + uy * t, thz + uz * t
        if _behind_every_view(
            table_vmf, off, width, height, n_phi, dirs, di, dw, sx, sy, qx, qy, qz, tol, xi, iu, iv, wt
        ):
            lo, hi = prev, t
            for _ in range(VIEW_BISECTIONS):
                mid = 0.5 * (lo + hi)
                qx, qy, qz = thx + ux * mid, thy + uy * mid, thz + uz * mid
                if _behind_every_view(
                    table_vmf, off, width, height, n_phi, dirs, di, dw, sx, sy, qx, qy, qz, tol, xi, iu, iv, wt
                ):
                    hi = mid
                else:
                    lo = mid
            # Back from the ramp's crossing, (1 + xi) tol behind the neighbours' surface, to the
            # surface itself: a point seen inside the surface it lies on misleads what follows (a
            # brick wall rendered 6 % too bright with it).
            back = 0.0
            for a in range(4):
                back += dw[a] * dirs[di[a], 2]
            return max(hi - (1.0 + xi) * tol * back / max(-uz, 1e-12), 0.0)
        prev = t
    return -1.0


@njit(cache=True)
def _march_one(
    mode,
    o,
    d,
    p,
    entry_face,
    t_cur,
    T1,
    t_max,
    seed,
    bottom,
    top,
    tex,
    adj,
    adj_edge,
    adj_same,
    diag,
    btf,
    vmf,
    vmf_offset,
    size,
    depth,
    resolution,
    grid,
    directions,
    dir_offset,
    dir_count,
    res_f,
    res_i,
    res_w,
):
    """March one ray; results in res_f (t_end, frac_u, frac_v, Tx, Ty, Tz), res_i (status, slab,
    face) and res_w (direction: omega_o at a VIEW hit, omega_i for LIGHT)."""
    v = np.empty((6, 3))
    corners = np.empty(3, np.int64)
    remap = np.array([0, 1, 2], np.int64)
    T2 = np.empty(3)
    iu = np.empty(4, np.int64)
    iv = np.empty(4, np.int64)
    wt = np.empty(4)
    di = np.empty(4, np.int64)
    dw = np.empty(4)
    have_wi = False
    # A ray that enters the shell through a border side wall comes from beyond the mesh's edge,
    # where the periodic VMF still shows geometry that the surface does not carry: only what each
    # segment itself meets counts, not what the VMF's line meets before it.
    own_segment_only = entry_face >= 2 and (mode == VIEW or mode == OCCLUDE)
    # A VIEW ray that enters through the base comes from inside a closed mesh or from behind an
    # open one: it meets the meso-geometry where its line does (as OCCLUDE finds it), from below.
    from_below = entry_face == 0 and mode == VIEW
    res_i[0] = LOST
    res_i[1] = p
    res_i[2] = -1
    res_f[0] = t_cur
    for step in range(MAX_SLABS):
        m = btf[p]
        dep = depth[m]
        _load_slab(bottom, top, p, v)
        # Exit of the slab: the nearest face beyond the entry (the entry face itself excluded).
        best_t = np.inf
        best_f = -1
        best_b1 = 0.0
        best_b2 = 0.0
        scale = abs(v[0, 0] - v[1, 0]) + abs(v[0, 1] - v[1, 1]) + abs(v[0, 2] - v[1, 2]) + 1e-30
        for f in range(8):
            if f == entry_face:
                continue
            _face_corners(diag, p, f, corners)
            t, b1, b2 = _ray_triangle(o, d, v, corners[0], corners[1], corners[2])
            if t > t_cur + EXIT_EPS * scale and t < best_t:
                best_t = t
                best_f = f
                best_b1 = b1
                best_b2 = b2
        if best_f < 0:
            # The ray starts on a face it is leaving through (a hit on the face between two
            # slabs): that face, at once.
            for f in range(8):
                if f == entry_face:
                    continue
                _face_corners(diag, p, f, corners)
                t, b1, b2 = _ray_triangle(o, d, v, corners[0], corners[1], corners[2])
                if abs(t - t_cur) <= EXIT_EPS * scale and _leaves(v, corners, d):
                    best_t, best_f, best_b1, best_b2 = max(t, t_cur), f, b1, b2
                    break
        if best_f < 0:
            res_i[0] = LOST
            res_f[0] = t_cur
            return
        _face_corners(diag, p, best_f, corners)
        remap[0], remap[1], remap[2] = 0, 1, 2
        _tex_point(tex, dep, p, corners, best_b1, best_b2, remap, T2)
        t_exit = best_t
        clipped = False
        if t_exit > t_max:  # the ray ends inside this slab (a solid, or the light)
            f_end = (t_max - t_cur) / (t_exit - t_cur)
            for c in range(3):
                T2[c] = T1[c] + f_end * (T2[c] - T1[c])
            t_exit = t_max
            clipped = True
        sx_ = T2[0] - T1[0]
        sy_ = T2[1] - T1[1]
        sz_ = T2[2] - T1[2]
        length = math.sqrt(sx_ * sx_ + sy_ * sy_ + sz_ * sz_)
        if length > MIN_SEGMENT:
            ux = sx_ / length
            uy = sy_ / length
            uz = sz_ / length
            moff = vmf_offset[m]
            width = resolution[m, 0]
            height = resolution[m, 1]
            dirs = directions[dir_offset[m] : dir_offset[m] + dir_count[m]]
            xi = hash_uniform(seed, step)
            if (mode == LIGHT or mode == EXIT) and not have_wi:
                # The hit's own slab (or, from a hit on a face, the first with a segment): the
                # default light direction.
                res_w[0], res_w[1], res_w[2] = ux, uy, uz
                have_wi = True
                if mode == LIGHT and uz <= 0.0:  # the light is below the surface here: no light
                    res_i[0] = DECIDED
                    res_i[1] = p
                    res_f[0] = t_exit
                    return
            elif mode == LIGHT and uz <= 0.0:
                res_w[0], res_w[1], res_w[2] = ux, uy, uz  # heads into the surface: no light
                res_i[0] = DECIDED
                res_i[1] = p
                res_f[0] = t_exit
                return
            elif (mode == VIEW and (uz < 0.0 or from_below)) or mode == OCCLUDE or mode == LIGHT:
                # The segment's upper end Th and the direction w pointing up along it.
                if uz < 0.0:
                    wx, wy, wz = -ux, -uy, -uz
                    thx, thy, thz = T1[0], T1[1], T1[2]
                else:
                    wx, wy, wz = ux, uy, uz
                    thx, thy, thz = T2[0], T2[1], T2[2]
                if wz > 0.0:
                    up = -thz / wz  # distance from Th up to the reference plane
                    t0x = thx + wx * up
                    t0y = thy + wy * up
                    lo = up if own_segment_only else -np.inf
                    hi = up + length
                    if mode == LIGHT:
                        hi -= LIGHT_BIAS * dep
                    through_base = mode == VIEW and best_f == 0 and not clipped
                    skip_coverage = False
                    if mode == VIEW and uz < 0.0 and not own_segment_only:
                        # Where the segment enters the geometry as the view neighbours see it, each
                        # along its own line: the coverage below reads them all at the segment's
                        # texel, where each sees another point (blending their depths put the point
                        # in mid-air beside a sphere and moved the lookups off its shadow).
                        s_in = _first_inside(
                            vmf, moff, width, height, grid[m, 0], grid[m, 1], dirs, size[m, 0], size[m, 1], dep,
                            thx, thy, thz, ux, uy, uz, length, hash_uniform(seed, 0), iu, iv, wt, di, dw,
                        )  # fmt: skip
                        # (One number a ray rather than a slab's, so that the point found does not
                        # depend on how the ray's path is cut into slabs.)
                        if s_in >= 0.0:
                            s_in = min(max(s_in, HIT_INSET * length), (1 - HIT_INSET) * length)
                            res_i[0] = HIT
                            res_i[1] = p
                            res_f[0] = t_cur + s_in / length * (t_exit - t_cur)
                            res_f[1] = t0x / size[m, 0]
                            res_f[2] = t0y / size[m, 1]
                            res_f[3] = thx + ux * s_in
                            res_f[4] = thy + uy * s_in
                            res_f[5] = thz + uz * s_in
                            res_w[0], res_w[1], res_w[2] = wx, wy, wz
                            return
                        # Nothing met: only a segment that reaches the base still hits it there.
                        skip_coverage = not through_base
                    cov, dist = 0.0, 0.0
                    if not skip_coverage:
                        cov, dist = _coverage(
                            vmf, moff, width, height, grid[m, 0], grid[m, 1], dirs, size[m, 0], size[m, 1],
                            t0x, t0y, wx, wy, wz, lo, hi, through_base, iu, iv, wt, di, dw,
                        )  # fmt: skip
                    if xi < cov:
                        if mode == LIGHT:
                            res_w[0], res_w[1], res_w[2] = ux, uy, uz
                            res_i[0] = DECIDED
                            res_i[1] = p
                            res_f[0] = t_exit
                            return
                        if mode == VIEW and uz > 0.0:
                            # The VMF knows where the line first meets the geometry from above, not
                            # its underside: the hit is put where the ray entered this slab, and
                            # reports the texel, view and point of the line seen from above.
                            res_i[0] = HIT_BELOW
                            res_i[1] = p
                            res_f[0] = t_cur
                            res_f[1] = t0x / size[m, 0]
                            res_f[2] = t0y / size[m, 1]
                            res_f[3], res_f[4], res_f[5] = t0x - wx * dist, t0y - wy * dist, -wz * dist
                            res_w[0], res_w[1], res_w[2] = wx, wy, wz
                            return
                        res_i[0] = HIT
                        res_i[1] = p
                        if mode == VIEW:
                            # Strictly inside the slab, so that rays leaving the hit find its faces ahead.
                            dist = min(max(dist, up + HIT_INSET * length), up + (1 - HIT_INSET) * length)
                            lam = (dist - up) / length
                            res_f[0] = t_cur + lam * (t_exit - t_cur)
                            res_f[1] = t0x / size[m, 0]
                            res_f[2] = t0y / size[m, 1]
                            res_f[3] = t0x - wx * dist
                            res_f[4] = t0y - wy * dist
                            res_f[5] = -wz * dist
                            res_w[0], res_w[1], res_w[2] = wx, wy, wz
                        else:
                            res_f[0] = t_exit
                        return
                    if own_segment_only and through_base:
                        # Seen from beyond the border, the VMF's line meets geometry before this
                        # segment that the surface does not carry, and says nothing of the segment
                        # itself: the ray reaches the base. Shade that point as seen from above
                        # (the parallax lookup finds the texel that sees it).
                        res_i[0] = HIT
                        res_i[1] = p
                        lam = 1 - HIT_INSET
                        res_f[0] = t_cur + lam * (t_exit - t_cur)
                        for c in range(3):
                            res_f[3 + c] = T1[c] + lam * (T2[c] - T1[c])
                        res_f[1] = res_f[3] / size[m, 0]
                        res_f[2] = res_f[4] / size[m, 1]
                        res_w[0], res_w[1], res_w[2] = 0.0, 0.0, 1.0
                        return
        if clipped:
            res_i[0] = TMAX
            res_i[1] = p
            res_f[0] = t_max
            return
        # On to the next slab, or out of the shell.
        res_f[0] = t_exit
        res_f[3], res_f[4], res_f[5] = T2[0], T2[1], T2[2]
        res_i[1] = p
        res_i[2] = best_f
        if best_f == 1:
            res_i[0] = LEFT_TOP
            return
        if best_f == 0:
            res_i[0] = LEFT_BOTTOM
            return
        e = (best_f - 2) // 2
        j = (best_f - 2) % 2
        q = adj[p, e]
        if q < 0:
            res_i[0] = LEFT_SIDE
            return
        e2 = adj_edge[p, e]
        # The exit point in q's texture mapping: q's corners e2, e2 + 1 are p's e + 1, e (or e,
        # e + 1 where the two triangles' windings disagree).
        if adj_same[p, e]:
            remap[e] = e2
            remap[(e + 1) % 3] = (e2 + 1) % 3
        else:
            remap[e] = (e2 + 1) % 3
            remap[(e + 1) % 3] = e2
        remap[(e + 2) % 3] = (e2 + 2) % 3
        m_q = btf[q]
        _tex_point(tex, depth[m_q], q, corners, best_b1, best_b2, remap, T1)
        entry_face = 2 + 2 * e2 + j
        p = q
        t_cur = t_exit
    res_i[0] = LOST


@njit(parallel=True, cache=True)
def march(
    mode,
    origins,
    dirs,
    slab,
    entry_face,
    t_start,
    t_tex,
    t_max,
    seeds,
    bottom,
    top,
    tex,
    adj,
    adj_edge,
    adj_same,
    diag,
    btf,
    vmf,
    vmf_offset,
    size,
    depth,
    resolution,
    grid,
    directions,
    dir_offset,
    dir_count,
    out_f,
    out_i,
    out_w,
):
    """March N rays in parallel (see the module docstring for the modes).

    origins, dirs (N, 3) world; slab, entry_face (N,) where each starts (entry_face -1: inside the
    slab, at t_start with texture point t_tex (N, 3)); for entries from outside, t_tex is computed
    here from the entry face. t_max (N,); seeds (N,) uint64. Results: out_f (N, 6) t_end, frac_u,
    frac_v, texture point; out_i (N, 3) status, slab, face; out_w (N, 3) direction.
    """
    for r in prange(origins.shape[0]):
        o = origins[r]
        d = dirs[r]
        p = slab[r]
        T1 = np.empty(3)
        t0 = t_start[r]
        if entry_face[r] >= 0:
            v = np.empty((6, 3))
            corners = np.empty(3, np.int64)
            _load_slab(bottom, top, p, v)
            _face_corners(diag, p, entry_face[r], corners)
            # The entry point's barycentrics, without the inside test (embree found the face).
            t, b1, b2 = _ray_triangle_unbounded(o, d, v, corners[0], corners[1], corners[2])
            remap = np.array([0, 1, 2], np.int64)
            _tex_point(tex, depth[btf[p]], p, corners, b1, b2, remap, T1)
            if np.isfinite(t):
                t0 = t  # float64, where embree's float32 distance would misplace shallow hits
        else:
            T1[0], T1[1], T1[2] = t_tex[r, 0], t_tex[r, 1], t_tex[r, 2]
        _march_one(
            mode,
            o,
            d,
            p,
            entry_face[r],
            t0,
            T1,
            t_max[r],
            seeds[r],
            bottom,
            top,
            tex,
            adj,
            adj_edge,
            adj_same,
            diag,
            btf,
            vmf,
            vmf_offset,
            size,
            depth,
            resolution,
            grid,
            directions,
            dir_offset,
            dir_count,
            out_f[r],
            out_i[r],
            out_w[r],
        )


@njit(inline="always", cache=True)
def _ray_triangle_unbounded(o, d, v, i0, i1, i2):
    """(t, b1, b2) of the ray's crossing of the triangle's plane, the barycentrics clamped into
    the triangle (t = inf if the ray is parallel to it)."""
    t, b1, b2 = _ray_triangle_plane(o, d, v, i0, i1, i2)
    b1 = min(max(b1, 0.0), 1.0)
    b2 = min(max(b2, 0.0), 1.0 - b1)
    return t, b1, b2


@njit(inline="always", cache=True)
def _leaves(v, corners, d):
    """Whether direction d crosses the face (corners of the slab v (6, 3)) outward: its normal,
    turned away from the slab's centre, points along d."""
    a, b, c = corners[0], corners[1], corners[2]
    nx = (v[b, 1] - v[a, 1]) * (v[c, 2] - v[a, 2]) - (v[b, 2] - v[a, 2]) * (v[c, 1] - v[a, 1])
    ny = (v[b, 2] - v[a, 2]) * (v[c, 0] - v[a, 0]) - (v[b, 0] - v[a, 0]) * (v[c, 2] - v[a, 2])
    nz = (v[b, 0] - v[a, 0]) * (v[c, 1] - v[a, 1]) - (v[b, 1] - v[a, 1]) * (v[c, 0] - v[a, 0])
    # Outward: from the slab's centre toward the face's centre.
    ox = oy = oz = 0.0
    fx = fy = fz = 0.0
    for k in range(6):
        ox += v[k, 0] / 6
        oy += v[k, 1] / 6
        oz += v[k, 2] / 6
    for k in range(3):
        fx += v[corners[k], 0] / 3
        fy += v[corners[k], 1] / 3
        fz += v[corners[k], 2] / 3
    if nx * (fx - ox) + ny * (fy - oy) + nz * (fz - oz) < 0:
        nx, ny, nz = -nx, -ny, -nz
    return nx * d[0] + ny * d[1] + nz * d[2] > 0


@njit(parallel=True, cache=True)
def entering(dirs, slab, face, bottom, top, diag, out):
    """out (N,) bool: whether a ray with direction dirs[n] crossing `face` of `slab` enters the
    slab (does not leave through it)."""
    for r in prange(dirs.shape[0]):
        v = np.empty((6, 3))
        corners = np.empty(3, np.int64)
        p = slab[r]
        _load_slab(bottom, top, p, v)
        _face_corners(diag, p, face[r], corners)
        out[r] = not _leaves(v, corners, dirs[r])
