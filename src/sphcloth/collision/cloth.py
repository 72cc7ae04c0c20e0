"""Cloth self-collision and cloth-cloth collision: proximity within a thickness, repulsion, friction, no crossing.

One query covers both: every cloth's vertices and triangles sit in one array (``Model.cloth_x``, ``cloth_tri``), so a
layer of a sheet folding onto itself and a sheet falling onto another are the same vertex-triangle and edge-edge
pairs over one BVH of all cloth triangles. The phase runs after the cloth's integration, whatever the integrator: its
inputs are the start positions x0 (state s), the predicted end positions x1 and velocities v1 (state t), the inverse
masses and the triangles, and it moves x1 (and v1 with it) so that no pair ends closer than its thickness h and none
passes through another within the step.

Method (a conservative, displacement-limited form of Bridson, Fedkiw and Anderson, *Robust treatment of collisions,
contact and friction for cloth animation*, SIGGRAPH 2002, resolved in position-based form as in Müller et al.,
*Position based dynamics*, 2007):

1. Step limit. Every vertex moves at most ``STEP_LIMIT`` h_i within a step (prediction and corrections together), with
   h_i its cloth's thickness. A point of a triangle is a convex combination of its vertices, so no point of any pair
   moves more than that: a pair farther apart than h + 2 STEP_LIMIT h at the start cannot come within h of each other
   at any time of the step, nor cross. This is why the test is continuous although it looks only at the two ends:
   it needs no root finding of the cubic coplanarity equation (fragile in float32), and the limit (0.25 h per step)
   lies far above the speeds these scenes reach; where it bites, a vertex is slowed, which is counted as changed
   momentum, not as a crossing.
2. Candidates (broad phase, ``collision/cloth_candidates.py``). One BVH per cloth over its triangles (``wp.Mesh`` over
   the positions) gives each vertex the triangles within (REACH + SKIN) h of it, and each of its edges the edges within
   that distance, in one query per vertex and cloth; the exact distance filters them. Each vertex keeps them in its own
   slots and its own edges' slots, so this pass is a gather. The lists are kept over the following steps while no
   vertex has moved more than SKIN h / 2 (less the move common to all vertices) since they were found: no pair then
   has closed by more than SKIN h, so every pair within the reach at a step's start is listed, and the search runs
   only every few dozen steps (on CPU it is not launched in between; the flag rides on the step-limit launch). Pairs
   that share a vertex, and pairs of one cloth closer than (REACH + SKIN) h in the cloth's rest shape (neighbours
   within a sheet's plane, whose distance the springs keep), are never pairs; ``self_collision = false`` drops all
   pairs of that cloth with itself; pairs of different cloths are always tested.
3. Side. Each pair's side is taken at the start of the step, where the cloth does not intersect itself: a vertex's
   side of a triangle's plane, an edge's direction from the other edge's closest point. At the end a pair is in
   contact when it is closer than its target distance on that side, or on the other side (it crossed).
4. Repulsion. A pair in contact is pushed apart along the (end) normal to its target distance, min(h, d0 +
   ``SEPARATION_SPEED`` dt) with d0 the start distance: a pair that starts closer than h is parted at a bounded speed
   instead of being fired apart. The correction lambda is shared between the vertex and the triangle's three vertices
   (or the two edges' four) by barycentric weights b_k and inverse masses w_k: dx_p = lambda w_p n, dx_k = -lambda b_k
   w_k n, so m_p dx_p + sum_k m_k dx_k = 0 and, since v1 changes by dx / dt, linear momentum is conserved. Pinned
   vertices (w = 0) never move.
5. Friction. Coulomb: the pair's relative tangential displacement over the step is removed up to ``friction`` times
   the normal correction, with the same weights.
6. Iteration. ``ITERATIONS`` Jacobi sweeps over the candidates at the current end positions (on CPU only over the
   vertices and edges that have any, and none while the lists are empty); a vertex in c contacts counts its inverse
   mass c times when lambda is computed (as the coupling does for shared vertices), which keeps
   the sum of its corrections from overshooting and keeps every pair's exchange equal and opposite. With colliders,
   each sweep follows a pass that puts the vertices out of them (``collision.colliders``): a sheet pressed onto a
   collider by another is pushed out of it, and the pairs' sweep then parts the two sheets, so that the stack
   settles at the sum of the thicknesses over the iterations (Gauss-Seidel between the two groups, the colliders
   first, as in the stacking solve of Guendelman, Bridson and Fedkiw 2003); where it cannot in one step, the last
   sweep leaves the lower sheet a little within its collider's thickness rather than through the other sheet.
7. Failsafe (``collision.cloth_failsafe``). An edge that ends the step through a triangle it was not through at the
   start has its and the triangle's vertices put back at their start positions, at rest, until none has.

Thickness h [m] is per cloth (``[[cloth]] thickness``), by default half its mean edge length (below the 0.71 of an edge
at which a grid's non-adjacent features lie in its plane); a pair of two cloths uses the mean of theirs.
Limitations: a fold tighter than (REACH + SKIN) h in the rest shape (a crease within about one edge) is not tested;
fluid caught between two layers is kept by the fluid coupling, not by this phase.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..cloth.mass_spring import clamp_to_box
from ..cloth.solver import triangle_edges
from ..core.structs import fill_struct
from ..parallel import LIGHT_SPLIT_ROWS, row_kernel
from .cloth_candidates import (
    EDGE_SLOTS,
    REACH,
    SKIN,
    STEP_LIMIT,
    VERTEX_SLOTS,
    ClothCandidates,
    ClothFeatures,
    ClothSheetBVH,
    compute_cloth_candidates,
    segment_closest_params,
)
from .cloth_failsafe import (
    DEVICE_ROUNDS,
    RESTORE_ROUNDS,
    ClothRestore,
    apply_crossing_restore,
    compute_new_crossings,
)
from .untangle import ClothSides, ClothUntangle

__all__ = ["REACH", "STEP_LIMIT", "ClothCollision", "cloth_edges", "default_thickness", "needs_cloth_collision"]
ITERATIONS = 4
CORRECT, COUNT = 0, 1
"""What a pass of ``solve_cloth_contacts`` does with each pair in contact."""
SEPARATION_SPEED = 0.2
"""The fastest a pair found closer than its thickness is parted [m/s]."""
DEFAULT_FRICTION = 0.3
BARY_MARGIN = 0.01
"""How far outside its triangle (in barycentric weight) a vertex's projection may lie and still be a contact."""


