"""The particle-cloth contact both couplings share: eq. 7-9 on the fluid and eq. 10-11 on the cloth (Harada,
Koshizuka and Kawaguchi 2007, 5.3-5.4).

Each coupling leaves per particle the distance to the cloth, signed towards the kept side, and the side code naming
its triangle (``core.surface``); the two differ only in where on that triangle the contact acts, chosen by the kernels'
``exact`` flag:

- ``harada2007`` (``exact = 0``): the triangle's unit normal turned to the kept side, the mean of its vertices'
  velocities, and a third of the reaction to each vertex;
- ``exact`` (``exact = 1``): the closest point q with barycentric weights w (``core.surface.closest_point_weights``),
  the normal along q -> x (``core.surface.contact_normal``), the cloth's velocity at q, and the reaction by w.

The flag picks small functions that keep each coupling's own float operations: harada2007's vertex mean and division
by 9 are not the same bits as weights of a third.

Eq. 7's penalty uses the reduced mass of the particle and the cloth at the contact, m_i / (1 + m_i w_q), with w_q the
inverse mass the triangle offers one contact: sum_k w_k^2 n_k / m_k, vertex k's inverse mass shared among the n_k
contacts pushing it this step (``compute_cloth_contact_count``), as a Jacobi solver splits a vertex among its
constraints (harada2007: w_k = 1/3, so sum_k n_k / m_k / 9). A pinned triangle offers none and gets eq. 7 exactly;
the force on the fluid and its reaction stay equal and opposite.
"""

import warp as wp

from ..contracts import Stateless
from ..core.fluid_params import FluidParams, fluid_particle_mass
from ..core.structs import fill_struct
from ..core.surface import (
    ClothArrays,
    FluidContact,
    closest_point_weights,
    contact_normal,
    in_cloth_contact,
    side_bit,
    side_normal,
    side_triangle,
    triangle_normal,
    triangle_points,
    weighted,
)
from ..core.walls import WallTables, eval_wall_contact_acceleration


@wp.func
def contact_point_weights(exact: int, a: wp.vec3, b: wp.vec3, c: wp.vec3, x: wp.vec3):
    """The weights by which the contact of particle x acts on triangle abc's vertices: the closest point's (exact),
    else a third each."""
    if exact != 0:
        return closest_point_weights(a, b, c, x)
    return wp.vec3(1.0 / 3.0)


@wp.func
def contact_side_normal(
    exact: int,
    x: wp.vec3,
    d: float,
    code: int,
    w: wp.vec3,
    a: wp.vec3,
    b: wp.vec3,
    c: wp.vec3,
    cloth_x: wp.array(dtype=wp.vec3),
    v: wp.vec3i,
    h: float,
):
    """Unit normal of the contact towards the kept side: from the point with weights w towards x (exact, see
    ``contact_normal``), else triangle abc's normal turned to that side."""
    if exact != 0:
        return contact_normal(x, weighted(w, a, b, c), d, side_normal(cloth_x, v, code), h)
    n = triangle_normal(a, b, c)
    if side_bit(code) == 0:
        n = -n
    return n


@wp.func
def contact_frame(exact: int, i: int, h: float, fluid: FluidContact, cloth: ClothArrays):
    """Where particle i in contact touches the cloth: its triangle's vertices v, the weights w by which the contact acts
    on them, and the contact's unit normal towards the kept side."""
    code = fluid.cloth_side[i]
    v = cloth.tri[side_triangle(code)]
    a, b, c = triangle_points(cloth.x, v)
    x = fluid.x[i]
    w = contact_point_weights(exact, a, b, c, x)
    return v, w, contact_side_normal(exact, x, fluid.cloth_distance[i], code, w, a, b, c, cloth.x, v, h)


@wp.func
def contact_reduced_mass(
    exact: int,
    mass: float,
    w: wp.vec3,
    v: wp.vec3i,
    cloth_inv_mass: wp.array(dtype=float),
    cloth_contact_count: wp.array(dtype=int),
):
    """m_i / (1 + m_i w_q) [kg] for the particle of ``mass`` and the contact point with weights w (module notes)."""
    if exact != 0:
        inv_mass = float(0.0)
        for k in range(3):
            inv_mass += w[k] * w[k] * cloth_inv_mass[v[k]] * float(wp.max(cloth_contact_count[v[k]], 1))
        return mass / (1.0 + mass * inv_mass)
    inv_mass_sum = float(0.0)
    for k in range(3):
        inv_mass_sum += cloth_inv_mass[v[k]] * float(wp.max(cloth_contact_count[v[k]], 1))
    return mass / (1.0 + mass * inv_mass_sum / 9.0)


