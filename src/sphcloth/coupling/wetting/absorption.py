"""Absorption (``coupling.wetting``, step 1): a particle in contact with the cloth gives dm = rate dt m0 (1 - S_q) to
the closest point q of its triangle, split among the triangle's vertices by the barycentric weights w_k, scaled down
alike where a vertex is asked for more than its room; the water brings its momentum (an inelastic merge). A particle
left with less than ``REMOVE_FRACTION`` of m0 gives the rest too and is removed at the next cell sort."""

import warp as wp

from ...core.surface import (
    FAR,
    ClothArrays,
    FluidContact,
    closest_point_weights,
    side_in_contact,
    side_triangle,
    triangle_points,
)
from ...parallel import LIGHT_SPLIT_ROWS, row_kernel
from .model import WetVertices, saturation

REMOVE_FRACTION = 0.05
"""A particle with less than this share of the nominal mass left gives the rest to the cloth and is removed."""


@wp.func
def contact_weights(i: int, spacing: float, fluid: FluidContact, cloth: ClothArrays):
    """The vertices of the particle's triangle and the closest point's weights on it where it touches the cloth
    (0 <= d < spacing, on its side), else zero weights."""
    d = fluid.cloth_distance[i]
    code = fluid.cloth_side[i]
    if d >= spacing or d < 0.0 or d >= FAR or code < 0 or side_in_contact(code) == 0:
        return wp.vec3i(0), wp.vec3(0.0)
    v = cloth.tri[side_triangle(code)]
    a, b, c = triangle_points(cloth.x, v)
    return v, closest_point_weights(a, b, c, fluid.x[i])


@wp.kernel
def compute_absorption_demand(
    dt: float,
    nominal_mass: float,
    spacing: float,
    fluid: FluidContact,
    cloth: ClothArrays,
    vertices: WetVertices,
    fluid_mass: wp.array(dtype=float),
    cloth_water: wp.array(dtype=float),
    fluid_absorb: wp.array(dtype=float),
    vertex_demand: wp.array(dtype=float),
):
    """Each touching particle's wish dm [kg] for the step, and its shares w_k dm summed per vertex (a scatter)."""
    i = wp.tid()
    fluid_absorb[i] = 0.0
    if i >= fluid.active_count[0]:
        return
    v, w = contact_weights(i, spacing, fluid, cloth)
    if w[0] + w[1] + w[2] <= 0.0:
        return
    s_q = float(0.0)
    r_q = float(0.0)
    for k in range(3):
        s_q += w[k] * saturation(cloth_water[v[k]], vertices.capacity[v[k]])
        r_q += w[k] * vertices.rate[v[k]]
    dm = wp.min(fluid_mass[i], r_q * dt * nominal_mass * wp.max(1.0 - s_q, 0.0))
    if dm <= 0.0:
        return
    fluid_absorb[i] = dm
    for k in range(3):
        wp.atomic_add(vertex_demand, v[k], w[k] * dm)


@wp.kernel
def compute_absorption_factor(
    index_offset: int,
    vertices: WetVertices,
    cloth_water: wp.array(dtype=float),
    vertex_demand: wp.array(dtype=float),
    vertex_factor: wp.array(dtype=float),
):
    """The share of the asked water each vertex takes: all of it while there is room, else its room / the ask."""
    k = wp.tid() + index_offset
    demand = vertex_demand[k]
    room = wp.max(vertices.capacity[k] - cloth_water[k], 0.0)
    f = float(1.0)
    if demand > room:
        f = room / demand
    vertex_factor[k] = f


