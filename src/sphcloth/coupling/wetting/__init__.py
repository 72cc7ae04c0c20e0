"""Wet cloth: fluid soaks into the cloth, weighs it down, wicks along it, drains down it and drips out of it.

After the porous-flow idea of Lenaerts, Adams and Dutré ("Porous flow in particle-based fluid simulations",
SIGGRAPH 2008), at the cloth's resolution: each cloth vertex holds water W_k [kg] up to its capacity C_k = absorbency
x its dry mass (saturation S_k = W_k / C_k); fluid particles carry a mass of their own (``State.fluid_mass``).

1. Absorption. A particle in contact with the cloth (closer than the rest spacing, on its side) gives
   dm = rate dt m0 (1 - S_q) to the closest point q of its triangle (S_q and the rate interpolated there by the
   barycentric weights w_k), split among the triangle's vertices by w_k; where the particles touching a vertex ask
   for more than its room C_k - W_k, every share is scaled down alike (``compute_absorption_factor``), so no vertex
   takes more than its room. A particle left with less than ``REMOVE_FRACTION`` of the nominal mass m0 gives the
   rest too and is removed at the next cell sort (``grid.UniformGrid.build``, ``alive``). The water absorbed brings
   its momentum: an inelastic merge, v_k <- (M_k v_k + dm v_i) / (M_k + dm).
2. Mass. Each vertex's inverse mass is 1 / (dry mass + W_k) in every cloth phase and in the coupling (pins stay 0).
3. Wicking and drainage, on the triangle edges with the cotangent weights kappa_ij = (cot a + cot b) / 2 of the rest
   shape (negative ones clamped to 0), a finite-volume form of the diffusion equation dc/dt = D lap c for the water
   per area c = rho_cap S (rho_cap = absorbency x areal density [kg/m^2]) plus a downhill flux of speed ``drainage``:
   the flux from i to j is F_ij = rho_cap kappa_ij (D (S_i - S_j) + u [(h_i - h_j)^+ S_i - (h_j - h_i)^+ S_j])
   [kg/s], h the height against gravity. F_ji = -F_ij exactly (the same products in the other order), so water is
   conserved to round-off. Explicit in ``substeps`` sub-steps a step (the diffusion limit dt_sub sum_j D rho_cap
   kappa_ij / C_i <= 1/2, drainage included at twice the rest edge's height), and limited: a vertex whose outflows
   would take more than it holds sends a share W_i / (dt_sub outflow) of each (the limiter of flux-corrected
   transport), so no vertex goes below zero whatever the step. Drainage fills the lowest vertices past saturation.
4. Dripping. A vertex holding more than ``drip_threshold`` x C_k by at least ``DRIP_FRACTION`` m0 releases a particle
   of mass min(excess, m0) one spacing below it (along gravity), with the vertex's velocity, into the next free
   particle slot (emitters and drips share the inactive tail; the model keeps slots for the water the cloth can
   hold). Water with no slot to go to waits in the cloth.

Total water, sum of the particles' masses plus sum_k W_k, is conserved step by step to float32 round-off
(tests/test_wetting.py). A scene whose cloths all have ``absorbency = 0`` builds none of this: no array, no launch,
the frames of a waterproof run unchanged.

One module per step: ``absorption``, ``mass``, ``wicking`` (with drainage) and ``drips``; the static arrays they read
in ``model``; ``Wetting`` here holds the scratch arrays and runs the steps in that order.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ...core.structs import fill_struct
from ..contact import ContactArrays
from .absorption import REMOVE_FRACTION, Absorption, absorb
from .drips import drip
from .mass import apply_mass_order, compute_wet_inverse_mass
from .model import DRIP_FRACTION, WetCloth, WetModel, WetState, WickingEdges, build_wet_model
from .wicking import wick

__all__ = ["DRIP_FRACTION", "REMOVE_FRACTION", "WetModel", "Wetting", "build_wet_model"]

KERNEL_MODULES = tuple(f"{__name__}.{name}" for name in ("absorption", "mass", "wicking", "drips"))
"""The modules whose kernels the wet cloth launches (loaded on the Simulator's thread)."""


class Wetting:
    """The wet cloth's scratch arrays and launches from its ``StepContext`` whose model has a WetModel."""

    def __init__(self, ctx):
        self.ctx = ctx
        m, d = ctx.model, ctx.device
        self.wm: WetModel = m.wet
        nv, n = m.cloth_vertex_count, m.fluid_particle_capacity
        self.fluid_mass_share = wp.ones(n, dtype=float, device=d)
        """m / m0 of each row after the step's cell sort, for the density and force sums."""
        zeros = lambda count, dtype=float: wp.zeros(count, dtype=dtype, device=d)  # noqa: E731
        self.absorption = fill_struct(
            Absorption, absorb=zeros(n), demand=zeros(nv), factor=zeros(nv), gain=zeros(nv), momentum=zeros(nv, wp.vec3)
        )
        """The absorption's scratch (``absorption.Absorption``); its per-vertex factor serves the wicking too."""
        self.water_scratch = wp.zeros(nv, dtype=float, device=d)
        self.absorbed_count = wp.zeros(1, dtype=int, device=d)
        self.drip_count = wp.zeros(1, dtype=int, device=d)
        g = np.asarray(m.gravity, float)
        down = wp.vec3(*(g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, 0.0, -1.0])))
        self.inv_mass = wp.clone(m.cloth_inv_mass)
        """The cloth's inverse masses with the water it holds (the simulator's ``cloth_inv_mass``)."""
        self.wet = fill_struct(
            WetCloth,
            self.wm,
            "vertex",
            nominal_mass=m.fluid_particle_mass,
            spacing=m.fluid_spacing,
            down=down,
            particle_capacity=n,
            dry_mass=m.cloth_vertex_mass,
            pinned_inv_mass=m.cloth_inv_mass,
        )
        """The wet cloth as the kernels read it (``model.WetCloth``)."""
        self.edges = fill_struct(WickingEdges, self.wm, "edge")
        self.fluxes = {}
        """Each state's ``wicking.WickingFlux`` for each water buffer, built once."""
        contact = ContactArrays(ctx)
        self.states = {
            id(s): fill_struct(WetState, s, fluid=contact.fluid(s), cloth=contact.cloth(s)) for s in ctx.states
        }
        """Each state's ``model.WetState``."""

    def update_inverse_mass(self, s):
        self.ctx.launcher.launch_rows(
            compute_wet_inverse_mass,
            self.ctx.model.cloth_vertex_count,
            inputs=[self.wet, self.states[id(s)]],
            outputs=[self.inv_mass],
        )

    def order_masses(self, state_in, state_out):
        """After the cell sort: the masses of ``state_in`` in the cell order of ``state_out``."""
        ctx, m = self.ctx, self.ctx.model
        order = [ctx.fluid_grid.sorted_index, state_out.fluid_active_count]
        ctx.launcher.launch_rows(
            apply_mass_order,
            m.fluid_particle_capacity,
            inputs=[m.fluid_particle_mass, *order, state_in.fluid_mass],
            outputs=[state_out.fluid_mass, self.fluid_mass_share],
        )

    def solve(self, state_in, state_out):
        """The step's absorption, wicking, drainage and drips on ``state_out`` (its cloth water starts from
        ``state_in``'s), then the cloth's inverse masses with the water it holds."""
        wp.copy(state_out.cloth_water, state_in.cloth_water)
        state = self.states[id(state_out)]
        absorb(self, state)
        wick(self, state_out)
        drip(self, state)
        self.update_inverse_mass(state_out)

    # -- checkpoint (``contracts.Checkpointed``) --
    def state_arrays(self) -> dict:
        """The counters of particles soaked up and dripped so far (the water itself is in the states)."""
        return {"absorbed": self.absorbed_count, "dripped": self.drip_count}

    def state_values(self) -> dict:
        return {}

    def load_state(self, values: dict):
        """The inverse masses follow from the water each vertex holds in the restored state."""
        self.update_inverse_mass(self.ctx.states[0])
