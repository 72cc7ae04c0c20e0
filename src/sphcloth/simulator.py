"""The coupled step of Harada 2007: fluid grid, cloth grid, closest triangle, density, forces, cloth, integration.

``Simulator.step()`` advances one time step ``model.dt``: each line below is one physical phase and each phase a thin
launcher of one or two kernels. The two States are double-buffered: the fluid grid phase writes the cell-ordered fluid
into the other state and the cloth Verlet step writes the new cloth positions there, then the states swap. Everything
is preallocated here; a step allocates nothing, copies nothing to the host and is capturable as a CUDA graph.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import warp as wp

from .cloth.mass_spring import integrate_cloth
from .coupling.exact import (
    ExactCoupling,
    compute_closest_cloth_point,
    eval_fluid_cloth_forces_exact,
)
from .coupling.harada2007 import (
    Harada2007Coupling,
    compute_closest_triangle,
    compute_cloth_centroids,
    eval_fluid_cloth_forces,
)
from .fluid.dfsph import DFSPHSolver
from .fluid.emitter import (
    apply_emitter,
    apply_emitter_count,
    apply_emitter_count_timed,
    apply_emitter_timed,
    apply_step_count,
)
from .fluid.wcsph import (
    FluidParams,
    WCSPHSolver,
    apply_cell_order,
    compute_fluid_density,
    eval_fluid_forces,
    integrate_fluid,
)
from .grid import UniformGrid
from .model import Model, State
from .parallel import LIGHT_SPLIT_ROWS, StepLauncher, row_kernel

for _kernel in (compute_fluid_density, eval_fluid_forces):
    row_kernel(_kernel)
# eq. 5's work is in the few layers of fluid within a voxel of the cloth: dealt finer
row_kernel(compute_closest_triangle, chunks_per_thread=4)
row_kernel(compute_closest_cloth_point, chunks_per_thread=4)
for _kernel in (eval_fluid_cloth_forces, eval_fluid_cloth_forces_exact, integrate_cloth):
    row_kernel(_kernel, chunks_per_thread=1)
# a few nanoseconds a row: below LIGHT_SPLIT_ROWS a chunk costs less than handing it to a thread (parallel notes)
for _kernel in (integrate_fluid, apply_cell_order, compute_cloth_centroids):
    row_kernel(_kernel, min_split_rows=LIGHT_SPLIT_ROWS, chunks_per_thread=1)

KERNEL_MODULES = tuple(
    sys.modules[name]
    for name in (
        "sphcloth.grid",
        "sphcloth.fluid.wcsph",
        "sphcloth.fluid.dfsph_boundary",
        "sphcloth.fluid.dfsph_kernels",
        "sphcloth.coupling.boundary",
        "sphcloth.fluid.emitter",
        "sphcloth.coupling.harada2007",
        "sphcloth.coupling.exact",
        "sphcloth.cloth.mass_spring",
    )
)

PHASES = (
    "fluid_grid",
    "cloth_grid",
    "distance",
    "density",
    "divergence",
    "coupling",
    "forces",
    "cloth",
    "integrate",
    "crossings",
)
COUPLINGS = {"harada2007": Harada2007Coupling, "exact": ExactCoupling}
"""Particle-cloth coupling methods by the name a scene gives (``simulation.coupling``), a file each in ``coupling``."""
FLUID_SOLVERS = {"wcsph": WCSPHSolver, "dfsph": DFSPHSolver}
"""Pressure solvers by the name a scene gives (``fluid.pressure``), a file each in ``fluid``."""
CLOTH_DT_SAFETY = 0.9
"""The cloth's substep stays below this share of its springs' stable step (as ``scene.resolution`` caps dt)."""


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
        for module in KERNEL_MODULES:
            wp.load_module(module, device=d)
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
        self.cloth_contact_count = wp.zeros(nv, dtype=int, device=d)
        self.emitter_emitted = [wp.zeros(1, dtype=int, device=d) for _ in model.emitters]
        self.stat_near_count = wp.zeros(1, dtype=int, device=d)
        self.stat_leak_count = wp.zeros(1, dtype=int, device=d)
        self.stat_crossing_count = wp.zeros(1, dtype=int, device=d)
        """Particles stopped at the cloth by the continuous contact (exact coupling) since the counter was zeroed."""
        self.stat_force_on_cloth = wp.zeros(1, dtype=wp.vec3, device=d)
        self.step_count = 0
        self.phase_hook = None
        self.coupling = COUPLINGS[model.coupling](self) if nt > 0 else None
        """The particle-cloth coupling method (``coupling.harada2007`` or ``coupling.exact``), None without cloth."""
        self.dt = model.dt
        """The time step [s] the next step takes: model.dt, or for an adaptive solver what ``set_dt`` gave."""
        self._time = 0.0
        self._previous_time = -1.0
        self.fluid_solver = FLUID_SOLVERS[getattr(model, "fluid_pressure_solver", "wcsph")](self)
        """The pressure solver (``fluid.wcsph`` or ``fluid.dfsph``): the fluid's phases of the step."""
        # a fluid step longer than the cloth's stable one runs the cloth in substeps, through a spare buffer
        self._cloth_spare = None
        if self.fluid_solver.adaptive and nv > 0:
            self._cloth_spare = (wp.zeros(nv, dtype=wp.vec3, device=d), wp.zeros(nv, dtype=wp.vec3, device=d))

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
        p.cubic_coefficient, p.cubic_gradient_coefficient = m.cubic_coefficients
        return p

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
        self.solve_fluid_divergence(t)
        self.eval_coupling_forces(t, s)
        self.eval_fluid_forces(t)
        self.integrate_cloth(s, t)
        self.integrate_fluid(t)
        self.solve_cloth_crossings(s, t)
        self.state_0, self.state_1 = t, s
        self.step_count += 1
        self._previous_time = self._time
        self._time += self.dt

    def _phase(self, name: str):
        if self.phase_hook is not None:
            self.phase_hook(name)

    def emit_fluid(self, s: State):
        m = self.model
        if self.fluid_solver.adaptive:
            self._emit_fluid_timed(s)
            return
        for e, offsets, emitted in zip(m.emitters, m.emitter_disc_offsets, self.emitter_emitted, strict=True):
            common = [s.step_index, m.dt]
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

    def _emit_fluid_timed(self, s: State):
        """Emitters under a varying time step: discs due between the last step's time and this one's."""
        m = self.model
        for e, offsets, emitted in zip(m.emitters, m.emitter_disc_offsets, self.emitter_emitted, strict=True):
            clock = [self._time, self._previous_time]
            timing = [e.start, e.stop, e.layer_spacing / e.speed, e.capacity, m.fluid_particle_capacity]
            self.launcher.launch_whole(
                apply_emitter_timed,
                len(e.disc_offsets),
                inputs=[
                    *clock,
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
                apply_emitter_count_timed,
                1,
                inputs=[*clock, *timing, len(e.disc_offsets)],
                outputs=[emitted, s.fluid_active_count],
            )
        self.launcher.launch_whole(apply_step_count, 1, inputs=[], outputs=[s.step_index])

    def build_grids(self, s: State, t: State):
        """The fluid's grid (``build_fluid_grid``) and the cloth's (``build_cloth_grid``), which is independent of it.

        On CPU the cloth's grid is built on a second thread while the fluid's keys sort, a single-threaded radix sort
        (pour, 16,384 particles: 0.3 ms against 0.7 for the cloth grid), unless a phase hook is timing the phases.
        """
        if self.phase_hook is None and self.model.cloth_tri_count > 0:
            self.build_fluid_grid(s, t, beside=lambda: self.build_cloth_grid(s))
        else:
            self.build_fluid_grid(s, t)
            self.build_cloth_grid(s)

    def build_fluid_grid(self, s: State, t: State, beside=None):
        """Sort the fluid by cell and write it, cell-ordered, into ``t`` (``beside``: see ``UniformGrid.build``)."""
        self._phase("fluid_grid")
        self.fluid_grid.build(s.fluid_x, s.fluid_active_count, self.launcher, beside=beside)
        self.launcher.launch_rows(
            apply_cell_order,
            self.model.fluid_particle_capacity,
            inputs=[self.fluid_grid.sorted_index, s.fluid_x, s.fluid_v, s.fluid_id, s.fluid_cloth_side],
            outputs=[t.fluid_x, t.fluid_v, t.fluid_id, t.fluid_cloth_side],
        )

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
        """Damped Verlet (eq. 3) of the cloth, ``s`` -> ``t``, with the springs (eq. 4) and the fluid's reaction; in
        equal substeps when the step is longer than the springs allow (the fluid's force held over them)."""
        self._phase("cloth")
        m = self.model
        substeps = 1
        if self._cloth_spare is not None and self.dt > CLOTH_DT_SAFETY * m.cloth_stable_dt:
            substeps = math.ceil(self.dt / (CLOTH_DT_SAFETY * m.cloth_stable_dt))
        dt = self.dt / substeps
        source = (s.cloth_x, s.cloth_v)
        for k in range(substeps):
            # alternate so that the last substep lands in t
            target = (t.cloth_x, t.cloth_v) if (substeps - k) % 2 == 1 else self._cloth_spare
            self._integrate_cloth_once(source, target, dt)
            source = target

    def _integrate_cloth_once(self, source, target, dt: float):
        m, p = self.model, self.params
        self.launcher.launch_rows(
            integrate_cloth,
            m.cloth_vertex_count,
            inputs=[
                source[0],
                source[1],
                self.cloth_fluid_force,
                m.cloth_inv_mass,
                m.cloth_damping,
                m.cloth_vertex_spring_start,
                m.cloth_spring_neighbor,
                m.cloth_spring_rest_length,
                m.cloth_spring_stiffness,
                p.gravity,
                p.domain_lower,
                p.domain_upper,
                dt,
            ],
            outputs=[target[0], target[1]],
        )

    def integrate_fluid(self, t: State):
        """Symplectic Euler for the fluid, in place in ``t``."""
        self._phase("integrate")
        self.fluid_solver.integrate(t)

    def solve_cloth_crossings(self, s: State, t: State):
        """Continuous contact (exact coupling): no particle passes through the cloth within the step."""
        self._phase("crossings")
        if self.coupling is not None:
            self.coupling.solve_crossings(s, t)

    def close(self):
        self.launcher.close()
