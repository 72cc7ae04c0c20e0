"""Mass (``coupling.wetting``, step 2): each cloth vertex weighs its dry mass plus the water it holds, in every cloth
phase and in the coupling; the fluid's particles carry masses of their own, which follow them into cell order."""

import warp as wp

from ...parallel import LIGHT_SPLIT_ROWS, row_kernel
from .model import WetCloth, WetState


@wp.kernel
def compute_wet_inverse_mass(index_offset: int, wet: WetCloth, state: WetState, cloth_inv_mass: wp.array(dtype=float)):
    """1 / (dry mass + water) [1/kg]; a dry vertex keeps the model's value (so a cloth that stays dry steps as a
    waterproof one does, bit for bit), a pinned one 0."""
    k = wp.tid() + index_offset
    inv = wet.pinned_inv_mass[k]
    water = state.cloth_water[k]
    if inv > 0.0 and water > 0.0:
        inv = 1.0 / (wet.dry_mass[k] + water)
    cloth_inv_mass[k] = inv


@wp.kernel
def apply_mass_order(
    index_offset: int,
    nominal_mass: float,
    sorted_index: wp.array(dtype=int),
    active_count: wp.array(dtype=int),
    fluid_mass: wp.array(dtype=float),
    fluid_mass_out: wp.array(dtype=float),
    fluid_mass_share: wp.array(dtype=float),
):
    """The particles' masses in cell order, every free slot a nominal particle for the emitters, and each one's share
    m / m0 for the neighbour sums (one division a particle, not one a neighbour; exactly 1.0 for a whole one)."""
    i = wp.tid() + index_offset
    mass = nominal_mass
    if i < active_count[0]:
        mass = fluid_mass[sorted_index[i]]
    fluid_mass_out[i] = mass
    fluid_mass_share[i] = mass / nominal_mass


row_kernel(compute_wet_inverse_mass, min_split_rows=LIGHT_SPLIT_ROWS)
row_kernel(apply_mass_order, min_split_rows=LIGHT_SPLIT_ROWS)
