"""An independent leak check: every fluid particle's motion in every step swept against the cloth's, in float64.

Written from the geometry alone, without sphcloth's coupling code (no kept side, no nearest-centroid rule, no
reach): it reads the states a ``run.Run`` passes through, after every step (its simulator's ``step`` wrapped), and
checks each pair of consecutive states two ways. ``run_cli_checked`` does the same inside ``sphcloth`` run as a
command.

- **Swept test** (continuous collision detection, Provot 1997): between two states each particle moves on the
  segment p0 -> p1 and each triangle's corners on a0 -> a1, b0 -> b1, c0 -> c1, all linearly in t in [0, 1]. The
  particle lies in the moving triangle's plane where the cubic f(t) = (p - a) . ((b - a) x (c - a)) is zero; at each
  sign change of f in [0, 1] (found on the intervals where f is monotone, by bisection to 1e-12 of the step) the
  point is tested against the triangle at that t by its barycentric weights (closed, with 1e-9 of slack so that a
  crossing through a shared edge counts on either face). Guarantee: under that linear interpolation of both motions,
  every crossing of the particle's centre through any triangle of the cloth's surface is found; a particle that goes
  round a sheet's border crosses no triangle and is not counted. What it does not see is a crossing undone within
  one step by a path that is not straight, which a step of the solvers (x += v dt) cannot make.
- **Side test** against the true closest point: for each particle within ``reach`` of the cloth, the closest point
  over every triangle (exact point-triangle distance, Ericson 2005, 5.1.5) and the side of it, the sign of
  (p - q) . n, where q lies inside a face (at an edge or corner the side is not defined on an open sheet, and is not
  taken). A particle whose side flips between two states while its closest face stays the same or one sharing an
  edge with it has crossed that face.

Both are counted as distinct particles per step; ``LeakCheck.events`` keeps the first few for the failure message.
"""

from __future__ import annotations

import numpy as np

SLACK = 1e-9
"""Barycentric slack of a crossing point: one through an edge shared by two faces counts on either."""


def state_arrays(sim) -> tuple[np.ndarray, np.ndarray]:
    """The fluid positions indexed by creation index (capacity rows, NaN where not active or soaked up) and the cloth's
    vertex positions, float64 copies of the simulator's current state."""
    s = sim.state
    n = int(s.fluid_active_count.numpy()[0])
    ids = s.fluid_id.numpy()[:n]
    x = s.fluid_x.numpy()[:n].astype(np.float64)
    if s.fluid_mass is not None:  # wet cloth: a particle soaked up has no mass and is no longer fluid
        alive = s.fluid_mass.numpy()[:n] > 0.0
        ids, x = ids[alive], x[alive]
    fluid = np.full((sim.model.fluid_particle_capacity, 3), np.nan)
    fluid[ids] = x
    return fluid, s.cloth_x.numpy().astype(np.float64)


def box_pairs(lo_a, hi_a, lo_b, hi_b, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Every (i, j) whose axis-aligned boxes [lo_a[i], hi_a[i]] and [lo_b[j], hi_b[j]] overlap, through a uniform grid
    of ``cell`` [m] (each box entered in every cell it touches)."""

    def entries(lo, hi):
        c0 = np.floor(lo / cell).astype(np.int64)
        c1 = np.floor(hi / cell).astype(np.int64)
        span = c1 - c0 + 1
        count = span.prod(1)
        owner = np.repeat(np.arange(len(lo)), count)
        k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        sx, sy = span[owner, 0], span[owner, 1]
        cx, cy, cz = k % sx, (k // sx) % sy, k // (sx * sy)
        cells = c0[owner] + np.stack([cx, cy, cz], 1)
        key = (cells[:, 0] * 1_000_003 + cells[:, 1]) * 1_000_033 + cells[:, 2]
        return owner, key

    empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if len(lo_a) == 0 or len(lo_b) == 0:
        return empty
    # only the boxes of each side that meet the other side's whole box enter the grid
    sa = np.flatnonzero(np.all((lo_a <= hi_b.max(0)) & (hi_a >= lo_b.min(0)), axis=1))
    sb = np.flatnonzero(np.all((lo_b <= hi_a.max(0)) & (hi_b >= lo_a.min(0)), axis=1))
    if len(sa) == 0 or len(sb) == 0:
        return empty
    oa, ka = entries(lo_a[sa], hi_a[sa])
    ob, kb = entries(lo_b[sb], hi_b[sb])
    oa, ob = sa[oa], sb[ob]
    order = np.argsort(kb, kind="stable")
    ob, kb = ob[order], kb[order]
    first = np.searchsorted(kb, ka, "left")
    last = np.searchsorted(kb, ka, "right")
    count = last - first
    i = np.repeat(oa, count)
    j = ob[np.repeat(first, count) + np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)]
    pair = np.unique(i * len(lo_b) + j)
    i, j = pair // len(lo_b), pair % len(lo_b)
    keep = np.all((lo_a[i] <= hi_b[j]) & (lo_b[j] <= hi_a[i]), axis=1)
    return i[keep], j[keep]


def corner_bounds(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle's box from its (T, 3, 3) corners (elementwise over the three: a reduction over an axis of 3 is
    several times slower)."""
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)


