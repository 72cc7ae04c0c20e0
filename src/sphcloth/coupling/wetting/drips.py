"""Dripping (``coupling.wetting``, step 4): a vertex holding more than its threshold by at least ``DRIP_FRACTION`` m0
releases a particle of mass min(excess, m0) one spacing below it (along gravity), with the vertex's velocity, into the
next free particle slot; water with no slot to go to waits in the cloth."""

import warp as wp

from ...core.surface import NO_SIDE
from .model import DRIP_FRACTION, WetCloth, WetState


@wp.kernel
def apply_drips(wet: WetCloth, state: WetState, drip_count: wp.array(dtype=int)):
    """A particle of the water a vertex holds above its threshold, released one spacing below it into the state's next
    free particle slot (a scatter into the slot counter: never split)."""
    k = wp.tid()
    if wet.drip[k] <= 0.0:
        return
    excess = state.cloth_water[k] - wet.drip[k]
    if excess < DRIP_FRACTION * wet.nominal_mass:
        return
    active_count = state.fluid.active_count
    slot = wp.atomic_add(active_count, 0, 1)
    if slot >= wet.particle_capacity:
        wp.atomic_sub(active_count, 0, 1)
        return
    mass = wp.min(excess, wet.nominal_mass)
    state.cloth_water[k] = state.cloth_water[k] - mass
    state.fluid.x[slot] = state.cloth.x[k] + wet.down * wet.spacing
    state.fluid_v[slot] = state.cloth.v[k]
    state.fluid_mass[slot] = mass
    state.fluid.cloth_side[slot] = NO_SIDE
    wp.atomic_add(drip_count, 0, 1)


def drip(wetting, state: WetState):
    """The step's drips from the cloth of ``state`` (a state's ``WetState``) into its free particle slots, counted in
    ``wetting.drip_count`` (``coupling.wetting.Wetting``)."""
    launch = wetting.ctx.launcher.launch_whole
    launch(apply_drips, wetting.ctx.model.cloth_vertex_count, inputs=[wetting.wet], outputs=[state, wetting.drip_count])
