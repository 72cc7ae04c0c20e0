"""Model (static parameters and topology) and State (what changes each step) of a coupled scene.

A Model is made by ``builder.ModelBuilder.finalize(device)`` and never changes while stepping; every attribute is
declared in ``Model.__init__`` with its unit, shape and dtype, and set once by the builder. A State holds what a step
reads and writes; a ``Simulator`` keeps two and swaps them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import warp as wp


class ModelError(ValueError):
    """Invalid model input; the message names the field and the value."""


def resolve_device(device: str | None) -> str:
    """``auto`` (or None) picks the first CUDA device when one exists, else ``cpu``."""
    if device in (None, "auto"):
        return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
    if device == "cpu":
        return "cpu"
    if device == "cuda" or (device.startswith("cuda:") and device[5:].isdigit()):
        index = 0 if device == "cuda" else int(device[5:])
        if index >= wp.get_cuda_device_count():
            raise ModelError(f"device: '{device}' is not available (CUDA devices here: {wp.get_cuda_device_count()})")
        return f"cuda:{index}"
    raise ModelError(f"device: '{device}' is not one of auto, cpu, cuda, cuda:N")


@dataclasses.dataclass
class Emitter:
    """A nozzle that injects a disc of particles every ``spacing / speed`` seconds between start and stop [s]."""

    position: np.ndarray
    direction: np.ndarray
    radius: float
    speed: float
    start: float
    stop: float
    capacity: int
    disc_offsets: np.ndarray | None = None
    layer_spacing: float = 0.0

    @property
    def rate(self) -> float:
        """Particles per second while emitting."""
        return len(self.disc_offsets) * self.speed / self.layer_spacing


class Model:
    """Static description of a coupled scene on one device: fluid, cloth, colliders, the methods that step them.

    Arrays named ``*_np`` are host (numpy) copies kept for statistics and exports; the others are Warp arrays on
    ``device``. Cloth arrays are empty (shape (0, ...)) when the scene has no cloth.
    """

    def __init__(self):
        # -- the device and the methods (names in ``sphcloth.registry``) --
        self.device: str = "cpu"
        """Warp device the arrays live on: ``cpu`` or ``cuda:N``."""
        self.fluid_pressure_solver: str = "wcsph"
        """Pressure solver, a registered ``fluid_solver`` name (``fluid/<name>.py``)."""
        self.coupling: str = "exact"
        """Particle-cloth coupling, a registered ``coupling`` name (``coupling/<name>.py``)."""
        self.cloth_collision: bool = True
        """Whether cloth collides with itself and with other cloth (``collision.cloth``)."""
        self.dt: float = 0.0
        """Time step [s]; an adaptive pressure solver's cap."""
        self.gravity: np.ndarray = np.zeros(3)
        """Gravity [m/s^2], shape (3,), float64."""
        self.domain_lower: np.ndarray = np.zeros(3)
        """Lower corner of the box walls [m], shape (3,), float64."""
        self.domain_upper: np.ndarray = np.zeros(3)
        """Upper corner of the box walls [m], shape (3,), float64."""

        # -- fluid (Müller et al. 2003; DFSPH after Bender and Koschier 2015) --
        self.fluid_particle_capacity: int = 0
        """Particle rows, active and inactive (emitter and drip slots)."""
        self.fluid_initial_count: int = 0
        """Particles active at the start."""
        self.fluid_x0: np.ndarray = np.zeros((0, 3), np.float32)
        """Initial positions [m], shape (capacity, 3), float32; inactive rows parked inside the domain."""
        self.fluid_v0: np.ndarray = np.zeros((0, 3), np.float32)
        """Initial velocities [m/s], shape (capacity, 3), float32."""
        self.fluid_particle_mass: float = 0.0
        """Mass of a particle [kg]: rho0 over the kernel sum of a rest lattice (the density kernel's)."""
        self.fluid_spacing: float = 0.0
        """Rest spacing s [m], eq. 7's rest distance eps."""
        self.fluid_smoothing_length: float = 0.0
        """Kernel support h [m]."""
        self.fluid_rest_density: float = 0.0
        """Rest density rho0 [kg/m^3]."""
        self.fluid_speed_of_sound: float = 0.0
        """Speed of sound c [m/s] of the Tait equation."""
        self.fluid_stiffness: float = 0.0
        """Tait stiffness B = rho0 c^2 / 7 [Pa]."""
        self.fluid_viscosity: float = 0.0
        """Dynamic viscosity mu [Pa s]."""
        self.fluid_max_density_error: float = 0.001
        """DFSPH: mean relative compression the constant-density solver stops at."""
        self.fluid_max_divergence_error: float = 0.001
        """DFSPH: mean dt |D rho / Dt| / rho0 the divergence solver stops at."""
        self.fluid_max_iterations: int = 100
        """DFSPH: iterations per solve at most."""
        self.fluid_cfl: float = 0.4
        """DFSPH: the step is cfl spacing / max speed, capped by ``dt``."""
        self.fluid_xsph: float = 0.0
        """DFSPH: XSPH velocity smoothing coefficient."""
        self.kernel_coefficients: tuple[float, float, float] = (0.0, 0.0, 0.0)
        """Poly6, spiky-gradient and viscosity-Laplacian normalisations at h (``sph_kernels``)."""
        self.cubic_coefficients: tuple[float, float] = (0.0, 0.0)
        """Cubic spline and its gradient's normalisations at h (``sph_kernels``)."""
        self.emitters: list[Emitter] = []
        """Nozzles (host), in the order their slots follow the initial particles."""
        self.emitter_disc_offsets: list[wp.array] = []
        """Each emitter's disc of offsets [m], shape (disc_count,), vec3."""

        # -- box walls: precomputed tables of eq. 7-9 against distance (``wall_tables``) --
        self.wall_table_inv_step: float = 0.0
        """Table entries per metre of wall distance [1/m]."""
        self.wall_density_table: wp.array | None = None
        """Eq. 9: the wall's density contribution [kg/m^3] by distance, shape (TABLE_SIZE,), float32."""
        self.wall_viscosity_table: wp.array | None = None
        """Eq. 8: the wall's viscosity weight [1/m^2] by distance, shape (TABLE_SIZE,), float32."""
        self.wall_pressure_table: wp.array | None = None
        """The wall's pressure-gradient weight [1/m] by distance, shape (TABLE_SIZE,), float32."""
        self.wall_gradient_table: wp.array | None = None
        """DFSPH: the wall's density gradient [kg/m^4] by distance, shape (TABLE_SIZE,), float32 (placeholder else)."""
        self.wall_edge_density_table: wp.array | None = None
        """DFSPH: density near an edge of two walls [kg/m^3], shape (TABLE_SIZE, TABLE_SIZE), float32."""
        self.wall_edge_gradient_table: wp.array | None = None
        """DFSPH: density gradient near an edge of two walls [kg/m^4], shape (TABLE_SIZE, TABLE_SIZE), float32."""
        self.wall_tables = None
        """The six tables above as kernels take them (``core.walls.WallTables``)."""

        # -- colliders (``collision``) --
        self.collider_count: int = 0
        """Solid obstacles."""
        self.colliders: list = []
        """Each obstacle's host description (``collision.shapes.BuiltCollider``)."""
        self.collider_params: wp.array | None = None
        """Each obstacle's shape and motion (``collision.colliders.ColliderParams``), None without colliders."""
        self.collider_meshes: list[wp.Mesh] = []
        """The ``wp.Mesh`` of each mesh obstacle, kept alive here."""

        # -- cloth (section 4; ``cloth``) --
        self.cloth_sheet_count: int = 0
        """Cloths (sheets and meshes)."""
        self.cloth_sheets: list = []
        """Each cloth as built (``cloth.sheet.BuiltSheet``), in model order."""
        self.cloth_vertex_count: int = 0
        """Cloth vertices of all cloths."""
        self.cloth_tri_count: int = 0
        """Cloth triangles of all cloths."""
        self.cloth_x0: np.ndarray = np.zeros((0, 3), np.float32)
        """Initial vertex positions [m], shape (vertex_count, 3), float32."""
        self.cloth_vertex_mass_np: np.ndarray = np.zeros(0)
        """Lumped vertex masses [kg], shape (vertex_count,), float64 (host)."""
        self.cloth_vertex_mass: wp.array | None = None
        """Lumped vertex masses [kg], shape (vertex_count,), float32."""
        self.cloth_inv_mass: wp.array | None = None
        """Inverse vertex masses [1/kg], 0 where pinned, shape (vertex_count,), float32."""
        self.cloth_pinned_np: np.ndarray = np.zeros(0, bool)
        """Pinned vertices, shape (vertex_count,), bool (host)."""
        self.cloth_damping_np: np.ndarray = np.zeros(0, np.float32)
        """Velocity damping of eq. 3 [1/s] per vertex, shape (vertex_count,), float32 (host)."""
        self.cloth_damping: wp.array | None = None
        """Velocity damping of eq. 3 [1/s] per vertex, shape (vertex_count,), float32."""
        self.cloth_tri_np: np.ndarray = np.zeros((0, 3), np.int32)
        """Triangles' vertex indices, shape (tri_count, 3), int32 (host)."""
        self.cloth_tri: wp.array | None = None
        """Triangles' vertex indices, shape (tri_count,), vec3i."""
        self.cloth_tri_sheet: wp.array | None = None
        """The cloth each triangle belongs to, shape (tri_count,), int32."""
        self.cloth_tri_boundary: wp.array | None = None
        """Bit k set where triangle edge k lies on the cloth's border, shape (tri_count,), int32."""
        self.cloth_sheet_axes: wp.array | None = None
        """Each cloth's local axes as rows, its rest normal last, shape (sheet_count,), mat33."""
        self.cloth_sheet_boxes: int = 0
        """1 where the cloths' bounds are taken along their own axes, 0 where the world box is the same."""
        self.cloth_grid_cell_size: float = 0.0
        """Harada 2007's centroid grid: cell size [m] such that the 27 cells hold a particle's closest centroid."""
        self.cloth_stable_dt: float = math.inf
        """The explicit springs' and bending's stable step [s] (inf without explicit cloth)."""

        # -- springs (eq. 4) of explicit cloths, as a per-vertex gather list (CSR, both directions) --
        self.cloth_spring_count: int = 0
        """Springs (each once)."""
        self.cloth_spring_pairs_np: np.ndarray = np.zeros((0, 2), np.int32)
        """Each spring's two vertices, shape (spring_count, 2), int32 (host)."""
        self.cloth_spring_rest_length_np: np.ndarray = np.zeros(0)
        """Each spring's rest length [m], shape (spring_count,), float64 (host)."""
        self.cloth_vertex_spring_start: wp.array | None = None
        """First gather entry of each vertex, shape (vertex_count + 1,), int32."""
        self.cloth_spring_neighbor: wp.array | None = None
        """The other vertex of each gather entry, shape (2 spring_count,), int32."""
        self.cloth_spring_rest_length: wp.array | None = None
        """Rest length [m] of each gather entry, shape (2 spring_count,), float32."""
        self.cloth_spring_stiffness: wp.array | None = None
        """Stiffness k [N/m] of each gather entry, shape (2 spring_count,), float32."""
        self.cloth_solver = None
        """The constraint, bending and strain-limit lists of all cloths (``cloth.solver.ClothSolverModel``)."""

        # -- cloth collision (``collision.cloth``) --
        self.cloth_thickness_np: np.ndarray = np.zeros(0, np.float32)
        """Collision thickness [m] per vertex, shape (vertex_count,), float32 (host)."""
        self.cloth_thickness: wp.array | None = None
        """Collision thickness [m] per vertex, shape (vertex_count,), float32."""
        self.cloth_friction: wp.array | None = None
        """Coulomb friction coefficient per vertex, shape (vertex_count,), float32."""
        self.cloth_vertex_sheet: wp.array | None = None
        """The cloth each vertex belongs to, shape (vertex_count,), int32."""
        self.cloth_sheet_self_collision_np: np.ndarray = np.zeros(0, np.int32)
        """1 where a cloth collides with itself, shape (sheet_count,), int32 (host)."""
        self.cloth_sheet_self_collision: wp.array | None = None
        """1 where a cloth collides with itself, shape (max(sheet_count, 1),), int32."""

        # -- wet cloth (``coupling.wetting``) --
        self.wet = None
        """The absorbent cloth's arrays (``coupling.wetting.WetModel``), None where every cloth is waterproof."""