def barycentric(p, a, b, c):
    """Weights (u, v, w) of the projection of p on the plane of (a, b, c): p ~ u a + v b + w c."""
    e0, e1, r = b - a, c - a, p - a
    d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    d20, d21 = (r * e0).sum(1), (r * e1).sum(1)
    den = d00 * d11 - d01 * d01
    den = np.where(den == 0.0, np.inf, den)  # a degenerate triangle has no inside
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return 1.0 - v - w, v, w


def swept_crossings(x0, x1, y0, y1, tri, cell: float) -> np.ndarray:
    """Particles (rows of x0 / x1, NaN rows skipped) whose straight motion x0 -> x1 crosses a triangle of the cloth
    moving y0 -> y1 (vertex rows, triangles ``tri``): the indices, unique."""
    ok = np.flatnonzero(np.all(np.isfinite(x0) & np.isfinite(x1), axis=1))
    p0, p1 = x0[ok], x1[ok]
    corners0, corners1 = y0[tri], y1[tri]
    (lo0, hi0), (lo1, hi1) = corner_bounds(corners0), corner_bounds(corners1)
    tlo, thi = np.minimum(lo0, lo1), np.maximum(hi0, hi1)
    plo, phi = np.minimum(p0, p1), np.maximum(p0, p1)
    # only particles inside the cloth's swept box can meet it
    near = np.all((plo <= thi.max(0)) & (phi >= tlo.min(0)), axis=1)
    ok, p0, p1, plo, phi = ok[near], p0[near], p1[near], plo[near], phi[near]
    i, j = box_pairs(plo, phi, tlo, thi, cell)
    if len(i) == 0:
        return np.zeros(0, np.int64)
    a0, b0, c0 = (corners0[j, k] for k in range(3))
    a1, b1, c1 = (corners1[j, k] for k in range(3))
    q0, dq = p0[i] - a0, (p1[i] - a1) - (p0[i] - a0)
    e10, de1 = b0 - a0, (b1 - a1) - (b0 - a0)
    e20, de2 = c0 - a0, (c1 - a1) - (c0 - a0)
    n0 = np.cross(e10, e20)
    n1 = np.cross(e10, de2) + np.cross(de1, e20)
    n2 = np.cross(de1, de2)
    dot = lambda u, v: (u * v).sum(1)  # noqa: E731
    k0, k1 = dot(q0, n0), dot(q0, n1) + dot(dq, n0)
    k2, k3 = dot(q0, n2) + dot(dq, n1), dot(dq, n2)

    def f(t):
        return ((k3 * t + k2) * t + k1) * t + k0

    # the cubic is monotone between the roots of f' = 3 k3 t^2 + 2 k2 t + k1 that fall in (0, 1)
    qa, qb, qc = 3.0 * k3, 2.0 * k2, k1
    disc = qb * qb - 4.0 * qa * qc
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.where(qa != 0.0, (-qb - sq) / (2.0 * qa), np.where(qb != 0.0, -qc / qb, np.nan))
        r2 = np.where(qa != 0.0, (-qb + sq) / (2.0 * qa), np.nan)
    r1 = np.where(disc >= 0.0, r1, np.nan)
    r2 = np.where(disc >= 0.0, r2, np.nan)
    knots = np.stack([np.zeros_like(k0), r1, r2, np.ones_like(k0)], 1)
    knots = np.where((knots > 0.0) & (knots < 1.0) | (knots == 0.0) | (knots == 1.0), knots, np.nan)
    knots.sort(1)  # NaN last
    crossed = np.zeros(len(i), bool)
    for s in range(3):
        lo, hi = knots[:, s], knots[:, s + 1]
        flo, fhi = f(np.nan_to_num(lo)), f(np.nan_to_num(hi))
        live = np.isfinite(lo) & np.isfinite(hi) & (flo * fhi < 0.0)
        if not live.any():
            continue
        lo, hi, flo = lo[live], hi[live], flo[live]
        sub = np.flatnonzero(live)
        m3, m2, m1, m0 = k3[sub], k2[sub], k1[sub], k0[sub]
        for _ in range(40):  # 2^-40 of the step
            mid = 0.5 * (lo + hi)
            fm = ((m3 * mid + m2) * mid + m1) * mid + m0
            left = flo * fm <= 0.0
            hi = np.where(left, mid, hi)
            lo, flo = np.where(left, lo, mid), np.where(left, flo, fm)
        t = (0.5 * (lo + hi))[:, None]
        u, v, w = barycentric(
            p0[i[sub]] + t * (p1[i[sub]] - p0[i[sub]]), a0[sub] + t * (a1[sub] - a0[sub]),
            b0[sub] + t * (b1[sub] - b0[sub]), c0[sub] + t * (c1[sub] - c0[sub]),
        )  # fmt: skip
        crossed[sub] |= (u >= -SLACK) & (v >= -SLACK) & (w >= -SLACK)
    return np.unique(ok[i[crossed]])


