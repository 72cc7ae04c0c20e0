"""Absorption (``coupling.wetting``, step 1): a particle in contact with the cloth gives dm = rate dt m0 (1 - S_q) to
the closest point q of its triangle, split among the triangle's vertices by the barycentric weights w_k, scaled down
alike where a vertex is asked for more than its room; the water brings its momentum (an inelastic merge). A particle
left with less than ``REMOVE_FRACTION`` of m0 gives the rest too and is removed at the next cell sort."""

import warp as wp

from ...core.surface import (
    FAR,
    closest_point_weights,
    side_in_contact,
    side_triangle,
    triangle_points,
)
from ...parallel import LIGHT_SPLIT_ROWS, row_kernel
from .model import WetCloth, WetState, saturation

REMOVE_FRACTION = 0.05
"""A particle with less than this share of the nominal mass left gives the rest to the cloth and is removed."""


@wp.struct
class Absorption:
    """The step's absorption as its kernels hand it on: each particle's wish dm [kg], and per vertex the water asked of
    it [kg], the share of the ask it grants, and the water [kg] and momentum [kg m/s] it gains."""

    absorb: wp.array(dtype=float)
    demand: wp.array(dtype=float)
    factor: wp.array(dtype=float)
    gain: wp.array(dtype=float)
    momentum: wp.array(dtype=wp.vec3)


@wp.func
def contact_weights(wet: WetCloth, state: WetState, i: int):
    """The vertices of the particle's triangle and the closest point's weights on it where it touches the cloth
    (0 <= d < spacing, on its side), else zero weights."""
    d = state.fluid.cloth_distance[i]
    code = state.fluid.cloth_side[i]
    if d >= wet.spacing or d < 0.0 or d >= FAR or code < 0 or side_in_contact(code) == 0:
        return wp.vec3i(0), wp.vec3(0.0)
    v = state.cloth.tri[side_triangle(code)]
    a, b, c = triangle_points(state.cloth.x, v)
    return v, closest_point_weights(a, b, c, state.fluid.x[i])


@wp.kernel
def compute_absorption_demand(dt: float, wet: WetCloth, state: WetState, absorption: Absorption):
    """Each touching particle's wish dm [kg] for the step (``absorption.absorb``), and its shares w_k dm summed per
    vertex (``absorption.demand``, a scatter)."""
    i = wp.tid()
    absorption.absorb[i] = 0.0
    if i >= state.fluid.active_count[0]:
        return
    v, w = contact_weights(wet, state, i)
    if w[0] + w[1] + w[2] <= 0.0:
        return
    s_q = float(0.0)
    r_q = float(0.0)
    for k in range(3):
        s_q += w[k] * saturation(state.cloth_water[v[k]], wet.capacity[v[k]])
        r_q += w[k] * wet.rate[v[k]]
    dm = wp.min(state.fluid_mass[i], r_q * dt * wet.nominal_mass * wp.max(1.0 - s_q, 0.0))
    if dm <= 0.0:
        return
    absorption.absorb[i] = dm
    for k in range(3):
        wp.atomic_add(absorption.demand, v[k], w[k] * dm)


@wp.kernel
def compute_absorption_factor(index_offset: int, wet: WetCloth, state: WetState, absorption: Absorption):
    """The share of the asked water each vertex takes (``absorption.factor``): all of it while there is room, else its
    room / the ask."""
    k = wp.tid() + index_offset
    demand = absorption.demand[k]
    room = wp.max(wet.capacity[k] - state.cloth_water[k], 0.0)
    f = float(1.0)
    if demand > room:
        f = room / demand
    absorption.factor[k] = f


@wp.kernel
def apply_absorption(wet: WetCloth, state: WetState, absorption: Absorption, absorbed_count: wp.array(dtype=int)):
    """Move the granted water from each particle (``state.fluid_mass``) to its triangle's vertices
    (``state.cloth_water``, ``absorption.gain``), with its momentum (``absorption.momentum``); a particle left nearly
    empty gives all it has (a scatter: never split)."""
    i = wp.tid()
    if i >= state.fluid.active_count[0]:
        return
    dm = absorption.absorb[i]
    if dm <= 0.0:
        return
    v, w = contact_weights(wet, state, i)
    give = wp.vec3(0.0)
    for k in range(3):
        give[k] = w[k] * dm * absorption.factor[v[k]]
    mass = state.fluid_mass[i]
    left = mass - (give[0] + give[1] + give[2])
    if left < REMOVE_FRACTION * wet.nominal_mass:
        # the rest too, by the weights, so that what the particle loses is exactly what the vertices gain
        give = w * mass
        give[2] = mass - give[0] - give[1]
        left = 0.0
        wp.atomic_add(absorbed_count, 0, 1)
    state.fluid_mass[i] = left
    vel = state.fluid_v[i]
    for k in range(3):
        wp.atomic_add(state.cloth_water, v[k], give[k])
        wp.atomic_add(absorption.gain, v[k], give[k])
        wp.atomic_add(absorption.momentum, v[k], give[k] * vel)


@wp.kernel
def apply_absorbed_momentum(index_offset: int, wet: WetCloth, absorption: Absorption, state: WetState):
    """v_k <- (M v_k + sum dm v_i) / (M + sum dm) into ``state.cloth.v``, M the vertex's mass before the step's water
    (pins stay put)."""
    k = wp.tid() + index_offset
    gain = absorption.gain[k]
    if gain <= 0.0 or wet.pinned_inv_mass[k] == 0.0:
        return
    total = wet.dry_mass[k] + state.cloth_water[k]
    state.cloth.v[k] = ((total - gain) * state.cloth.v[k] + absorption.momentum[k]) / total


row_kernel(compute_absorption_factor, min_split_rows=LIGHT_SPLIT_ROWS)
row_kernel(apply_absorbed_momentum, min_split_rows=LIGHT_SPLIT_ROWS)


def absorb(wetting, state: WetState):
    """The step's absorption on ``state`` (a state's ``WetState``), with the scratch arrays of ``wetting``
    (``coupling.wetting.Wetting``)."""
    ctx, m, wet, a = wetting.ctx, wetting.ctx.model, wetting.wet, wetting.absorption
    for array in (a.demand, a.gain, a.momentum):
        array.zero_()
    lr, lw = ctx.launcher.launch_rows, ctx.launcher.launch_whole
    n, nv = m.fluid_particle_capacity, m.cloth_vertex_count
    lw(compute_absorption_demand, n, inputs=[ctx.dt, wet, state], outputs=[a])
    lr(compute_absorption_factor, nv, inputs=[wet, state], outputs=[a])
    lw(apply_absorption, n, inputs=[wet], outputs=[state, a, wetting.absorbed_count])
    lr(apply_absorbed_momentum, nv, inputs=[wet, a], outputs=[state])
