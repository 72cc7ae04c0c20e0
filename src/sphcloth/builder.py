"""The ModelBuilder: collects fluid blocks, spheres, emitters, cloths and colliders on the host, validates them once,
and ``finalize(device)`` makes the Model on a Warp device.

Nothing is allocated while stepping: emitters get their inactive particle slots here. The builder's defaults are the
scene file's (``scene_schema``), so a model built from Python and one from a scene file that leaves a key out agree.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from . import model as model_module
from . import registry
from .cloth.mesh import ClothMesh, build_mesh, max_stable_dt_mesh
from .cloth.sheet import BuiltSheet, ClothSheet, build_sheet
from .cloth.solver import ClothSolverModel, spec_of
from .collision.cloth import default_thickness
from .collision.shapes import Collider, build_collider
from .core.structs import fill_struct
from .core.walls import WallTables
from .coupling.wetting import build_wet_model
from .model import Emitter, Model, ModelError
from .scene_schema import FluidConfig, SimulationConfig
from .sph_kernels import (
    cubic_coefficients,
    cubic_spline_gradient_np,
    cubic_spline_np,
    kernel_coefficients,
    poly6_np,
)
from .wall_tables import compute_edge_tables, compute_wall_gradient_table, compute_wall_tables, lattice_kernel_sum


def _default(config, key: str):
    """The scene file's default of ``key`` in ``config`` (a ``scene_schema`` table)."""
    return config.model_fields[key].default


DEFAULT_GRAVITY = tuple(_default(FluidConfig, "gravity"))
"""Gravity [m/s^2] where neither the scene nor the caller gives it."""


def disc_lattice(radius: float, spacing: float, direction: np.ndarray) -> np.ndarray:
    """Points of a square lattice of ``spacing`` inside a disc of ``radius`` normal to ``direction``."""
    n = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    k = int(math.floor(radius / spacing))
    pts = []
    for a in range(-k, k + 1):
        for b in range(-k, k + 1):
            if (a * a + b * b) * spacing * spacing <= radius * radius:
                pts.append(a * spacing * u + b * spacing * w)
    return np.array(pts, dtype=np.float64).reshape(-1, 3)


