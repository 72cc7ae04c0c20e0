"""The narrow context a component of the step is built from: the model, the launcher, the shared fields, the clock.

``Simulator`` makes one ``StepContext`` and hands it to every component (fluid solver, coupling, cloth contact,
colliders, wetting) instead of itself, so what a component may use is this class and nothing else. The shared fields
are the per-step buffers that several phases read and write (declared below with their units); components ask one
another only through the peers' contracts (``contracts.FluidSolver``, ``contracts.Coupling``), never by name.
"""

from __future__ import annotations

import warp as wp

ROW_QUANTUM = 4096
"""On CPU the neighbour passes launch over the active rows rounded up to this (``StepContext.fluid_rows``): few
distinct sizes, so few recorded launches."""


class StepContext:
    """What the components of one Simulator share. Built once; the Simulator advances ``dt`` and ``time``.

    Args:
        model: the finalized Model.
        launcher: the ``parallel.StepLauncher`` every launch goes through.
        params: the fluid's parameters (``core.fluid_params.FluidParams``), passed to kernels by value.
        fluid_grid: the fluid's uniform grid (``grid.UniformGrid``), rebuilt by the grid phase each step.
        states: the Simulator's two States (components that keep a structure per state, such as a BVH over its
            cloth positions, build one for each).
    """

    def __init__(self, model, launcher, params, fluid_grid, states, active_host=None):
        d = model.device
        n, nv = model.fluid_particle_capacity, model.cloth_vertex_count
        self.model = model
        self.device = d
        self.launcher = launcher
        self.params = params
        self.fluid_grid = fluid_grid
        self.states = tuple(states)
        self.dt: float = model.dt
        """The time step [s] the next step takes: model.dt, or what an adaptive solver's stable_dt gave."""
        self.time: float = 0.0
        """Simulated time [s] at the start of the next step (an adaptive solver's clock)."""
        # -- the shared fields --
        self.fluid_density = wp.zeros(n, dtype=float, device=d)
        """Density [kg/m^3] per fluid row (cell order), shape (capacity,), float32."""
        self.fluid_pressure = wp.zeros(n, dtype=float, device=d)
        """Pressure [Pa] per fluid row, shape (capacity,), float32."""
        self.fluid_acceleration = wp.zeros(n, dtype=wp.vec3, device=d)
        """Acceleration [m/s^2] per fluid row: the coupling's, then the fluid's forces added, shape (capacity,)."""
        self.fluid_cloth_distance = wp.full(n, 1.0e9, dtype=float, device=d)
        """Distance [m] of each fluid row to the nearest cloth (the coupling's measure), shape (capacity,)."""
        self.cloth_fluid_force = wp.zeros(nv, dtype=wp.vec3, device=d)
        """The fluid's force [N] on each cloth vertex (eq. 10-11), shape (vertex_count,), vec3."""
        self.cloth_contact_count = wp.zeros(nv, dtype=int, device=d)
        """Fluid particles in contact with each cloth vertex's triangles this step, shape (vertex_count,), int32."""
        # -- the step's counters (zeroed by the coupling each step or by a caller between frames) --
        self.stat_near_count = wp.zeros(1, dtype=int, device=d)
        """Particles within the coupling's reach of the cloth in the last step."""
        self.stat_leak_count = wp.zeros(1, dtype=int, device=d)
        """Particles found on the other side of the cloth than they were kept on, since zeroed."""
        self.stat_crossing_count = wp.zeros(1, dtype=int, device=d)
        """Particles stopped at the cloth by a continuous test since zeroed."""
        self.stat_force_on_cloth = wp.zeros(1, dtype=wp.vec3, device=d)
        """The fluid's total force [N] on the cloth in the last step."""
        self._active_host = active_host
        self._no_masses = wp.zeros(1, dtype=float, device=d)
        # -- peers, set by the Simulator once built; asked through their contracts --
        self.fluid_solver = None
        """The pressure solver (``contracts.FluidSolver``)."""
        self.coupling = None
        """The particle-cloth coupling (``contracts.Coupling``), None without cloth."""
        self.wetting = None
        """Wet cloth (``contracts.WettingPhases``), None where no cloth absorbs."""

    @property
    def cloth_inv_mass(self) -> wp.array:
        """Each cloth vertex's inverse mass [1/kg] in the step's phases: the model's, or with the water held."""
        return self.wetting.inv_mass if self.wetting is not None else self.model.cloth_inv_mass

    def fluid_rows(self) -> int:
        """Rows the neighbour passes launch over, kernels that write nothing past the active count: all of them on
        CUDA (a captured graph has fixed sizes); on CPU the active ones rounded up to ``ROW_QUANTUM``, so that an
        inactive tail (emitter and drip slots) does not leave a thread its share of empty rows."""
        n = self.model.fluid_particle_capacity
        if self._active_host is None:
            return n
        return min(n, -(-int(self._active_host[0]) // ROW_QUANTUM) * ROW_QUANTUM)

    def mass_shares(self) -> wp.array:
        """m / m0 of each row after the cell sort where particles have masses of their own, else a placeholder."""
        return self.wetting.fluid_mass_share if self.wetting is not None else self._no_masses

    def masses(self, state) -> wp.array:
        """The particles' own masses where they have them (wet cloth), else a placeholder the kernels never read."""
        return state.fluid_mass if state.fluid_mass is not None else self._no_masses

    def zero_coupling_counters(self):
        """Before a coupling's reaction scatter: the cloth's fluid force and the step's contact counters."""
        self.cloth_fluid_force.zero_()
        self.stat_near_count.zero_()
        self.stat_force_on_cloth.zero_()
