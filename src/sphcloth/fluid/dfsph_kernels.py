"""The kernels of ``fluid.dfsph`` (the method and its notation are in that module's notes): density and the DFSPH
factor, the density change the two solvers iterate on, the pressure's velocity update, warm start, XSPH and the
integration. Gather kernels writing their own row only, so all but the cloth reaction split over CPU threads."""

import warp as wp

from ..core.fluid_params import FluidParams, fluid_neighbor_spans, neighbor_mass_share
from ..core.surface import FAR
from ..core.walls import BOUNDARY_PRESSURE, box_wall_acceleration
from ..coupling.boundary import compute_fluid_cloth_boundary, compute_fluid_cloth_velocity
from ..grid import GridTable
from ..parallel import LIGHT_SPLIT_ROWS, row_kernel
from ..sph_kernels import cubic_spline, cubic_spline_gradient_scale, viscosity_laplacian
from ..wall_tables import lookup_wall_table
from .dfsph_boundary import (
    DFSPHBoundary,
    add_boundary_density_change,
    add_cloth_gradient,
    box_density,
    box_gradient,
    collider_gradient_at,
    compute_fluid_collider_boundary,
)

NEIGHBOUR_CAPACITY = 48
"""Neighbour slots a particle's list starts with (``compute_dfsph_density``): at h = 2 spacings a particle at rest has
32 within its support. A step where one has more grows every list to fit (``DFSPHSolver.compute_density``)."""

DIVERGENCE_MIN_DENSITY = wp.constant(0.95)
"""A particle less dense than this share of rho0 lacks neighbours (a free surface, a spray droplet): its divergence is
not corrected, as SPlisHSPlasH skips particles with too few neighbours."""


@wp.func
def mass_gradient(p: FluidParams, share_j: float, scale: float, r: wp.vec3):
    """m_j grad W_ij [kg/m^4] from the mass share m_j / m0, the gradient's scale and r = x_i - x_j [m]: the one
    expression of the density pass and the solver passes, which must agree to the bit (``neighbour_gradient``)."""
    return (share_j * p.particle_mass) * (scale * r)


@wp.func
def boundary_pressure_acceleration(k_i: float, walls_cloth: wp.vec3, boundary: DFSPHBoundary, i: int):
    """The boundaries' share of the module's a_i for stiffness k_i [m/s^2 is -this]: BOUNDARY_PRESSURE k_i (B_walls
    + B_cloth + B_colliders), with ``walls_cloth`` = B_walls + B_cloth (``add_cloth_gradient``); one expression for
    every pass that applies a stiffness (``apply_pressure_velocity``, and the warm starts in ``compute_dfsph_density``
    and ``eval_dfsph_forces``), so that they agree to the bit."""
    return (BOUNDARY_PRESSURE * k_i) * (walls_cloth + collider_gradient_at(boundary, i))


@wp.func
def stored_boundary_pressure_acceleration(p: FluidParams, boundary: DFSPHBoundary, i: int, k_i: float):
    """``boundary_pressure_acceleration`` with the box walls' gradient the density pass stored."""
    walls_cloth = add_cloth_gradient(p, boundary, i, boundary.wall_gradient[i])
    return boundary_pressure_acceleration(k_i, walls_cloth, boundary, i)


