"""The cloth as a pressure solver's boundary: per particle, the contact normal and the cloth's velocity there, and the
reaction of the pressure the solver applies through it (``fluid.dfsph``).

Both couplings leave per particle the distance to the cloth, signed towards the kept side, and the side code
(``fluid_cloth_side`` = 4 t + 2 c + s) naming its triangle t. From them, as the couplings' force kernels do for eq. 7-9
(``contact``): the normal (harada2007: the triangle's, turned to the kept side; exact: along the line from the closest
point q to the particle), the cloth's velocity at the contact and the weights its reaction goes to the vertices by (a
third each; q's barycentric weights). They are kept per particle here because a pressure solver reads them in every
iteration. The cloth yields within the solve: ``apply_cloth_pressure_impulse`` gives each iteration's reaction to the
vertices as a velocity change and ``compute_fluid_cloth_velocity`` folds it into the velocity the next iteration's
prediction uses (``fluid.dfsph``).
"""

import warp as wp

from ..core.fluid_params import FluidParams, fluid_particle_mass
from ..core.surface import in_cloth_contact, side_triangle, weighted
from ..core.walls import BOUNDARY_PRESSURE
from ..wall_tables import lookup_wall_table
from .contact import add_triangle_force, contact_frame


@wp.kernel
def compute_fluid_cloth_boundary(
    index_offset: int,
    exact: int,
    h: float,
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_side: wp.array(dtype=int),
    cloth_x: wp.array(dtype=wp.vec3),
    cloth_v: wp.array(dtype=wp.vec3),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_inv_mass: wp.array(dtype=float),
    fluid_cloth_normal: wp.array(dtype=wp.vec3),
    fluid_cloth_velocity: wp.array(dtype=wp.vec3),
    fluid_cloth_weights: wp.array(dtype=wp.vec3),
    fluid_cloth_inv_mass: wp.array(dtype=float),
):
    """Unit normal towards the kept side, the cloth's velocity [m/s] at each particle in contact, the weights its
    reaction goes to the triangle's vertices by, and the inverse mass [1/kg] of the cloth at that point, sum_c w_c^2 /
    m_c (zero where pinned); zero elsewhere."""
    i = wp.tid() + index_offset
    fluid_cloth_normal[i] = wp.vec3(0.0)
    fluid_cloth_velocity[i] = wp.vec3(0.0)
    fluid_cloth_weights[i] = wp.vec3(0.0)
    fluid_cloth_inv_mass[i] = 0.0
    if not in_cloth_contact(i, active_count, fluid_cloth_distance):
        return
    v, w, n = contact_frame(exact, i, h, fluid_x, fluid_cloth_distance, fluid_cloth_side, cloth_x, cloth_tri)
    fluid_cloth_normal[i] = n
    fluid_cloth_velocity[i] = weighted(w, cloth_v[v[0]], cloth_v[v[1]], cloth_v[v[2]])
    fluid_cloth_weights[i] = w
    fluid_cloth_inv_mass[i] = (
        w[0] * w[0] * cloth_inv_mass[v[0]] + w[1] * w[1] * cloth_inv_mass[v[1]] + w[2] * w[2] * cloth_inv_mass[v[2]]
    )


@wp.func
def cloth_pressure_force(
    particle_mass: float, k: float, d: float, n: wp.vec3, wall_gradient_table: wp.array(dtype=float), inv_step: float
):
    """The force [N] on the cloth from stiffness k acting through its virtual particles at distance d, normal n: minus
    m BOUNDARY_PRESSURE k grad_wall(d) n, the reaction of what the solvers apply to the particle."""
    return (-particle_mass * BOUNDARY_PRESSURE * k * lookup_wall_table(wall_gradient_table, d, inv_step)) * n


