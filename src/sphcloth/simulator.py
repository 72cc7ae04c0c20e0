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
from .collision.collider_edges import apply_cloth_collider_edges
from .collision.collider_phases import Colliders
from .collision.colliders import compute_collider_density, solve_cloth_colliders, solve_fluid_colliders
from .collision.untangle import UNTANGLE_EVERY
from .context import StepContext
from .core.fluid_params import FluidParams
from .core.structs import fill_struct
from .coupling.contact import eval_fluid_cloth_forces
from .coupling.exact import compute_closest_cloth_point, compute_fluid_cloth_crossing
from .coupling.harada2007 import compute_closest_triangle, compute_cloth_centroids
from .coupling.wetting import KERNEL_MODULES as WETTING_KERNEL_MODULES
from .coupling.wetting import Wetting
from .fluid.emitter import EmitterClock, Nozzle, apply_emitter, apply_emitter_count, apply_step_count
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
    apply_cloth_collider_edges,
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
    "sphcloth.collision.collider_edges",
    "sphcloth.collision.untangle",
    "sphcloth.collision.cloth_failsafe",
    "sphcloth.collision.intersections",
    *WETTING_KERNEL_MODULES,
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
    "cloth_contacts",
    "integrate",
    "crossings",
    "colliders",
    "wetting",
)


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
        self.params = self._fluid_params(fluid_solver_class.penalty_distance)
        active = wp.array([model.fluid_initial_count], dtype=int, device=d)
        step_index = wp.zeros(1, dtype=int, device=d)
        self.state_0 = self._new_state(active, step_index, initial=True)
        self.state_1 = self._new_state(active, step_index, initial=False)
        limit = None if cell_table_limit is None else int(cell_table_limit) * n
        self.fluid_grid = UniformGrid(
            model.domain_lower, model.domain_upper, model.fluid_smoothing_length, n, d, dense_limit=limit
        )
        active_host = None if wp.get_device(d).is_cuda else active.numpy()  # a view of the count on CPU
        self.ctx = ctx = StepContext(
            model, self.launcher, self.params, self.fluid_grid, (self.state_0, self.state_1), active_host
        )
        """What the components share (``context.StepContext``): they are built from it, never from the Simulator."""
        # the shared fields, read by runs, benchmarks and viewers as the Simulator's (the same arrays)
        self.fluid_density, self.fluid_pressure = ctx.fluid_density, ctx.fluid_pressure
        self.fluid_acceleration, self.fluid_cloth_distance = ctx.fluid_acceleration, ctx.fluid_cloth_distance
        self.cloth_fluid_force, self.cloth_contact_count = ctx.cloth_fluid_force, ctx.cloth_contact_count
        self.stat_near_count, self.stat_leak_count = ctx.stat_near_count, ctx.stat_leak_count
        self.stat_crossing_count, self.stat_force_on_cloth = ctx.stat_crossing_count, ctx.stat_force_on_cloth
        self.cloth_no_force = wp.zeros(nv, dtype=wp.vec3, device=d)
        self.cloth_solver = ClothSolver(model.cloth_solver, self.launcher, d)
        self.emitter_emitted = [wp.zeros(1, dtype=int, device=d) for _ in model.emitters]
        self.emitter_clock = fill_struct(
            EmitterClock, step_index=step_index, dt=model.dt, host_time=-1.0, host_previous_time=-1.0
        )
        """The step's time as the emitters read it (``fluid.emitter.EmitterClock``); an adaptive step sets its host
        times."""
        self.nozzles = [self._nozzle(k) for k in range(len(model.emitters))]
        """Each emitter as its kernels read it (``fluid.emitter.Nozzle``)."""
        self.step_count = 0
        self.phase_hook = None
        self.previous_time = -1.0
        """Simulated time [s] at the start of the last step (-1 before the first): an adaptive step's emitters."""
        self.wetting = ctx.wetting = Wetting(ctx) if model.wet is not None else None
        """Wet cloth: absorption, wicking, drainage and drips (``coupling.wetting``); None if no cloth absorbs."""
        self.coupling = ctx.coupling = coupling_class(ctx) if nt > 0 else None
        """The particle-cloth coupling (``contracts.Coupling``, a registered name), None without cloth."""
        self.cloth_collision = ClothCollision(ctx) if nt > 0 and needs_cloth_collision(model) else None
        """Cloth self- and cloth-cloth collision (``collision.cloth``), None where no cloth pair can meet."""
        self.colliders = Colliders(ctx) if model.collider_count > 0 else None
        """The colliders' fluid boundary and cloth contact (``collision.colliders``), None without colliders."""
        self.fluid_solver = ctx.fluid_solver = fluid_solver_class(ctx)
        """The pressure solver (``contracts.FluidSolver``, a registered name): the fluid's phases of the step."""

    # -- construction -------------------------------------------------------------------------------------------
    def _fluid_params(self, penalty_distance: float) -> FluidParams:
        """The fluid's parameters as kernels take them; eq. 7's rest distance is ``penalty_distance`` spacings (the
        pressure solver's: a solver whose boundaries hold the fluid keeps the penalty only as a guard closer in)."""
        m = self.model
        p = FluidParams()
        p.particle_mass = m.fluid_particle_mass
        p.spacing = penalty_distance * m.fluid_spacing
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

    def _nozzle(self, k: int) -> Nozzle:
        """The model's emitter ``k`` (``model.Emitter``) as its kernels read it, counting in ``emitter_emitted[k]``."""
        m = self.model
        e = m.emitters[k]
        return fill_struct(
            Nozzle,
            e,  # speed, start, stop
            position=wp.vec3(*e.position),
            direction=wp.vec3(*e.direction),
            interval=e.layer_spacing / e.speed,
            disc_offsets=m.emitter_disc_offsets[k],
            budget=e.capacity,
            emitted=self.emitter_emitted[k],
            particle_capacity=m.fluid_particle_capacity,
        )

    @property
    def cloth_inv_mass(self) -> wp.array:
        """Each cloth vertex's inverse mass [1/kg] in the step's phases (``context.StepContext.cloth_inv_mass``)."""
        return self.ctx.cloth_inv_mass

    def checkpointed(self) -> dict:
        """The components that keep state across steps (``contracts.Checkpointed``), by their checkpoint prefix."""
        untangle = self.cloth_collision.untangle if self.cloth_collision is not None else None
        parts = {"solver": self.fluid_solver, "coupling": self.coupling, "wetting": self.wetting, "untangle": untangle}
        return {prefix: c for prefix, c in parts.items() if c is not None}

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
    def dt(self) -> float:
        """The time step [s] the next step takes: model.dt, or for an adaptive solver what ``set_dt`` gave."""
        return self.ctx.dt

    @property
    def time(self) -> float:
        """Simulated time [s] of the current state."""
        if self.fluid_solver.adaptive:
            return self.ctx.time
        return self.step_count * self.model.dt

    @time.setter
    def time(self, value: float):
        self.ctx.time = float(value)

    def set_dt(self, dt: float):
        """The next steps' time step [s] (adaptive solvers; ``run.Run`` picks it from ``fluid_solver.stable_dt``)."""
        self.ctx.dt = float(dt)
        self.params.dt = self.ctx.dt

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
        """Advance one time step of ``self.dt`` seconds (``model.dt`` unless an adaptive solver's ``set_dt``).

        Every phase takes the step's start ``state_in`` and its result ``state_out`` (``contracts``), then the two
        swap."""
        state_in, state_out = self.state_0, self.state_1
        self.untangle_cloth(state_in, state_out)
        self.emit_fluid(state_in, state_out)
        self.build_grids(state_in, state_out)
        self.compute_cloth_distance(state_in, state_out)
        self.compute_fluid_density(state_in, state_out)
        self.compute_collider_density(state_in, state_out)
        self.solve_fluid_divergence(state_in, state_out)
        self.eval_coupling_forces(state_in, state_out)
        self.eval_fluid_forces(state_in, state_out)
        self.integrate_cloth(state_in, state_out)
        self.solve_cloth_constraints(state_in, state_out)
        self.solve_cloth_contacts(state_in, state_out)
        self.integrate_fluid(state_in, state_out)
        self.solve_colliders(state_in, state_out)
        self.solve_cloth_crossings(state_in, state_out)
        self.solve_wetting(state_in, state_out)
        self.state_0, self.state_1 = state_out, state_in
        self.step_count += 1
        self.previous_time = self.ctx.time
        self.ctx.time += self.dt

    def _phase(self, name: str):
        if self.phase_hook is not None:
            self.phase_hook(name)

    def untangle_cloth(self, state_in: State, state_out: State):
        """Every ``UNTANGLE_EVERY`` steps, where cloths cross: which of their vertices are on the wrong side, for the
        contact solve to bring back (``collision.untangle``; host work, so not under a CUDA graph's capture, where
        ``Run`` calls it between frames)."""
        untangle = self.cloth_collision.untangle if self.cloth_collision is not None else None
        if untangle is None or self.step_count % UNTANGLE_EVERY != 0 or wp.get_device(self.model.device).is_capturing:
            return
        untangle.update(state_in)

    def emit_fluid(self, state_in: State, state_out: State):
        """Emitters' discs due this step: decided on the device from the step counter at a fixed step, or from the
        host's times where an adaptive solver varies it."""
        clock = self.emitter_clock
        if self.fluid_solver.adaptive:
            clock.host_time, clock.host_previous_time = self.ctx.time, self.previous_time
        active = state_in.fluid_active_count
        for nozzle in self.nozzles:
            self.launcher.launch_whole(
                apply_emitter,
                nozzle.disc_offsets.shape[0],
                inputs=[clock, nozzle, active],
                outputs=[state_in.fluid_x, state_in.fluid_v, state_in.fluid_cloth_side],
            )
            self.launcher.launch_whole(apply_emitter_count, 1, inputs=[clock, nozzle], outputs=[active])
        self.launcher.launch_whole(apply_step_count, 1, inputs=[], outputs=[state_in.step_index])

    def build_grids(self, state_in: State, state_out: State):
        """The fluid's grid (``build_fluid_grid``) and the cloth's (``build_cloth_grid``), which is independent of it.

        On CPU the cloth's grid is built on a second thread while the fluid's keys sort (a single-threaded radix sort),
        unless a phase hook is timing the phases.
        """
        if self.phase_hook is None and self.model.cloth_tri_count > 0:
            self.build_fluid_grid(state_in, state_out, beside=lambda: self.build_cloth_grid(state_in, state_out))
        else:
            self.build_fluid_grid(state_in, state_out)
            self.build_cloth_grid(state_in, state_out)

    def build_fluid_grid(self, state_in: State, state_out: State, beside=None):
        """Sort the fluid of ``state_in`` by cell and write it, cell-ordered, into ``state_out`` (``beside``: see
        ``UniformGrid.build``)."""
        self._phase("fluid_grid")
        s, t = state_in, state_out
        # particles soaked up by the cloth (no mass left) sort to the end and leave the active rows
        self.fluid_grid.build(s.fluid_x, s.fluid_active_count, self.launcher, beside=beside, alive=s.fluid_mass)
        self.launcher.launch_rows(
            apply_cell_order,
            self.model.fluid_particle_capacity,
            inputs=[self.fluid_grid.sorted_index, s.fluid_x, s.fluid_v, s.fluid_id, s.fluid_cloth_side],
            outputs=[t.fluid_x, t.fluid_v, t.fluid_id, t.fluid_cloth_side],
        )
        if self.wetting is not None:
            self.wetting.order_masses(state_in, state_out)

    def build_cloth_grid(self, state_in: State, state_out: State):
        """The coupling's structure over the cloth in ``state_in`` (a centroid grid, a BVH)."""
        self._phase("cloth_grid")
        if self.coupling is not None:
            self.coupling.build(state_in, state_out)

    def compute_cloth_distance(self, state_in: State, state_out: State):
        """Each particle of the cell-ordered fluid in ``state_out``: its closest point of the cloth in ``state_in``,
        distance and side."""
        self._phase("distance")
        if self.coupling is not None:
            self.coupling.compute_distance(state_in, state_out)

    def compute_fluid_density(self, state_in: State, state_out: State):
        """Density with the walls' and the cloth's contributions (and the pressure solver's per-particle factors)."""
        self._phase("density")
        self.fluid_solver.compute_density(state_in, state_out)

    def solve_fluid_divergence(self, state_in: State, state_out: State):
        """The divergence-free solve on the last step's velocities (DFSPH); nothing for WCSPH."""
        self._phase("divergence")
        self.fluid_solver.solve_divergence(state_in, state_out)

    def compute_collider_density(self, state_in: State, state_out: State):
        """Eq. 9 of the colliders' walls added to the density (pressure recomputed), their eq. 7-8 kept for later."""
        self._phase("colliders")
        if self.colliders is not None:
            self.colliders.compute_density(state_in, state_out)

    def eval_coupling_forces(self, state_in: State, state_out: State):
        """Eq. 7-9 on the fluid (into ``fluid_acceleration``), then eq. 10-11 on the cloth and the step's counters."""
        self._phase("coupling")
        if self.coupling is not None:
            self.coupling.eval_forces(state_in, state_out)

    def eval_fluid_forces(self, state_in: State, state_out: State):
        """The SPH and box-wall forces (eq. 1-2, 7-9 at the walls), added to the coupling acceleration if any; for
        DFSPH the non-pressure forces and the constant-density solve."""
        self._phase("forces")
        self.fluid_solver.eval_forces(state_in, state_out)

    def integrate_cloth(self, state_in: State, state_out: State):
        """Damped Verlet (eq. 3) of the cloth, ``state_in`` -> ``state_out``, with the springs (eq. 4), bending and the
        fluid's reaction; for an XPBD cloth (no springs here) the prediction that its constraints then correct."""
        self._phase("cloth")
        m, p = self.model, self.params
        bending = self.cloth_solver.eval_bending_forces(state_in.cloth_x)
        extra = self.cloth_solver.cloth_bending_force if bending else self.cloth_no_force
        self.launcher.launch_rows(
            integrate_cloth,
            m.cloth_vertex_count,
            inputs=[
                state_in.cloth_x,
                state_in.cloth_v,
                self.cloth_fluid_force,
                extra,
                self.cloth_solver.mass_spring(m, self.cloth_inv_mass),
                p.gravity,
                p.domain_lower,
                p.domain_upper,
                self.dt,
            ],
            outputs=[state_out.cloth_x, state_out.cloth_v],
        )

    def solve_cloth_constraints(self, state_in: State, state_out: State):
        """XPBD springs and bending, then strain limiting (``cloth.xpbd``), on the integrated cloth in ``state_out``."""
        self._phase("cloth_constraints")
        p = self.params
        self.cloth_solver.solve_constraints(
            state_in, state_out, self.cloth_inv_mass, p.domain_lower, p.domain_upper, self.dt
        )

    def solve_cloth_contacts(self, state_in: State, state_out: State):
        """One contact solve for the cloth against itself, other cloth and the colliders: the cloth moved from
        ``state_in`` to ``state_out`` keeps its thickness from each, never crossing another cloth."""
        self._phase("cloth_contacts")
        if self.cloth_collision is not None:
            self.cloth_collision.solve(state_in, state_out, self.colliders)
        elif self.colliders is not None:
            self.colliders.solve_cloth(state_in, state_out)

    def integrate_fluid(self, state_in: State, state_out: State):
        """Symplectic Euler for the fluid, in place in ``state_out``."""
        self._phase("integrate")
        self.fluid_solver.integrate(state_in, state_out)

    def solve_colliders(self, state_in: State, state_out: State):
        """The colliders' forces on the fluid applied and no particle left inside one."""
        self._phase("colliders")
        if self.colliders is not None:
            self.colliders.solve_fluid(state_in, state_out)

    def solve_cloth_crossings(self, state_in: State, state_out: State):
        """Continuous contact (exact coupling): no particle passes through the cloth within the step."""
        self._phase("crossings")
        if self.coupling is not None:
            self.coupling.solve_crossings(state_in, state_out)

    def solve_wetting(self, state_in: State, state_out: State):
        """Wet cloth: the fluid in contact soaks in, the water wicks, drains and drips (``coupling.wetting``)."""
        self._phase("wetting")
        if self.wetting is not None:
            self.wetting.solve(state_in, state_out)

    def close(self):
        self.launcher.close()