@wp.kernel
def compute_dfsph_density(
    index_offset: int,
    p: FluidParams,
    grid: GridTable,
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_mass_share: wp.array(dtype=float),
    boundary: DFSPHBoundary,
    neighbour_capacity: int,
    warm: float,
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_stiffness: wp.array(dtype=float),
    fluid_density: wp.array(dtype=float),
    fluid_alpha: wp.array(dtype=float),
    fluid_pressure: wp.array(dtype=float),
    fluid_neighbour_count: wp.array(dtype=int),
    fluid_neighbour_index: wp.array(dtype=int),
    fluid_neighbour_scale: wp.array(dtype=float),
    fluid_v_out: wp.array(dtype=wp.vec3),
    fluid_stiffness_out: wp.array(dtype=float),
    stiffness_increment: wp.array(dtype=float),
):
    """Density [kg/m^3] (cubic spline, walls, cloth, colliders) and the DFSPH factor alpha [m^8/kg^2]; the pressure
    the coupling applies at the cloth is zero (the solvers apply it). The cloth yields to the pressure on it: the factor
    counts the density change of the cloth's own motion, m |B_cloth|^2 / m_cloth (``boundary.cloth_inv_mass``).

    Particles of masses of their own (wet cloth, ``fluid_mass_share`` m_j / m0): rho_i = sum_j m_j W_ij, and the
    factor's sum_j |m_j grad W_ij|^2 becomes m_i sum_j m_j |grad W_ij|^2 (the density change of i's own stiffness,
    which moves each j by m_i / m_j of what it moves i).

    With them, each particle's neighbours j != i and the scale s_ij of grad W_ij = s_ij (x_i - x_j) [1/m^5], up to
    ``neighbour_capacity`` in row i's slots, and their count (all of them, so the caller sees a list that
    overflowed), and the box walls' gradient sum_b Psi_b grad W_ib [kg/m^4] into ``boundary.wall_gradient``: the
    positions do not change until the step's integration, so the solvers' iterations read these instead of searching
    the grid and the wall tables again. The passes form m_j grad W_ij from s_ij and the positions
    (``neighbour_gradient``) with the same operations as here, so their sums are the same to the bit as with the vector
    stored, in half the list's bytes.

    And the divergence solver's warm start, which needs these gradients and not the velocities: the increment k_i =
    ``warm`` times the last step's stiffness (``fluid_stiffness``, in cell order), which becomes the stiffness
    (``fluid_stiffness_out``, ``stiffness_increment``), and v_i + dt a_i of its pressure into ``fluid_v_out`` (the
    caller copies it to v: a second pass after a grown list starts from the same v). The same operations, in the
    same order, as a warm start of its own and ``apply_pressure_velocity`` would do, one neighbour pass fewer."""
    i = wp.tid() + index_offset
    fluid_pressure[i] = 0.0
    fluid_neighbour_count[i] = 0
    if i >= active_count[0]:
        fluid_alpha[i] = 0.0
        fluid_v_out[i] = fluid_v[i]
        fluid_stiffness_out[i] = 0.0
        stiffness_increment[i] = 0.0
        return
    xi = fluid_x[i]
    h2 = p.h * p.h
    kernel_sum = float(0.0)
    gradient_sum = wp.vec3(0.0)
    gradient_square_sum = float(0.0)
    count = int(0)
    base = i * neighbour_capacity
    share_i = neighbor_mass_share(p, fluid_mass_share, i)
    k_i = warm * fluid_stiffness[i]
    a = wp.vec3(0.0)
    begin, end = fluid_neighbor_spans(grid, xi)
    for k in range(9):
        for j in range(begin[k], end[k]):
            r = xi - fluid_x[j]
            r2 = wp.dot(r, r)
            if r2 >= h2:
                continue
            d = wp.sqrt(r2)
            share_j = neighbor_mass_share(p, fluid_mass_share, j)
            kernel_sum += share_j * cubic_spline(d, p.h, p.cubic_coefficient)
            if j != i:
                scale = cubic_spline_gradient_scale(d, p.h, p.cubic_gradient_coefficient)
                g = mass_gradient(p, share_j, scale, r)
                gradient_sum += g
                gradient_square_sum += (share_i / share_j) * wp.dot(g, g)
                a -= (k_i + warm * fluid_stiffness[j]) * g
                if count < neighbour_capacity:
                    fluid_neighbour_index[base + count] = j
                    fluid_neighbour_scale[base + count] = scale
                count += 1
    fluid_neighbour_count[i] = count
    d_cloth = boundary.cloth_distance[i]
    rho = p.particle_mass * kernel_sum + box_density(p, boundary, xi)
    rho += lookup_wall_table(boundary.walls.density_table, d_cloth, p.wall_table_inv_step)
    walls = box_gradient(p, boundary, xi)
    boundary.wall_gradient[i] = walls
    b_i = add_cloth_gradient(p, boundary, i, walls)
    a -= boundary_pressure_acceleration(k_i, b_i, boundary, i)
    fluid_v_out[i] = fluid_v[i] + p.dt * a
    fluid_stiffness_out[i] = 0.0 + k_i
    stiffness_increment[i] = k_i
    if boundary.has_colliders != 0:
        rho += boundary.collider_density[i]
        b_i += boundary.collider_gradient[i]
    # the boundary acts with BOUNDARY_PRESSURE k_i (see the module notes), so its share of the factor does too
    mirrored = wp.dot(gradient_sum + BOUNDARY_PRESSURE * b_i, gradient_sum + b_i)
    denominator = wp.max(mirrored, 0.0) + gradient_square_sum
    if d_cloth < FAR:
        cloth = lookup_wall_table(boundary.walls.gradient_table, d_cloth, p.wall_table_inv_step)
        denominator += share_i * p.particle_mass * BOUNDARY_PRESSURE * boundary.cloth_inv_mass[i] * cloth * cloth
    alpha = float(0.0)
    if denominator > 0.0:
        alpha = 1.0 / denominator
    fluid_density[i] = rho
    fluid_alpha[i] = alpha


