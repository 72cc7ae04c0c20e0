"""The scene file's schema (pydantic, strict: unknown keys and wrong types rejected), its limits and defaults;
``scene`` loads, checks and builds scenes with it."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator

from .cloth.materials import MATERIAL_NAMES, MATERIALS
from .cloth.sheet import PIN_NAMES, ClothSheet
from .collision.config import ColliderConfig
from .registry import DEFAULTS, names

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)]
CFL_NUMBER = 0.4
MAX_SCENE_FILE_BYTES = 1 << 20
DEFAULT_MAX_STRAIN = math.inf
MAX_SHEET_VERTICES = 1 << 20
"""A sheet's vertex limit: larger sheets take minutes to build on the host (``benchmarks/RESULTS.md``)."""
BYTES_PER_PARTICLE = 4096
"""Host memory a fluid particle costs a run at its peak [B], rounded up from the peak RSS of an exporting run."""
BYTES_PER_CLOTH_VERTEX = 2048
"""Host memory per cloth vertex [B]: building a sheet's peak, with the model's and the states' arrays on top."""
BASE_BYTES = 256 << 20
"""What a run costs before its first particle [B]: Python, Warp, VTK."""
# the viscosity number below which a WCSPH column at rest goes unstable (benchmarks/RESULTS.md)
MIN_VISCOSITY_NUMBER = 0.002


class SceneError(ValueError):
    """A scene that cannot be run; the message is one line naming the field and the value."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


def registered(kind: str, value: str) -> str:
    """``value`` if ``sphcloth.registry`` knows it as a ``kind``, else the error a scene reports."""
    if value not in names(kind):
        raise ValueError(f"not one of {', '.join(repr(n) for n in names(kind))}")
    return value


class SimulationConfig(Strict):
    dt: PositiveFloat = Field(description="time step [s] at fluid.particle_count particles")
    frame_rate: PositiveFloat = Field(30.0, description="output frames per second of simulated time [1/s]")
    frames: Annotated[int, Field(gt=0)] = Field(150, description="output frames of a run (--frames overrides)")
    seed: Annotated[int, Field(ge=0, lt=2**63)] = Field(0, description="seed of the initial position jitter")
    jitter: Annotated[float, Field(ge=0, le=0.5)] = Field(0.0, description="initial jitter, fraction of the spacing")
    coupling: str = Field(
        DEFAULTS["coupling"],
        description="particle-cloth coupling, a name in sphcloth.registry: the exact closest point (default) or the "
        "paper's approximation (harada2007)",
    )
    cloth_collision: bool = Field(
        True, description="cloth against itself (per cloth: self_collision) and other cloth; off: no such phase"
    )

    @field_validator("coupling")
    @classmethod
    def _coupling(cls, v):
        return registered("coupling", v)


class Box(Strict):
    """An axis-aligned box [m] whose upper corner must lie above its lower corner on every axis."""

    lower: Vec3 = Field(description="lower corner (x, y, z) [m]")
    upper: Vec3 = Field(description="upper corner (x, y, z) [m], above lower on every axis")

    @model_validator(mode="after")
    def _ordered(self):
        for k, axis in enumerate("xyz"):
            if self.upper[k] <= self.lower[k]:
                raise ValueError(f"upper.{axis} = {self.upper[k]} must be above lower.{axis} = {self.lower[k]}")
        return self


class DomainConfig(Box):
    pass


class FluidBlock(Box):
    velocity: Vec3 = Field([0.0, 0.0, 0.0], description="initial velocity of the block's particles [m/s]")


class FluidSphere(Strict):
    center: Vec3 = Field(description="centre of the ball of fluid [m]")
    radius: PositiveFloat = Field(description="radius of the ball [m]")
    velocity: Vec3 = Field([0.0, 0.0, 0.0], description="initial velocity of the ball's particles [m/s]")


class EmitterConfig(Strict):
    position: Vec3 = Field(description="centre of the nozzle's disc [m]")
    direction: Vec3 = Field(description="direction the fluid leaves in (any length, not zero)")
    radius: PositiveFloat = Field(description="radius of the nozzle's disc [m]")
    speed: PositiveFloat = Field(description="speed of the emitted fluid [m/s]")
    start: NonNegativeFloat = Field(0.0, description="time the emitter opens [s]")
    stop: PositiveFloat | None = Field(
        None, description="time the emitter closes [s]; unset: when its particles run out"
    )
    share: PositiveFloat = Field(1.0, description="share of the particles left after blocks and spheres")

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v):
        if all(c == 0.0 for c in v):
            raise ValueError("direction must not be [0, 0, 0]")
        return v


class FluidConfig(Strict):
    particle_count: Annotated[int, Field(gt=0)] = Field(
        description="fluid particles the scene is made for (--particles rescales spacing and dt)"
    )
    spacing: PositiveFloat = Field(description="rest spacing of the particle lattice [m] at particle_count")
    smoothing_ratio: Annotated[float, Field(ge=1.5, le=4.0)] = Field(
        2.0, description="smoothing length h over the spacing (h = smoothing_ratio x spacing)"
    )
    rest_density: PositiveFloat = Field(1000.0, description="rest density rho0 [kg/m^3]")
    speed_of_sound: PositiveFloat = Field(
        20.0, description="wcsph: speed of sound c of the Tait equation [m/s]; sets the stiffness and the stable dt"
    )
    viscosity: NonNegativeFloat = Field(
        1.0, description="dynamic viscosity mu [Pa s]; wcsph needs at least 0.002 rho0 c h"
    )
    gravity: Vec3 = Field([0.0, 0.0, -9.81], description="gravitational acceleration [m/s^2]")
    blocks: list[FluidBlock] = Field([], description="boxes filled with fluid at the start")
    spheres: list[FluidSphere] = Field([], description="balls of fluid at the start")
    emitters: list[EmitterConfig] = Field([], description="nozzles that emit fluid during the run")
    pressure: str = Field(
        DEFAULTS["fluid_solver"],
        description="pressure solver, a name in sphcloth.registry: weakly compressible (wcsph: Tait, the paper's) or "
        "divergence-free (dfsph)",
    )
    max_density_error: Annotated[float, Field(gt=0, le=0.1)] = Field(
        0.001, description="dfsph: mean compression the constant-density solver stops at (0.001 = 0.1 %)"
    )
    max_divergence_error: Annotated[float, Field(gt=0, le=0.1)] = Field(
        0.001, description="dfsph: mean dt |D rho / Dt| / rho0 the divergence solver stops at"
    )
    max_iterations: Annotated[int, Field(ge=1, le=10000)] = Field(100, description="dfsph: iterations per solve")
    cfl: Annotated[float, Field(gt=0, le=1.0)] = Field(
        0.4, description="dfsph: dt = cfl spacing / max speed, capped by simulation.dt"
    )
    xsph: Annotated[float, Field(ge=0, le=0.5)] = Field(
        0.01,
        description="dfsph: XSPH velocity smoothing coefficient (0: the physical viscosity alone; Models: its "
        "effective viscosity)",
    )

    @field_validator("pressure")
    @classmethod
    def _pressure(cls, v):
        return registered("fluid_solver", v)

    @model_validator(mode="after")
    def _dfsph_only(self):
        if self.pressure != "dfsph":
            for key in DFSPH_ONLY:
                if key in self.model_fields_set:
                    raise ValueError(f"{key} applies to pressure = 'dfsph' only (pressure is '{self.pressure}')")
        return self


DFSPH_ONLY = ("max_density_error", "max_divergence_error", "max_iterations", "cfl", "xsph")


_SHEET = ClothSheet()
"""The cloth dataclasses' defaults, which a ``[[cloth]]`` table that leaves a key out takes too."""

