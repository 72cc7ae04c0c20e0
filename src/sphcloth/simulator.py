"""The coupled step of Harada 2007: fluid grid, cloth grid, closest triangle, density, forces, cloth, integration.

``Simulator.step()`` advances one time step ``model.dt``: each line below is one physical phase and each phase a thin
launcher of one or two kernels. The two States are double-buffered: the fluid grid phase writes the cell-ordered fluid
into the other state and the cloth Verlet step writes the new cloth positions there, then the states swap. Everything
is preallocated here; a step allocates nothing, copies nothing to the host and is capturable as a CUDA graph.
"""

from __future__ import annotations

import importlib

import numpy as np
import warp as wp

from . import registry
from .cloth.bending import compute_cloth_bending_vector, eval_cloth_bending_force, solve_cloth_bending
from .cloth.mass_spring import integrate_cloth
from .cloth.solver import ClothSolver
from .cloth.xpbd import (
    apply_cloth_displacement,
    compute_cloth_displacement,
    solve_cloth_distance,
    solve_cloth_strain_limit,
    solve_cloth_tethers,
)
from .collision.cloth import ClothCollision, needs_cloth_collision
from .collision.colliders import Colliders, compute_collider_density, solve_cloth_colliders, solve_fluid_colliders
from .core.fluid_params import FluidParams
from .coupling.contact import eval_fluid_cloth_forces
from .coupling.exact import compute_closest_cloth_point, compute_fluid_cloth_crossing
from .coupling.harada2007 import compute_closest_triangle, compute_cloth_centroids
from .coupling.wetting import (
    Wetting,
    apply_absorbed_momentum,
    apply_mass_order,
    apply_wicking,
    compute_absorption_factor,
    compute_wet_inverse_mass,
    compute_wicking_limit,
)
from .fluid.emitter import apply_emitter, apply_emitter_count, apply_step_count
from .fluid.wcsph import (
    apply_cell_order,
    compute_fluid_density,
    eval_fluid_forces,
    integrate_fluid,
)
from .grid import UniformGrid
from .model import Model, State
from .parallel import LIGHT_SPLIT_ROWS, StepLauncher, row_kernel

for _kernel in (
    compute_fluid_density,
    eval_fluid_forces,
    compute_collider_density,
    solve_fluid_colliders,
    # eq. 5's work is in the few layers of fluid within a voxel of the cloth: the launcher's balance cuts its rows there
    compute_closest_triangle,
    compute_closest_cloth_point,
    compute_fluid_cloth_crossing,
    eval_fluid_cloth_forces,
    integrate_cloth,
    eval_cloth_bending_force,
    solve_cloth_tethers,
    solve_cloth_colliders,
    compute_wicking_limit,
    apply_wicking,
):
    row_kernel(_kernel)
# a cloth colour holds a few hundred to a few thousand constraints: split only when large
for _kernel in (solve_cloth_distance, solve_cloth_bending, solve_cloth_strain_limit, compute_cloth_bending_vector):
    row_kernel(_kernel, min_split_rows=LIGHT_SPLIT_ROWS)
# a few nanoseconds a row: below LIGHT_SPLIT_ROWS a range costs less than handing it to a thread (parallel notes)
for _kernel in (
    integrate_fluid,
    apply_cell_order,
    compute_cloth_centroids,
    compute_cloth_displacement,
    apply_cloth_displacement,
    apply_mass_order,
    compute_absorption_factor,
    apply_absorbed_momentum,
    compute_wet_inverse_mass,
):
    row_kernel(_kernel, min_split_rows=LIGHT_SPLIT_ROWS)

KERNEL_MODULES = (
    "sphcloth.grid",
    "sphcloth.fluid.wcsph",
    "sphcloth.fluid.emitter",
    "sphcloth.cloth.mass_spring",
    "sphcloth.cloth.bending",
    "sphcloth.cloth.xpbd",
    "sphcloth.collision.cloth",
    "sphcloth.collision.colliders",
    "sphcloth.coupling.wetting",
)
"""The modules whose kernels every step may launch; the fluid solver and the coupling name their own
(``kernel_modules`` of their contracts)."""

PHASES = (
    "fluid_grid",
    "cloth_grid",
    "distance",
    "density",
    "divergence",
    "coupling",
    "forces",
    "cloth",
    "cloth_constraints",
    "self_collision",
    "integrate",
    "crossings",
    "colliders",
    "wetting",
)
ROW_QUANTUM = 4096
"""On CPU the neighbour passes launch over the active rows rounded up to this (``Simulator.fluid_rows``): few distinct
sizes, so few recorded launches."""


