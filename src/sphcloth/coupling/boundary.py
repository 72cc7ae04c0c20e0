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
    """One state's particles in contact with the cloth as a pressure solver's boundary: their contact
    (``FluidContact``), their own masses where they have them (else a placeholder, ``FluidParams.variable_mass``), the
    cloth's triangles and vertex inverse masses [1/kg], and the wall tables (the gradient's).

    Per particle (capacity rows), what ``compute_fluid_cloth_boundary`` leaves: the unit normal towards the kept side,
    the cloth's velocity [m/s] at the contact at the step's start, the weights by which the contact acts on the
    triangle's vertices and the cloth's inverse mass [1/kg] there; and as the solvers iterate, the velocity change
    [m/s] their pressure has given each vertex (``apply_cloth_pressure_impulse``) and the cloth's velocity at each
    contact with it (``compute_fluid_cloth_velocity``)."""

    fluid: FluidContact
    mass: wp.array(dtype=float)
    tri: wp.array(dtype=wp.vec3i)
    cloth_inv_mass: wp.array(dtype=float)
    walls: WallTables
    normal: wp.array(dtype=wp.vec3)
    velocity: wp.array(dtype=wp.vec3)
    weights: wp.array(dtype=wp.vec3)
    inv_mass: wp.array(dtype=float)
    velocity_change: wp.array(dtype=wp.vec3)
    velocity_solved: wp.array(dtype=wp.vec3)


@wp.kernel
def compute_fluid_cloth_boundary(index_offset: int, exact: int, h: float, cloth: ClothArrays, boundary: ClothBoundary):
    """Into ``boundary``: the unit normal towards the kept side, the cloth's velocity [m/s] at each particle in
    contact, the weights its reaction goes to the triangle's vertices by, and the inverse mass [1/kg] of the cloth at
    that point, sum_c w_c^2 / m_c (zero where pinned); zero elsewhere."""
    i = wp.tid() + index_offset
    boundary.normal[i] = wp.vec3(0.0)
    boundary.velocity[i] = wp.vec3(0.0)
    boundary.weights[i] = wp.vec3(0.0)
    boundary.inv_mass[i] = 0.0
    fluid = boundary.fluid
    if not in_cloth_contact(i, fluid.active_count, fluid.cloth_distance):
        return
    v, w, n = contact_frame(exact, i, h, fluid, cloth)
    boundary.normal[i] = n
    boundary.velocity[i] = weighted(w, cloth.v[v[0]], cloth.v[v[1]], cloth.v[v[2]])
    boundary.weights[i] = w
    inv_mass = boundary.cloth_inv_mass
    boundary.inv_mass[i] = w[0] * w[0] * inv_mass[v[0]] + w[1] * w[1] * inv_mass[v[1]] + w[2] * w[2] * inv_mass[v[2]]


@wp.func
def cloth_pressure_force(p: FluidParams, boundary: ClothBoundary, i: int, k: float):
    """The force [N] on the cloth from particle i's stiffness k acting through its virtual particles at its distance
    d, along its normal n: minus m_i BOUNDARY_PRESSURE k grad_wall(d) n, the reaction of what the solvers apply to the
    particle."""
    m_i = fluid_particle_mass(p, boundary.mass, i)
    d = boundary.fluid.cloth_distance[i]
    grad_wall = lookup_wall_table(boundary.walls.gradient_table, d, p.wall_table_inv_step)
    return (-m_i * BOUNDARY_PRESSURE * k * grad_wall) * boundary.normal[i]


@wp.func
def contact_triangle(boundary: ClothBoundary, i: int):
    """The vertices of the triangle particle i (in contact) touches."""
    return boundary.tri[side_triangle(boundary.fluid.cloth_side[i])]


@wp.kernel
def apply_cloth_pressure_impulse(p: FluidParams, dt: float, increment: wp.array(dtype=float), boundary: ClothBoundary):
    """The velocity change [m/s] the pressure a solver iteration added (the stiffness ``increment``) gives the cloth's
    vertices, added to ``boundary.velocity_change``: dt f w_c / m_c for the reaction f of
    ``eval_cloth_pressure_reaction``. A scatter: never split."""
    i = wp.tid()
    if not in_cloth_contact(i, boundary.fluid.active_count, boundary.fluid.cloth_distance):
        return
    v = contact_triangle(boundary, i)
    dk = increment[i]
    if dk == 0.0:
        return
    f = cloth_pressure_force(p, boundary, i, dk)
    w = boundary.weights[i]
    for c in range(3):
        wp.atomic_add(boundary.velocity_change, v[c], (dt * w[c] * boundary.cloth_inv_mass[v[c]]) * f)


@wp.kernel
def compute_fluid_cloth_velocity(index_offset: int, boundary: ClothBoundary):
    """The cloth's velocity at each particle in contact with what the solvers' pressure has given it so far [m/s],
    into ``boundary.velocity_solved``."""
    i = wp.tid() + index_offset
    boundary.velocity_solved[i] = wp.vec3(0.0)
    if not in_cloth_contact(i, boundary.fluid.active_count, boundary.fluid.cloth_distance):
        return
    v = contact_triangle(boundary, i)
    change = boundary.velocity_change
    boundary.velocity_solved[i] = boundary.velocity[i] + weighted(
        boundary.weights[i], change[v[0]], change[v[1]], change[v[2]]
    )


@wp.kernel
def eval_cloth_pressure_reaction(
    p: FluidParams,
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
    v = contact_triangle(boundary, i)
    f = cloth_pressure_force(p, boundary, i, divergence_stiffness[i] + density_stiffness[i])
    add_triangle_force(cloth_fluid_force, force_on_cloth, v, boundary.weights[i], f)
