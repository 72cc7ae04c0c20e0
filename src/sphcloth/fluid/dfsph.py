"""Divergence-free SPH after Bender and Koschier, "Divergence-Free Smoothed Particle Hydrodynamics" (SCA 2015) and
"Divergence-Free SPH for Incompressible and Viscous Fluids" (TVCG 2017): the fluid stays incompressible at any
viscosity, water's included, with no speed of sound in the time step.

Pressure acts through a stiffness per particle, k_i = p_i / rho_i^2 [m^5 / (kg s^2)], in the symmetric form

    a_i = - sum_j m (k_i + k_j) grad W_ij - k_i sum_b Psi_b grad W_ib                        (fluid and boundary)

so that a Jacobi step on particle i alone changes its density by -dt^2 k_i / alpha_i, with the DFSPH factor

    alpha_i = 1 / (|sum_j m grad W_ij + sum_b Psi_b grad W_ib|^2 + sum_j |m grad W_ij|^2).

Two solvers iterate that update over the same neighbour loops (``eval_density_change``, ``apply_pressure_velocity``):

- divergence (start of the step, on the velocities of the last one): k_i += max(D rho_i / Dt, 0) alpha_i / dt until
  the mean of dt D rho / Dt / rho0 is below ``max_divergence_error``;
- constant density (after the non-pressure forces): with rho*_i = rho_i + dt D rho_i / Dt, k_i += max(rho*_i - rho0,
  0) alpha_i / dt^2 until the mean of max(rho* - rho0, 0) / rho0 is below ``max_density_error``.

Both start from half their last step's stiffness (warm start; the stiffness arrays follow the particles through the
cell sort). Density is the poly6 sum as in ``fluid.wcsph``; gradients are the spiky kernel's, as in PBF (Macklin and
Müller 2013), so that no particle pair clumps. Boundaries are Akinci-style (Akinci et al. 2012) virtual particles of
the fluid's mass on the rest lattice behind each surface, summed once into tables by distance: eq. 9's density
(``wall_density_table``) and the spiky gradient (``wall_gradient_table``, ``wall_tables.compute_wall_gradient_table``)
for the box walls and, through the coupling's closest distance, normal and velocity per particle
(``coupling.boundary``), for the cloth. The cloth's boundary term is a pressure force on the fluid; its reaction,
-m (k_div + k_density) grad_wall(d) n, goes to the cloth's vertices (eq. 10-11) by the coupling's weights.

Viscosity is the physical one (Müller's Laplacian with mu, the same loop as ``fluid.wcsph``) plus XSPH smoothing
(Monaghan 1989) v_i += c sum_j (m / rho_j) (v_j - v_i) W_ij with c = ``xsph`` after each step; the divergence solve
needs no artificial viscosity for stability, and at c = 0 the fluid runs at mu alone (see the README's effective
viscosity). The step's size is set by the caller (``Simulator.set_dt``): dt = cfl spacing / max speed, capped.
The error sums are read back on the host after each iteration, so a DFSPH step is not capturable as a CUDA graph.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ..coupling.boundary import compute_fluid_cloth_boundary, eval_cloth_pressure_reaction
from ..coupling.harada2007 import FAR
from ..grid import GridParams, grid_cell_coord, grid_neighbor_spans
from ..parallel import LIGHT_SPLIT_ROWS, row_kernel
from ..sph_kernels import cubic_spline, cubic_spline_gradient
from ..wall_tables import lookup_edge_table, lookup_wall_table
from .wcsph import FluidParams, box_wall_density, eval_fluid_forces

DIVERGENCE, DENSITY = 0, 1
MIN_DIVERGENCE_ITERATIONS = 1
MIN_DENSITY_ITERATIONS = 2
WARM_START = 0.5
BOUNDARY_PRESSURE = wp.constant(2.0)
"""The boundary's virtual particles carry the particle's own stiffness (pressure mirroring, Akinci et al. 2012): a_i
gets -2 k_i sum_b Psi_b grad W_ib, so that a uniform pressure pushes a particle at a wall neither into it nor off it
(with k_i alone the fluid's side, 2 k_i, wins and the fluid sinks into the walls)."""
PENALTY_DISTANCE = 0.5
"""eq. 7's eps as a share of the spacing under DFSPH (``fluid.wcsph.wall_penalty``)."""
DIVERGENCE_MIN_DENSITY = wp.constant(0.95)
"""A particle less dense than this share of rho0 lacks neighbours (a free surface, a spray droplet): its divergence is
not corrected, as SPlisHSPlasH skips particles with too few neighbours."""


@wp.func
def cloth_normal_at(fluid_cloth_normal: wp.array(dtype=wp.vec3), i: int, cloth_distance: float):
    """The cloth's normal at particle i, zero where no cloth is within reach (the array may then be a stub)."""
    if cloth_distance < FAR:
        return fluid_cloth_normal[i]
    return wp.vec3(0.0)


@wp.func
def nearer_wall(p: FluidParams, x: wp.vec3, k: int):
    """Distance [m] to the nearer box wall across axis k, and the sign of that wall's normal (towards the fluid)."""
    d_lo = x[k] - p.domain_lower[k]
    d_hi = p.domain_upper[k] - x[k]
    if d_lo <= d_hi:
        return d_lo, 1.0
    return d_hi, -1.0


@wp.func
def box_density(
    p: FluidParams, x: wp.vec3, density_table: wp.array(dtype=float), edge_density_table: wp.array2d(dtype=float)
):
    """The box walls' density [kg/m^3]: the six planes (eq. 9), less each edge's overlap counted twice."""
    rho = box_wall_density(p, x, density_table)
    for a in range(3):
        for b in range(a + 1, 3):
            da, sa = nearer_wall(p, x, a)
            db, sb = nearer_wall(p, x, b)
            rho -= lookup_edge_table(edge_density_table, da, db, p.wall_table_inv_step)
    return rho


@wp.func
def boundary_gradient(
    p: FluidParams,
    x: wp.vec3,
    cloth_distance: float,
    cloth_normal: wp.vec3,
    gradient_table: wp.array(dtype=float),
    edge_gradient_table: wp.array2d(dtype=float),
):
    """sum_b Psi_b grad W_ib over the box walls and the cloth [kg/m^4]: -grad_wall(d) n per surface, n towards x, and
    each edge's overlap taken back once (``wall_tables.compute_edge_tables``)."""
    g = wp.vec3(0.0)
    for k in range(3):
        g[k] = lookup_wall_table(gradient_table, p.domain_upper[k] - x[k], p.wall_table_inv_step) - lookup_wall_table(
            gradient_table, x[k] - p.domain_lower[k], p.wall_table_inv_step
        )
    for a in range(3):
        for b in range(a + 1, 3):
            da, sa = nearer_wall(p, x, a)
            db, sb = nearer_wall(p, x, b)
            g[a] = g[a] + sa * lookup_edge_table(edge_gradient_table, da, db, p.wall_table_inv_step)
            g[b] = g[b] + sb * lookup_edge_table(edge_gradient_table, db, da, p.wall_table_inv_step)
    if cloth_distance < FAR:
        g -= lookup_wall_table(gradient_table, cloth_distance, p.wall_table_inv_step) * cloth_normal
    return g


@wp.kernel
def compute_dfsph_density(
    index_offset: int,
    p: FluidParams,
    grid: GridParams,
    row_start: wp.array(dtype=int),
    cell_offset: wp.array(dtype=wp.uint16),
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_normal: wp.array(dtype=wp.vec3),
    wall_density_table: wp.array(dtype=float),
    wall_gradient_table: wp.array(dtype=float),
    wall_edge_density_table: wp.array2d(dtype=float),
    wall_edge_gradient_table: wp.array2d(dtype=float),
    fluid_density: wp.array(dtype=float),
    fluid_alpha: wp.array(dtype=float),
    fluid_pressure: wp.array(dtype=float),
):
    """Density [kg/m^3] (poly6, walls, cloth) and the DFSPH factor alpha [m^8/kg^2]; the pressure the coupling
    applies at the cloth is zero (the solvers apply it)."""
    i = wp.tid() + index_offset
    fluid_pressure[i] = 0.0
    if i >= active_count[0]:
        fluid_alpha[i] = 0.0
        return
    xi = fluid_x[i]
    h2 = p.h * p.h
    c = grid_cell_coord(grid, xi)
    kernel_sum = float(0.0)
    gradient_sum = wp.vec3(0.0)
    gradient_square_sum = float(0.0)
    begin, end = grid_neighbor_spans(grid, row_start, cell_offset, c)
    for k in range(9):
        for j in range(begin[k], end[k]):
            r = xi - fluid_x[j]
            r2 = wp.dot(r, r)
            if r2 >= h2:
                continue
            d = wp.sqrt(r2)
            kernel_sum += cubic_spline(d, p.h, p.cubic_coefficient)
            if j != i:
                g = p.particle_mass * cubic_spline_gradient(r, d, p.h, p.cubic_gradient_coefficient)
                gradient_sum += g
                gradient_square_sum += wp.dot(g, g)
    d_cloth = fluid_cloth_distance[i]
    rho = p.particle_mass * kernel_sum + box_density(p, xi, wall_density_table, wall_edge_density_table)
    rho += lookup_wall_table(wall_density_table, d_cloth, p.wall_table_inv_step)
    n_cloth = cloth_normal_at(fluid_cloth_normal, i, d_cloth)
    boundary = boundary_gradient(p, xi, d_cloth, n_cloth, wall_gradient_table, wall_edge_gradient_table)
    # the boundary's pressure is mirrored (2 k_i, see the module notes), so its share of the factor is too
    mirrored = wp.dot(gradient_sum + BOUNDARY_PRESSURE * boundary, gradient_sum + boundary)
    denominator = wp.max(mirrored, 0.0) + gradient_square_sum
    alpha = float(0.0)
    if denominator > 0.0:
        alpha = 1.0 / denominator
    fluid_density[i] = rho
    fluid_alpha[i] = alpha


@wp.kernel
def eval_density_change(
    index_offset: int,
    p: FluidParams,
    grid: GridParams,
    row_start: wp.array(dtype=int),
    cell_offset: wp.array(dtype=wp.uint16),
    active_count: wp.array(dtype=int),
    mode: int,
    dt: float,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_density: wp.array(dtype=float),
    fluid_alpha: wp.array(dtype=float),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_normal: wp.array(dtype=wp.vec3),
    fluid_cloth_velocity: wp.array(dtype=wp.vec3),
    wall_gradient_table: wp.array(dtype=float),
    wall_edge_gradient_table: wp.array2d(dtype=float),
    stiffness_increment: wp.array(dtype=float),
    fluid_error: wp.array(dtype=float),
):
    """D rho / Dt = sum_j m (v_i - v_j) . grad W_ij + sum_b Psi_b (v_i - v_b) . grad W_ib, then the solver's residual:
    the stiffness increment [m^5/(kg s^2)] that cancels it on its own, and its relative error (mode DIVERGENCE: dt
    D rho / Dt / rho0; DENSITY: (rho + dt D rho / Dt - rho0) / rho0; both counted when positive only)."""
    i = wp.tid() + index_offset
    stiffness_increment[i] = 0.0
    fluid_error[i] = 0.0
    if i >= active_count[0]:
        return
    xi = fluid_x[i]
    vi = fluid_v[i]
    h2 = p.h * p.h
    c = grid_cell_coord(grid, xi)
    change = float(0.0)
    begin, end = grid_neighbor_spans(grid, row_start, cell_offset, c)
    for k in range(9):
        for j in range(begin[k], end[k]):
            r = xi - fluid_x[j]
            r2 = wp.dot(r, r)
            if r2 >= h2 or j == i:
                continue
            change += wp.dot(vi - fluid_v[j], cubic_spline_gradient(r, wp.sqrt(r2), p.h, p.cubic_gradient_coefficient))
    change *= p.particle_mass
    d_cloth = fluid_cloth_distance[i]
    # the walls are at rest; the cloth moves at its velocity at the closest point
    walls = boundary_gradient(p, xi, FAR, wp.vec3(0.0), wall_gradient_table, wall_edge_gradient_table)
    change += wp.dot(vi, walls)
    if d_cloth < FAR:
        cloth = -lookup_wall_table(wall_gradient_table, d_cloth, p.wall_table_inv_step) * fluid_cloth_normal[i]
        change += wp.dot(vi - fluid_cloth_velocity[i], cloth)
    rho = fluid_density[i]
    if mode == 0:
        residual = wp.max(change, 0.0)
        if rho < DIVERGENCE_MIN_DENSITY * p.rest_density:
            residual = 0.0
        stiffness_increment[i] = residual * fluid_alpha[i] / dt
        fluid_error[i] = residual * dt / p.rest_density
    else:
        residual = wp.max(rho + dt * change - p.rest_density, 0.0)
        stiffness_increment[i] = residual * fluid_alpha[i] / (dt * dt)
        fluid_error[i] = residual / p.rest_density


@wp.kernel
def apply_pressure_velocity(
    index_offset: int,
    p: FluidParams,
    grid: GridParams,
    row_start: wp.array(dtype=int),
    cell_offset: wp.array(dtype=wp.uint16),
    active_count: wp.array(dtype=int),
    dt: float,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_normal: wp.array(dtype=wp.vec3),
    wall_gradient_table: wp.array(dtype=float),
    wall_edge_gradient_table: wp.array2d(dtype=float),
    stiffness_increment: wp.array(dtype=float),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_stiffness: wp.array(dtype=float),
):
    """v_i += dt a_i for the increment's pressure (the module's a_i), and the increment added to the stiffness."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    xi = fluid_x[i]
    ki = stiffness_increment[i]
    h2 = p.h * p.h
    c = grid_cell_coord(grid, xi)
    a = wp.vec3(0.0)
    begin, end = grid_neighbor_spans(grid, row_start, cell_offset, c)
    for k in range(9):
        for j in range(begin[k], end[k]):
            r = xi - fluid_x[j]
            r2 = wp.dot(r, r)
            if r2 >= h2 or j == i:
                continue
            kk = ki + stiffness_increment[j]
            if kk != 0.0:
                a -= kk * cubic_spline_gradient(r, wp.sqrt(r2), p.h, p.cubic_gradient_coefficient)
    a *= p.particle_mass
    d_cloth = fluid_cloth_distance[i]
    n_cloth = cloth_normal_at(fluid_cloth_normal, i, d_cloth)
    a -= (BOUNDARY_PRESSURE * ki) * boundary_gradient(
        p, xi, d_cloth, n_cloth, wall_gradient_table, wall_edge_gradient_table
    )
    fluid_v[i] = fluid_v[i] + dt * a
    fluid_stiffness[i] = fluid_stiffness[i] + ki


@wp.kernel
def apply_warm_start(
    index_offset: int,
    active_count: wp.array(dtype=int),
    warm: float,
    fluid_stiffness: wp.array(dtype=float),
    stiffness_increment: wp.array(dtype=float),
):
    """The first increment is ``warm`` of the last step's stiffness; the stiffness restarts from zero."""
    i = wp.tid() + index_offset
    k = float(0.0)
    if i < active_count[0]:
        k = warm * fluid_stiffness[i]
    stiffness_increment[i] = k
    fluid_stiffness[i] = 0.0


@wp.kernel
def apply_stiffness_order(
    index_offset: int,
    sorted_index: wp.array(dtype=int),
    stiffness_a: wp.array(dtype=float),
    stiffness_b: wp.array(dtype=float),
    stiffness_a_out: wp.array(dtype=float),
    stiffness_b_out: wp.array(dtype=float),
):
    """The two solvers' stiffness follow their particles into cell order (as ``apply_cell_order``)."""
    i = wp.tid() + index_offset
    j = sorted_index[i]
    stiffness_a_out[i] = stiffness_a[j]
    stiffness_b_out[i] = stiffness_b[j]


@wp.kernel
def integrate_fluid_velocity(
    index_offset: int,
    active_count: wp.array(dtype=int),
    fluid_acceleration: wp.array(dtype=wp.vec3),
    dt: float,
    fluid_v: wp.array(dtype=wp.vec3),
):
    """v* = v + dt a for the non-pressure forces."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    fluid_v[i] = fluid_v[i] + fluid_acceleration[i] * dt


@wp.kernel
def compute_xsph_velocity(
    index_offset: int,
    p: FluidParams,
    grid: GridParams,
    row_start: wp.array(dtype=int),
    cell_offset: wp.array(dtype=wp.uint16),
    active_count: wp.array(dtype=int),
    coefficient: float,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_density: wp.array(dtype=float),
    fluid_v_out: wp.array(dtype=wp.vec3),
):
    """XSPH (Monaghan 1989): v_i + c sum_j (m / rho_j) (v_j - v_i) W_ij into ``fluid_v_out``."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    xi = fluid_x[i]
    vi = fluid_v[i]
    h2 = p.h * p.h
    c = grid_cell_coord(grid, xi)
    dv = wp.vec3(0.0)
    begin, end = grid_neighbor_spans(grid, row_start, cell_offset, c)
    for k in range(9):
        for j in range(begin[k], end[k]):
            r = xi - fluid_x[j]
            r2 = wp.dot(r, r)
            if r2 >= h2 or j == i:
                continue
            dv += (cubic_spline(wp.sqrt(r2), p.h, p.cubic_coefficient) / fluid_density[j]) * (fluid_v[j] - vi)
    fluid_v_out[i] = vi + (coefficient * p.particle_mass) * dv


@wp.kernel
def integrate_fluid_position(
    index_offset: int,
    active_count: wp.array(dtype=int),
    fluid_v: wp.array(dtype=wp.vec3),
    dt: float,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_speed2: wp.array(dtype=float),
):
    """x += dt v, and |v|^2 [m^2/s^2] for the next step's CFL limit (0 in inactive rows)."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        fluid_speed2[i] = 0.0
        return
    v = fluid_v[i]
    fluid_x[i] = fluid_x[i] + v * dt
    fluid_speed2[i] = wp.dot(v, v)


@wp.kernel
def compute_dfsph_pressure(
    index_offset: int,
    active_count: wp.array(dtype=int),
    fluid_density: wp.array(dtype=float),
    fluid_stiffness: wp.array(dtype=float),
    fluid_pressure: wp.array(dtype=float),
):
    """p = k rho^2 [Pa] of the constant-density solve, for output (after the coupling phase has read zero)."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    rho = fluid_density[i]
    fluid_pressure[i] = fluid_stiffness[i] * rho * rho


for _kernel in (compute_dfsph_density, eval_density_change, apply_pressure_velocity, compute_xsph_velocity):
    row_kernel(_kernel)
row_kernel(compute_fluid_cloth_boundary, chunks_per_thread=4)  # the work is in the few layers near the cloth
for _kernel in (
    apply_warm_start,
    apply_stiffness_order,
    integrate_fluid_velocity,
    integrate_fluid_position,
    compute_dfsph_pressure,
):
    row_kernel(_kernel, min_split_rows=LIGHT_SPLIT_ROWS, chunks_per_thread=1)


class DFSPHSolver:
    """DFSPH for a ``Simulator`` (``sim``): the phases ``Simulator.step`` calls, the arrays they keep.

    Per particle (capacity rows): alpha, the divergence and density solvers' stiffness and a spare of each for the
    cell sort, the iteration's increment and error, |v|^2, and with cloth the boundary's normal and velocity: 44 B, 68
    B with cloth.
    """

    name = "dfsph"
    adaptive = True

    def __init__(self, sim):
        self.sim = sim
        m, d = sim.model, sim.device
        n = m.fluid_particle_capacity
        self.fluid_alpha = wp.zeros(n, dtype=float, device=d)
        self.divergence_stiffness = wp.zeros(n, dtype=float, device=d)
        self.density_stiffness = wp.zeros(n, dtype=float, device=d)
        self._spare = (wp.zeros(n, dtype=float, device=d), wp.zeros(n, dtype=float, device=d))
        self.stiffness_increment = wp.zeros(n, dtype=float, device=d)
        self.fluid_error = wp.zeros(n, dtype=float, device=d)
        self.fluid_speed2 = wp.zeros(n, dtype=float, device=d)
        self.fluid_v_smoothed = wp.zeros(n, dtype=wp.vec3, device=d) if m.fluid_xsph > 0.0 else None
        cloth = m.cloth_tri_count > 0
        self.fluid_cloth_normal = wp.zeros(n if cloth else 1, dtype=wp.vec3, device=d)
        self.fluid_cloth_velocity = wp.zeros(n if cloth else 1, dtype=wp.vec3, device=d)
        # the boundaries' pressure holds the fluid at its rest distance; eq. 7's penalty stays only as a guard much
        # closer in (at eps = s it kicked the bottom layer, compressed under the column by the solver's tolerance)
        sim.params.spacing = PENALTY_DISTANCE * m.fluid_spacing
        self.iterations = [0, 0]
        """Iterations of the last step: divergence, density."""
        self.errors = [0.0, 0.0]
        """Mean relative errors the last step's solvers ended at: divergence, density."""
        self.max_speed = float(np.sqrt(np.max(np.sum(m.fluid_v0.astype(np.float64) ** 2, axis=1), initial=0.0)))
        for e in m.emitters:
            self.max_speed = max(self.max_speed, e.speed)

    # -- time step ----------------------------------------------------------------------------------------------
    def stable_dt(self) -> float:
        """dt = cfl spacing / max speed [s], capped by the model's dt (``simulation.dt``)."""
        m = self.sim.model
        emitting = max((e.speed for e in m.emitters), default=0.0)
        speed = max(self.max_speed, emitting)
        if speed <= 0.0:
            return m.dt
        return min(m.dt, m.fluid_cfl * m.fluid_spacing / speed)

    # -- phases -------------------------------------------------------------------------------------------------
    def compute_density(self, t):
        """Stiffness into cell order, the cloth's boundary per particle, density and alpha."""
        sim, m = self.sim, self.sim.model
        a, b = self._spare
        sim.launcher.launch_rows(
            apply_stiffness_order,
            m.fluid_particle_capacity,
            inputs=[sim.fluid_grid.sorted_index, self.divergence_stiffness, self.density_stiffness],
            outputs=[a, b],
        )
        self._spare = (self.divergence_stiffness, self.density_stiffness)
        self.divergence_stiffness, self.density_stiffness = a, b
        if sim.coupling is not None:
            s = sim.state_0
            sim.launcher.launch_rows(
                compute_fluid_cloth_boundary,
                m.fluid_particle_capacity,
                inputs=[
                    int(m.coupling == "exact"),
                    m.fluid_smoothing_length,
                    t.fluid_active_count,
                    t.fluid_x,
                    sim.fluid_cloth_distance,
                    t.fluid_cloth_side,
                    s.cloth_x,
                    s.cloth_v,
                    m.cloth_tri,
                ],
                outputs=[self.fluid_cloth_normal, self.fluid_cloth_velocity],
            )
        sim.launcher.launch_rows(
            compute_dfsph_density,
            m.fluid_particle_capacity,
            inputs=[
                sim.params,
                *self._grid(),
                t.fluid_active_count,
                t.fluid_x,
                sim.fluid_cloth_distance,
                self.fluid_cloth_normal,
                m.wall_density_table,
                m.wall_gradient_table,
                m.wall_edge_density_table,
                m.wall_edge_gradient_table,
            ],
            outputs=[sim.fluid_density, self.fluid_alpha, sim.fluid_pressure],
        )

    def solve_divergence(self, t):
        """The divergence solver on the velocities the last step left (TVCG 2017, algorithm 2)."""
        m = self.sim.model
        self.iterations[0], self.errors[0] = self._solve(
            t, DIVERGENCE, self.divergence_stiffness, m.fluid_max_divergence_error, MIN_DIVERGENCE_ITERATIONS
        )

    def eval_forces(self, t):
        """Non-pressure forces (viscosity, gravity, the walls' and the coupling's penalty and viscosity), v*, the
        constant-density solver, and the reaction of the cloth's pressure on the cloth."""
        sim, m = self.sim, self.sim.model
        sim.launcher.launch_rows(
            eval_fluid_forces,
            m.fluid_particle_capacity,
            inputs=[
                sim.params,
                *self._grid(),
                t.fluid_active_count,
                t.fluid_x,
                t.fluid_v,
                sim.fluid_density,
                sim.fluid_pressure,
                int(sim.coupling is not None),
                0,
                m.wall_viscosity_table,
                m.wall_pressure_table,
            ],
            outputs=[sim.fluid_acceleration],
        )
        sim.launcher.launch_rows(
            integrate_fluid_velocity,
            m.fluid_particle_capacity,
            inputs=[t.fluid_active_count, sim.fluid_acceleration, sim.dt],
            outputs=[t.fluid_v],
        )
        self.iterations[1], self.errors[1] = self._solve(
            t, DENSITY, self.density_stiffness, m.fluid_max_density_error, MIN_DENSITY_ITERATIONS
        )
        if sim.coupling is not None:
            s = sim.state_0
            sim.launcher.launch_whole(
                eval_cloth_pressure_reaction,
                m.fluid_particle_capacity,
                inputs=[
                    int(m.coupling == "exact"),
                    m.fluid_particle_mass,
                    m.wall_table_inv_step,
                    t.fluid_active_count,
                    t.fluid_x,
                    sim.fluid_cloth_distance,
                    t.fluid_cloth_side,
                    self.fluid_cloth_normal,
                    self.divergence_stiffness,
                    self.density_stiffness,
                    m.wall_gradient_table,
                    s.cloth_x,
                    m.cloth_tri,
                ],
                outputs=[sim.cloth_fluid_force, sim.stat_force_on_cloth],
            )
        sim.launcher.launch_rows(
            compute_dfsph_pressure,
            m.fluid_particle_capacity,
            inputs=[t.fluid_active_count, sim.fluid_density, self.density_stiffness],
            outputs=[sim.fluid_pressure],
        )

    def integrate(self, t):
        """XSPH smoothing (if ``xsph`` > 0), then x += dt v; the largest speed for the next step's dt."""
        sim, m = self.sim, self.sim.model
        if self.fluid_v_smoothed is not None:
            sim.launcher.launch_rows(
                compute_xsph_velocity,
                m.fluid_particle_capacity,
                inputs=[
                    sim.params,
                    *self._grid(),
                    t.fluid_active_count,
                    m.fluid_xsph,
                    t.fluid_x,
                    t.fluid_v,
                    sim.fluid_density,
                ],
                outputs=[self.fluid_v_smoothed],
            )
            wp.copy(t.fluid_v, self.fluid_v_smoothed)
        sim.launcher.launch_rows(
            integrate_fluid_position,
            m.fluid_particle_capacity,
            inputs=[t.fluid_active_count, t.fluid_v, sim.dt],
            outputs=[t.fluid_x, self.fluid_speed2],
        )
        n = int(t.fluid_active_count.numpy()[0])
        self.max_speed = math.sqrt(float(self.fluid_speed2.numpy()[:n].max(initial=0.0)))

    # -- helpers ------------------------------------------------------------------------------------------------
    def _grid(self):
        g = self.sim.fluid_grid
        return [g.params, g.row_start, g.cell_offset]

    def _solve(self, t, mode: int, stiffness, tolerance: float, min_iterations: int):
        """Warm start, then Jacobi iterations until the mean error is within ``tolerance`` (at least
        ``min_iterations``, at most the model's ``max_iterations``); returns (iterations, mean error)."""
        sim, m = self.sim, self.sim.model
        cap = m.fluid_particle_capacity
        sim.launcher.launch_rows(
            apply_warm_start,
            cap,
            inputs=[t.fluid_active_count, WARM_START],
            outputs=[stiffness, self.stiffness_increment],
        )
        self._apply(t, stiffness)
        n = max(int(t.fluid_active_count.numpy()[0]), 1)
        cloth = [sim.fluid_cloth_distance, self.fluid_cloth_normal, self.fluid_cloth_velocity]
        iterations = 0
        while True:
            sim.launcher.launch_rows(
                eval_density_change,
                cap,
                inputs=[
                    sim.params,
                    *self._grid(),
                    t.fluid_active_count,
                    mode,
                    sim.dt,
                    t.fluid_x,
                    t.fluid_v,
                    sim.fluid_density,
                    self.fluid_alpha,
                    *cloth,
                    m.wall_gradient_table,
                    m.wall_edge_gradient_table,
                ],
                outputs=[self.stiffness_increment, self.fluid_error],
            )
            error = float(self.fluid_error.numpy()[:n].sum(dtype=np.float64)) / n
            if (error <= tolerance and iterations >= min_iterations) or iterations >= m.fluid_max_iterations:
                return iterations, error
            self._apply(t, stiffness)
            iterations += 1

    def _apply(self, t, stiffness):
        sim, m = self.sim, self.sim.model
        sim.launcher.launch_rows(
            apply_pressure_velocity,
            m.fluid_particle_capacity,
            inputs=[
                sim.params,
                *self._grid(),
                t.fluid_active_count,
                sim.dt,
                t.fluid_x,
                sim.fluid_cloth_distance,
                self.fluid_cloth_normal,
                m.wall_gradient_table,
                m.wall_edge_gradient_table,
                self.stiffness_increment,
            ],
            outputs=[t.fluid_v, stiffness],
        )