def closest_on_triangles(p, a, b, c) -> tuple[np.ndarray, np.ndarray]:
    """The closest point of each triangle (a, b, c) to p (rows), and whether it lies inside the face (not on an edge or
    corner): Ericson, Real-Time Collision Detection (2005), 5.1.5, by Voronoi regions."""
    ab, ac, ap = b - a, c - a, p - a
    dot = lambda u, v: (u * v).sum(1)  # noqa: E731
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.empty_like(p)
        face = np.zeros(len(p), bool)
        region_a = (d1 <= 0) & (d2 <= 0)
        region_b = (d3 >= 0) & (d4 <= d3)
        region_c = (d6 >= 0) & (d5 <= d6)
        region_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        region_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        region_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        denom = 1.0 / (va + vb + vc)
        v, w = vb * denom, vc * denom
        q[:] = a + ab * v[:, None] + ac * w[:, None]
        face[:] = True
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        for mask, point in (
            (region_bc, b + (c - b) * t_bc[:, None]),
            (region_ac, a + ac * (d2 / (d2 - d6))[:, None]),
            (region_c, c),
            (region_ab, a + ab * (d1 / (d1 - d3))[:, None]),
            (region_b, b),
            (region_a, a),
        ):
            q[mask] = point[mask]
            face[mask] = False
    return q, face


def closest_faces(x, y, tri, reach: float, cell: float):
    """For each particle (rows of x, NaN skipped) within ``reach`` of the cloth (vertices y, triangles tri): its index,
    closest triangle, and side of that triangle (+1 / -1 along its normal (b - a) x (c - a); 0 where the closest point
    is on an edge or corner)."""
    ok = np.flatnonzero(np.all(np.isfinite(x), axis=1))
    p = x[ok]
    corners = y[tri]
    tlo, thi = corner_bounds(corners)
    near = np.all((p <= thi.max(0) + reach) & (p >= tlo.min(0) - reach), axis=1)
    ok, p = ok[near], p[near]
    # the reach on the particles' side: they are fewer than the triangles near the cloth, so fewer cells to enter
    i, j = box_pairs(p - reach, p + reach, tlo, thi, cell)
    empty = np.zeros(0, np.int64)
    if len(i) == 0:
        return empty, empty, empty
    a, b, c = corners[j, 0], corners[j, 1], corners[j, 2]
    q, face = closest_on_triangles(p[i], a, b, c)
    d = np.linalg.norm(p[i] - q, axis=1)
    # the closest triangle of each particle: sort by (particle, distance) and take the first of each particle
    order = np.lexsort((d, i))
    i, j, d, face, q = i[order], j[order], d[order], face[order], q[order]
    first = np.r_[True, i[1:] != i[:-1]]
    i, j, d, face, q = i[first], j[first], d[first], face[first], q[first]
    keep = d < reach
    i, j, face, q = i[keep], j[keep], face[keep], q[keep]
    n = np.cross(corners[j, 1] - corners[j, 0], corners[j, 2] - corners[j, 0])
    side = np.where(face, np.sign(((p[i] - q) * n).sum(1)), 0).astype(np.int64)
    return ok[i], j, side


def triangle_neighbours(tri: np.ndarray) -> list[set[int]]:
    """Each triangle and those sharing an edge with it."""
    owners: dict[tuple[int, int], list[int]] = {}
    for k, t in enumerate(tri):
        for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            owners.setdefault((min(e), max(e)), []).append(k)
    out = [{k} for k in range(len(tri))]
    for ts in owners.values():
        for k in ts:
            out[k].update(ts)
    return out


