"""The contracts between ``Simulator.step()`` and the components it calls: what each phase reads and writes.

A component is built from a ``context.StepContext`` (the model, the launcher, the shared per-step fields and the
clock; never the simulator) and is registered by name in ``sphcloth.registry`` where a scene chooses it. Every phase
takes the step's two states in the same order, ``(state_in, state_out)``: ``state_in`` holds the step's start
(the last step's result, fluid rows in the last step's cell order), ``state_out`` the step's result; after the grid
phase ``state_out`` holds the cell-ordered fluid that every later fluid phase reads and updates, and after the cloth's
integration it holds the cloth's new positions. The Simulator swaps the two after the step.

Each contract below lists, per phase, the fields of the states and of the context it reads (R) and writes (W). Their
units and shapes are declared in ``model.State`` and ``context.StepContext``. A component that keeps arrays across
steps (warm starts, counters) names them in ``state_arrays``, so a checkpoint saves and restores them without knowing
the component (SPlisHSPlasH's ``TimeStep::saveState``/``loadState``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import warp as wp


@runtime_checkable
class Checkpointed(Protocol):
    """What a component keeps across steps, for ``checkpoint``: arrays restored in place and a few plain values."""

    def state_arrays(self) -> dict[str, wp.array]:
        """The arrays a checkpoint saves and later assigns back, by a name unique within the component."""
        ...

    def state_values(self) -> dict[str, float]:
        """Plain values (JSON numbers) a checkpoint saves beside the arrays."""
        ...

    def load_state(self, values: dict[str, float]) -> None:
        """After the arrays are assigned back: take the saved values and rebuild what derives from the arrays."""
        ...


class Stateless:
    """The ``Checkpointed`` methods of a component that keeps nothing across steps (everything it holds is rebuilt
    from the states each step): a base class, so such a component says so in one word."""

    def state_arrays(self) -> dict:
        return {}

    def state_values(self) -> dict:
        return {}

    def load_state(self, values: dict) -> None:
        pass


@runtime_checkable
class FluidSolver(Checkpointed, Protocol):
    """A pressure solver (``fluid/<name>.py``): the fluid's phases of a step.

    Built as ``Solver(ctx)``. Registered under ``fluid_solver``.
    """

    name: str
    kernel_modules: tuple[str, ...]
    """The modules whose kernels it launches: the Simulator loads them on its own thread before any step."""
    penalty_distance: float
    """Eq. 7's rest distance in spacings (1 for the paper's penalty; less where the solver's own boundary pressure
    holds the fluid and the penalty is only a guard)."""
    adaptive: bool
    """True where the solver picks each step's dt (``stable_dt``); False for a fixed ``model.dt``."""
    colliders_in_solve: bool
    """True where the solver takes the colliders as its own pressure boundary; then the colliders' eq. 7-9 density
    pass (``Colliders.compute_density``) does nothing."""
    iterations: tuple[int, int] | list[int]
    """Iterations of the last step: divergence solve, density solve (0, 0 for a solver without iterations)."""

    def stable_dt(self) -> float:
        """The next step's dt [s]: ``model.dt`` for a fixed step, else the solver's stable step (at most model.dt)."""
        ...

    def compute_density(self, state_in, state_out) -> None:
        """R state_out.fluid_x, fluid_active_count, ctx.fluid_cloth_distance; W ctx.fluid_density, ctx.fluid_pressure
        (and the solver's own per-particle factors)."""
        ...

    def solve_divergence(self, state_in, state_out) -> None:
        """R/W state_out.fluid_v: the velocities made divergence-free (nothing for a weakly compressible solver)."""
        ...

    def eval_forces(self, state_in, state_out) -> None:
        """R state_out fluid, ctx.fluid_density, ctx.fluid_pressure; W ctx.fluid_acceleration (added to the
        coupling's), or for a solver that integrates itself, the pressure-corrected velocities."""
        ...

    def integrate(self, state_in, state_out) -> None:
        """R ctx.fluid_acceleration; W state_out.fluid_x, state_out.fluid_v (symplectic Euler over ctx.dt)."""
        ...