def default_thickness(x: np.ndarray, tri: np.ndarray) -> float:
    """Half the mean edge length [m] of the triangles ``tri`` over the points ``x``."""
    edges = triangle_edges(tri)
    return 0.5 * float(np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1).mean())


def cloth_edges(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The unique edges (E, 2) of ``tri`` and, per triangle, the edges it owns (T, 3): slot k holds the index of its
    edge from vertex k to vertex k + 1 if this is the first triangle that has that edge, else -1 (so each edge is
    reached through one triangle)."""
    t = len(tri)
    all_edges = np.sort(np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1).reshape(-1, 2), axis=1)
    edges, first = np.unique(all_edges, axis=0, return_index=True)
    owned = np.full(3 * t, -1, np.int32)
    owned[first] = np.arange(len(edges), dtype=np.int32)
    return edges.astype(np.int32), owned.reshape(t, 3)


def needs_cloth_collision(model) -> bool:
    """Whether a model has any pair to test: cloth collision is on, and two cloths or more, or one with
    ``self_collision``."""
    if not getattr(model, "cloth_collision", False):
        return False
    return model.cloth_sheet_count > 1 or bool(np.any(model.cloth_sheet_self_collision_np))


@wp.func
def projection_weights(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """Barycentric weights of p's projection on the plane of triangle abc (unclamped)."""
    v0 = b - a
    v1 = c - a
    v2 = p - a
    d00 = wp.dot(v0, v0)
    d01 = wp.dot(v0, v1)
    d11 = wp.dot(v1, v1)
    d20 = wp.dot(v2, v0)
    d21 = wp.dot(v2, v1)
    denom = d00 * d11 - d01 * d01
    if denom <= 0.0:
        return wp.vec3(-1.0)
    wb = (d11 * d20 - d01 * d21) / denom
    wc = (d00 * d21 - d01 * d20) / denom
    return wp.vec3(1.0 - wb - wc, wb, wc)


@wp.func
def friction_lambda(relative_move: wp.vec3, n: wp.vec3, inv_mass_sum: float, normal_lambda: float, mu: float):
    """The tangential correction (direction, lambda) that removes a pair's sliding up to mu times the normal one."""
    tangential = relative_move - wp.dot(relative_move, n) * n
    length = wp.length(tangential)
    if length < 1.0e-12 or inv_mass_sum <= 0.0:
        return wp.vec3(0.0), 0.0
    return tangential / length, wp.min(length / inv_mass_sum, mu * normal_lambda)


@wp.func
def shared_inv_mass(w: float, count: int):
    return w * float(wp.max(count, 1))


@wp.struct
class ClothContactSums:
    """The sweep's sums: each vertex's contact count (``count``) and its summed correction [m] (``correction``)."""

    count: wp.array(dtype=int)
    correction: wp.array(dtype=wp.vec3)


@wp.func
def caught_against(v: wp.vec3i, sheet: int, sides: ClothSides):
    """Whether a vertex of triangle v is caught on the wrong side of cloth ``sheet`` (``collision.untangle``)."""
    return sides.sheet[v[0]] == sheet or sides.sheet[v[1]] == sheet or sides.sheet[v[2]] == sheet


@wp.func
def edge_caught(idx: wp.vec4i, vertex_sheet: wp.array(dtype=int), sides: ClothSides):
    """Whether a vertex of edge idx[0:2] is caught against the other edge's cloth, or one of idx[2:4] against the
    first's: their side is being changed, so the pair's start side is not kept."""
    first = vertex_sheet[idx[0]]
    second = vertex_sheet[idx[2]]
    return (
        sides.sheet[idx[0]] == second
        or sides.sheet[idx[1]] == second
        or sides.sheet[idx[2]] == first
        or sides.sheet[idx[3]] == first
    )


@wp.func
def apply_pair_contact(
    count_only: int,
    idx: wp.vec4i,
    w: wp.vec4,
    depth: float,
    n: wp.vec3,
    mu: float,
    cloth_x0: wp.array(dtype=wp.vec3),
    cloth_x1: wp.array(dtype=wp.vec3),
    cloth_inv_mass: wp.array(dtype=float),
    sums: ClothContactSums,
):
    """One contact of the four vertices ``idx`` with signed weights ``w`` (the correction of vertex k is w_k w_k n
    lambda, so sum_k m_k dx_k = 0), ``depth`` [m] short of its target along ``n``: counted on each free vertex
    (``count_only`` = COUNT), or its normal and friction correction (module notes, steps 4-5) added to ``sums``."""
    if count_only != 0:
        for k in range(4):
            if cloth_inv_mass[idx[k]] > 0.0:
                wp.atomic_add(sums.count, idx[k], 1)
        return
    inv_sum = float(0.0)
    move = wp.vec3(0.0)
    for k in range(4):
        inv_sum += w[k] * w[k] * shared_inv_mass(cloth_inv_mass[idx[k]], sums.count[idx[k]])
        move += w[k] * (cloth_x1[idx[k]] - cloth_x0[idx[k]])
    lam = float(0.0)
    if inv_sum > 0.0:
        lam = depth / inv_sum
    tangent, lam_t = friction_lambda(move, n, inv_sum, lam, mu)
    dx = lam * n - lam_t * tangent
    for k in range(4):
        wp.atomic_add(sums.correction, idx[k], (w[k] * cloth_inv_mass[idx[k]]) * dx)


@wp.kernel
def solve_cloth_contacts(
    rows: wp.array(dtype=int),
    vertex_rows: int,
    count_only: int,
    dt: float,
    cloth_x0: wp.array(dtype=wp.vec3),
    cloth_x1: wp.array(dtype=wp.vec3),
    cloth_inv_mass: wp.array(dtype=float),
    features: ClothFeatures,
    lists: ClothCandidates,
    sides: ClothSides,
    sums: ClothContactSums,
):
    """One pass over the contacts at the end positions, on the start side, counted (``count_only`` = COUNT) or
    corrected (CORRECT): the vertex-triangle contacts of the vertices ``rows[:vertex_rows]``, then the edge-edge
    contacts of the edges in the rows after them. A vertex
    caught on the wrong side of a cloth (``sides``, ``collision.untangle``) is pushed to its side of that cloth's
    triangles instead, and its other pairs with that cloth are left alone. A scatter into shared vertices: never
    split."""
    r = wp.tid()
    if r < vertex_rows:
        i = rows[r]
        p0 = cloth_x0[i]
        p1 = cloth_x1[i]
        for slot in range(wp.min(lists.vertex_candidate_count[i], VERTEX_SLOTS)):
            v = features.tri[lists.vertex_candidate_tri[i * VERTEX_SLOTS + slot]]
            a0 = cloth_x0[v[0]]
            a1 = cloth_x1[v[0]]
            b1 = cloth_x1[v[1]]
            c1 = cloth_x1[v[2]]
            n0 = wp.cross(cloth_x0[v[1]] - a0, cloth_x0[v[2]] - a0)
            n1 = wp.cross(b1 - a1, c1 - a1)
            if wp.length(n0) < 1.0e-20 or wp.length(n1) < 1.0e-20:
                continue
            n0 = wp.normalize(n0)
            start = wp.dot(p0 - a0, n0)
            side = float(1.0)
            if start < 0.0:
                side = -1.0
            untangling = sides.sheet[i] == features.vertex_sheet[v[0]]
            if untangling:
                side = sides.side[i]
            elif caught_against(v, features.vertex_sheet[i], sides):
                continue
            n = wp.normalize(n1) * side
            w = projection_weights(p1, a1, b1, c1)
            if wp.min(w[0], wp.min(w[1], w[2])) < -BARY_MARGIN:
                continue
            h = 0.5 * (features.thickness[i] + features.thickness[v[0]])
            target = wp.min(h, wp.abs(start) + SEPARATION_SPEED * dt)
            if untangling:
                target = h
            depth = target - wp.dot(p1 - a1, n)
            if depth <= 0.0:
                continue
            idx = wp.vec4i(i, v[0], v[1], v[2])
            w = wp.vec3(wp.max(w[0], 0.0), wp.max(w[1], 0.0), wp.max(w[2], 0.0))
            w = w / (w[0] + w[1] + w[2])
            # the vertex against its projection on the triangle: weight +1 on it, -b_k on the triangle's vertices
            signed = wp.vec4(1.0, -w[0], -w[1], -w[2])
            mu = 0.5 * (features.friction[i] + features.friction[v[0]])
            apply_pair_contact(count_only, idx, signed, depth, n, mu, cloth_x0, cloth_x1, cloth_inv_mass, sums)
        return
    e = rows[r]
    ev = features.edge[e]
    for slot in range(wp.min(lists.edge_candidate_count[e], EDGE_SLOTS)):
        fv = features.edge[lists.edge_candidate_edge[e * EDGE_SLOTS + slot]]
        idx = wp.vec4i(ev[0], ev[1], fv[0], fv[1])
        if edge_caught(idx, features.vertex_sheet, sides):
            continue
        st0 = segment_closest_params(cloth_x0[idx[0]], cloth_x0[idx[1]], cloth_x0[idx[2]], cloth_x0[idx[3]])
        r0 = wp.lerp(cloth_x0[idx[0]], cloth_x0[idx[1]], st0[0]) - wp.lerp(cloth_x0[idx[2]], cloth_x0[idx[3]], st0[1])
        d0 = wp.length(r0)
        if d0 < 1.0e-12:
            continue
        st = segment_closest_params(cloth_x1[idx[0]], cloth_x1[idx[1]], cloth_x1[idx[2]], cloth_x1[idx[3]])
        r1 = wp.lerp(cloth_x1[idx[0]], cloth_x1[idx[1]], st[0]) - wp.lerp(cloth_x1[idx[2]], cloth_x1[idx[3]], st[1])
        n = r0 / d0
        d1 = wp.dot(r1, n)
        if d1 > 0.0:
            n = wp.normalize(r1)
            d1 = wp.length(r1)
        h = 0.5 * (features.thickness[idx[0]] + features.thickness[idx[2]])
        depth = wp.min(h, d0 + SEPARATION_SPEED * dt) - d1
        if depth <= 0.0:
            continue
        # signed weights: +(1 - s), +s on the first edge, -(1 - t), -t on the second
        signed = wp.vec4(1.0 - st[0], st[0], -(1.0 - st[1]), -st[1])
        mu = 0.5 * (features.friction[idx[0]] + features.friction[idx[2]])
        apply_pair_contact(count_only, idx, signed, depth, n, mu, cloth_x0, cloth_x1, cloth_inv_mass, sums)


@wp.kernel
def apply_cloth_collision_correction(
    index_offset: int,
    dt: float,
    domain_lower: wp.vec3,
    domain_upper: wp.vec3,
    half_skin: float,
    cloth_x0: wp.array(dtype=wp.vec3),
    cloth_inv_mass: wp.array(dtype=float),
    features: ClothFeatures,
    lists: ClothCandidates,
    sums: ClothContactSums,
    cloth_x1: wp.array(dtype=wp.vec3),
    cloth_v1: wp.array(dtype=wp.vec3),
):
    """x1 += correction, the step's displacement kept within STEP_LIMIT h and the box; v1 changes by the move / dt.
    With ``half_skin`` > 0, raise ``lists.rebuild`` where x0 has moved farther than ``half_skin`` h since the
    candidates were found, less the centre c of all vertices' moves (every thread writes the same 1, so the rows may
    be split)."""
    i = wp.tid() + index_offset
    h = features.thickness[i]
    if half_skin > 0.0:
        c = 0.5 * (lists.moved_lower[0] + lists.moved_upper[0])
        if wp.length(cloth_x0[i] - lists.build_x[i] - c) > half_skin * h:
            lists.rebuild[0] = 1
    dx = sums.correction[i]
    sums.correction[i] = wp.vec3(0.0)
    sums.count[i] = 0
    if cloth_inv_mass[i] == 0.0:
        return
    x = cloth_x1[i]
    x0 = cloth_x0[i]
    moved = x + dx - x0
    limit = STEP_LIMIT * h
    length = wp.length(moved)
    if length > limit:
        moved = moved * (limit / length)
    x_new = clamp_to_box(x0 + moved, domain_lower, domain_upper)
    cloth_x1[i] = x_new
    cloth_v1[i] = cloth_v1[i] + (x_new - x) / dt


@wp.kernel
def compute_moved_bounds(cloth_x0: wp.array(dtype=wp.vec3), lists: ClothCandidates):
    """The box of every vertex's move since the candidates were found. A scatter into one value: never split."""
    i = wp.tid()
    d = cloth_x0[i] - lists.build_x[i]
    wp.atomic_min(lists.moved_lower, 0, d)
    wp.atomic_max(lists.moved_upper, 0, d)


# a few nanoseconds a row: a thread hand-off costs more than it saves below LIGHT_SPLIT_ROWS
row_kernel(apply_cloth_collision_correction, min_split_rows=LIGHT_SPLIT_ROWS)
row_kernel(apply_crossing_restore, min_split_rows=LIGHT_SPLIT_ROWS)
row_kernel(compute_new_crossings, min_split_rows=LIGHT_SPLIT_ROWS)


class ClothCollision:
    """The arrays and launches of cloth self- and cloth-cloth collision from its ``StepContext``.

    One ``wp.Mesh`` per cloth and state over that state's cloth positions (no copy), refit when the candidates are
    found again (``collision.cloth_candidates``) from that state.
    """

    def __init__(self, ctx):
        self.ctx = ctx
        m, d = ctx.model, ctx.device
        edges, tri_edge = cloth_edges(m.cloth_tri_np)
        self.edge_count = len(edges)
        self.untangle = ClothUntangle(ctx) if m.cloth_sheet_count > 1 else None
        """The analysis of crossed cloths (``collision.untangle``), where two cloths or more collide."""
        if self.untangle is not None:
            self.sides = self.untangle.sides
        else:  # one cloth: never caught
            self.sides = ClothSides()
            self.sides.sheet = wp.full(m.cloth_vertex_count, -1, dtype=int, device=d)
            self.sides.side = wp.zeros(m.cloth_vertex_count, dtype=float, device=d)
        self.cloth_edge = wp.array(edges, dtype=wp.vec2i, device=d)
        self.cloth_tri_edge = wp.array(tri_edge, dtype=wp.vec3i, device=d)
        # edges run from their lower vertex, in its order: vertex i owns rows vertex_edge_start[i] to [i + 1]
        start = np.searchsorted(edges[:, 0], np.arange(m.cloth_vertex_count + 1)).astype(np.int32)
        self.vertex_edge_start = wp.array(start, dtype=int, device=d)
        self.cloth_rest_x = wp.array(m.cloth_x0, dtype=wp.vec3, device=d)
        self.features = fill_struct(
            ClothFeatures,
            m,
            "cloth",
            tri_edge=self.cloth_tri_edge,
            edge=self.cloth_edge,
            vertex_edge_start=self.vertex_edge_start,
            rest_x=self.cloth_rest_x,
        )
        # one BVH per cloth and state over that state's positions (no copy), each queried with its pair's reach
        tri_sheet = m.cloth_tri_sheet.numpy()
        starts = np.searchsorted(tri_sheet, np.arange(m.cloth_sheet_count + 1))
        self.sheet_tri_start = wp.array(starts[:-1].astype(np.int32), dtype=int, device=d)
        first_vertex = m.cloth_tri_np[starts[:-1], 0]
        self.sheet_thickness = wp.array(m.cloth_thickness_np[first_vertex], dtype=float, device=d)
        self._indices = [
            wp.array(m.cloth_tri_np[a:b].reshape(-1).astype(np.int32), dtype=int, device=d)
            for a, b in zip(starts[:-1], starts[1:], strict=True)
        ]
        self.meshes = {
            id(s): [wp.Mesh(points=s.cloth_x, indices=indices) for indices in self._indices] for s in ctx.states
        }
        self.mesh_ids = {
            key: wp.array(np.array([mesh.id for mesh in meshes], np.uint64), dtype=wp.uint64, device=d)
            for key, meshes in self.meshes.items()
        }
        self.sheets = {key: fill_struct(ClothSheetBVH, self, "sheet", mesh=ids) for key, ids in self.mesh_ids.items()}
        nv = m.cloth_vertex_count
        self.vertex_candidate_count = wp.zeros(nv, dtype=int, device=d)
        self.vertex_candidate_tri = wp.zeros(nv * VERTEX_SLOTS, dtype=int, device=d)
        self.edge_candidate_count = wp.zeros(self.edge_count, dtype=int, device=d)
        self.edge_candidate_edge = wp.zeros(self.edge_count * EDGE_SLOTS, dtype=int, device=d)
        self.contact_count = wp.zeros(nv, dtype=int, device=d)
        self.correction = wp.zeros(nv, dtype=wp.vec3, device=d)
        self.sums = fill_struct(ClothContactSums, count=self.contact_count, correction=self.correction)
        self.crossed = wp.zeros(1, dtype=int, device=d)
        self.restored = wp.zeros(nv, dtype=int, device=d)
        """Each vertex's restores by the failsafe since the run last zeroed them, shape (vertices,)."""
        self.restore = fill_struct(ClothRestore, self, mark=wp.zeros(nv, dtype=int, device=d))
        self.skin = SKIN
        self.half_skin = 0.5 * SKIN
        # two vertices far apart in different directions: the lists are found at the first step
        far = np.where(np.arange(nv)[:, None] == 0, 1.0e6, -1.0e6)
        self.build_x = wp.array((m.cloth_x0 + far).astype(np.float32), dtype=wp.vec3, device=d)
        self.moved_bounds = [wp.zeros(1, dtype=wp.vec3, device=d) for _ in range(2)]
        self.rebuild = wp.zeros(1, dtype=int, device=d)
        self.lists = fill_struct(
            ClothCandidates, self, moved_lower=self.moved_bounds[0], moved_upper=self.moved_bounds[1]
        )
        self.on_host = not wp.get_device(d).is_cuda
        if self.on_host:  # views of the arrays on CPU
            self._rebuild_host = self.rebuild.numpy()
            self._build_x_host = self.build_x.numpy()
            self._moved_host = [bounds.numpy() for bounds in self.moved_bounds]
            self._crossed_host = self.crossed.numpy()
        self._sweeps = {}
        self._sweeps_dt = None
        """Per start state, on CPU: one sweep's launches recorded (found again with the lists), replayed without the
        launcher's argument keys."""
        rows = np.concatenate([np.arange(nv), np.arange(self.edge_count)]).astype(np.int32)
        self.rows = wp.array(rows, dtype=int, device=d)
        self.row_count = [nv, self.edge_count]
        """The vertices and then the edges the sweeps visit (``rows``, ``row_count`` of each): on CPU those with
        candidates (set when the lists are found), on CUDA all of them (fixed work)."""

    def solve(self, state_in, state_out, colliders=None):
        """Move the cloth of ``state_out`` (predicted from ``state_in``) so that no pair ends within its thickness or
        crossed, and none within its thickness of a collider where that can be had without a crossing.

        One contact solve (the module notes, step 6): each iteration puts the vertices out of the ``colliders``
        (``ColliderPhases.solve_cloth``, hard, with friction), then sweeps the cloth pairs, whose corrections push a
        sheet pressed onto a collider and the sheet on it apart; the pairs come last, so a pair that cannot reach
        its thickness in the step leaves a vertex a little inside the collider's thickness, never a crossing. Last,
        the failsafe (step 7) puts back at its start every vertex of an edge and a triangle newly through each other."""
        # pairs near each other move alike: a move common to all vertices (c) changes no distance, so the lists hold
        # while every vertex's move less c stays within half its skin; no pair has then closed by its whole skin
        if self.on_host:  # views of the arrays: no launch
            self._rebuild_host[0] = 0
            moved = state_in.cloth_x.numpy() - self._build_x_host
            self._moved_host[0][0] = moved.min(axis=0)
            self._moved_host[1][0] = moved.max(axis=0)
        else:
            self.rebuild.zero_()
            self.moved_bounds[0].fill_(wp.vec3(1.0e30))
            self.moved_bounds[1].fill_(wp.vec3(-1.0e30))
            self.ctx.launcher.launch_whole(
                compute_moved_bounds, self.ctx.model.cloth_vertex_count, [state_in.cloth_x, self.lists], []
            )
        # the step limit on the prediction itself; is a vertex past the skin?
        self._apply(state_in, state_out, self.half_skin)
        if not self.on_host or self._rebuild_host[0] != 0:
            self._find_candidates(state_in)
        if self.row_count[0] == 0 and self.row_count[1] == 0:
            if colliders is not None:
                colliders.solve_cloth(state_in, state_out)
            return
        if self._sweeps_dt != self.ctx.dt:  # recorded at another step (an adaptive solver's dt changed)
            self._sweeps = {}
        sweep = self._sweeps.get(id(state_in)) if self.on_host else None
        for _ in range(ITERATIONS):
            if colliders is not None:
                colliders.solve_cloth(state_in, state_out)
            if sweep is None:
                for mode in (COUNT, CORRECT):
                    self._launch_pass(state_in, state_out, mode)
                self._apply(state_in, state_out, 0.0)
            else:
                for command in sweep:
                    command.launch()
        self._restore_crossed(state_in, state_out)

    def candidate_slots(self) -> list:
        """(candidate counts, slots) of the vertices' and the edges' lists: a count above its slots dropped pairs."""
        return [(self.vertex_candidate_count, VERTEX_SLOTS), (self.edge_candidate_count, EDGE_SLOTS)]

    def _launch_pass(self, s, t, mode: int):
        self.ctx.launcher.launch_whole(
            solve_cloth_contacts, sum(self.row_count), inputs=self._contact_inputs(s, t, mode), outputs=[]
        )

    def _restore_crossed(self, s, t):
        """The failsafe (``collision.cloth_failsafe``): put back the vertices of every edge newly through a triangle,
        until none is (on CPU, at most ``RESTORE_ROUNDS``) or for ``DEVICE_ROUNDS`` (CUDA, without a host read)."""
        launcher, nv = self.ctx.launcher, self.ctx.model.cloth_vertex_count
        inputs = [s.cloth_x, t.cloth_x, self.features, self.lists, self.sides, self.restore]
        restore = [s.cloth_x, self.ctx.cloth_inv_mass, self.restore, t.cloth_x, t.cloth_v]
        for _ in range(RESTORE_ROUNDS if self.on_host else DEVICE_ROUNDS):
            self.crossed.zero_()
            launcher.launch_rows(compute_new_crossings, self.edge_count, inputs=inputs, outputs=[])
            if self.on_host and self._crossed_host[0] == 0:
                return
            launcher.launch_rows(apply_crossing_restore, nv, inputs=restore, outputs=[])

    def _find_candidates(self, s):
        m = self.ctx.model
        for mesh in self.meshes[id(s)]:
            mesh.refit()
        self.ctx.launcher.launch_rows(
            compute_cloth_candidates,
            m.cloth_vertex_count,
            inputs=[self.sheets[id(s)], self.skin, s.cloth_x, self.features],
            outputs=[self.lists],
        )
        if self.on_host:
            rows = [np.flatnonzero(count.numpy()) for count in (self.vertex_candidate_count, self.edge_candidate_count)]
            self.rows.numpy()[: len(rows[0]) + len(rows[1])] = np.concatenate(rows)  # a view of the array on CPU
            self.row_count = [len(rows[0]), len(rows[1])]
            self._sweeps = {}
            if any(self.row_count) and m.cloth_vertex_count < 2 * LIGHT_SPLIT_ROWS:  # the correction: one launch
                self._sweeps = {key: self._record_sweep(s, t) for key, (s, t) in self._state_pairs().items()}
                self._sweeps_dt = self.ctx.dt

    def _state_pairs(self):
        a, b = self.ctx.states
        return {id(a): (a, b), id(b): (b, a)}

    def _record_sweep(self, s, t) -> list:
        launches = [(solve_cloth_contacts, self._contact_inputs(s, t, mode)) for mode in (COUNT, CORRECT)]
        # a row kernel's index_offset first
        launches.append((apply_cloth_collision_correction, [0, *self._apply_inputs(s, t, 0.0)]))
        dims = [sum(self.row_count), sum(self.row_count), self.ctx.model.cloth_vertex_count]
        return [
            wp.launch(kernel, dim=dim, inputs=inputs, record_cmd=True, device=self.ctx.device)
            for (kernel, inputs), dim in zip(launches, dims, strict=True)
        ]

    def _contact_inputs(self, s, t, mode: int) -> list:
        """The inputs of one count, correction or mark pass over the vertices' and edges' candidates."""
        head = [self.rows, self.row_count[0], mode, self.ctx.dt, s.cloth_x, t.cloth_x, self.ctx.cloth_inv_mass]
        return [*head, self.features, self.lists, self.sides, self.sums]

    def _apply_inputs(self, s, t, half_skin: float) -> list:
        """The inputs of ``apply_cloth_collision_correction`` after its ``index_offset``, outputs included."""
        p = self.ctx.params
        head = [self.ctx.dt, p.domain_lower, p.domain_upper, half_skin, s.cloth_x, self.ctx.cloth_inv_mass]
        return [*head, self.features, self.lists, self.sums, t.cloth_x, t.cloth_v]

    def _apply(self, s, t, half_skin: float):
        inputs = self._apply_inputs(s, t, half_skin)
        self.ctx.launcher.launch_rows(
            apply_cloth_collision_correction, self.ctx.model.cloth_vertex_count, inputs=inputs, outputs=[]
        )
