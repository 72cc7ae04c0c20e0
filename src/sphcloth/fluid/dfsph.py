"""Divergence-free SPH after Bender and Koschier, "Divergence-Free Smoothed Particle Hydrodynamics" (SCA 2015) and
"Divergence-Free SPH for Incompressible and Viscous Fluids" (TVCG 2017): the fluid stays incompressible at any
viscosity, water's included, with no speed of sound in the time step.

Pressure acts through a stiffness per particle, k_i = p_i / rho_i^2 [m^5 / (kg s^2)], in the symmetric form

    a_i = - sum_j m (k_i + k_j) grad W_ij - k_i sum_b Psi_b grad W_ib                        (fluid and boundary)

so that a Jacobi step on particle i alone changes its density by -dt^2 k_i / alpha_i, with the DFSPH factor

    alpha_i = 1 / (|G_i + B_i|^2 + sum_j |m grad W_ij|^2)

with G_i = sum_j m grad W_ij and B_i = sum_b Psi_b grad W_ib

(the boundary acts with the particle's stiffness once, ``core.walls.BOUNDARY_PRESSURE``).

Two solvers iterate that update over the same neighbour loops (``eval_density_change``, ``apply_pressure_velocity``):

- divergence (start of the step, on the velocities of the last one): k_i += max(D rho_i / Dt, 0) alpha_i / dt until
  the mean of dt D rho / Dt / rho0 is below ``max_divergence_error``;
- constant density (after the non-pressure forces): with rho*_i = rho_i + dt D rho_i / Dt, k_i += max(rho*_i - rho0,
  0) alpha_i / dt^2 until the mean of max(rho* - rho0, 0) / rho0 is below ``max_density_error``.

Both start from half their last step's stiffness (warm start; the stiffness arrays follow the particles through the cell
sort). A warm start's pressure needs the gradients and the stiffness, not the velocities, so it is summed in a pass that
reads the neighbours anyway: the divergence solver's in the density pass, the constant-density solver's in the
non-pressure forces' (the same operations in the same order as a pass of its own, one pass fewer each). Density and
gradient are the cubic spline's (``sph_kernels.cubic_spline``), so that the predicted density change
is the derivative of the density summed. Boundaries (``fluid.dfsph_boundary``) are Akinci-style virtual particles on the
rest lattice behind each surface, summed into tables by distance: density and gradient for the box's planes, edges and
corners, through the coupling's closest distance, normal and velocity per particle (``coupling.boundary``) for the
cloth, and each collider as a plane at its signed distance, moving with its surface. The cloth's boundary terms are
pressure forces on the fluid; their reaction goes to the cloth's vertices (eq. 10-11) by the coupling's weights. The
cloth yields to it within the solve: each iteration's reaction is given to the vertices as a velocity change (dt f w_c /
m_c), which the next iteration's prediction sees in the cloth's velocity, and alpha counts the cloth's own motion (m
|B_cloth|^2 sum_c w_c^2 / m_c): a cloth taken for a wall at its start-of-step velocity would give a vertex lighter than
a particle more than the particle's momentum and fling the fluid back. Kernels: ``fluid.dfsph_kernels``. Wet
cloth gives particles masses of their own (``coupling.wetting``): m_j enters each sum above, the factor's square term is
m_i sum_j m_j |grad W_ij|^2, and the cloth's reaction is by the particle's mass.

Solver: both solves are a projected, relaxed Jacobi iteration on the stiffness, k_i <- max(k_i + omega r_i alpha_i /
dt^n, 0) with the two-sided residual r_i (the predicted compression or compression rate, negative where the fluid
expands) and omega = ``RELAXATION``: a stiffness that overshoots comes back down within the step, and none is negative
(no tension). The column at rest and what was tried on it are in benchmarks/RESULTS.md.

Viscosity is the physical one (Müller's Laplacian with mu, the same loop as ``fluid.wcsph``) plus XSPH smoothing
(Monaghan 1989) v_i += c sum_j (m / rho_j) (v_j - v_i) W_ij with c = ``xsph`` after each step; the divergence solve
needs no artificial viscosity for stability, and at c = 0 the fluid runs at mu alone. XSPH acts as a kinematic
viscosity nu = c m2 / (2 dt) with m2 = 0.075 h^2 the cubic spline's second moment: at the default c = 0.01, h = 2 cm
and dt = 2 ms, 7.5e-5 m^2/s (0.075 Pa s for water, README).
The step's size is set by the caller (``Simulator.set_dt``): dt = cfl spacing / max speed, capped.
The error sums are read back on the host after each iteration, so a DFSPH step is not capturable as a CUDA graph.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ..collision.shapes import collider_surface_speed
from ..core.structs import fill_struct
from ..coupling.boundary import (
    ClothBoundary,
    apply_cloth_pressure_impulse,
    compute_fluid_cloth_boundary,
    compute_fluid_cloth_velocity,
    eval_cloth_pressure_reaction,
)
from ..coupling.contact import ContactArrays
from ..sph_kernels import cubic_spline_gradient_np, cubic_spline_np
from .dfsph_boundary import BoundaryTables, DFSPHBoundary, compute_fluid_collider_boundary
from .dfsph_kernels import (
    NEIGHBOUR_CAPACITY,
    apply_pressure_velocity,
    apply_stiffness_order,
    compute_dfsph_density,
    compute_dfsph_pressure,
    compute_xsph_velocity,
    eval_density_change,
    eval_dfsph_forces,
    integrate_dfsph_velocity,
    integrate_fluid_position,
)

DIVERGENCE, DENSITY = 0, 1
MIN_DIVERGENCE_ITERATIONS = 1
MIN_DENSITY_ITERATIONS = 2
WARM_START = 0.5
RELAXATION = 0.5
"""omega of the projected Jacobi step k_i <- max(k_i + omega r_i alpha_i / dt^n, 0): the iteration matrix D^-1 A
reaches beyond 2 on the rest lattice (``tools/dfsph_column.py``), so omega = 1 diverges in its stiffest modes."""
PENALTY_DISTANCE = 0.5
"""eq. 7's eps as a share of the spacing under DFSPH (``core.walls.wall_penalty``)."""


