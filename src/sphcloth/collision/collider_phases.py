"""The colliders' phases of a step: their walls for the fluid, and their passes of the cloth's contact solve.

Built only for a model with colliders (a scene without any launches nothing). The kernels are in
``collision.colliders`` (vertices and fluid) and ``collision.collider_edges`` (cloth edges against sharp collider
edges).
"""

from __future__ import annotations

import warp as wp

from ..core.structs import fill_struct
from .cloth import cloth_edges
from .collider_edges import (
    EdgeContactSums,
    apply_cloth_collider_edges,
    solve_cloth_collider_edges,
    upload_feature_edges,
)
from .colliders import (
    FLUID_GAP,
    ColliderCloth,
    ColliderFluid,
    ColliderSet,
    compute_collider_density,
    solve_cloth_colliders,
    solve_fluid_colliders,
)


class Colliders:
    """The colliders' arrays and launches from its ``StepContext``: the fluid's boundary and the cloth's contact.

    Built only for a model with colliders: a scene without any launches nothing.
    """

    def __init__(self, ctx):
        self.ctx = ctx
        m = ctx.model
        self.fluid_collider_acceleration = wp.zeros(m.fluid_particle_capacity, dtype=wp.vec3, device=ctx.device)
        """The colliders' eq. 7-8 and wall pressure on each particle [m/s^2], shape (capacity,), vec3."""
        self.cloth_impulse = wp.zeros(m.cloth_vertex_count, dtype=wp.vec3, device=ctx.device)
        """Each cloth vertex's impulse from the colliders [N s] since the run last zeroed it, shape (vertices,)."""
        # one step counter, shared by the states
        self.colliders = fill_struct(
            ColliderSet, params=m.collider_params, step_index=ctx.states[0].step_index, walls=m.wall_tables
        )
        self.feature_edges, self.feature_edge_count = upload_feature_edges(m.colliders, ctx.device)
        """The box and mesh colliders' sharp edges (``collision.collider_edges``), and how many."""
        self.cloth_edge = None
        if self.feature_edge_count > 0 and m.cloth_vertex_count > 0:
            self.cloth_edge = wp.array(cloth_edges(m.cloth_tri_np)[0], dtype=wp.vec2i, device=ctx.device)
            nv = m.cloth_vertex_count
            self.edge_sums = EdgeContactSums()
            self.edge_sums.correction = wp.zeros(nv, dtype=wp.vec3, device=ctx.device)
            self.edge_sums.count = wp.zeros(nv, dtype=int, device=ctx.device)
        self._views = {}

    def _fluid(self, t) -> ColliderFluid:
        """``t``'s fluid as a ``ColliderFluid`` (one a state, kept while its arrays are)."""
        ctx = self.ctx
        key = ("fluid", t.fluid_x.ptr, t.fluid_v.ptr)
        if key not in self._views:
            own = {"density": ctx.fluid_density, "pressure": ctx.fluid_pressure}
            own["collider_acceleration"] = self.fluid_collider_acceleration
            self._views[key] = fill_struct(ColliderFluid, t, "fluid", **own)
        return self._views[key]

    def _cloth(self, t) -> ColliderCloth:
        """``t``'s cloth as a ``ColliderCloth`` (one a state, kept while its arrays are)."""
        ctx = self.ctx
        key = ("cloth", t.cloth_x.ptr, t.cloth_v.ptr, ctx.cloth_inv_mass.ptr)
        if key not in self._views:
            own = {"inv_mass": ctx.cloth_inv_mass, "thickness": ctx.model.cloth_thickness}
            own["impulse"] = self.cloth_impulse
            self._views[key] = fill_struct(ColliderCloth, t, "cloth", **own)
        return self._views[key]

    def compute_density(self, state_in, state_out):
        ctx = self.ctx
        if ctx.fluid_solver.colliders_in_solve:
            return  # the solver's boundary (``fluid.dfsph_boundary.compute_fluid_collider_boundary``)
        inputs = [ctx.params, self.colliders, self._fluid(state_out)]
        ctx.launcher.launch_rows(compute_collider_density, ctx.model.fluid_particle_capacity, inputs, [])

    def _step_end(self) -> float:
        """An adaptive step's end from the host's clock (advanced after the step), else -1: from the step counter."""
        ctx = self.ctx
        return ctx.time + ctx.dt if ctx.fluid_solver.adaptive else -1.0

    def solve_cloth(self, state_in, state_out):
        """Each free vertex of ``state_out`` at least its thickness from every collider, with friction; the impulse
        given summed in ``cloth_impulse``. A pass of the cloth's contact solve (``collision.cloth``)."""
        ctx, m = self.ctx, self.ctx.model
        if m.cloth_vertex_count == 0:
            return
        cloth, end = self._cloth(state_out), self._step_end()
        inputs = [ctx.dt, end, self.colliders, cloth]
        ctx.launcher.launch_rows(solve_cloth_colliders, m.cloth_vertex_count, inputs, [])
        if self.cloth_edge is not None:
            head = [ctx.dt, end, self.colliders, self.feature_edges, self.cloth_edge, state_in.cloth_x]
            ctx.launcher.launch_whole(
                solve_cloth_collider_edges, len(self.cloth_edge), [*head, cloth, self.edge_sums], []
            )
            inputs = [ctx.dt, self.edge_sums, cloth]
            ctx.launcher.launch_rows(apply_cloth_collider_edges, m.cloth_vertex_count, inputs, [])

    def solve_fluid(self, state_in, state_out):
        """The colliders' eq. 7-8 and wall pressure applied to the fluid of ``state_out``, none left inside one."""
        ctx, m = self.ctx, self.ctx.model
        inputs = [ctx.params, FLUID_GAP * m.fluid_spacing, self._step_end(), self.colliders, self._fluid(state_out)]
        ctx.launcher.launch_rows(solve_fluid_colliders, m.fluid_particle_capacity, inputs, [])
