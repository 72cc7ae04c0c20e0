"""Weakly compressible SPH after Müller, Charypar and Gross 2003, as used by Harada 2007 (section 3).

    rho_i = sum_j m W_poly6(x_ij) + rho_wall(d_walls) + rho_wall(d_cloth)                        (eq. 9 for walls)
    p_i   = B ((rho_i / rho0)^7 - 1), clamped at 0;  B = rho0 c^2 / 7                            (Tait)
    a_i   = - sum_j m (p_i / rho_i^2 + p_j / rho_j^2) grad W_spiky(x_ij)
            + mu / rho_i sum_j m (v_j - v_i) / rho_j lap W_visc(|x_ij|) + g + walls + f_cloth / m

The pressure term is the usual symmetric form (Monaghan 1992) rather than Müller's m (p_i + p_j) / (2 rho_j): both
conserve momentum, but in a linear pressure field Müller's average halves the gradient, so a column at rest needs
twice the hydrostatic pressure, twice the compression, to hold itself up.
The equation of state is Tait's with exponent 7 rather than Müller's linear k (rho - rho0): for the same speed of
sound c it resists compression more steeply, so the density error stays near (v/c)^2 at a time step set by the same
CFL limit, dt <= 0.4 h / c. Negative pressure is clamped to zero so free surfaces do not clump (tensile instability).
Symplectic Euler: v += a dt, then x += v dt.

The box walls use the paper's wall model, eq. 7-9 with the wall pressure that goes with eq. 9's density
(``core.walls``). Kernels whose threads write only their own row take ``index_offset`` first, so
``parallel.StepLauncher.launch_rows`` may split them over CPU threads.
"""

import warp as wp

from ..contracts import Stateless
from ..core.fluid_params import FluidParams, fluid_neighbor_spans, neighbor_mass_share
from ..core.walls import WallTables, box_wall_acceleration, box_wall_density, tait_pressure
from ..grid import GridTable
from ..sph_kernels import poly6, spiky_gradient, viscosity_laplacian
from ..wall_tables import lookup_wall_table


@wp.kernel
def compute_fluid_density(
    index_offset: int,
    p: FluidParams,
    grid: GridTable,
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_mass_share: wp.array(dtype=float),
    fluid_cloth_distance: wp.array(dtype=float),
    walls: WallTables,
    fluid_density: wp.array(dtype=float),
    fluid_pressure: wp.array(dtype=float),
):
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    xi = fluid_x[i]
    h2 = p.h * p.h
    kernel_sum = float(0.0)
    begin, end = fluid_neighbor_spans(grid, xi)
    for k in range(9):
        for j in range(begin[k], end[k]):
            r = xi - fluid_x[j]
            kernel_sum += neighbor_mass_share(p, fluid_mass_share, j) * poly6(wp.dot(r, r), h2, p.poly6_coefficient)
    rho = p.particle_mass * kernel_sum + box_wall_density(p, walls, xi)
    d_cloth = fluid_cloth_distance[i]
    # the sheet's wall table stands for the fluid beyond it, seen from the particle's kept side; one that has leaked
    # (d < 0) is in that fluid, whose particles it already sums, so the table is not read for it (it would double a
    # leaked slab's density). Nearer than the rest spacing a particle is in contact with the sheet, which eq. 7
    # resolves; the table is read at the spacing there, the fluid's own layering at rest: read at d, the virtual
    # layer's overlap would raise a particle a moving sheet presses close far above rho0, and Tait's pressure would
    # throw it off.
    if d_cloth >= 0.0:
        rho += lookup_wall_table(walls.density_table, wp.max(d_cloth, p.spacing), p.wall_table_inv_step)
    fluid_density[i] = rho
    fluid_pressure[i] = tait_pressure(p, rho)