@runtime_checkable
class Coupling(Checkpointed, Protocol):
    """A particle-cloth coupling (``coupling/<name>.py``): distance, forces both ways, crossings.

    Built as ``Coupling(ctx)`` when the model has cloth. Registered under ``coupling``.
    """

    name: str
    kernel_modules: tuple[str, ...]
    """The modules whose kernels it launches: the Simulator loads them on its own thread before any step."""
    closest_point: bool
    """True where ``ctx.fluid_cloth_distance`` is the distance to the true closest point of the cloth surface and
    ``fluid_cloth_side`` its side (a boundary may then take the surface's normal there); False for an approximation
    (the paper's plane of the closest centroid's triangle)."""

    def build(self, state_in, state_out) -> None:
        """R state_in.cloth_x: the structure over the cloth (a grid or a BVH) the distance query uses."""
        ...

    def compute_distance(self, state_in, state_out) -> None:
        """R state_out fluid (cell-ordered), state_in cloth; W ctx.fluid_cloth_distance, state_out.fluid_cloth_side."""
        ...

    def eval_forces(self, state_in, state_out) -> None:
        """Eq. 7-9 on the fluid and eq. 10-11 on the cloth: W ctx.fluid_acceleration (every row written, not added
        to: the fluid solver adds its forces to it), ctx.cloth_fluid_force, ctx.cloth_contact_count and the step's
        counters (near, leak, force on cloth)."""
        ...

    def grids(self) -> tuple:
        """The uniform grids (``grid.UniformGrid``) it keeps, whose overflow a run checks every frame."""
        ...

    def solve_crossings(self, state_in, state_out) -> None:
        """R the cloth's motion state_in -> state_out; W state_out fluid: no particle ends the step on the other side
        (nothing for a coupling without a continuous test)."""
        ...


@runtime_checkable
class ClothModel(Protocol):
    """A cloth model a sheet names (``cloth/models.py``); registered under ``cloth_solver``."""

    name: str
    explicit_forces: bool
    """True: springs and bending are forces of the Verlet step (stable below ``model.cloth_stable_dt``); False: they
    are constraints of ``ClothSolver.solve_constraints``."""


@runtime_checkable
class ClothContact(Protocol):
    """Cloth against itself and other cloth (``collision.cloth``), after the cloth's integration."""

    def solve(self, state_in, state_out, colliders=None) -> None:
        """R state_in.cloth_x (the pairs' sides at the start); R/W state_out.cloth_x, cloth_v: every pair at its
        thickness, uncrossed, with equal and opposite corrections; the ``colliders``' cloth passes
        (``ColliderPhases.solve_cloth``) in the same iterations, the cloth pairs last."""
        ...


@runtime_checkable
class ColliderPhases(Protocol):
    """Solid obstacles (``collision.colliders``): their walls for the fluid and their contact for the cloth."""

    def compute_density(self, state_in, state_out) -> None:
        """Eq. 9 of the colliders added to ctx.fluid_density (pressure recomputed); nothing where the fluid solver's
        ``colliders_in_solve``."""
        ...

    def solve_cloth(self, state_in, state_out) -> None:
        """W state_out.cloth_x, cloth_v: every free vertex at its thickness from the colliders, with friction; the
        impulse given added to ``cloth_impulse`` [N s] per vertex. One pass of the cloth's contact solve."""
        ...

    def solve_fluid(self, state_in, state_out) -> None:
        """W state_out fluid: the colliders' wall forces applied, no particle left inside."""
        ...


@runtime_checkable
class WettingPhases(Checkpointed, Protocol):
    """Wet cloth (``coupling.wetting``): absorption, wicking, drainage, drips; total water conserved."""

    def order_masses(self, state_in, state_out) -> None:
        """R the grid's sort; W state_out.fluid_mass in the new cell order."""
        ...

    def solve(self, state_in, state_out) -> None:
        """R/W state_out.fluid_mass, cloth_water, cloth_v, fluid rows of drips."""
        ...
