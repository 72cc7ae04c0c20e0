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
from ..core.surface import ClothArrays, FluidContact, in_cloth_contact, side_triangle, weighted
from ..core.walls import BOUNDARY_PRESSURE, WallTables
from ..wall_tables import lookup_wall_table
from .contact import add_triangle_force, contact_frame


@wp.struct
class ClothBoundary:
    """One state's particles as the pressure reaction kernels read their contact with the cloth: the contact
    (``FluidContact``), the particles' own masses where they have them (else a placeholder, ``FluidParams``'s
    ``variable_mass``), the cloth's triangles, and per particle what ``compute_fluid_cloth_boundary`` left: the unit
    normal towards the kept side, the cloth's velocity [m/s] at the contact at the step's start and the weights by
    which the contact acts on the triangle's vertices."""

    fluid: FluidContact
    mass: wp.array(dtype=float)
    tri: wp.array(dtype=wp.vec3i)
    normal: wp.array(dtype=wp.vec3)
    velocity: wp.array(dtype=wp.vec3)
    weights: wp.array(dtype=wp.vec3)


@wp.kernel
def compute_fluid_cloth_boundary(
    index_offset: int,
    exact: int,
    h: float,
    fluid: FluidContact,
    cloth: ClothArrays,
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
    if not in_cloth_contact(i, fluid.active_count, fluid.cloth_distance):
        return
    v, w, n = contact_frame(exact, i, h, fluid, cloth)
    fluid_cloth_normal[i] = n
    fluid_cloth_velocity[i] = weighted(w, cloth.v[v[0]], cloth.v[v[1]], cloth.v[v[2]])
    fluid_cloth_weights[i] = w
    fluid_cloth_inv_mass[i] = (
        w[0] * w[0] * cloth_inv_mass[v[0]] + w[1] * w[1] * cloth_inv_mass[v[1]] + w[2] * w[2] * cloth_inv_mass[v[2]]
    )


@wp.func
def cloth_pressure_force(p: FluidParams, walls: WallTables, boundary: ClothBoundary, i: int, k: float):
    """The force [N] on the cloth from particle i's stiffness k acting through its virtual particles at its distance
    d, along its normal n: minus m_i BOUNDARY_PRESSURE k grad_wall(d) n, the reaction of what the solvers apply to the
    particle."""
    m_i = fluid_particle_mass(p, boundary.mass, i)
    d = boundary.fluid.cloth_distance[i]
    grad_wall = lookup_wall_table(walls.gradient_table, d, p.wall_table_inv_step)
    return (-m_i * BOUNDARY_PRESSURE * k * grad_wall) * boundary.normal[i]


@wp.kernel
def apply_cloth_pressure_impulse(
    p: FluidParams,
    walls: WallTables,
    dt: float,
    boundary: ClothBoundary,
    stiffness_increment: wp.array(dtype=float),
    cloth_inv_mass: wp.array(dtype=float),
    cloth_velocity_change: wp.array(dtype=wp.vec3),
):
    """The velocity change [m/s] the pressure a solver iteration added (``stiffness_increment``) gives the cloth's
    vertices: dt f w_c / m_c for the reaction f of ``eval_cloth_pressure_reaction``. A scatter: never split."""
    i = wp.tid()
    if not in_cloth_contact(i, boundary.fluid.active_count, boundary.fluid.cloth_distance):
        return
    dk = stiffness_increment[i]
    if dk == 0.0:
        return
    f = cloth_pressure_force(p, walls, boundary, i, dk)
    v = boundary.tri[side_triangle(boundary.fluid.cloth_side[i])]
    w = boundary.weights[i]
    for c in range(3):
        wp.atomic_add(cloth_velocity_change, v[c], (dt * w[c] * cloth_inv_mass[v[c]]) * f)


@wp.kernel
def compute_fluid_cloth_velocity(
    index_offset: int,
    boundary: ClothBoundary,
    cloth_velocity_change: wp.array(dtype=wp.vec3),
    fluid_cloth_velocity_solved: wp.array(dtype=wp.vec3),
):
    """The cloth's velocity at each particle in contact with what the solvers' pressure has given it so far [m/s]."""
    i = wp.tid() + index_offset
    fluid_cloth_velocity_solved[i] = wp.vec3(0.0)
    if not in_cloth_contact(i, boundary.fluid.active_count, boundary.fluid.cloth_distance):
        return
    v = boundary.tri[side_triangle(boundary.fluid.cloth_side[i])]
    fluid_cloth_velocity_solved[i] = boundary.velocity[i] + weighted(
        boundary.weights[i], cloth_velocity_change[v[0]], cloth_velocity_change[v[1]], cloth_velocity_change[v[2]]
    )


@wp.kernel
def eval_cloth_pressure_reaction(
    p: FluidParams,
    walls: WallTables,
    boundary: ClothBoundary,
    divergence_stiffness: wp.array(dtype=float),
    density_stiffness: wp.array(dtype=float),
    cloth_fluid_force: wp.array(dtype=wp.vec3),
    force_on_cloth: wp.array(dtype=wp.vec3),
):
    """The cloth's share of the step's pressure [N]: ``cloth_pressure_force`` of k_div + k_density, to the vertices by
    the weights ``compute_fluid_cloth_boundary`` left. A scatter: never split."""
    i = wp.tid()
    if not in_cloth_contact(i, boundary.fluid.active_count, boundary.fluid.cloth_distance):
        return
    f = cloth_pressure_force(p, walls, boundary, i, divergence_stiffness[i] + density_stiffness[i])
    v = boundary.tri[side_triangle(boundary.fluid.cloth_side[i])]
    add_triangle_force(cloth_fluid_force, force_on_cloth, v, boundary.weights[i], f)