@wp.kernel
def eval_fluid_forces(
    index_offset: int,
    p: FluidParams,
    grid: GridTable,
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_mass_share: wp.array(dtype=float),
    fluid_density: wp.array(dtype=float),
    fluid_pressure: wp.array(dtype=float),
    add_coupling: int,
    walls: WallTables,
    fluid_acceleration: wp.array(dtype=wp.vec3),
):
    """Writes each particle's acceleration [m/s^2]; with ``add_coupling`` it adds to the coupling's, already there.
    (``fluid.dfsph`` has its own, over its neighbour lists and without the pressure: ``eval_dfsph_forces``.)"""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    xi = fluid_x[i]
    vi = fluid_v[i]
    rho_i = fluid_density[i]
    p_i_over_rho2 = fluid_pressure[i] / (rho_i * rho_i)
    h2 = p.h * p.h
    a_pressure = wp.vec3(0.0)
    a_viscous = wp.vec3(0.0)
    begin, end = fluid_neighbor_spans(grid, xi)
    for k in range(9):
        for j in range(begin[k], end[k]):
            r = xi - fluid_x[j]
            r2 = wp.dot(r, r)
            if r2 >= h2 or j == i:
                continue
            d = wp.sqrt(r2)
            rho_j = fluid_density[j]
            share = neighbor_mass_share(p, fluid_mass_share, j)
            a_pressure -= (share * (p_i_over_rho2 + fluid_pressure[j] / (rho_j * rho_j))) * spiky_gradient(
                r, d, p.h, p.spiky_coefficient
            )
            a_viscous += (share * viscosity_laplacian(d, p.h, p.viscosity_coefficient) / rho_j) * (fluid_v[j] - vi)
    a = p.particle_mass * (a_pressure + (p.viscosity / rho_i) * a_viscous) + p.gravity
    a += box_wall_acceleration(p, walls, xi, vi, rho_i, fluid_pressure[i])
    if add_coupling != 0:
        a += fluid_acceleration[i]
    fluid_acceleration[i] = a


@wp.kernel
def integrate_fluid(
    index_offset: int,
    active_count: wp.array(dtype=int),
    fluid_acceleration: wp.array(dtype=wp.vec3),
    dt: float,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
):
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    v = fluid_v[i] + fluid_acceleration[i] * dt
    fluid_v[i] = v
    fluid_x[i] = fluid_x[i] + v * dt


@wp.kernel
def apply_cell_order(
    index_offset: int,
    sorted_index: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_id: wp.array(dtype=int),
    fluid_cloth_side: wp.array(dtype=int),
    fluid_x_out: wp.array(dtype=wp.vec3),
    fluid_v_out: wp.array(dtype=wp.vec3),
    fluid_id_out: wp.array(dtype=int),
    fluid_cloth_side_out: wp.array(dtype=int),
):
    i = wp.tid() + index_offset
    j = sorted_index[i]
    fluid_x_out[i] = fluid_x[j]
    fluid_v_out[i] = fluid_v[j]
    fluid_id_out[i] = fluid_id[j]
    fluid_cloth_side_out[i] = fluid_cloth_side[j]


class WCSPHSolver(Stateless):
    """WCSPH from its ``StepContext``: the phases ``Simulator.step`` calls (density with the Tait pressure,
    forces, symplectic Euler) at the model's fixed time step. No divergence phase, no iterations."""

    name = "wcsph"
    penalty_distance = 1.0
    """Eq. 7's rest distance in spacings: the paper's eps = s."""
    kernel_modules = ("sphcloth.fluid.wcsph",)
    adaptive = False
    colliders_in_solve = False
    """The colliders enter through ``collision.colliders``'s eq. 7-9 pass (``Simulator.compute_collider_density``)."""
    iterations = (0, 0)

    def __init__(self, ctx):
        self.ctx = ctx
        self.grid = ctx.fluid_grid.table

    def stable_dt(self) -> float:
        return self.ctx.model.dt

    def _neighbour_pass(self, t) -> list:
        """The arguments both neighbour passes begin with: constants, grid, active count, positions."""
        return [self.ctx.params, self.grid, t.fluid_active_count, t.fluid_x]

    def compute_density(self, state_in, state_out):
        ctx, m = self.ctx, self.ctx.model
        ctx.launcher.launch_rows(
            compute_fluid_density,
            ctx.fluid_rows(),
            inputs=[
                *self._neighbour_pass(state_out),
                ctx.mass_shares(),
                ctx.fluid_cloth_distance,
                m.wall_tables,
            ],
            outputs=[ctx.fluid_density, ctx.fluid_pressure],
        )

    def solve_divergence(self, state_in, state_out):
        """Weakly compressible: the Tait pressure of the next phase is all there is."""

    def eval_forces(self, state_in, state_out):
        ctx, m = self.ctx, self.ctx.model
        ctx.launcher.launch_rows(
            eval_fluid_forces,
            ctx.fluid_rows(),
            inputs=[
                *self._neighbour_pass(state_out),
                state_out.fluid_v,
                ctx.mass_shares(),
                ctx.fluid_density,
                ctx.fluid_pressure,
                int(m.cloth_tri_count > 0),
                m.wall_tables,
            ],
            outputs=[ctx.fluid_acceleration],
        )

    def integrate(self, state_in, state_out):
        ctx, m = self.ctx, self.ctx.model
        ctx.launcher.launch_rows(
            integrate_fluid,
            m.fluid_particle_capacity,
            inputs=[state_out.fluid_active_count, ctx.fluid_acceleration, ctx.dt],
            outputs=[state_out.fluid_x, state_out.fluid_v],
        )
