"""The cloth models of a scene, by name (``[[cloth]] solver``), and what they add to the step.

- ``mass-spring``: the paper's explicit damped Verlet over springs (``mass_spring``), with isometric bending
  (``bending``) as an explicit force; stable only below the springs' step limit.
- ``xpbd``: the same springs and bending as XPBD constraints (``xpbd``), unconditionally stable at any stiffness.

Either may add strain limiting (``max_strain``, ``max_compression``). ``ClothSolverModel`` holds the static lists
(built once from the sheets, on the device); ``ClothSolver`` holds the per-step scratch and launches the phases. A
scene whose cloths are all mass-spring without bending or strain limits launches nothing here.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import warp as wp

from .. import registry
from ..core.structs import fill_struct
from .bending import (
    ROWS_PER_ELEMENT,
    BendingConstraints,
    BendingStencils,
    ExplicitBending,
    StencilArrays,
    bending_stencils,
    compute_cloth_bending_vector,
    eval_cloth_bending_force,
    solve_cloth_bending,
)
from .mass_spring import ClothMassSpring
from .spec import ClothModelSpec
from .xpbd import (
    ClothDisplacement,
    DistanceConstraints,
    EdgeList,
    StrainLimits,
    Tethers,
    apply_cloth_displacement,
    color_constraints,
    color_order,
    compute_cloth_displacement,
    solve_cloth_distance,
    solve_cloth_strain_limit,
    solve_cloth_tethers,
)

TETHER_PINS = 4
"""Long-range attachments per vertex: to its nearest few pins (corners: all four; an edge: the closest stretch)."""


def spec_of(sheet) -> ClothModelSpec:
    return ClothModelSpec(**{f.name: getattr(sheet, f.name) for f in dataclasses.fields(ClothModelSpec)})


def triangle_edges(tri: np.ndarray) -> np.ndarray:
    """The unique edges (E, 2) of triangles (T, 3)."""
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0)


def _concat_stencils(parts: list[tuple[BendingStencils, int]]) -> BendingStencils:
    starts, vertices, weights, stiffness, base = [np.zeros(1, np.int64)], [], [], [], 0
    for st, offset in parts:
        starts.append(st.start[1:].astype(np.int64) + base)
        vertices.append(st.vertex.astype(np.int64) + offset)
        weights.append(st.weight)
        stiffness.append(st.stiffness)
        base += len(st.vertex)
    cat = lambda a, dt: np.concatenate(a).astype(dt) if a else np.zeros(0, dt)  # noqa: E731
    return BendingStencils(
        np.concatenate(starts).astype(np.int32), cat(vertices, np.int32), cat(weights, float), cat(stiffness, float)
    )


def _reorder(st: BendingStencils, order: np.ndarray) -> BendingStencils:
    size = np.diff(st.start)[order]
    start = np.concatenate([[0], np.cumsum(size)]).astype(np.int32)
    # entry j of new stencil r comes from entry j of old stencil order[r]
    take = np.repeat(st.start[:-1][order] - start[:-1], size) + np.arange(start[-1])
    return BendingStencils(start, st.vertex[take], st.weight[take], st.stiffness[order])


class ClothSolverModel:
    """Static constraint and stencil lists of all cloths, on ``device``.

    Args:
        built: the cloths' BuiltSheet (vertices, triangles, springs) in model order.
        specs: their ClothModelSpec.
        vertex_offsets: first vertex of each cloth in the model's arrays.
    """

    def __init__(self, built, specs: list[ClothModelSpec], vertex_offsets: list[int], vertex_count: int, device):
        f = lambda a, dt=float: wp.array(np.asarray(a), dtype=dt, device=device)  # noqa: E731
        self.vertex_count = vertex_count
        # a cloth of constraints (XPBD) solves its springs and bending here; an explicit one feels them as forces
        xpbd = [not registry.get("cloth_solver", s.solver).explicit_forces for s in specs]
        # XPBD distance constraints: the springs of XPBD cloths, compliance 1 / k
        pairs, rest, comp = [np.zeros((0, 2), np.int64)], [np.zeros(0)], [np.zeros(0)]
        for b, o, on in zip(built, vertex_offsets, xpbd, strict=True):
            if on:
                pairs.append(np.stack([b.spring_i, b.spring_j], axis=1) + o)
                rest.append(b.spring_rest)
                comp.append(1.0 / b.spring_k)
        pairs, rest, comp = np.concatenate(pairs), np.concatenate(rest), np.concatenate(comp)
        order, self.distance_colors = color_order(color_constraints(pairs, vertex_count))
        self.distance_count = len(pairs)
        self.distance_pair = f(pairs[order].astype(np.int32), wp.vec2i)
        self.distance_rest = f(rest[order])
        self.distance_compliance = f(comp[order])
        # bending: XPBD stencils (coloured) and explicit ones (with the vertex -> entry gather list)
        implicit, explicit = [], []
        for b, o, s, on in zip(built, vertex_offsets, specs, xpbd, strict=True):
            st = bending_stencils(b.x, b.tri, s.bend_stiffness)
            if len(st):
                (implicit if on else explicit).append((st, o))
        st = _concat_stencils(implicit)
        # a triangle's three stencils (x_uu, x_uv, x_vv) share its six vertices and are solved by one thread
        elements = st.padded()[0::ROWS_PER_ELEMENT]
        order, self.bend_colors = color_order(color_constraints(elements, vertex_count))
        rows = (ROWS_PER_ELEMENT * order[:, None] + np.arange(ROWS_PER_ELEMENT)).ravel()
        st = _reorder(st, rows)
        self.bend_count = len(st)
        self.bend_start, self.bend_vertex, self.bend_weight = f(st.start, int), f(st.vertex, int), f(st.weight)
        self.bend_compliance = f(1.0 / np.maximum(st.stiffness, 1e-300))
        ex = _concat_stencils(explicit)
        self.explicit_bend_count = len(ex)
        entry_stencil = np.repeat(np.arange(len(ex)), np.diff(ex.start)).astype(np.int32)
        by_vertex = np.argsort(ex.vertex, kind="stable")
        counts = np.bincount(ex.vertex, minlength=vertex_count)
        self.explicit_bend_stencils = ex
        self.explicit_start, self.explicit_vertex = f(ex.start, int), f(ex.vertex, int)
        self.explicit_weight, self.explicit_stiffness = f(ex.weight), f(ex.stiffness)
        self.explicit_entry_stencil = f(entry_stencil, int)
        self.explicit_vertex_entry_start = f(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), int)
        self.explicit_vertex_entry = f(by_vertex.astype(np.int32), int)
        # strain limits on every triangle edge of the cloths that set one
        pairs, rest, smax, cmax = [np.zeros((0, 2), np.int64)], [np.zeros(0)], [np.zeros(0)], [np.zeros(0)]
        for b, o, s in zip(built, vertex_offsets, specs, strict=True):
            if math.isfinite(s.max_strain) or math.isfinite(s.max_compression):
                e = triangle_edges(b.tri)
                pairs.append(e + o)
                rest.append(np.linalg.norm(b.x[e[:, 1]] - b.x[e[:, 0]], axis=1))
                big = 1.0e30  # an infinite bound: never reached (and finite for float32)
                smax.append(np.full(len(e), s.max_strain if math.isfinite(s.max_strain) else big))
                cmax.append(np.full(len(e), s.max_compression if math.isfinite(s.max_compression) else big))
        pairs, rest, smax, cmax = (np.concatenate(a) for a in (pairs, rest, smax, cmax))
        self._build_tethers(built, specs, vertex_offsets, vertex_count, f)
        order, self.strain_colors = color_order(color_constraints(pairs, vertex_count))
        self.strain_count = len(pairs)
        self.strain_pair = f(pairs[order].astype(np.int32), wp.vec2i)
        self.strain_rest = f(rest[order])
        self.strain_max_strain, self.strain_max_compression = f(smax[order]), f(cmax[order])
        self.iterations = max((s.iterations for s, on in zip(specs, xpbd, strict=True) if on), default=0)
        self.strain_iterations = max(
            (s.strain_iterations for s in specs if math.isfinite(s.max_strain) or math.isfinite(s.max_compression)),
            default=0,
        )
        # every triangle edge, for the strain statistics of each frame
        tri = [b.tri + o for b, o in zip(built, vertex_offsets, strict=True)]
        self.stat_edges = triangle_edges(np.concatenate(tri)) if tri else np.zeros((0, 2), np.int64)
        x0 = np.concatenate([b.x for b in built]) if built else np.zeros((0, 3))
        self.stat_rest = np.linalg.norm(x0[self.stat_edges[:, 1]] - x0[self.stat_edges[:, 0]], axis=1)

    def _build_tethers(self, built, specs, vertex_offsets, vertex_count, f):
        """Each free vertex of a strain-limited flat cloth is tethered to its TETHER_PINS nearest pins, at
        (1 + max_strain) x their rest distance (in the rest plane: the geodesic distance of a flat cloth). A cloth
        whose rest shape is not flat gets no tethers (its edges are still limited)."""
        counts = np.zeros(vertex_count, np.int64)
        pin_parts, length_parts = [np.zeros(0, np.int64)], [np.zeros(0)]
        for b, o, s in zip(built, vertex_offsets, specs, strict=True):
            pins = np.flatnonzero(b.pinned)
            if not math.isfinite(s.max_strain) or not len(pins) or not len(b.x) or (~b.pinned).sum() == 0:
                continue
            centred = b.x - b.x.mean(0)
            sv = np.linalg.svd(centred, compute_uv=False)
            if sv[-1] > 1e-6 * sv[0]:
                continue
            free = np.flatnonzero(~b.pinned)
            k = min(TETHER_PINS, len(pins))
            counts[free + o] = k
            # vertices in order, each with its k nearest pins: the CSR rows follow directly
            for chunk in np.array_split(free, max(1, len(free) * len(pins) // 4_000_000 + 1)):
                d = np.linalg.norm(b.x[chunk, None, :] - b.x[None, pins, :], axis=2)
                near = np.argpartition(d, k - 1, axis=1)[:, :k]
                pin_parts.append((pins[near] + o).ravel())
                length_parts.append(((1.0 + s.max_strain) * np.take_along_axis(d, near, axis=1)).ravel())
        self.tether_count = int(counts.sum())
        self.tether_start = f(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), int)
        self.tether_pin = f(np.concatenate(pin_parts).astype(np.int32), int)
        self.tether_length = f(np.concatenate(length_parts))

    @property
    def has_constraints(self) -> bool:
        return (
            (self.distance_count + self.bend_count) > 0
            and self.iterations > 0
            or (self.strain_count > 0 and self.strain_iterations > 0)
        )


class ClothSolver:
    """The constraint and bending phases of one Simulator (scratch arrays preallocated)."""

    def __init__(self, sm: ClothSolverModel, launcher, device):
        self.sm = sm
        self.launcher = launcher
        n = max(sm.vertex_count, 1)
        self.cloth_dx = wp.zeros(n, dtype=wp.vec3, device=device)
        self.distance_lambda = wp.zeros(max(sm.distance_count, 1), dtype=float, device=device)
        self.bend_lambda = wp.zeros(max(sm.bend_count, 1), dtype=wp.vec3, device=device)
        self.bend_vector = wp.zeros(max(sm.explicit_bend_count, 1), dtype=wp.vec3, device=device)
        self.cloth_bending_force = wp.zeros(n, dtype=wp.vec3, device=device)
        edges = fill_struct(EdgeList, sm, "distance")
        self.distance = fill_struct(DistanceConstraints, sm, "distance", edges=edges, multiplier=self.distance_lambda)
        self.strain = fill_struct(StrainLimits, sm, "strain", edges=fill_struct(EdgeList, sm, "strain"))
        self.tethers = fill_struct(Tethers, sm, "tether")
        stencils = fill_struct(StencilArrays, sm, "bend")
        self.bending = fill_struct(BendingConstraints, sm, "bend", stencils=stencils, multiplier=self.bend_lambda)
        stencils = fill_struct(StencilArrays, sm, "explicit")
        self.explicit_bending = fill_struct(
            ExplicitBending, sm, "explicit", stencils=stencils, bend_vector=self.bend_vector
        )
        self._views = {}
        """The structs over arrays given at a launch (``ClothDisplacement``, ``ClothMassSpring``), by those arrays'
        pointers: one a state."""

    def _displacement(self, cloth_x, inv_mass):
        key = ("displacement", cloth_x.ptr, inv_mass.ptr)
        cloth = self._views.get(key)
        if cloth is None:
            cloth = fill_struct(ClothDisplacement, x=cloth_x, inv_mass=inv_mass, dx=self.cloth_dx)
            self._views[key] = cloth
        return cloth

    def mass_spring(self, model, inv_mass) -> ClothMassSpring:
        """The ``model``'s springs and damping with the inverse masses ``inv_mass``, for ``integrate_cloth``."""
        key = ("mass_spring", inv_mass.ptr)
        if key not in self._views:
            own = {"inv_mass": inv_mass, "damping": model.cloth_damping}
            own["vertex_spring_start"] = model.cloth_vertex_spring_start
            self._views[key] = fill_struct(ClothMassSpring, model, "cloth_spring", **own)
        return self._views[key]

    def eval_bending_forces(self, cloth_x) -> bool:
        """The explicit bending force of mass-spring cloths into ``cloth_bending_force``; False if there is none."""
        sm = self.sm
        if sm.explicit_bend_count == 0:
            return False
        bending = self.explicit_bending
        self.launcher.launch_rows(compute_cloth_bending_vector, sm.explicit_bend_count, [cloth_x], [bending])
        self.launcher.launch_rows(eval_cloth_bending_force, sm.vertex_count, [bending], [self.cloth_bending_force])
        return True

    def _sweep(self, kernel, colors: list[int], head: list, constraints, cloth):
        """One sweep of ``kernel`` over its constraints, a launch per colour (``colors``: the colours' offsets)."""
        for begin, end in zip(colors[:-1], colors[1:], strict=True):
            self.launcher.launch_rows(kernel, end - begin, inputs=[begin, *head, constraints], outputs=[cloth])

    def solve_constraints(self, s, t, inv_mass, domain_lower, domain_upper, dt: float):
        """Steps 1-4 of ``xpbd``: ``s`` holds the step's start, ``t`` the integrated step, overwritten."""
        sm, lr = self.sm, self.launcher.launch_rows
        if not sm.has_constraints:
            return
        cloth = self._displacement(s.cloth_x, inv_mass)
        lr(compute_cloth_displacement, sm.vertex_count, inputs=[t.cloth_v, dt], outputs=[self.cloth_dx])
        if sm.iterations > 0:
            self.distance_lambda.zero_()
            self.bend_lambda.zero_()
        for _ in range(sm.iterations):
            self._sweep(solve_cloth_distance, sm.distance_colors, [dt], self.distance, cloth)
            self._sweep(solve_cloth_bending, sm.bend_colors, [dt], self.bending, cloth)
        if sm.strain_iterations and sm.tether_count:
            # once, before the sweeps: each vertex moves alone towards its pins, so the long-range bound needs no
            # iteration across vertices; the edges' sweeps then settle the local stretch
            lr(solve_cloth_tethers, sm.vertex_count, inputs=[self.tethers], outputs=[cloth])
        for _ in range(sm.strain_iterations):
            self._sweep(solve_cloth_strain_limit, sm.strain_colors, [], self.strain, cloth)
        lr(
            apply_cloth_displacement,
            sm.vertex_count,
            inputs=[s.cloth_x, self.cloth_dx, domain_lower, domain_upper, dt],
            outputs=[t.cloth_x, t.cloth_v],
        )


def edge_strain(cloth_x: np.ndarray, edges: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """|x_b - x_a| / rest - 1 of each edge (host)."""
    d = cloth_x[edges[:, 1]].astype(np.float64) - cloth_x[edges[:, 0]]
    return np.linalg.norm(d, axis=1) / rest - 1.0