@wp.func
def neighbour_gradient(
    p: FluidParams,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_mass_share: wp.array(dtype=float),
    xi: wp.vec3,
    j: int,
    scale: float,
):
    """m_j grad W_ij [kg/m^4] of a listed neighbour j from its scale (``compute_dfsph_density``)."""
    return mass_gradient(p, neighbor_mass_share(p, fluid_mass_share, j), scale, xi - fluid_x[j])


@wp.kernel
def eval_density_change(
    index_offset: int,
    p: FluidParams,
    active_count: wp.array(dtype=int),
    mode: int,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_mass_share: wp.array(dtype=float),
    fluid_density: wp.array(dtype=float),
    fluid_alpha: wp.array(dtype=float),
    boundary: DFSPHBoundary,
    fluid_stiffness: wp.array(dtype=float),
    relaxation: float,
    neighbour_capacity: int,
    fluid_neighbour_count: wp.array(dtype=int),
    fluid_neighbour_index: wp.array(dtype=int),
    fluid_neighbour_scale: wp.array(dtype=float),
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
    change = float(0.0)
    base = i * neighbour_capacity
    for s in range(fluid_neighbour_count[i]):
        j = fluid_neighbour_index[base + s]
        g = neighbour_gradient(p, fluid_x, fluid_mass_share, xi, j, fluid_neighbour_scale[base + s])
        change += wp.dot(vi - fluid_v[j], g)
    change = add_boundary_density_change(p, boundary, i, vi, change)
    rho = fluid_density[i]
    k_i = fluid_stiffness[i]
    if mode == 0:
        residual = change
        if rho < DIVERGENCE_MIN_DENSITY * p.rest_density:
            residual = 0.0
        stiffness_increment[i] = wp.max(k_i + relaxation * residual * fluid_alpha[i] / p.dt, 0.0) - k_i
        fluid_error[i] = wp.max(residual, 0.0) * p.dt / p.rest_density
    else:
        residual = rho + p.dt * change - p.rest_density
        stiffness_increment[i] = wp.max(k_i + relaxation * residual * fluid_alpha[i] / (p.dt * p.dt), 0.0) - k_i
        fluid_error[i] = wp.max(residual, 0.0) / p.rest_density


@wp.kernel
def apply_pressure_velocity(
    index_offset: int,
    p: FluidParams,
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_mass_share: wp.array(dtype=float),
    boundary: DFSPHBoundary,
    stiffness_increment: wp.array(dtype=float),
    neighbour_capacity: int,
    fluid_neighbour_count: wp.array(dtype=int),
    fluid_neighbour_index: wp.array(dtype=int),
    fluid_neighbour_scale: wp.array(dtype=float),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_stiffness: wp.array(dtype=float),
):
    """v_i += dt a_i for the increment's pressure (the module's a_i), and the increment added to the stiffness."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    xi = fluid_x[i]
    ki = stiffness_increment[i]
    a = wp.vec3(0.0)
    base = i * neighbour_capacity
    for s in range(fluid_neighbour_count[i]):
        j = fluid_neighbour_index[base + s]
        g = neighbour_gradient(p, fluid_x, fluid_mass_share, xi, j, fluid_neighbour_scale[base + s])
        a -= (ki + stiffness_increment[j]) * g
    a -= stored_boundary_pressure_acceleration(p, boundary, i, ki)
    fluid_v[i] = fluid_v[i] + p.dt * a
    fluid_stiffness[i] = fluid_stiffness[i] + ki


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
def integrate_dfsph_velocity(
    index_offset: int,
    active_count: wp.array(dtype=int),
    dt: float,
    warm: float,
    fluid_acceleration: wp.array(dtype=wp.vec3),
    has_colliders: int,
    fluid_collider_acceleration: wp.array(dtype=wp.vec3),
    fluid_pressure_acceleration: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_stiffness: wp.array(dtype=float),
    stiffness_increment: wp.array(dtype=float),
):
    """v* = v + dt a for the non-pressure forces (the fluid's and the colliders'), then the constant-density solver's
    warm start: the increment ``warm`` k_i of the last step's stiffness, which becomes the stiffness, and v += dt a_p
    of its pressure (``eval_dfsph_forces``)."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        stiffness_increment[i] = 0.0
        fluid_stiffness[i] = 0.0
        return
    v = fluid_v[i] + fluid_acceleration[i] * dt
    if has_colliders != 0:
        v = v + fluid_collider_acceleration[i] * dt
    fluid_v[i] = v + dt * fluid_pressure_acceleration[i]
    k = warm * fluid_stiffness[i]
    stiffness_increment[i] = k
    fluid_stiffness[i] = 0.0 + k


@wp.kernel
def compute_xsph_velocity(
    index_offset: int,
    p: FluidParams,
    active_count: wp.array(dtype=int),
    coefficient: float,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_mass_share: wp.array(dtype=float),
    fluid_density: wp.array(dtype=float),
    neighbour_capacity: int,
    fluid_neighbour_count: wp.array(dtype=int),
    fluid_neighbour_index: wp.array(dtype=int),
    fluid_v_out: wp.array(dtype=wp.vec3),
):
    """XSPH (Monaghan 1989): v_i + c sum_j (m_j / rho_j) (v_j - v_i) W_ij into ``fluid_v_out``, over the step's
    neighbour lists (the positions have not moved since ``compute_dfsph_density``)."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    xi = fluid_x[i]
    vi = fluid_v[i]
    dv = wp.vec3(0.0)
    base = i * neighbour_capacity
    for s in range(fluid_neighbour_count[i]):
        j = fluid_neighbour_index[base + s]
        r = xi - fluid_x[j]
        w = neighbor_mass_share(p, fluid_mass_share, j) * cubic_spline(wp.sqrt(wp.dot(r, r)), p.h, p.cubic_coefficient)
        dv += (w / fluid_density[j]) * (fluid_v[j] - vi)
    fluid_v_out[i] = vi + (coefficient * p.particle_mass) * dv


@wp.kernel
def eval_dfsph_forces(
    index_offset: int,
    p: FluidParams,
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_mass_share: wp.array(dtype=float),
    fluid_density: wp.array(dtype=float),
    add_coupling: int,
    boundary: DFSPHBoundary,
    warm: float,
    fluid_stiffness: wp.array(dtype=float),
    neighbour_capacity: int,
    fluid_neighbour_count: wp.array(dtype=int),
    fluid_neighbour_index: wp.array(dtype=int),
    fluid_neighbour_scale: wp.array(dtype=float),
    fluid_acceleration: wp.array(dtype=wp.vec3),
    fluid_pressure_acceleration: wp.array(dtype=wp.vec3),
):
    """The non-pressure acceleration [m/s^2]: viscosity (eq. 2, ``fluid.wcsph.eval_fluid_forces``'s term), gravity
    and the box walls' penalty and viscosity, over the step's neighbour lists; with ``add_coupling`` added to the
    coupling's acceleration, already there. The pressure is the solvers' (zero here).

    And the pressure acceleration a_p [m/s^2] of the constant-density solver's warm start, ``warm`` times the last
    step's stiffness (``fluid_stiffness``), which depends on the gradients and not on the velocities: the same
    operations, in the same order, as ``apply_pressure_velocity`` would do on that increment, one neighbour pass
    fewer (``integrate_dfsph_velocity`` applies it)."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    xi = fluid_x[i]
    vi = fluid_v[i]
    rho_i = fluid_density[i]
    k_i = warm * fluid_stiffness[i]
    a_viscous = wp.vec3(0.0)
    a_pressure = wp.vec3(0.0)
    base = i * neighbour_capacity
    for s in range(fluid_neighbour_count[i]):
        j = fluid_neighbour_index[base + s]
        r = xi - fluid_x[j]
        d = wp.sqrt(wp.dot(r, r))
        share = neighbor_mass_share(p, fluid_mass_share, j)
        a_viscous += (share * viscosity_laplacian(d, p.h, p.viscosity_coefficient) / fluid_density[j]) * (
            fluid_v[j] - vi
        )
        a_pressure -= (k_i + warm * fluid_stiffness[j]) * mass_gradient(p, share, fluid_neighbour_scale[base + s], r)
    a = p.particle_mass * ((p.viscosity / rho_i) * a_viscous) + p.gravity
    a += box_wall_acceleration(p, boundary.walls, xi, vi, rho_i, 0.0)
    if add_coupling != 0:
        a += fluid_acceleration[i]
    fluid_acceleration[i] = a
    a_pressure -= stored_boundary_pressure_acceleration(p, boundary, i, k_i)
    fluid_pressure_acceleration[i] = a_pressure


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


for _kernel in (
    compute_dfsph_density,
    eval_density_change,
    apply_pressure_velocity,
    compute_xsph_velocity,
    eval_dfsph_forces,
    # the cloth's work is in the few layers near it: the launcher's balance cuts the rows there
    compute_fluid_cloth_boundary,
    compute_fluid_cloth_velocity,
    compute_fluid_collider_boundary,
):
    row_kernel(_kernel)
for _kernel in (
    apply_stiffness_order,
    integrate_dfsph_velocity,
    integrate_fluid_position,
    compute_dfsph_pressure,
):
    row_kernel(_kernel, min_split_rows=LIGHT_SPLIT_ROWS)