MESH_ONLY = ("mesh", "scale", "pin_vertices", "pin_box")
SHEET_ONLY = ("resolution", "size", "pin")


class ClothConfig(Strict):
    """A rectangular sheet (``resolution``, ``size``, ``pin``) or a triangle mesh from a file (``mesh``, ``scale``,
    ``pin_vertices``, ``pin_box``); the rest applies to both. ``mesh`` is relative to the scene file."""

    mesh: str | None = Field(
        None,
        description="triangle mesh file (OBJ, PLY, STL, USD), relative to the scene file; unset: a rectangular sheet",
    )
    scale: PositiveFloat | Annotated[list[PositiveFloat], Field(min_length=3, max_length=3)] = Field(
        1.0, description="mesh: scale factor, one or per axis [x, y, z]"
    )
    pin_vertices: list[Annotated[int, Field(ge=0)]] = Field(
        [], description="mesh: indices of the file's vertices to pin"
    )
    pin_box: Box | None = Field(None, description="mesh: pin every vertex inside this box [m], after placement")
    resolution: Annotated[list[Annotated[int, Field(ge=2, le=4096)]], Field(min_length=2, max_length=2)] = Field(
        [65, 65], description="sheet: vertices along x and y"
    )
    size: Vec2 = Field([1.0, 1.0], description="sheet: side lengths along x and y [m]")
    center: Vec3 = Field(description="where the sheet's centre (a mesh's bounding-box centre) goes [m]")
    rotation: Vec3 = Field([0.0, 0.0, 0.0], description="Euler angles about x, then y, then z [deg]")
    areal_density: PositiveFloat = Field(_SHEET.areal_density, description="mass per area [kg/m^2]")
    stretch_stiffness: PositiveFloat = Field(
        _SHEET.stretch_stiffness, description="spring constant of the edge (adjacent) springs [N/m]"
    )
    shear_stiffness: PositiveFloat = Field(
        _SHEET.shear_stiffness, description="spring constant of the diagonal (shear) springs [N/m]"
    )
    damping: NonNegativeFloat = Field(
        _SHEET.damping, description="velocity damping rate [1/s] (eq. 3's factor exp(-damping dt))"
    )
    pin: str | list[Annotated[list[int], Field(min_length=2, max_length=2)]] = Field(
        "corners",
        description="sheet: pinned vertices, one of none, corners, all, edge-x0, edge-x1, edge-y0, edge-y1, edges, "
        "or a list of [i, j]",
    )
    material: Literal[MATERIAL_NAMES] | None = Field(
        None, description="fabric preset that fills the cloth-model keys left out (cloth.materials); unset: none"
    )
    solver: str = Field(
        DEFAULTS["cloth_solver"], description="cloth model, a name in sphcloth.registry: mass-spring or xpbd"
    )
    bend_stiffness: NonNegativeFloat = Field(0.0, description="bending stiffness D [N m]; 0: no bending resistance")
    max_strain: Annotated[float, Field(gt=0.0)] = Field(
        DEFAULT_MAX_STRAIN, description="strain limit: no edge longer than (1 + max_strain) x rest; inf: no limit"
    )
    max_compression: Annotated[float, Field(gt=0.0)] = Field(
        math.inf, description="compression limit: no edge shorter than (1 - max_compression) x rest; inf: no limit"
    )
    iterations: Annotated[int, Field(ge=1, le=200)] = Field(10, description="xpbd: constraint sweeps a step")
    strain_iterations: Annotated[int, Field(ge=0, le=200)] = Field(4, description="strain-limiting sweeps a step")

    @model_validator(mode="before")
    @classmethod
    def _material(cls, data):
        # a preset fills the keys the table does not set (cloth.materials)
        if isinstance(data, dict) and data.get("material") in MATERIALS:
            data = {**MATERIALS[data["material"]], **data}
        return data

    self_collision: bool = Field(True, description="collide with itself (other cloths are always collided with)")
    thickness: PositiveFloat | None = Field(None, description="collision thickness [m]; default half the mean edge")
    friction: NonNegativeFloat = Field(0.3, description="Coulomb friction coefficient of cloth-cloth contact")
    absorbency: NonNegativeFloat = Field(
        0.0, description="water held at saturation [kg per kg of dry cloth]; 0: waterproof (cloth.wetting)"
    )
    absorption_rate: PositiveFloat = Field(
        20.0, description="share of a touching particle's mass soaked up a second [1/s]"
    )
    wicking: NonNegativeFloat = Field(2.0e-4, description="diffusion coefficient of the water along the cloth [m^2/s]")
    drainage: NonNegativeFloat = Field(5.0e-3, description="speed at which held water runs down a vertical cloth [m/s]")
    drip_threshold: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.9, description="saturation above which water drips out of the cloth"
    )

    @field_validator("solver")
    @classmethod
    def _solver(cls, v):
        return registered("cloth_solver", v)

    @field_validator("pin")
    @classmethod
    def _pin(cls, v):
        if isinstance(v, str) and v not in PIN_NAMES:
            raise ValueError(f"'{v}' is not one of {', '.join(PIN_NAMES)} or a list of [i, j]")
        return v

    @model_validator(mode="after")
    def _sheet_or_mesh(self):
        given = self.model_fields_set
        wrong = [k for k in (SHEET_ONLY if self.mesh is not None else MESH_ONLY[1:]) if k in given]
        if wrong:
            kind = "a mesh cloth (mesh = ...)" if self.mesh is not None else "a sheet (no mesh)"
            raise ValueError(f"{wrong[0]} does not apply to {kind}")
        return self


class Scene(Strict):
    name: str = Field(description="the scene's name: runs go to runs/<name>")
    description: str = Field("", description="one line that sphcloth scenes prints")
    simulation: SimulationConfig = Field(description="time step, output frames and the coupling")
    domain: DomainConfig = Field(description="the box the fluid is held in; its walls are the domain's faces")
    fluid: FluidConfig = Field(description="the fluid: its particles, material, solver and where it starts")
    cloth: list[ClothConfig] = Field([], description="cloth sheets or meshes, one table each")
    colliders: list[ColliderConfig] = Field([], description="solid obstacles, one table each")
    _built_cloth: dict = PrivateAttr(default_factory=dict)
    """Each cloth as built (``scene.built_cloth``), by its table's JSON: a cloth is read and built once per scene."""