class DFSPHSolver:
    """DFSPH from its ``StepContext``: the phases ``Simulator.step`` calls, the arrays they keep.

    Per particle (capacity rows): alpha, the divergence and density solvers' stiffness and a spare of each for the cell
    sort, the iteration's increment and error, |v|^2, the box walls' gradient, and with cloth the boundary's normal,
    velocity (at the step's start and as solved so far), vertex weights and inverse mass, and the warm starts' velocity
    and pressure acceleration: 80 B, 132 B with cloth, 32 B more with colliders (their density, gradient, B . v_b and
    non-pressure acceleration); the step's neighbour list, a count and ``NEIGHBOUR_CAPACITY`` slots of index and the
    gradient's scale s_ij (grad W_ij = s_ij (x_i - x_j): 388 B, more if a step needs more slots); and per cloth vertex
    the velocity the solvers' pressure has given it (12 B). The list makes an iteration a loop over the particle's own
    neighbours with their gradients instead of a search of 27 cells, 85 % of whose points lie outside the support. The
    non-pressure forces and XSPH read the list too (the positions do not move before the integration), in the grid
    search's order, so their sums are the same to the bit. The neighbour passes launch over the active rows
    (``StepContext.fluid_rows``), so that a filling pour's empty rows do not leave a thread idle.
    """

    name = "dfsph"
    penalty_distance = PENALTY_DISTANCE
    """Eq. 7's rest distance in spacings: the boundaries' pressure holds the fluid at its rest distance, so the
    penalty stays only as a guard much closer in (at one spacing it kicked the bottom layer, compressed under the
    column by the solver's tolerance)."""
    kernel_modules = ("sphcloth.fluid.dfsph_kernels", "sphcloth.fluid.dfsph_boundary", "sphcloth.coupling.boundary")
    adaptive = True
    colliders_in_solve = True
    """The colliders are the pressure solvers' boundary here (``fluid.dfsph_boundary``), not ``collision.colliders``'s
    eq. 7-9 pass."""

    def __init__(self, ctx):
        self.ctx = ctx
        m, d = ctx.model, ctx.device
        n = m.fluid_particle_capacity
        self.fluid_alpha = wp.zeros(n, dtype=float, device=d)
        self.divergence_stiffness = wp.zeros(n, dtype=float, device=d)
        self.density_stiffness = wp.zeros(n, dtype=float, device=d)
        self._spare = (wp.zeros(n, dtype=float, device=d), wp.zeros(n, dtype=float, device=d))
        self.stiffness_increment = wp.zeros(n, dtype=float, device=d)
        self.fluid_error = wp.zeros(n, dtype=float, device=d)
        self.fluid_speed2 = wp.zeros(n, dtype=float, device=d)
        self.fluid_wall_gradient = wp.zeros(n, dtype=wp.vec3, device=d)
        # the warm starts' results, from the density and the forces pass: velocity, pressure acceleration
        self.fluid_warm_velocity = wp.zeros(n, dtype=wp.vec3, device=d)
        self.fluid_pressure_acceleration = wp.zeros(n, dtype=wp.vec3, device=d)
        # the step's neighbour lists (``compute_dfsph_density``), read by every solver iteration
        self.fluid_neighbour_count = wp.zeros(n, dtype=int, device=d)
        self._allocate_neighbours(NEIGHBOUR_CAPACITY)
        self._cloth = {}
        self.fluid_v_smoothed = wp.zeros(n, dtype=wp.vec3, device=d) if m.fluid_xsph > 0.0 else None
        self.boundary = BoundaryTables(
            m.fluid_spacing,
            m.fluid_smoothing_length,
            m.fluid_particle_mass,
            cubic_spline_np,
            cubic_spline_gradient_np,
            d,
        )
        cloth = m.cloth_tri_count > 0
        rows = n if cloth else 1
        self.fluid_cloth_normal = wp.zeros(rows, dtype=wp.vec3, device=d)
        self.fluid_cloth_velocity = wp.zeros(rows, dtype=wp.vec3, device=d)
        self.fluid_cloth_weights = wp.zeros(rows, dtype=wp.vec3, device=d)
        self.fluid_cloth_inv_mass = wp.zeros(rows, dtype=float, device=d)
        self.fluid_cloth_velocity_solved = wp.zeros(rows, dtype=wp.vec3, device=d)
        # what the solvers' pressure has given each cloth vertex this step [m/s] (the cloth yields as it is pushed)
        self.cloth_velocity_change = wp.zeros(max(m.cloth_vertex_count, 1), dtype=wp.vec3, device=d)
        self.contact_arrays = ContactArrays(ctx)
        rows = n if m.collider_count > 0 else 1
        self.fluid_collider_density = wp.zeros(rows, dtype=float, device=d)
        self.fluid_collider_gradient = wp.zeros(rows, dtype=wp.vec3, device=d)
        self.fluid_collider_flux = wp.zeros(rows, dtype=float, device=d)
        self.fluid_collider_acceleration = wp.zeros(rows, dtype=wp.vec3, device=d)
        self.grid = ctx.fluid_grid.table
        self.fluid_boundary = self._boundary_struct()
        reach = float(np.linalg.norm(m.domain_upper - m.domain_lower))
        self.collider_speed = max((collider_surface_speed(c, reach) for c in m.colliders), default=0.0)
        self.iterations = [0, 0]
        """Iterations of the last step: divergence, density."""
        self.errors = [0.0, 0.0]
        """Mean relative errors the last step's solvers ended at: divergence, density."""
        self.max_speed = float(np.sqrt(np.max(np.sum(m.fluid_v0.astype(np.float64) ** 2, axis=1), initial=0.0)))
        for e in m.emitters:
            self.max_speed = max(self.max_speed, e.speed)

    def _boundary_struct(self) -> DFSPHBoundary:
        """The boundary arrays and tables the solver's kernels read, in one struct built once (its arrays are never
        reallocated, so the CPU launcher's recorded launches stay valid)."""
        ctx, m = self.ctx, self.ctx.model
        b = DFSPHBoundary()
        b.wall_gradient = self.fluid_wall_gradient
        b.cloth_distance = ctx.fluid_cloth_distance
        b.cloth_normal = self.fluid_cloth_normal
        b.cloth_inv_mass = self.fluid_cloth_inv_mass
        b.cloth_velocity = self.fluid_cloth_velocity_solved
        b.has_colliders = int(m.collider_count > 0)
        b.collider_density = self.fluid_collider_density
        b.collider_gradient = self.fluid_collider_gradient
        b.collider_flux = self.fluid_collider_flux
        b.walls = m.wall_tables
        b.corner_table = self.boundary.corner
        b.corner_inv_step = self.boundary.corner_inv_step
        return b

    # -- time step ----------------------------------------------------------------------------------------------
    def stable_dt(self) -> float:
        """dt = cfl spacing / max speed [s], capped by the model's dt (``simulation.dt``). The speed is the fluid's, an
        emitter's or a moving collider's surface (so that no surface passes more than cfl spacings in a step)."""
        m = self.ctx.model
        emitting = max((e.speed for e in m.emitters), default=0.0)
        speed = max(self.max_speed, emitting, self.collider_speed)
        if speed <= 0.0:
            return m.dt
        return min(m.dt, m.fluid_cfl * m.fluid_spacing / speed)

    # -- phases -------------------------------------------------------------------------------------------------
    def compute_density(self, state_in, state_out):
        """Stiffness into cell order, the cloth's boundary per particle, density and alpha, and the divergence
        solver's warm start."""
        ctx, m = self.ctx, self.ctx.model
        a, b = self._spare
        ctx.launcher.launch_rows(
            apply_stiffness_order,
            m.fluid_particle_capacity,
            inputs=[ctx.fluid_grid.sorted_index, self.divergence_stiffness, self.density_stiffness],
            outputs=[a, b],
        )
        # the density pass reads the last divergence stiffness from a (the spare now) and writes the warm start's over
        # the old array
        self._spare = (a, self.density_stiffness)
        self.density_stiffness = b
        if ctx.coupling is not None:
            exact, cloth = int(ctx.coupling.closest_point), self.contact_arrays.cloth(state_in)
            ctx.launcher.launch_rows(
                compute_fluid_cloth_boundary,
                ctx.fluid_rows(),
                inputs=[exact, m.fluid_smoothing_length, cloth],
                outputs=[self.cloth_boundary(state_out)],  # its normal, velocity, weights and inverse mass
            )
            self.cloth_velocity_change.zero_()
            wp.copy(self.fluid_cloth_velocity_solved, self.fluid_cloth_velocity)
        if m.collider_count > 0:
            ctx.launcher.launch_rows(
                compute_fluid_collider_boundary,
                ctx.fluid_rows(),
                inputs=[
                    ctx.params,
                    ctx.time,  # the step's start
                    m.collider_params,
                    state_out.fluid_active_count,
                    state_out.fluid_x,
                    state_out.fluid_v,
                    self.fluid_boundary,  # its collider density, gradient and flux are written here
                ],
                outputs=[self.fluid_collider_acceleration],
            )
        self._compute_density_alpha(state_out)
        n = int(state_out.fluid_active_count.numpy()[0])
        most = int(self.fluid_neighbour_count.numpy()[:n].max(initial=0))
        if most > self.neighbour_capacity:
            # a particle with more neighbours than its slots: room for all, and the lists again
            self._allocate_neighbours(most + NEIGHBOUR_CAPACITY // 4)
            self._compute_density_alpha(state_out)
        rows = ctx.fluid_rows()
        wp.copy(state_out.fluid_v, self.fluid_warm_velocity, count=rows)
        if rows < m.fluid_particle_capacity:
            self.divergence_stiffness[rows:].zero_()  # rows that were active before the fluid lost particles
        self._apply_cloth(state_out)

    def _allocate_neighbours(self, capacity: int):
        n, d = self.ctx.model.fluid_particle_capacity, self.ctx.device
        self.neighbour_capacity = capacity
        self.fluid_neighbour_index = wp.zeros(n * capacity, dtype=int, device=d)
        self.fluid_neighbour_scale = wp.zeros(n * capacity, dtype=float, device=d)

    def _compute_density_alpha(self, t):
        ctx = self.ctx
        ctx.launcher.launch_rows(
            compute_dfsph_density,
            ctx.fluid_rows(),
            inputs=[
                ctx.params,
                self.grid,
                t.fluid_active_count,
                t.fluid_x,
                ctx.mass_shares(),
                self.fluid_boundary,  # its box walls' gradient is written here
                self.neighbour_capacity,
                WARM_START,
                t.fluid_v,
                self._spare[0],  # the last divergence stiffness, in cell order (``compute_density``)
            ],
            outputs=[
                ctx.fluid_density,
                self.fluid_alpha,
                ctx.fluid_pressure,
                *self._neighbours()[1:],
                self.fluid_warm_velocity,
                self.divergence_stiffness,
                self.stiffness_increment,
            ],
        )

    def solve_divergence(self, state_in, state_out):
        """The divergence solver on the velocities the last step left (TVCG 2017, algorithm 2)."""
        m = self.ctx.model
        self.iterations[0], self.errors[0] = self._solve(
            state_out, DIVERGENCE, self.divergence_stiffness, m.fluid_max_divergence_error, MIN_DIVERGENCE_ITERATIONS
        )

    def eval_forces(self, state_in, state_out):
        """Non-pressure forces (viscosity, gravity, the walls' and the coupling's penalty and viscosity), v*, the
        constant-density solver (its warm start's pressure summed in the forces' pass), and the reaction of the
        cloth's pressure on the cloth."""
        ctx, m = self.ctx, self.ctx.model
        ctx.launcher.launch_rows(
            eval_dfsph_forces,
            ctx.fluid_rows(),
            inputs=[
                ctx.params,
                state_out.fluid_active_count,
                state_out.fluid_x,
                state_out.fluid_v,
                ctx.mass_shares(),
                ctx.fluid_density,
                int(ctx.coupling is not None),
                self.fluid_boundary,
                WARM_START,
                self.density_stiffness,
                *self._neighbours(),
            ],
            outputs=[ctx.fluid_acceleration, self.fluid_pressure_acceleration],
        )
        ctx.launcher.launch_rows(
            integrate_dfsph_velocity,
            m.fluid_particle_capacity,
            inputs=[
                state_out.fluid_active_count,
                ctx.dt,
                WARM_START,
                ctx.fluid_acceleration,
                self.fluid_boundary.has_colliders,
                self.fluid_collider_acceleration,
                self.fluid_pressure_acceleration,
            ],
            outputs=[state_out.fluid_v, self.density_stiffness, self.stiffness_increment],
        )
        self._apply_cloth(state_out)
        self.iterations[1], self.errors[1] = self._solve(
            state_out, DENSITY, self.density_stiffness, m.fluid_max_density_error, MIN_DENSITY_ITERATIONS
        )
        if ctx.coupling is not None:
            ctx.launcher.launch_whole(
                eval_cloth_pressure_reaction,
                ctx.fluid_rows(),
                inputs=[ctx.params, self.cloth_boundary(state_out), self.divergence_stiffness, self.density_stiffness],
                outputs=[ctx.cloth_fluid_force, ctx.stat_force_on_cloth],
            )
        ctx.launcher.launch_rows(
            compute_dfsph_pressure,
            m.fluid_particle_capacity,
            inputs=[state_out.fluid_active_count, ctx.fluid_density, self.density_stiffness],
            outputs=[ctx.fluid_pressure],
        )

    def integrate(self, state_in, state_out):
        """XSPH smoothing (if ``xsph`` > 0), then x += dt v; the largest speed for the next step's dt."""
        ctx, m = self.ctx, self.ctx.model
        if self.fluid_v_smoothed is not None:
            ctx.launcher.launch_rows(
                compute_xsph_velocity,
                ctx.fluid_rows(),
                inputs=[
                    ctx.params,
                    state_out.fluid_active_count,
                    m.fluid_xsph,
                    state_out.fluid_x,
                    state_out.fluid_v,
                    ctx.mass_shares(),
                    ctx.fluid_density,
                    *self._neighbours()[:3],
                ],
                outputs=[self.fluid_v_smoothed],
            )
            wp.copy(state_out.fluid_v, self.fluid_v_smoothed)
        ctx.launcher.launch_rows(
            integrate_fluid_position,
            m.fluid_particle_capacity,
            inputs=[state_out.fluid_active_count, state_out.fluid_v, ctx.dt],
            outputs=[state_out.fluid_x, self.fluid_speed2],
        )
        n = int(state_out.fluid_active_count.numpy()[0])
        self.max_speed = math.sqrt(float(self.fluid_speed2.numpy()[:n].max(initial=0.0)))

    # -- helpers ------------------------------------------------------------------------------------------------
    def cloth_boundary(self, t) -> ClothBoundary:
        """``t``'s contact with the cloth as the pressure reaction kernels take it (``coupling.boundary``), built once
        a state."""
        key = id(t)
        if key not in self._cloth:
            ctx, m = self.ctx, self.ctx.model
            self._cloth[key] = fill_struct(
                ClothBoundary,
                self,
                "fluid_cloth",  # normal, velocity, weights, inv_mass and velocity_solved: the arrays kept here
                fluid=self.contact_arrays.fluid(t),
                mass=ctx.masses(t),
                tri=m.cloth_tri,
                cloth_inv_mass=ctx.cloth_inv_mass,
                walls=m.wall_tables,
                velocity_change=self.cloth_velocity_change,
            )
        return self._cloth[key]

    def _neighbours(self) -> list:
        """The step's neighbour lists as the passes take them: the slots a row has, and the count, index and
        gradient scale arrays. Direct kernel arguments rather than a struct: every pass reads them once a neighbour,
        and a launch's own arrays are indexed with their strides known when contiguous (benchmarks/RESULTS.md)."""
        return [
            self.neighbour_capacity,
            self.fluid_neighbour_count,
            self.fluid_neighbour_index,
            self.fluid_neighbour_scale,
        ]

    def _solve(self, t, mode: int, stiffness, tolerance: float, min_iterations: int):
        """From the warm start (applied with the density or the forces pass), Jacobi iterations until the mean error
        is within ``tolerance`` (at least ``min_iterations``, at most the model's ``max_iterations``); returns
        (iterations, mean error)."""
        m = self.ctx.model
        n = max(int(t.fluid_active_count.numpy()[0]), 1)
        iterations = 0
        while True:
            self._eval(t, mode, stiffness)
            error = float(self.fluid_error.numpy()[:n].sum(dtype=np.float64)) / n
            if (error <= tolerance and iterations >= min_iterations) or iterations >= m.fluid_max_iterations:
                return iterations, error
            self._apply(t, stiffness)
            iterations += 1

    def _eval(self, t, mode: int, stiffness):
        """The density change at the velocities so far: the increment of each stiffness and each particle's error."""
        ctx = self.ctx
        ctx.launcher.launch_rows(
            eval_density_change,
            ctx.fluid_rows(),
            inputs=[
                ctx.params,
                t.fluid_active_count,
                mode,
                t.fluid_x,
                t.fluid_v,
                ctx.mass_shares(),
                ctx.fluid_density,
                self.fluid_alpha,
                self.fluid_boundary,
                stiffness,
                RELAXATION,
                *self._neighbours(),
            ],
            outputs=[self.stiffness_increment, self.fluid_error],
        )

    def _apply(self, t, stiffness):
        ctx = self.ctx
        ctx.launcher.launch_rows(
            apply_pressure_velocity,
            ctx.fluid_rows(),
            inputs=[
                ctx.params,
                t.fluid_active_count,
                t.fluid_x,
                ctx.mass_shares(),
                self.fluid_boundary,
                self.stiffness_increment,
                *self._neighbours(),
            ],
            outputs=[t.fluid_v, stiffness],
        )
        self._apply_cloth(t)

    def _apply_cloth(self, t):
        """The reaction of the fluid's pressure increment (``stiffness_increment``) moves the cloth, which the next
        iteration's prediction sees."""
        ctx = self.ctx
        if ctx.coupling is not None:
            boundary = self.cloth_boundary(t)
            ctx.launcher.launch_whole(
                apply_cloth_pressure_impulse,
                ctx.fluid_rows(),
                inputs=[ctx.params, ctx.dt, self.stiffness_increment],
                outputs=[boundary],  # its vertices' velocity change
            )
            # the velocity solved so far at each contact
            ctx.launcher.launch_rows(compute_fluid_cloth_velocity, ctx.fluid_rows(), inputs=[], outputs=[boundary])

    # -- checkpoint (``contracts.Checkpointed``) --
    def state_arrays(self) -> dict:
        """The warm starts, in the last step's cell order."""
        return {"divergence_stiffness": self.divergence_stiffness, "density_stiffness": self.density_stiffness}

    def state_values(self) -> dict:
        """The largest speed [m/s] the next step's CFL limit is sized by."""
        return {"max_speed": float(self.max_speed)}

    def load_state(self, values: dict):
        self.max_speed = float(values["max_speed"])