def lattice_in_box(lower, upper, spacing: float) -> np.ndarray:
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    counts = np.maximum(np.floor((upper - lower) / spacing + 1e-6).astype(int), 0)
    axes = [lower[k] + (np.arange(counts[k]) + 0.5) * spacing for k in range(3)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([a.ravel() for a in g], axis=1)


def lattice_in_sphere(center, radius: float, spacing: float) -> np.ndarray:
    center = np.asarray(center, float)
    box = lattice_in_box(center - radius, center + radius, spacing)
    return box[np.linalg.norm(box - center, axis=1) <= radius]


class ModelBuilder:
    """Collects the scene on the host; ``finalize(device)`` validates it and returns a Model."""

    def __init__(
        self,
        *,
        domain_lower,
        domain_upper,
        spacing: float,
        smoothing_ratio: float = _default(FluidConfig, "smoothing_ratio"),
        rest_density: float = _default(FluidConfig, "rest_density"),
        speed_of_sound: float = _default(FluidConfig, "speed_of_sound"),
        viscosity: float = _default(FluidConfig, "viscosity"),
        gravity=DEFAULT_GRAVITY,
        dt: float,
        seed: int = _default(SimulationConfig, "seed"),
        jitter: float = _default(SimulationConfig, "jitter"),
        coupling: str = registry.DEFAULTS["coupling"],
        cloth_collision: bool = _default(SimulationConfig, "cloth_collision"),
        pressure: str = registry.DEFAULTS["fluid_solver"],
        max_density_error: float = _default(FluidConfig, "max_density_error"),
        max_divergence_error: float = _default(FluidConfig, "max_divergence_error"),
        max_iterations: int = _default(FluidConfig, "max_iterations"),
        cfl: float = _default(FluidConfig, "cfl"),
        xsph: float = _default(FluidConfig, "xsph"),
    ):
        self.domain_lower = np.asarray(domain_lower, dtype=np.float64)
        self.domain_upper = np.asarray(domain_upper, dtype=np.float64)
        self.spacing = float(spacing)
        self.smoothing_ratio = float(smoothing_ratio)
        self.rest_density = float(rest_density)
        self.speed_of_sound = float(speed_of_sound)
        self.viscosity = float(viscosity)
        self.gravity = np.asarray(gravity, dtype=np.float64)
        self.dt = float(dt)
        self.seed = int(seed)
        self.jitter = float(jitter)
        self.coupling = self._registered("coupling", coupling, "coupling")
        self.cloth_collision = bool(cloth_collision)
        self.pressure = self._registered("fluid_solver", pressure, "pressure")
        self.max_density_error = float(max_density_error)
        self.max_divergence_error = float(max_divergence_error)
        self.max_iterations = int(max_iterations)
        self.cfl = float(cfl)
        self.xsph = float(xsph)
        self.fluid_points: list[np.ndarray] = []
        self.fluid_velocities: list[np.ndarray] = []
        self.emitters: list[Emitter] = []
        self.sheets: list[ClothSheet | ClothMesh] = []
        self.built_sheets: list[BuiltSheet | None] = []
        self.colliders: list[Collider] = []

    @staticmethod
    def _registered(kind: str, name: str, field: str) -> str:
        try:
            return registry.check(kind, name, field)
        except ValueError as e:
            raise ModelError(str(e)) from None

    @property
    def smoothing_length(self) -> float:
        return self.spacing * self.smoothing_ratio

    def add_fluid_block(self, lower, upper, velocity=(0.0, 0.0, 0.0)) -> int:
        """Fill the box [lower, upper] [m] with particles at the rest spacing; returns the particle count.

        Faces of the block that lie on a domain wall are moved in by half a spacing, so the outer particles sit at
        the wall's rest distance eps = s (eq. 7) rather than inside the penalty zone.
        """
        lower = np.maximum(np.asarray(lower, float), self.domain_lower)
        upper = np.minimum(np.asarray(upper, float), self.domain_upper)
        half = 0.5 * self.spacing
        lower = np.where(lower <= self.domain_lower + 1e-12, lower + half, lower)
        upper = np.where(upper >= self.domain_upper - 1e-12, upper - half, upper)
        pts = lattice_in_box(lower, upper, self.spacing)
        return self._add_points(pts, velocity)

    def add_fluid_sphere(self, center, radius: float, velocity=(0.0, 0.0, 0.0)) -> int:
        """Fill a ball [m] with particles at the rest spacing; returns the particle count."""
        pts = lattice_in_sphere(center, radius, self.spacing)
        return self._add_points(pts, velocity)

    def _add_points(self, pts, velocity) -> int:
        self.fluid_points.append(pts)
        self.fluid_velocities.append(np.broadcast_to(np.asarray(velocity, float), pts.shape).copy())
        return len(pts)

    def add_emitter(self, position, direction, radius: float, speed: float, capacity: int, start=0.0, stop=math.inf):
        """A nozzle at ``position`` [m] shooting along ``direction`` at ``speed`` [m/s] up to ``capacity`` particles."""
        direction = np.asarray(direction, float)
        norm = np.linalg.norm(direction)
        if norm == 0.0:
            raise ModelError("emitter.direction: [0, 0, 0] has no direction")
        direction = direction / norm
        emitter = Emitter(
            position=np.asarray(position, float),
            direction=direction,
            radius=float(radius),
            speed=float(speed),
            start=float(start),
            stop=float(stop),
            capacity=int(capacity),
            disc_offsets=disc_lattice(radius, self.spacing, direction),
            layer_spacing=self.spacing,
        )
        if len(emitter.disc_offsets) == 0:
            raise ModelError(f"emitter.radius: {radius} holds no particle at spacing {self.spacing}")
        self.emitters.append(emitter)
        return emitter

    def add_cloth_sheet(self, sheet: ClothSheet | ClothMesh, *, built: BuiltSheet | None = None):
        """Add a rectangular mass-spring sheet (``cloth.sheet.ClothSheet``) or a cloth from a triangle mesh file
        (``cloth.mesh.ClothMesh``); both become the same springs, masses and triangles. ``built``: the cloth as
        ``build_sheet`` / ``build_mesh`` made it already (a scene's checks build it once), else built here."""
        self.sheets.append(sheet)
        self.built_sheets.append(built)

    def add_collider(self, collider: Collider):
        """Add a solid obstacle (``collision.shapes.Collider``); fluid placed inside it is dropped by ``finalize``."""
        self.colliders.append(collider)

    @property
    def fluid_initial_count(self) -> int:
        return int(sum(len(p) for p in self.fluid_points))

    @property
    def fluid_capacity(self) -> int:
        return self.fluid_initial_count + sum(e.capacity for e in self.emitters)

    def finalize(self, device: str = "auto") -> Model:
        device = model_module.resolve_device(device)  # looked up when called: a test may redirect devices
        m = Model()
        m.device = device
        s, h = self.spacing, self.smoothing_length
        m.fluid_spacing = s
        m.fluid_smoothing_length = h
        m.fluid_rest_density = self.rest_density
        # mass such that a particle inside a rest lattice has exactly rho0 by summation
        # DFSPH sums density with the cubic spline, whose gradient it uses (sph_kernels)
        dfsph = self.pressure == "dfsph"
        density_kernel = cubic_spline_np if dfsph else poly6_np
        m.fluid_particle_mass = self.rest_density / lattice_kernel_sum(s, h, density_kernel)
        m.fluid_speed_of_sound = self.speed_of_sound
        m.fluid_stiffness = self.rest_density * self.speed_of_sound**2 / 7.0
        m.fluid_viscosity = self.viscosity
        m.gravity = self.gravity.copy()
        m.dt = self.dt
        m.coupling = self.coupling
        m.cloth_collision = self.cloth_collision
        m.fluid_pressure_solver = self.pressure
        m.fluid_max_density_error = self.max_density_error
        m.fluid_max_divergence_error = self.max_divergence_error
        m.fluid_max_iterations = self.max_iterations
        m.fluid_cfl = self.cfl
        m.fluid_xsph = self.xsph
        m.domain_lower = self.domain_lower.copy()
        m.domain_upper = self.domain_upper.copy()
        m.kernel_coefficients = kernel_coefficients(h)
        _, rho_wall, visc_wall, press_wall = compute_wall_tables(
            s, h, m.fluid_particle_mass, self.rest_density, density_kernel
        )
        m.wall_table_inv_step = (len(rho_wall) - 1) / h
        m.wall_density_table = wp.array(rho_wall, dtype=float, device=device)
        m.wall_viscosity_table = wp.array(visc_wall, dtype=float, device=device)
        m.wall_pressure_table = wp.array(press_wall, dtype=float, device=device)
        m.cubic_coefficients = cubic_coefficients(h)
        if dfsph:
            grad_wall = compute_wall_gradient_table(s, h, m.fluid_particle_mass, cubic_spline_gradient_np)
            rho_edge, grad_edge = compute_edge_tables(
                s, h, m.fluid_particle_mass, cubic_spline_np, cubic_spline_gradient_np
            )
        else:
            grad_wall, rho_edge, grad_edge = np.zeros(2), np.zeros((2, 2)), np.zeros((2, 2))
        m.wall_gradient_table = wp.array(grad_wall, dtype=float, device=device)
        m.wall_edge_density_table = wp.array(rho_edge, dtype=float, device=device)
        m.wall_edge_gradient_table = wp.array(grad_edge, dtype=float, device=device)
        m.wall_tables = fill_struct(WallTables, m, "wall")

        rng = np.random.default_rng(self.seed)
        initial = np.concatenate(self.fluid_points) if self.fluid_points else np.zeros((0, 3))
        initial_v = np.concatenate(self.fluid_velocities) if self.fluid_velocities else np.zeros((0, 3))
        if self.jitter > 0.0 and len(initial):
            initial = initial + rng.uniform(-self.jitter, self.jitter, initial.shape) * s
        if self.colliders:
            initial, initial_v = self._finalize_colliders(m, device, initial, initial_v)
        else:
            m.collider_count, m.colliders, m.collider_params, m.collider_meshes = 0, [], None, []
        capacity = len(initial) + sum(e.capacity for e in self.emitters)
        m.fluid_particle_capacity = capacity
        m.fluid_initial_count = len(initial)
        x0 = np.zeros((capacity, 3))
        v0 = np.zeros((capacity, 3))
        x0[: len(initial)] = initial
        v0[: len(initial)] = initial_v
        # inactive rows are never read until an emitter fills them (any emitter takes the front of the inactive
        # tail); they are parked at the emitters' nozzles only so that no row holds a point outside the domain
        slot = len(initial)
        for e in self.emitters:
            x0[slot : slot + e.capacity] = e.position
            slot += e.capacity
        m.fluid_x0 = x0.astype(np.float32)
        m.fluid_v0 = v0.astype(np.float32)
        m.emitters = self.emitters
        m.emitter_disc_offsets = [wp.array(e.disc_offsets, dtype=wp.vec3, device=device) for e in self.emitters]
        self._finalize_cloth(m, device)
        if m.wet is not None:
            # slots for the drips of the water the cloth may hold (``coupling.wetting``), parked mid-domain
            extra = m.wet.drip_slots
            centre = 0.5 * (self.domain_lower + self.domain_upper)
            m.fluid_x0 = np.concatenate([m.fluid_x0, np.tile(centre, (extra, 1)).astype(np.float32)])
            m.fluid_v0 = np.concatenate([m.fluid_v0, np.zeros((extra, 3), np.float32)])
            m.fluid_particle_capacity += extra
        return m

    def _finalize_colliders(self, m: Model, device, initial: np.ndarray, initial_v: np.ndarray):
        """Colliders onto the device; the fluid's initial particles closer to one than eq. 7's rest distance (one
        spacing, where the penalty would push them) are dropped, so fluid placed around a collider starts at rest."""
        from .collision.colliders import collider_distance_at, upload_colliders

        diagonal = float(np.linalg.norm(self.domain_upper - self.domain_lower))
        m.colliders = [build_collider(c, display_size=diagonal) for c in self.colliders]
        m.collider_count = len(m.colliders)
        m.collider_params, m.collider_meshes = upload_colliders(m.colliders, device)
        distance, _ = collider_distance_at(m.collider_params, initial, 0.0, self.spacing, device)
        keep = distance >= self.spacing
        return initial[keep], initial_v[keep]

    def _finalize_cloth(self, m: Model, device):
        built = [
            b if b is not None else build_mesh(s) if isinstance(s, ClothMesh) else build_sheet(s)
            for s, b in zip(self.sheets, self.built_sheets, strict=True)
        ]
        m.cloth_stable_dt = min((max_stable_dt_mesh(b) for b in built), default=math.inf)
        vertex_offset = 0
        x, mass, pinned, tri, tri_sheet, tri_boundary, damping = [], [], [], [], [], [], []
        springs, offsets = [], []
        specs = [spec_of(s) for s in self.sheets]
        for k, b in enumerate(built):
            offsets.append(vertex_offset)
            x.append(b.x)
            mass.append(b.mass)
            pinned.append(b.pinned)
            tri.append(b.tri + vertex_offset)
            tri_sheet.append(np.full(len(b.tri), k))
            tri_boundary.append(b.tri_boundary)
            damping.append(np.full(len(b.x), b.damping))
            if registry.get("cloth_solver", specs[k].solver).explicit_forces:  # else constraints (cloth.solver)
                springs.append((b.spring_i + vertex_offset, b.spring_j + vertex_offset, b.spring_rest, b.spring_k))
            vertex_offset += len(b.x)
        m.cloth_sheet_count = len(built)
        m.cloth_sheets = built
        m.cloth_vertex_count = vertex_offset
        m.cloth_tri_count = int(sum(len(t) for t in tri))
        cat = lambda a, shape, dt: np.concatenate(a).astype(dt) if a else np.zeros(shape, dt)  # noqa: E731
        m.cloth_x0 = cat(x, (0, 3), np.float32)
        m.cloth_vertex_mass_np = cat(mass, (0,), np.float64)
        m.cloth_pinned_np = cat(pinned, (0,), bool)
        m.cloth_tri_np = cat(tri, (0, 3), np.int32)
        m.cloth_damping_np = cat(damping, (0,), np.float32)
        inv_mass = np.where(m.cloth_pinned_np, 0.0, 1.0 / np.maximum(m.cloth_vertex_mass_np, 1e-30))
        m.cloth_inv_mass = wp.array(inv_mass.astype(np.float32), dtype=float, device=device)
        m.cloth_vertex_mass = wp.array(m.cloth_vertex_mass_np.astype(np.float32), dtype=float, device=device)
        m.cloth_damping = wp.array(m.cloth_damping_np, dtype=float, device=device)
        m.cloth_tri = wp.array(m.cloth_tri_np, dtype=wp.vec3i, device=device)
        m.cloth_tri_sheet = wp.array(cat(tri_sheet, (0,), np.int32), dtype=int, device=device)
        m.cloth_tri_boundary = wp.array(cat(tri_boundary, (0,), np.int32), dtype=int, device=device)
        self._finalize_cloth_collision(m, built, device)
        # rows: each sheet's local axes (its rest normal last), for bounds along them (coupling.compute_cloth_bounds)
        axes = [b.axes.T for b in built] or [np.eye(3)]
        m.cloth_sheet_axes = wp.array(np.array(axes, np.float32), dtype=wp.mat33, device=device)
        # one sheet along the world axes has the axis-aligned box for its own: its test would only cost time
        aligned = len(built) == 1 and np.allclose(np.abs(built[0].axes), np.eye(3))
        m.cloth_sheet_boxes = 0 if aligned else 1
        # springs as a per-vertex gather list (CSR), both directions, so spring forces need no atomics
        if springs:
            si = np.concatenate([s[0] for s in springs])
            sj = np.concatenate([s[1] for s in springs])
            rest = np.concatenate([s[2] for s in springs])
            stiff = np.concatenate([s[3] for s in springs])
        else:
            si = sj = np.zeros(0, np.int64)
            rest = stiff = np.zeros(0)
        src = np.concatenate([si, sj])
        dst = np.concatenate([sj, si])
        order = np.argsort(src, kind="stable")
        counts = np.bincount(src, minlength=m.cloth_vertex_count)
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        m.cloth_spring_count = len(si)
        m.cloth_spring_pairs_np = np.stack([si, sj], axis=1).astype(np.int32)
        m.cloth_spring_rest_length_np = rest
        m.cloth_vertex_spring_start = wp.array(start, dtype=int, device=device)
        m.cloth_spring_neighbor = wp.array(dst[order].astype(np.int32), dtype=int, device=device)
        m.cloth_spring_rest_length = wp.array(
            np.concatenate([rest, rest])[order].astype(np.float32), dtype=float, device=device
        )
        m.cloth_spring_stiffness = wp.array(
            np.concatenate([stiff, stiff])[order].astype(np.float32), dtype=float, device=device
        )
        m.cloth_solver = ClothSolverModel(built, specs, offsets, m.cloth_vertex_count, device)
        m.wet = build_wet_model(
            built,
            self.sheets,
            offsets,
            m.cloth_vertex_mass_np,
            m.fluid_particle_mass,
            m.dt,
            m.fluid_particle_capacity,
            device,
        )
        centroid_spacing = max((b.centroid_spacing for b in built), default=m.fluid_smoothing_length)
        # a particle within h of a flat sheet has its closest centroid within sqrt(h^2 + r^2), r the farthest a point
        # of the sheet lies from every centroid: 0.527 of a square quad's side for two triangles per quad (sampled);
        # 0.75 leaves 40 % for stretch and shear. That distance is one voxel, so the 27 voxels hold the centroid.
        m.cloth_grid_cell_size = math.sqrt(m.fluid_smoothing_length**2 + (0.75 * centroid_spacing) ** 2)

    def _finalize_cloth_collision(self, m: Model, built, device):
        """Per-vertex thickness [m], friction and cloth index, per-cloth self-collision (``collision.cloth``)."""
        thickness, friction, flags = [], [], []
        for k, (sheet, b) in enumerate(zip(self.sheets, built, strict=True)):
            h = sheet.thickness if sheet.thickness is not None else default_thickness(b.x, b.tri)
            if not (math.isfinite(h) and h > 0.0):
                raise ModelError(f"cloth.{k}.thickness: {h} must be a positive length [m]")
            if not (math.isfinite(sheet.friction) and sheet.friction >= 0.0):
                raise ModelError(f"cloth.{k}.friction: {sheet.friction} must be a non-negative coefficient")
            thickness.append(np.full(len(b.x), h))
            friction.append(np.full(len(b.x), sheet.friction))
            flags.append(int(bool(sheet.self_collision)))
        cat = lambda a, dt: np.concatenate(a).astype(dt) if a else np.zeros(0, dt)  # noqa: E731
        sheet_of_vertex = [np.full(len(b.x), k) for k, b in enumerate(built)]
        m.cloth_thickness_np = cat(thickness, np.float32)
        m.cloth_sheet_self_collision_np = np.array(flags, np.int32)
        m.cloth_vertex_sheet = wp.array(cat(sheet_of_vertex, np.int32), dtype=int, device=device)
        m.cloth_thickness = wp.array(m.cloth_thickness_np, dtype=float, device=device)
        m.cloth_friction = wp.array(cat(friction, np.float32), dtype=float, device=device)
        m.cloth_sheet_self_collision = wp.array(
            m.cloth_sheet_self_collision_np if flags else np.zeros(1, np.int32), dtype=int, device=device
        )