class State:
    """What changes each step; a Simulator keeps two and swaps them after each step."""

    def __init__(self):
        self.fluid_x: wp.array | None = None
        """Positions [m], shape (capacity,), vec3; rows in cell order (``fluid_id`` gives each row's particle)."""
        self.fluid_v: wp.array | None = None
        """Velocities [m/s], shape (capacity,), vec3."""
        self.fluid_id: wp.array | None = None
        """Creation index of the particle held in each row, shape (capacity,), int32."""
        self.fluid_cloth_side: wp.array | None = None
        """Side of the nearest cloth each particle is kept on: 4 t + 2 (1 if it was in contact) + (1 if on the side
        the normal of its last nearest triangle t points to), -1 when no cloth is near; shape (capacity,), int32."""
        self.fluid_mass: wp.array | None = None
        """Each particle's mass [kg], shape (capacity,), float32, with wet cloth; else None (the model's mass)."""
        self.cloth_x: wp.array | None = None
        """Cloth vertex positions [m], shape (vertex_count,), vec3."""
        self.cloth_v: wp.array | None = None
        """Cloth vertex velocities [m/s] (eq. 3 in velocity form), shape (vertex_count,), vec3."""
        self.cloth_water: wp.array | None = None
        """Water held by each cloth vertex [kg], shape (vertex_count,), float32, with wet cloth; else None."""
        self.fluid_active_count: wp.array | None = None
        """Active particles (rows 0..n-1 of every fluid array), shape (1,), int32; shared by a simulator's states."""
        self.step_index: wp.array | None = None
        """Steps taken, shape (1,), int32; shared like ``fluid_active_count``."""