class LeakCheck:
    """Watches a ``run.Run`` step by step (its simulator's ``step`` wrapped; on the CPU, where no CUDA graph replays
    the steps unseen) and counts the particles that cross the cloth: ``swept`` by the swept test, ``flipped`` by the
    side test, over every step so far.

    ``reach`` [m]: the distance from the cloth within which the side test looks (default: the smoothing length).
    """

    def __init__(self, run, reach: float | None = None):
        self.run = run
        model = run.model
        self.tri = np.asarray(model.cloth_tri_np)
        self.reach = float(model.fluid_smoothing_length if reach is None else reach)
        self.cell = float(max(self.reach, model.fluid_spacing))
        if len(self.tri):
            edges = np.linalg.norm(model.cloth_x0[self.tri[:, 1]] - model.cloth_x0[self.tri[:, 0]], axis=1)
            self.cell = max(self.cell, float(np.median(edges)))
        self.neighbours = triangle_neighbours(self.tri)
        self.swept = 0
        self.flipped = 0
        self.steps = 0
        self.events: list[str] = []
        self._previous = state_arrays(run.sim)
        self._sides = self._faces(*self._previous) if len(self.tri) else None
        # after every step of the simulator itself, not through the run's heartbeat, which a watchdog takes over
        step = run.sim.step

        def checked_step():
            step()
            self.check_step()

        run.sim.step = checked_step

    def _faces(self, x, y):
        i, j, side = closest_faces(x, y, self.tri, self.reach, self.cell)
        face = np.full(len(x), -1, np.int64)
        sides = np.zeros(len(x), np.int64)
        face[i], sides[i] = j, side
        return face, sides

    def check_step(self):
        """Compare the simulator's current state with the one before (called after every step)."""
        x1, y1 = state_arrays(self.run.sim)
        x0, y0 = self._previous
        if len(self.tri):
            crossed = swept_crossings(x0, x1, y0, y1, self.tri, self.cell)
            face1, side1 = self._faces(x1, y1)
            face0, side0 = self._sides
            flip = np.flatnonzero((side0 != 0) & (side1 == -side0))
            flip = np.array([k for k in flip if face1[k] in self.neighbours[face0[k]]], np.int64)
            self.swept += len(crossed)
            self.flipped += len(flip)
            t = self.run.sim.time
            for k in crossed[:3]:
                self.events.append(f"step {self.steps + 1} (t = {t:.4f} s): particle {k} swept through the cloth")
            for k in flip[:3]:
                self.events.append(
                    f"step {self.steps + 1} (t = {t:.4f} s): particle {k} on the other side of face {face0[k]}"
                )
            del self.events[20:]
            self._sides = (face1, side1)
        self._previous = (x1, y1)
        self.steps += 1

    def assert_no_leak(self):
        """Both counts zero over at least one step."""
        assert self.steps > 0, "the leak check saw no step (a CUDA graph replays the steps unseen: run it on the CPU)"
        assert self.swept == 0 and self.flipped == 0, (
            f"independent leak check: {self.swept} particle-steps swept through the cloth, {self.flipped} flipped "
            f"side over {self.steps} steps; first: {self.events[:6]}"
        )


CLI_CHECKED = """
import json, sys
sys.path.insert(0, sys.argv[1])
from leak_check import LeakCheck
import sphcloth.run
checks = []
built = sphcloth.run.Run.__init__
def init(self, *args, **kwargs):
    built(self, *args, **kwargs)
    checks.append(LeakCheck(self))
sphcloth.run.Run.__init__ = init
from sphcloth.cli import main
rc = main(sys.argv[3:])
with open(sys.argv[2], "w") as f:
    json.dump([{"swept": c.swept, "flipped": c.flipped, "steps": c.steps, "events": c.events} for c in checks], f)
sys.exit(rc)
"""


def run_cli_checked(argv: list[str], out, timeout: float = 1800):
    """``sphcloth ARGV --no-progress --out OUT`` in a subprocess as users run it, with a ``LeakCheck`` on its run: the
    completed process and the check's counts (a dict: swept, flipped, steps, events)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    out = Path(out)
    report = out.with_name(out.name + "-leak-check.json")
    tests = str(Path(__file__).resolve().parent)
    command = [sys.executable, "-c", CLI_CHECKED, tests, str(report), *argv, "--no-progress", "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    checks = json.loads(report.read_text()) if report.exists() else []
    assert len(checks) == 1, (checks, done.stderr[-2000:])
    return done, checks[0]