class Simulator:
    """Owns two States, the scratch arrays and the grids of one Model.

    Args:
        model: the finalized Model.
        threads: CPU worker threads for row kernels (default: the cores available; ignored on CUDA).
        cell_table_limit: most entries of the fluid grid's dense cell table per particle (default 32; see ``grid``).
    """

    def __init__(self, model: Model, *, threads: int | None = None, cell_table_limit: int | None = None):
        self.model = model
        self.device = model.device
        d = self.device
        n = model.fluid_particle_capacity
        nv = model.cloth_vertex_count
        nt = model.cloth_tri_count
        # load (compile if needed) every kernel module here, on this thread: a first launch inside the launcher's
        # worker threads would load modules there, twice at once, and deadlock against imports (dlopen) running in
        # recorder threads (seen: a resumed run hung with a worker in Module.load while USD and VTK imported)
        coupling_class = registry.get("coupling", model.coupling)
        fluid_solver_class = registry.get("fluid_solver", model.fluid_pressure_solver)
        methods = (*coupling_class.kernel_modules, *fluid_solver_class.kernel_modules)
        for name in dict.fromkeys((*KERNEL_MODULES, *methods)):
            wp.load_module(importlib.import_module(name), device=d)
        self.launcher = StepLauncher(d, threads)
        self.params = self._fluid_params()
        active = wp.array([model.fluid_initial_count], dtype=int, device=d)
        step_index = wp.zeros(1, dtype=int, device=d)
        self.state_0 = self._new_state(active, step_index, initial=True)
        self.state_1 = self._new_state(active, step_index, initial=False)
        limit = None if cell_table_limit is None else int(cell_table_limit) * n
        self.fluid_grid = UniformGrid(
            model.domain_lower, model.domain_upper, model.fluid_smoothing_length, n, d, dense_limit=limit
        )
        self.fluid_density = wp.zeros(n, dtype=float, device=d)
        self.fluid_pressure = wp.zeros(n, dtype=float, device=d)
        self.fluid_acceleration = wp.zeros(n, dtype=wp.vec3, device=d)
        self.fluid_cloth_distance = wp.full(n, 1.0e9, dtype=float, device=d)
        self.cloth_fluid_force = wp.zeros(nv, dtype=wp.vec3, device=d)
        self.cloth_no_force = wp.zeros(nv, dtype=wp.vec3, device=d)
        self.cloth_solver = ClothSolver(model.cloth_solver, self.launcher, d)
        self.cloth_contact_count = wp.zeros(nv, dtype=int, device=d)
        self.emitter_emitted = [wp.zeros(1, dtype=int, device=d) for _ in model.emitters]
        self.stat_near_count = wp.zeros(1, dtype=int, device=d)
        self.stat_leak_count = wp.zeros(1, dtype=int, device=d)
        self.stat_crossing_count = wp.zeros(1, dtype=int, device=d)
        """Particles stopped at the cloth by the continuous contact (exact coupling) since the counter was zeroed."""
        self.stat_force_on_cloth = wp.zeros(1, dtype=wp.vec3, device=d)
        self.step_count = 0
        self.phase_hook = None
        self.coupling = coupling_class(self) if nt > 0 else None
        """The particle-cloth coupling method (``coupling.harada2007`` or ``coupling.exact``), None without cloth."""
        self.cloth_collision = ClothCollision(self) if nt > 0 and needs_cloth_collision(model) else None
        """Cloth self- and cloth-cloth collision (``collision.cloth``), None where no cloth pair can meet."""
        self.colliders = Colliders(self) if model.collider_count > 0 else None
        """The colliders' fluid boundary and cloth contact (``collision.colliders``), None without colliders."""
        self.wetting = Wetting(self) if model.wet is not None else None
        """Wet cloth: absorption, wicking, drainage and drips (``coupling.wetting``); None if no cloth absorbs."""
        self.cloth_inv_mass = self.wetting.inv_mass if self.wetting is not None else model.cloth_inv_mass
        """Each cloth vertex's inverse mass [1/kg] in the step's phases: the model's, or with the water held."""
        self._no_masses = wp.zeros(1, dtype=float, device=d)
        self._active_host = None if wp.get_device(d).is_cuda else active.numpy()  # a view of the count on CPU
        self.dt = model.dt
        """The time step [s] the next step takes: model.dt, or for an adaptive solver what ``set_dt`` gave."""
        self._time = 0.0
        self._previous_time = -1.0
        self.fluid_solver = fluid_solver_class(self)
        """The pressure solver (``fluid.wcsph`` or ``fluid.dfsph``): the fluid's phases of the step."""

    # -- construction -------------------------------------------------------------------------------------------
    def _fluid_params(self) -> FluidParams:
        m = self.model
        p = FluidParams()
        p.particle_mass = m.fluid_particle_mass
        p.spacing = m.fluid_spacing
        p.h = m.fluid_smoothing_length
        p.rest_density = m.fluid_rest_density
        p.stiffness = m.fluid_stiffness
        p.viscosity = m.fluid_viscosity
        p.gravity = wp.vec3(*m.gravity.tolist())
        p.domain_lower = wp.vec3(*m.domain_lower.tolist())
        p.domain_upper = wp.vec3(*m.domain_upper.tolist())
        p.dt = m.dt
        p.contact_speed = 0.1 * m.fluid_speed_of_sound
        p.poly6_coefficient, p.spiky_coefficient, p.viscosity_coefficient = m.kernel_coefficients
        p.wall_table_inv_step = m.wall_table_inv_step
        p.variable_mass = int(m.wet is not None)
        p.cubic_coefficient, p.cubic_gradient_coefficient = m.cubic_coefficients
        return p

    def fluid_rows(self) -> int:
        """Rows the neighbour passes (density, forces) launch over, kernels that write nothing past the active
        count: all of them on CUDA (a captured graph has fixed sizes); on CPU the active ones rounded up to
        ``ROW_QUANTUM``, so that an inactive tail (emitter and drip slots) does not leave a thread its share of empty
        rows (the wet scene's 25 % of drip rows made the density pass 20 % slower at 16,384 particles)."""
        n = self.model.fluid_particle_capacity
        if self._active_host is None:
            return n
        return min(n, -(-int(self._active_host[0]) // ROW_QUANTUM) * ROW_QUANTUM)

    def mass_shares(self) -> wp.array:
        """m / m0 of each row after the cell sort where particles have masses of their own, else a placeholder."""
        return self.wetting.fluid_mass_share if self.wetting is not None else self._no_masses

    def masses(self, state: State) -> wp.array:
        """The particles' own masses where they have them (wet cloth), else a placeholder the kernels never read."""
        return state.fluid_mass if state.fluid_mass is not None else self._no_masses

    def _new_state(self, active, step_index, initial: bool) -> State:
        m, d = self.model, self.device
        n = m.fluid_particle_capacity
        s = State()
        s.fluid_x = wp.array(m.fluid_x0, dtype=wp.vec3, device=d)
        s.fluid_v = wp.array(m.fluid_v0, dtype=wp.vec3, device=d)
        s.fluid_id = wp.array(np.arange(n, dtype=np.int32), dtype=int, device=d)
        s.fluid_cloth_side = wp.full(n, -1, dtype=int, device=d)
        s.cloth_x = wp.array(m.cloth_x0, dtype=wp.vec3, device=d)
        s.cloth_v = wp.zeros(m.cloth_vertex_count, dtype=wp.vec3, device=d)
        s.fluid_active_count = active
        s.step_index = step_index
        if m.wet is not None:
            s.fluid_mass = wp.full(n, m.fluid_particle_mass, dtype=float, device=d)
            s.cloth_water = wp.zeros(m.cloth_vertex_count, dtype=float, device=d)
        return s

    @property
    def time(self) -> float:
        """Simulated time [s] of the current state."""
        if self.fluid_solver.adaptive:
            return self._time
        return self.step_count * self.model.dt

    @time.setter
    def time(self, value: float):
        self._time = float(value)

    def set_dt(self, dt: float):
        """The next steps' time step [s] (adaptive solvers; ``run.Run`` picks it from ``fluid_solver.stable_dt``)."""
        self.dt = float(dt)
        self.params.dt = self.dt

    @property
    def state(self) -> State:
        """The current state (after the last step)."""
        return self.state_0

    def set_fluid_parameters(self, *, viscosity: float | None = None, gravity=None):
        """Change the fluid's viscosity [Pa s] or gravity [m/s^2] between steps (e.g. from a viewer)."""
        if viscosity is not None:
            self.params.viscosity = float(viscosity)
        if gravity is not None:
            self.params.gravity = wp.vec3(*[float(g) for g in gravity])

    # -- the step -----------------------------------------------------------------------------------------------
    def step(self):
        """Advance one time step of ``self.dt`` seconds (``model.dt`` unless an adaptive solver's ``set_dt``)."""
        s, t = self.state_0, self.state_1
        self.emit_fluid(s)
        self.build_grids(s, t)
        self.compute_cloth_distance(t, s)
        self.compute_fluid_density(t)
        self.compute_collider_density(t)
        self.solve_fluid_divergence(t)
        self.eval_coupling_forces(t, s)
        self.eval_fluid_forces(t)
        self.integrate_cloth(s, t)
        self.solve_cloth_constraints(s, t)
        self.solve_cloth_collisions(s, t)
        self.integrate_fluid(t)
        self.solve_colliders(t)
        self.solve_cloth_crossings(s, t)
        self.solve_wetting(s, t)
        self.state_0, self.state_1 = t, s
        self.step_count += 1
        self._previous_time = self._time
        self._time += self.dt

    def _phase(self, name: str):
        if self.phase_hook is not None:
            self.phase_hook(name)

    def emit_fluid(self, s: State):
        """Emitters' discs due this step: decided on the device from the step counter at a fixed step, or from the
        host's times where an adaptive solver varies it."""
        m = self.model
        clock = [self._time, self._previous_time] if self.fluid_solver.adaptive else [-1.0, -1.0]
        for e, offsets, emitted in zip(m.emitters, m.emitter_disc_offsets, self.emitter_emitted, strict=True):
            common = [s.step_index, m.dt, *clock]
            timing = [e.start, e.stop, e.layer_spacing / e.speed, e.capacity, m.fluid_particle_capacity]
            self.launcher.launch_whole(
                apply_emitter,
                len(e.disc_offsets),
                inputs=[
                    *common,
                    wp.vec3(*e.position),
                    wp.vec3(*e.direction),
                    e.speed,
                    *timing,
                    offsets,
                    emitted,
                    s.fluid_active_count,
                ],
                outputs=[s.fluid_x, s.fluid_v, s.fluid_cloth_side],
            )
            self.launcher.launch_whole(
                apply_emitter_count,
                1,
                inputs=[*common, *timing, len(e.disc_offsets)],
                outputs=[emitted, s.fluid_active_count],
            )
        self.launcher.launch_whole(apply_step_count, 1, inputs=[], outputs=[s.step_index])

    def build_grids(self, s: State, t: State):
        """The fluid's grid (``build_fluid_grid``) and the cloth's (``build_cloth_grid``), which is independent of it.

        On CPU the cloth's grid is built on a second thread while the fluid's keys sort (a single-threaded radix sort),
        unless a phase hook is timing the phases.
        """
        if self.phase_hook is None and self.model.cloth_tri_count > 0:
            self.build_fluid_grid(s, t, beside=lambda: self.build_cloth_grid(s))
        else:
            self.build_fluid_grid(s, t)
            self.build_cloth_grid(s)

    def build_fluid_grid(self, s: State, t: State, beside=None):
        """Sort the fluid by cell and write it, cell-ordered, into ``t`` (``beside``: see ``UniformGrid.build``)."""
        self._phase("fluid_grid")
        # particles soaked up by the cloth (no mass left) sort to the end and leave the active rows
        self.fluid_grid.build(s.fluid_x, s.fluid_active_count, self.launcher, beside=beside, alive=s.fluid_mass)
        self.launcher.launch_rows(
            apply_cell_order,
            self.model.fluid_particle_capacity,
            inputs=[self.fluid_grid.sorted_index, s.fluid_x, s.fluid_v, s.fluid_id, s.fluid_cloth_side],
            outputs=[t.fluid_x, t.fluid_v, t.fluid_id, t.fluid_cloth_side],
        )
        if self.wetting is not None:
            self.wetting.order_masses(s, t)

    def build_cloth_grid(self, s: State):
        """The coupling's structure over the cloth in ``s``: the centroid grid (harada2007) or the BVH (exact)."""
        self._phase("cloth_grid")
        if self.coupling is not None:
            self.coupling.build(s)

    def compute_cloth_distance(self, t: State, s: State):
        """Each particle of the cell-ordered fluid in ``t``: its closest cloth triangle in ``s``, distance and side."""
        self._phase("distance")
        if self.coupling is not None:
            self.coupling.compute_distance(t, s)

    def compute_fluid_density(self, t: State):
        """Density with the walls' and the cloth's contributions (and the pressure solver's per-particle factors)."""
        self._phase("density")
        self.fluid_solver.compute_density(t)

    def solve_fluid_divergence(self, t: State):
        """The divergence-free solve on the last step's velocities (DFSPH); nothing for WCSPH."""
        self._phase("divergence")
        self.fluid_solver.solve_divergence(t)

    def compute_collider_density(self, t: State):
        """Eq. 9 of the colliders' walls added to the density (pressure recomputed), their eq. 7-8 kept for later."""
        self._phase("colliders")
        if self.colliders is not None:
            self.colliders.compute_density(t)

    def eval_coupling_forces(self, t: State, s: State):
        """Eq. 7-9 on the fluid (into ``fluid_acceleration``), then eq. 10-11 on the cloth and the step's counters."""
        self._phase("coupling")
        if self.coupling is not None:
            self.coupling.eval_forces(t, s)

    def zero_coupling_counters(self):
        """Before a coupling's reaction scatter: the cloth's fluid force and the step's contact counters."""
        self.cloth_fluid_force.zero_()
        self.stat_near_count.zero_()
        self.stat_force_on_cloth.zero_()

    def eval_fluid_forces(self, t: State):
        """The SPH and box-wall forces (eq. 1-2, 7-9 at the walls), added to the coupling acceleration if any; for
        DFSPH the non-pressure forces and the constant-density solve."""
        self._phase("forces")
        self.fluid_solver.eval_forces(t)

    def integrate_cloth(self, s: State, t: State):
        """Damped Verlet (eq. 3) of the cloth, ``s`` -> ``t``, with the springs (eq. 4), bending and the fluid's
        reaction; for an XPBD cloth (no springs here) the prediction that its constraints then correct."""
        self._phase("cloth")
        m, p = self.model, self.params
        bending = self.cloth_solver.eval_bending_forces(s.cloth_x)
        extra = self.cloth_solver.cloth_bending_force if bending else self.cloth_no_force
        self.launcher.launch_rows(
            integrate_cloth,
            m.cloth_vertex_count,
            inputs=[
                s.cloth_x,
                s.cloth_v,
                self.cloth_fluid_force,
                extra,
                self.cloth_solver.mass_spring(m, self.cloth_inv_mass),
                p.gravity,
                p.domain_lower,
                p.domain_upper,
                self.dt,
            ],
            outputs=[t.cloth_x, t.cloth_v],
        )

    def solve_cloth_constraints(self, s: State, t: State):
        """XPBD springs and bending, then strain limiting (``cloth.xpbd``), on the integrated cloth in ``t``."""
        self._phase("cloth_constraints")
        p = self.params
        self.cloth_solver.solve_constraints(s, t, self.cloth_inv_mass, p.domain_lower, p.domain_upper, self.dt)

    def solve_cloth_collisions(self, s: State, t: State):
        """Cloth against itself and other cloth: the cloth moved from ``s`` to ``t`` keeps its thickness, uncrossed."""
        self._phase("self_collision")
        if self.cloth_collision is not None:
            self.cloth_collision.solve(s, t)

    def integrate_fluid(self, t: State):
        """Symplectic Euler for the fluid, in place in ``t``."""
        self._phase("integrate")
        self.fluid_solver.integrate(t)

    def solve_colliders(self, t: State):
        """Cloth vertices kept their thickness from the colliders (with friction); the colliders' forces on the fluid
        applied and no particle left inside one."""
        self._phase("colliders")
        if self.colliders is not None:
            self.colliders.solve(t)

    def solve_cloth_crossings(self, s: State, t: State):
        """Continuous contact (exact coupling): no particle passes through the cloth within the step."""
        self._phase("crossings")
        if self.coupling is not None:
            self.coupling.solve_crossings(s, t)

    def solve_wetting(self, s: State, t: State):
        """Wet cloth: the fluid in contact soaks in, the water wicks, drains and drips (``coupling.wetting``)."""
        self._phase("wetting")
        if self.wetting is not None:
            self.wetting.solve(s, t)

    def close(self):
        self.launcher.close()
