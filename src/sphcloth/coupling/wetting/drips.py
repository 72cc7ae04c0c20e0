"""Dripping (``coupling.wetting``, step 4): a vertex holding more than its threshold by at least ``DRIP_FRACTION`` m0
releases a particle of mass min(excess, m0) one spacing below it (along gravity), with the vertex's velocity, into the
next free particle slot; water with no slot to go to waits in the cloth."""

import warp as wp

from ...core.surface import NO_SIDE, ClothArrays

DRIP_FRACTION = 0.5
"""A vertex drips once its water above the threshold makes at least this share of a nominal particle: drips are
half a particle to a whole one (a cloth whose vertices hold less than that above the threshold drips only where
drainage gathers water past saturation)."""


@wp.kernel
def apply_drips(
    nominal_mass: float,
    spacing: float,
    down: wp.vec3,
    capacity: int,
    vertex_drip: wp.array(dtype=float),
    cloth: ClothArrays,
    cloth_water: wp.array(dtype=float),
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_mass: wp.array(dtype=float),
    fluid_cloth_side: wp.array(dtype=int),
    drip_count: wp.array(dtype=int),
):
    """A particle of the water a vertex holds above its threshold, released one spacing below it (a scatter into the
    slot counter: never split)."""
    k = wp.tid()
    if vertex_drip[k] <= 0.0:
        return
    excess = cloth_water[k] - vertex_drip[k]
    if excess < DRIP_FRACTION * nominal_mass:
        return
    slot = wp.atomic_add(active_count, 0, 1)
    if slot >= capacity:
        wp.atomic_sub(active_count, 0, 1)
        return
    mass = wp.min(excess, nominal_mass)
    cloth_water[k] = cloth_water[k] - mass
    fluid_x[slot] = cloth.x[k] + down * spacing
    fluid_v[slot] = cloth.v[k]
    fluid_mass[slot] = mass
    fluid_cloth_side[slot] = NO_SIDE
    wp.atomic_add(drip_count, 0, 1)


def drip(wet, state_out, cloth: ClothArrays):
    """The step's drips from ``state_out``'s cloth (``cloth`` its contact arrays) into its free particle slots, counted
    in ``wet.drip_count`` (``coupling.wetting.Wetting``)."""
    m, s = wet.ctx.model, state_out
    fluid = [s.fluid_active_count, s.fluid_x, s.fluid_v, s.fluid_mass, s.fluid_cloth_side]
    wet.ctx.launcher.launch_whole(
        apply_drips,
        m.cloth_vertex_count,
        inputs=[m.fluid_particle_mass, m.fluid_spacing, wet.down, m.fluid_particle_capacity, wet.wm.vertex_drip, cloth],
        outputs=[s.cloth_water, *fluid, wet.drip_count],
    )
