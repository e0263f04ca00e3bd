"""Rays against a scene to render: embree for plain triangles and for the shell's outer faces,
the marching kernel inside the shell (usdbtf.renderer.march).

A ray is traced against both embree scenes; where it meets the shell first, it marches through the
slabs until it hits the meso-geometry (by the VMF), reaches the solid found behind, or leaves the
shell, and then goes on from where it left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from usdbtf.renderer import march as mk
from usdbtf.renderer.lookup import substream
from usdbtf.renderer.shell import Shell

# Rays that go on past a face start this far (relative to the scene's extent) beyond it, so
# embree's float32 arithmetic does not find the same face again.
RAY_EPSILON = 2e-6
# Rays leaving a surface start this far (relative to the scene's extent) off it.
SURFACE_OFFSET = 1e-5
# A ray crossing more shell pieces and faces than this is given up.
MAX_ROUNDS = 32

# UNDERSIDE: the meso-geometry of a BTF surface met from below (march.HIT_BELOW), which its BTF,
# a record of the surface seen from above, does not describe.
NONE, SOLID, BTF, UNDERSIDE = 0, 1, 2, 3
# Random streams of the marches (usdbtf.renderer.lookup.substream), per round of a query.
INTERSECT_TAG = 1000
VISIBLE_TAG = 2000


@dataclass
class Hits:
    """First hits of N rays: kind NONE, SOLID, BTF or UNDERSIDE; t the distance from the ray's
    origin.

    Solid hits: tri (index into the tracer's solid triangles), b1, b2 barycentrics.
    BTF hits: slab, fu, fv (the texel's tile fractions, where the BTF is read), wo (N, 3) the view
    direction in the tile frame, tex (N, 3) the texture point of the hit, footprint (N,) the width
    of the camera pixel's footprint there in tile metres (0 where no one set it: a point).
    Underside hits (t where the ray entered the slab from below): slab, and fu, fv, wo, tex of the
    BTF hit that the same line travelled the other way, from above, would give.
    """

    kind: np.ndarray
    t: np.ndarray
    tri: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    slab: np.ndarray
    fu: np.ndarray
    fv: np.ndarray
    wo: np.ndarray
    tex: np.ndarray
    footprint: np.ndarray


def _embree_scene(triangles: np.ndarray, origin: np.ndarray):
    if len(triangles) == 0:
        return None
    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, (triangles - origin).astype(np.float32))
    return scene


class SceneTracer:
    """Closest hits and visibility in a scene of solid triangles (T, 3, 3) and a shell."""

    def __init__(self, solids: np.ndarray, shell: Shell, extent: float, centre: np.ndarray):
        # Coordinates relative to the scene's centre, so embree's float32 keeps its precision.
        self.centre = np.asarray(centre, np.float64)
        self.shell = shell
        self.eps = RAY_EPSILON * extent
        self.offset = SURFACE_OFFSET * extent
        self._solids = _embree_scene(solids, self.centre)
        self._shell = _embree_scene(shell.faces.astype(np.float64), self.centre)
        self.rays = 0  # embree rays and march starts, for the statistics
        self._marches = 0
        # Marches that found no way out of a slab, and rays past MAX_ROUNDS: both end as "nothing
        # hit" (a miss, or an unoccluded shadow ray), and are counted so the statistics show them.
        self.lost = 0

    # -- embree -----------------------------------------------------------------------------

    def _closest(self, scene, o, d, t_max):
        n = len(o)
        if scene is None or n == 0:
            return np.full(n, -1, np.int64), np.zeros(n), np.zeros(n), np.full(n, np.inf)
        self.rays += n
        r = scene.run(
            (o - self.centre).astype(np.float32),
            d.astype(np.float32),
            dists=np.minimum(t_max, 3.0e38).astype(np.float32),
            output=1,
        )
        prim = np.asarray(r["primID"]).astype(np.int64)
        hit = prim >= 0
        t = np.where(hit, np.asarray(r["tfar"], np.float64), np.inf)
        return np.where(hit, prim, -1), np.asarray(r["u"], np.float64), np.asarray(r["v"], np.float64), t

    def _occluded(self, scene, o, d, t_max):
        n = len(o)
        if scene is None or n == 0:
            return np.zeros(n, bool)
        self.rays += n
        occ = scene.run(
            (o - self.centre).astype(np.float32),
            d.astype(np.float32),
            dists=np.minimum(t_max, 3.0e38).astype(np.float32),
            query="OCCLUDED",
        )
        return np.asarray(occ) >= 0

    # -- marching ---------------------------------------------------------------------------

    def march(self, mode, o, d, slab, face, t_start, tex, t_max, seeds):
        """Run the marching kernel; returns (t_end, fu, fv, tex (N, 3), status, slab, face, w (N, 3))."""
        n = len(o)
        s = self.shell
        t = s.table
        out_f = np.zeros((n, 6))
        out_i = np.zeros((n, 3), np.int64)
        out_w = np.zeros((n, 3))
        if n:
            self._marches += n
            mk.march(
                mode,
                np.ascontiguousarray(o, np.float64),
                np.ascontiguousarray(d, np.float64),
                np.ascontiguousarray(slab, np.int64),
                np.ascontiguousarray(face, np.int64),
                np.ascontiguousarray(t_start, np.float64),
                np.ascontiguousarray(tex, np.float64),
                np.ascontiguousarray(t_max, np.float64),
                np.ascontiguousarray(seeds, np.uint64),
                s.bottom,
                s.top,
                s.tex,
                s.adj,
                s.adj_edge,
                s.adj_same,
                s.diag,
                s.btf,
                t.vmf,
                t.vmf_offset,
                t.size,
                t.depth,
                t.resolution,
                t.grid,
                t.directions,
                t.dir_offset,
                t.dir_count,
                out_f,
                out_i,
                out_w,
            )
        return (out_f[:, 0], out_f[:, 1], out_f[:, 2], out_f[:, 3:6], out_i[:, 0], out_i[:, 1], out_i[:, 2], out_w)

    def _shell_entries(self, o, d, t_max):
        """Shell faces the rays cross first within t_max: (slab, face code, t, whether entering)."""
        prim, _, _, t = self._closest(self._shell, o, d, t_max)
        hit = prim >= 0
        if not hit.any():
            zeros = np.zeros(len(o), np.int64)
            return hit, zeros, zeros, t, hit
        slab = np.where(hit, self.shell.face_slab[np.maximum(prim, 0)], 0)
        code = np.where(hit, self.shell.face_code[np.maximum(prim, 0)], 0)
        enters = np.zeros(len(o), bool)
        if hit.any():
            idx = np.nonzero(hit)[0]
            e = np.zeros(len(idx), bool)
            mk.entering(
                np.ascontiguousarray(d[idx]),
                slab[idx],
                code[idx],
                self.shell.bottom,
                self.shell.top,
                self.shell.diag,
                e,
            )
            enters[idx] = e
        return hit, slab, code, t, enters

    # -- queries ----------------------------------------------------------------------------

    def intersect(self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray, seeds: np.ndarray) -> Hits:
        """Closest hits of rays (origins, unit directions (N, 3), t_max (N,), seeds (N,) uint64)."""
        n = len(origins)
        hits = Hits(
            kind=np.zeros(n, np.int8),
            t=np.full(n, np.inf),
            tri=np.zeros(n, np.int64),
            b1=np.zeros(n),
            b2=np.zeros(n),
            slab=np.zeros(n, np.int64),
            fu=np.zeros(n),
            fv=np.zeros(n),
            wo=np.zeros((n, 3)),
            tex=np.zeros((n, 3)),
            footprint=np.zeros(n),
        )
        o = np.array(origins, np.float64)
        d = np.asarray(directions, np.float64)
        remaining = np.array(np.broadcast_to(t_max, (n,)), np.float64)
        travelled = np.zeros(n)
        seeds = np.asarray(seeds, np.uint64)
        active = np.arange(n)
        for round_ in range(MAX_ROUNDS):
            if len(active) == 0:
                break
            oa, da = o[active], d[active]
            prim, b1, b2, ts = self._closest(self._solids, oa, da, remaining[active])
            hit_b, slab, code, tb, enters = self._shell_entries(oa, da, np.minimum(ts, remaining[active]))
            shell_first = hit_b & (tb < ts)
            solid = ~shell_first & (prim >= 0)
            idx = active[solid]
            hits.kind[idx] = SOLID
            hits.t[idx] = travelled[idx] + ts[solid]
            hits.tri[idx], hits.b1[idx], hits.b2[idx] = prim[solid], b1[solid], b2[solid]
            go_on = np.zeros(len(active), bool)
            step = np.zeros(len(active))
            # A face crossed outward (the ray started inside the shell): step past it.
            leaving = shell_first & ~enters
            go_on |= leaving
            step[leaving] = tb[leaving]
            marching = np.nonzero(shell_first & enters)[0]
            if len(marching):
                m_seeds = substream(seeds[active[marching]], INTERSECT_TAG + round_)
                t_end, fu, fv, tex, status, m_slab, _, w = self.march(
                    mk.VIEW,
                    oa[marching],
                    da[marching],
                    slab[marching],
                    code[marching],
                    tb[marching],
                    np.zeros((len(marching), 3)),
                    np.minimum(ts[marching], remaining[active[marching]]),
                    m_seeds,
                )
                for ended, kind in ((mk.HIT, BTF), (mk.HIT_BELOW, UNDERSIDE)):
                    got = status == ended
                    idx = active[marching[got]]
                    hits.kind[idx] = kind
                    hits.t[idx] = travelled[idx] + t_end[got]
                    hits.slab[idx], hits.fu[idx], hits.fv[idx] = m_slab[got], fu[got], fv[got]
                    hits.wo[idx], hits.tex[idx] = w[got], tex[got]
                # Stopped at the solid behind: that is the hit.
                at_solid = (status == mk.TMAX) & (prim[marching] >= 0) & (ts[marching] <= remaining[active[marching]])
                k = marching[at_solid]
                idx = active[k]
                hits.kind[idx] = SOLID
                hits.t[idx] = travelled[idx] + ts[k]
                hits.tri[idx], hits.b1[idx], hits.b2[idx] = prim[k], b1[k], b2[k]
                out = np.isin(status, (mk.LEFT_TOP, mk.LEFT_BOTTOM, mk.LEFT_SIDE))
                go_on[marching[out]] = True
                step[marching[out]] = t_end[out]
                self.lost += int((status == mk.LOST).sum())
            sel = active[go_on]
            advance = step[go_on] + self.eps
            o[sel] += d[sel] * advance[:, None]
            travelled[sel] += advance
            remaining[sel] -= advance
            active = sel[remaining[sel] > 0]
        self.lost += len(active)
        return hits

    def visible(self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        """(N,) bool: nothing (no solid, no meso-geometry in a shell) lies along the rays within t_max."""
        n = len(origins)
        vis = np.ones(n, bool)
        o = np.array(origins, np.float64)
        d = np.asarray(directions, np.float64)
        remaining = np.array(np.broadcast_to(t_max, (n,)), np.float64)
        seeds = np.asarray(seeds, np.uint64)
        active = np.nonzero(remaining > 0)[0]
        for round_ in range(MAX_ROUNDS):
            if len(active) == 0:
                break
            oa, da = o[active], d[active]
            blocked = self._occluded(self._solids, oa, da, remaining[active])
            vis[active[blocked]] = False
            keep = ~blocked
            active, oa, da = active[keep], oa[keep], da[keep]
            hit_b, slab, code, tb, enters = self._shell_entries(oa, da, remaining[active])
            go_on = hit_b.copy()
            step = tb.copy()
            marching = np.nonzero(hit_b & enters)[0]
            if len(marching):
                m_seeds = substream(seeds[active[marching]], VISIBLE_TAG + round_)
                t_end, _, _, _, status, _, _, _ = self.march(
                    mk.OCCLUDE,
                    oa[marching],
                    da[marching],
                    slab[marching],
                    code[marching],
                    tb[marching],
                    np.zeros((len(marching), 3)),
                    remaining[active[marching]],
                    m_seeds,
                )
                vis[active[marching[status == mk.HIT]]] = False
                go_on[marching] = np.isin(status, (mk.LEFT_TOP, mk.LEFT_BOTTOM, mk.LEFT_SIDE))
                step[marching] = t_end
                self.lost += int((status == mk.LOST).sum())
            sel = active[go_on]
            advance = step[go_on] + self.eps
            o[sel] += d[sel] * advance[:, None]
            remaining[sel] -= advance
            active = sel[remaining[sel] > 0]
        self.lost += len(active)
        return vis

    @property
    def marches(self) -> int:
        return self._marches