@wp.kernel
def apply_cloth_pressure_impulse(
    p: FluidParams,
    fluid_mass: wp.array(dtype=float),
    table_inv_step: float,
    dt: float,
    active_count: wp.array(dtype=int),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_side: wp.array(dtype=int),
    fluid_cloth_normal: wp.array(dtype=wp.vec3),
    fluid_cloth_weights: wp.array(dtype=wp.vec3),
    stiffness_increment: wp.array(dtype=float),
    wall_gradient_table: wp.array(dtype=float),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_inv_mass: wp.array(dtype=float),
    cloth_velocity_change: wp.array(dtype=wp.vec3),
):
    """The velocity change [m/s] the pressure a solver iteration added (``stiffness_increment``) gives the cloth's
    vertices: dt f w_c / m_c for the reaction f of ``eval_cloth_pressure_reaction``. A scatter: never split."""
    i = wp.tid()
    if not in_cloth_contact(i, active_count, fluid_cloth_distance):
        return
    dk = stiffness_increment[i]
    if dk == 0.0:
        return
    m_i = fluid_particle_mass(p, fluid_mass, i)
    d = fluid_cloth_distance[i]
    f = cloth_pressure_force(m_i, dk, d, fluid_cloth_normal[i], wall_gradient_table, table_inv_step)
    v = cloth_tri[side_triangle(fluid_cloth_side[i])]
    w = fluid_cloth_weights[i]
    for c in range(3):
        wp.atomic_add(cloth_velocity_change, v[c], (dt * w[c] * cloth_inv_mass[v[c]]) * f)


@wp.kernel
def compute_fluid_cloth_velocity(
    index_offset: int,
    active_count: wp.array(dtype=int),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_side: wp.array(dtype=int),
    fluid_cloth_velocity: wp.array(dtype=wp.vec3),
    fluid_cloth_weights: wp.array(dtype=wp.vec3),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_velocity_change: wp.array(dtype=wp.vec3),
    fluid_cloth_velocity_solved: wp.array(dtype=wp.vec3),
):
    """The cloth's velocity at each particle in contact with what the solvers' pressure has given it so far [m/s]."""
    i = wp.tid() + index_offset
    fluid_cloth_velocity_solved[i] = wp.vec3(0.0)
    if not in_cloth_contact(i, active_count, fluid_cloth_distance):
        return
    v = cloth_tri[side_triangle(fluid_cloth_side[i])]
    fluid_cloth_velocity_solved[i] = fluid_cloth_velocity[i] + weighted(
        fluid_cloth_weights[i], cloth_velocity_change[v[0]], cloth_velocity_change[v[1]], cloth_velocity_change[v[2]]
    )


@wp.kernel
def eval_cloth_pressure_reaction(
    p: FluidParams,
    fluid_mass: wp.array(dtype=float),
    table_inv_step: float,
    active_count: wp.array(dtype=int),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_side: wp.array(dtype=int),
    fluid_cloth_normal: wp.array(dtype=wp.vec3),
    fluid_cloth_weights: wp.array(dtype=wp.vec3),
    divergence_stiffness: wp.array(dtype=float),
    density_stiffness: wp.array(dtype=float),
    wall_gradient_table: wp.array(dtype=float),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_fluid_force: wp.array(dtype=wp.vec3),
    force_on_cloth: wp.array(dtype=wp.vec3),
):
    """The cloth's share of the step's pressure [N]: ``cloth_pressure_force`` of k_div + k_density, to the vertices by
    the weights ``compute_fluid_cloth_boundary`` left. A scatter: never split."""
    i = wp.tid()
    if not in_cloth_contact(i, active_count, fluid_cloth_distance):
        return
    d = fluid_cloth_distance[i]
    k = divergence_stiffness[i] + density_stiffness[i]
    m_i = fluid_particle_mass(p, fluid_mass, i)
    f = cloth_pressure_force(m_i, k, d, fluid_cloth_normal[i], wall_gradient_table, table_inv_step)
    v = cloth_tri[side_triangle(fluid_cloth_side[i])]
    add_triangle_force(cloth_fluid_force, force_on_cloth, v, fluid_cloth_weights[i], f)