@wp.func
def contact_point_velocity(exact: int, w: wp.vec3, v: wp.vec3i, cloth_v: wp.array(dtype=wp.vec3)):
    """The cloth's velocity [m/s] at the contact: at the point with weights w (exact), else its vertices' mean."""
    if exact != 0:
        return weighted(w, cloth_v[v[0]], cloth_v[v[1]], cloth_v[v[2]])
    return (cloth_v[v[0]] + cloth_v[v[1]] + cloth_v[v[2]]) / 3.0


@wp.func
def add_triangle_force(
    cloth_fluid_force: wp.array(dtype=wp.vec3),
    force_on_cloth: wp.array(dtype=wp.vec3),
    v: wp.vec3i,
    w: wp.vec3,
    f: wp.vec3,
):
    """Scatter the force f [N] on the cloth to triangle v's vertices by the weights w; add it to the step's total."""
    for k in range(3):
        wp.atomic_add(cloth_fluid_force, v[k], f * w[k])
    wp.atomic_add(force_on_cloth, 0, f)


@wp.kernel
def compute_cloth_contact_count(eps: float, fluid: FluidContact, cloth: ClothArrays, contacts: wp.array(dtype=int)):
    """Penalty contacts per cloth vertex this step (``contacts``); a scatter into shared vertices, so never split."""
    i = wp.tid()
    if i >= fluid.active_count[0]:
        return
    if fluid.cloth_distance[i] >= eps:
        return
    v = cloth.tri[side_triangle(fluid.cloth_side[i])]
    wp.atomic_add(contacts, v[0], 1)
    wp.atomic_add(contacts, v[1], 1)
    wp.atomic_add(contacts, v[2], 1)


@wp.kernel
def eval_fluid_cloth_forces(
    index_offset: int,
    exact: int,
    p: FluidParams,
    fluid: FluidContact,
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_mass: wp.array(dtype=float),
    fluid_density: wp.array(dtype=float),
    fluid_pressure: wp.array(dtype=float),
    cloth: ClothArrays,
    cloth_inv_mass: wp.array(dtype=float),
    cloth_contact_count: wp.array(dtype=int),
    walls: WallTables,
    fluid_acceleration: wp.array(dtype=wp.vec3),
):
    """Eq. 7-9 at the contact, written as the particle's acceleration [m/s^2] (the fluid forces add to it)."""
    i = wp.tid() + index_offset
    fluid_acceleration[i] = wp.vec3(0.0)
    if not in_cloth_contact(i, fluid.active_count, fluid.cloth_distance):
        return
    # the normal recomputed rather than stored (12 B per particle)
    v, w, n = contact_frame(exact, i, p.h, fluid, cloth)
    mass = fluid_particle_mass(p, fluid_mass, i)
    reduced_mass = contact_reduced_mass(exact, mass, w, v, cloth_inv_mass, cloth_contact_count)
    fluid_acceleration[i] = eval_wall_contact_acceleration(
        p,
        walls,
        fluid.cloth_distance[i],
        n,
        contact_point_velocity(exact, w, v, cloth.v) - fluid_v[i],
        reduced_mass,
        mass,
        fluid_density[i],
        fluid_pressure[i],
    )


@wp.kernel
def eval_cloth_reaction(
    eps: float,
    exact: int,
    p: FluidParams,
    fluid_mass: wp.array(dtype=float),
    fluid: FluidContact,
    fluid_acceleration: wp.array(dtype=wp.vec3),
    cloth: ClothArrays,
    cloth_fluid_force: wp.array(dtype=wp.vec3),
    near_count: wp.array(dtype=int),
    leak_count: wp.array(dtype=int),
    force_on_cloth: wp.array(dtype=wp.vec3),
):
    """Eq. 10-11 from the coupling accelerations, by the contact's weights, and the step's counters (contacts within
    eps, leaks, total force). Threads of different particles add into shared vertices and counters: never split."""
    i = wp.tid()
    if not in_cloth_contact(i, fluid.active_count, fluid.cloth_distance):
        return
    d = fluid.cloth_distance[i]
    f = fluid_acceleration[i] * (-fluid_particle_mass(p, fluid_mass, i))
    v = cloth.tri[side_triangle(fluid.cloth_side[i])]
    a, b, c = triangle_points(cloth.x, v)
    add_triangle_force(cloth_fluid_force, force_on_cloth, v, contact_point_weights(exact, a, b, c, fluid.x[i]), f)
    if d < eps:
        wp.atomic_add(near_count, 0, 1)
    if d < 0.0:
        wp.atomic_add(leak_count, 0, 1)