@wp.kernel
def apply_absorption(
    nominal_mass: float,
    spacing: float,
    fluid: FluidContact,
    cloth: ClothArrays,
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_absorb: wp.array(dtype=float),
    vertex_factor: wp.array(dtype=float),
    fluid_mass: wp.array(dtype=float),
    cloth_water: wp.array(dtype=float),
    vertex_gain: wp.array(dtype=float),
    vertex_momentum: wp.array(dtype=wp.vec3),
    absorbed_count: wp.array(dtype=int),
):
    """Move the granted water from each particle to its triangle's vertices, with its momentum; a particle left
    nearly empty gives all it has (a scatter: never split)."""
    i = wp.tid()
    if i >= fluid.active_count[0]:
        return
    dm = fluid_absorb[i]
    if dm <= 0.0:
        return
    v, w = contact_weights(i, spacing, fluid, cloth)
    give = wp.vec3(0.0)
    for k in range(3):
        give[k] = w[k] * dm * vertex_factor[v[k]]
    mass = fluid_mass[i]
    left = mass - (give[0] + give[1] + give[2])
    if left < REMOVE_FRACTION * nominal_mass:
        # the rest too, by the weights, so that what the particle loses is exactly what the vertices gain
        give = w * mass
        give[2] = mass - give[0] - give[1]
        left = 0.0
        wp.atomic_add(absorbed_count, 0, 1)
    fluid_mass[i] = left
    vel = fluid_v[i]
    for k in range(3):
        wp.atomic_add(cloth_water, v[k], give[k])
        wp.atomic_add(vertex_gain, v[k], give[k])
        wp.atomic_add(vertex_momentum, v[k], give[k] * vel)


@wp.kernel
def apply_absorbed_momentum(
    index_offset: int,
    vertices: WetVertices,
    cloth_water: wp.array(dtype=float),
    vertex_gain: wp.array(dtype=float),
    vertex_momentum: wp.array(dtype=wp.vec3),
    cloth_v: wp.array(dtype=wp.vec3),
):
    """v_k <- (M v_k + sum dm v_i) / (M + sum dm), M the vertex's mass before the step's water (pins stay put)."""
    k = wp.tid() + index_offset
    gain = vertex_gain[k]
    if gain <= 0.0 or vertices.pinned_inv_mass[k] == 0.0:
        return
    total = vertices.dry_mass[k] + cloth_water[k]
    cloth_v[k] = ((total - gain) * cloth_v[k] + vertex_momentum[k]) / total


row_kernel(compute_absorption_factor, min_split_rows=LIGHT_SPLIT_ROWS)
row_kernel(apply_absorbed_momentum, min_split_rows=LIGHT_SPLIT_ROWS)


def absorb(wet, state_out, fluid: FluidContact, cloth: ClothArrays):
    """The step's absorption on ``state_out`` (``fluid`` and ``cloth`` its contact arrays), with the scratch arrays
    of ``wet`` (``coupling.wetting.Wetting``)."""
    ctx, m = wet.ctx, wet.ctx.model
    lr, lw = ctx.launcher.launch_rows, ctx.launcher.launch_whole
    for a in (wet.vertex_demand, wet.vertex_gain, wet.vertex_momentum):
        a.zero_()
    n, nv = m.fluid_particle_capacity, m.cloth_vertex_count
    nominal = [m.fluid_particle_mass, m.fluid_spacing, fluid, cloth]
    lw(
        compute_absorption_demand,
        n,
        inputs=[ctx.dt, *nominal, wet.vertices, state_out.fluid_mass, state_out.cloth_water],
        outputs=[wet.fluid_absorb, wet.vertex_demand],
    )
    lr(
        compute_absorption_factor,
        nv,
        inputs=[wet.vertices, state_out.cloth_water, wet.vertex_demand],
        outputs=[wet.vertex_factor],
    )
    lw(
        apply_absorption,
        n,
        inputs=[*nominal, state_out.fluid_v, wet.fluid_absorb, wet.vertex_factor],
        outputs=[state_out.fluid_mass, state_out.cloth_water, wet.vertex_gain, wet.vertex_momentum, wet.absorbed_count],
    )
    lr(
        apply_absorbed_momentum,
        nv,
        inputs=[wet.vertices, state_out.cloth_water, wet.vertex_gain, wet.vertex_momentum],
        outputs=[state_out.cloth_v],
    )
