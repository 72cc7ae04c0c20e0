"""Wall primitives of the SPH fluid (Harada 2007, section 3.3), shared by the pressure solvers, the cloth couplings
and the colliders: Tait's equation of state, eq. 7's penalty, eq. 8's wall viscosity, eq. 9's wall density and the
wall pressure that goes with it, for the box walls and for one moving wall (a cloth's contact point).

The penalty of eq. 7, m (eps - d) n / dt^2 when d < eps, is made an inelastic contact (``wall_penalty``); the tables of
eq. 8 and 9 are looked up by distance (``wall_tables``). The wall pressure is the particle's own half of the symmetric
pressure force against the wall density of eq. 9, -(p_i / rho_i^2) grad rho_wall: it balances the push of the fluid
neighbours toward the wall, so that a column at rest stands on its pressure and not on the penalty (beyond the paper).
"""

import warp as wp

from ..wall_tables import lookup_wall_table
from .fluid_params import FluidParams


@wp.struct
class WallTables:
    """The model's wall tables by distance (``wall_tables``, ``Model.wall_*_table``), read at
    ``FluidParams.wall_table_inv_step`` entries per metre: a plane's eq. 9 density [kg/m^3], eq. 8 viscosity weight
    [1/m^2], pressure-gradient weight [1/m] and (DFSPH; placeholders else) density gradient [kg/m^4], and where two
    planes meet their overlap's density and gradient, by the two distances."""

    density_table: wp.array(dtype=float)
    viscosity_table: wp.array(dtype=float)
    pressure_table: wp.array(dtype=float)
    gradient_table: wp.array(dtype=float)
    edge_density_table: wp.array2d(dtype=float)
    edge_gradient_table: wp.array2d(dtype=float)


BOUNDARY_PRESSURE = wp.constant(1.0)
"""How many times the particle's own stiffness the boundary's virtual particles act with under DFSPH: a_i gets -k_i
sum_b Psi_b grad W_ib once (Akinci et al. 2012's pressure mirroring in DFSPH's symmetric form, as SPlisHSPlasH applies
it), so the Jacobi operator stays symmetric. The fluid then rests with its wall layer nearer than one spacing to a wall
(benchmarks/RESULTS.md)."""


@wp.func
def tait_pressure(p: FluidParams, rho: float):
    """Tait's equation of state, p = B ((rho / rho0)^7 - 1) [Pa], clamped at 0 so free surfaces do not clump."""
    r = rho / p.rest_density
    r2 = r * r
    r7 = r2 * r2 * r2 * r
    return wp.max(p.stiffness * (r7 - 1.0), 0.0)


@wp.func
def box_wall_density(p: FluidParams, walls: WallTables, x: wp.vec3):
    """Eq. 9 summed over the six box walls [kg/m^3] at x [m]."""
    rho = float(0.0)
    for k in range(3):
        rho += lookup_wall_table(walls.density_table, x[k] - p.domain_lower[k], p.wall_table_inv_step)
        rho += lookup_wall_table(walls.density_table, p.domain_upper[k] - x[k], p.wall_table_inv_step)
    return rho


@wp.func
def wall_penalty(p: FluidParams, d: float, n: wp.vec3, approach_speed: float):
    """Eq. 7 per unit mass, (eps - d) n / dt^2 when the wall is closer than eps = s, made an inelastic contact.

    ``approach_speed`` = -(v - v_wall).n [m/s], positive when the particle closes in. Eq. 7 alone is an undamped
    spring at omega = 1 / dt: it returns every particle at its impact speed and, where a moving sheet catches a
    particle deep (its border sweeping over it, where the distance of eq. 6 jumps), fires it off at (eps - d) / dt,
    tens of m/s. So the contact sets the particle's speed away from the wall, within the step, to the one that resolves
    the depth at no more than ``contact_speed``, min(eps - d, contact_speed dt) / dt: the approach velocity is removed,
    and a particle already leaving that fast gets nothing (the depth's push is not added to its own separation, which
    would throw a layer released deep off the sheet).
    """
    if d >= p.spacing:
        return wp.vec3(0.0)
    target = wp.min(p.spacing - d, p.contact_speed * p.dt) / p.dt
    return (wp.max(target + approach_speed, 0.0) / p.dt) * n


@wp.func
def wall_viscosity(p: FluidParams, d: float, relative_v: wp.vec3, rho: float, visc_table: wp.array(dtype=float)):
    """Eq. 8 per unit mass, the wall moving at ``relative_v`` against the particle of density rho."""
    return (p.viscosity / rho * lookup_wall_table(visc_table, d, p.wall_table_inv_step)) * relative_v


@wp.func
def wall_pressure(
    p: FluidParams, d: float, n: wp.vec3, rho: float, pressure: float, press_table: wp.array(dtype=float)
):
    """Pressure of the wall's virtual particles mirrored from the particle (p_j = p_i, rho_j = rho_i), per unit mass."""
    return (pressure / (rho * rho) * lookup_wall_table(press_table, d, p.wall_table_inv_step)) * n


@wp.func
def eval_wall_contact_acceleration(
    p: FluidParams,
    walls: WallTables,
    d: float,
    n: wp.vec3,
    relative_v: wp.vec3,
    reduced_mass: float,
    particle_mass: float,
    rho: float,
    pressure: float,
):
    """A particle's acceleration [m/s^2] from a moving wall (a cloth's contact point) at distance d [m] along the unit
    normal n: eq. 7's penalty with the pair's ``reduced_mass`` [kg] on the particle of ``particle_mass`` [kg], eq. 8
    and the wall pressure; ``relative_v`` is the wall's velocity minus the particle's [m/s]. Nearer than the rest
    spacing the particle is in contact, which eq. 7 resolves: the wall pressure is read at the spacing, as the sheet's
    wall density is (``fluid.wcsph.compute_fluid_density``)."""
    f = reduced_mass * wall_penalty(p, d, n, wp.dot(relative_v, n))
    a = wall_viscosity(p, d, relative_v, rho, walls.viscosity_table)
    a += wall_pressure(p, wp.max(d, p.spacing), n, rho, pressure, walls.pressure_table)
    return f / particle_mass + a


@wp.func
def box_wall_acceleration(p: FluidParams, walls: WallTables, x: wp.vec3, v: wp.vec3, rho: float, pressure: float):
    """The six box walls' eq. 7 penalty, eq. 8 viscosity and wall pressure on a particle at x [m] moving at v [m/s]
    with density rho [kg/m^3] and pressure [Pa], per unit mass [m/s^2]."""
    a = wp.vec3(0.0)
    for k in range(3):
        n = wp.vec3(0.0)
        n[k] = 1.0
        d_lo = x[k] - p.domain_lower[k]
        if d_lo < p.h:
            a += wall_penalty(p, d_lo, n, -v[k]) + wall_viscosity(p, d_lo, -v, rho, walls.viscosity_table)
            a += wall_pressure(p, d_lo, n, rho, pressure, walls.pressure_table)
        d_hi = p.domain_upper[k] - x[k]
        if d_hi < p.h:
            a += wall_penalty(p, d_hi, -n, v[k]) + wall_viscosity(p, d_hi, -v, rho, walls.viscosity_table)
            a += wall_pressure(p, d_hi, -n, rho, pressure, walls.pressure_table)
    return a