class ContactArrays:
    """Each state's ``FluidContact`` and ``ClothArrays`` from its ``StepContext``, built once: they hold the
    state's arrays (no copies), and a launch that gets the same struct each step replays its recorded commands."""

    def __init__(self, ctx):
        self._fluid, self._cloth = {}, {}
        for state in ctx.states:
            fluid = fill_struct(FluidContact, state, "fluid", cloth_distance=ctx.fluid_cloth_distance)
            cloth = fill_struct(ClothArrays, ctx.model, "cloth", x=state.cloth_x, v=state.cloth_v)
            self._fluid[id(state)], self._cloth[id(state)] = fluid, cloth

    def fluid(self, state) -> FluidContact:
        return self._fluid[id(state)]

    def cloth(self, state) -> ClothArrays:
        return self._cloth[id(state)]


class ContactCoupling(Stateless):
    """A coupling whose contact is this module's, at the closest point by its weights (``closest_point``, ``exact``)
    or at the triangle's plane, a third to each vertex: each state's contact arrays, eq. 7-11 (``eval_forces``) and
    the launch of the coupling's own distance kernel (``launch_distance``)."""

    closest_point = False

    def __init__(self, ctx):
        self.ctx = ctx
        self.contact_arrays = ContactArrays(ctx)

    def launch_distance(self, kernel, cloth_inputs: list, state_out):
        """The coupling's distance ``kernel`` over the cell-ordered fluid of ``state_out``: its inputs h and
        ``cloth_inputs``, its output the fluid's contact (``FluidContact``: each particle's distance and side code,
        from its position and the side it kept)."""
        ctx, m = self.ctx, self.ctx.model
        ctx.launcher.launch_rows(
            kernel,
            m.fluid_particle_capacity,
            inputs=[m.fluid_smoothing_length, *cloth_inputs],
            outputs=[self.contact_arrays.fluid(state_out)],
        )

    def eval_forces(self, state_in, state_out):
        """Eq. 7-9 on the fluid of ``state_out`` (into ``ctx.fluid_acceleration``) against the cloth of ``state_in``,
        then eq. 10-11 on the cloth and the step's counters (module notes)."""
        ctx, m = self.ctx, self.ctx.model
        exact = int(self.closest_point)
        fluid, cloth = self.contact_arrays.fluid(state_out), self.contact_arrays.cloth(state_in)
        ctx.cloth_contact_count.zero_()
        ctx.launcher.launch_whole(
            compute_cloth_contact_count,
            m.fluid_particle_capacity,
            inputs=[m.fluid_spacing, fluid, cloth],
            outputs=[ctx.cloth_contact_count],
        )
        ctx.launcher.launch_rows(
            eval_fluid_cloth_forces,
            m.fluid_particle_capacity,
            inputs=[
                exact,
                ctx.params,
                fluid,
                state_out.fluid_v,
                ctx.masses(state_out),
                ctx.fluid_density,
                ctx.fluid_pressure,
                cloth,
                ctx.cloth_inv_mass,
                ctx.cloth_contact_count,
                m.wall_tables,
            ],
            outputs=[ctx.fluid_acceleration],
        )
        ctx.zero_coupling_counters()
        ctx.launcher.launch_whole(
            eval_cloth_reaction,
            m.fluid_particle_capacity,
            inputs=[m.fluid_spacing, exact, ctx.params, ctx.masses(state_out), fluid, ctx.fluid_acceleration, cloth],
            outputs=[ctx.cloth_fluid_force, ctx.stat_near_count, ctx.stat_leak_count, ctx.stat_force_on_cloth],
        )
