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
    frames: Annotated[int, Field(gt=0)] = Field(150, description="output frames of a run")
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

    lower: Vec3
    upper: Vec3

    @model_validator(mode="after")
    def _ordered(self):
        for k, axis in enumerate("xyz"):
            if self.upper[k] <= self.lower[k]:
                raise ValueError(f"upper.{axis} = {self.upper[k]} must be above lower.{axis} = {self.lower[k]}")
        return self


class DomainConfig(Box):
    pass


class FluidBlock(Box):
    velocity: Vec3 = [0.0, 0.0, 0.0]


class FluidSphere(Strict):
    center: Vec3
    radius: PositiveFloat
    velocity: Vec3 = [0.0, 0.0, 0.0]


class EmitterConfig(Strict):
    position: Vec3
    direction: Vec3
    radius: PositiveFloat
    speed: PositiveFloat
    start: NonNegativeFloat = 0.0
    stop: PositiveFloat | None = None
    share: PositiveFloat = Field(1.0, description="share of the particles left after blocks and spheres")

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v):
        if all(c == 0.0 for c in v):
            raise ValueError("direction must not be [0, 0, 0]")
        return v


class FluidConfig(Strict):
    particle_count: Annotated[int, Field(gt=0)]
    spacing: PositiveFloat
    smoothing_ratio: Annotated[float, Field(ge=1.5, le=4.0)] = 2.0
    rest_density: PositiveFloat = 1000.0
    speed_of_sound: PositiveFloat = 20.0
    viscosity: NonNegativeFloat = 1.0
    gravity: Vec3 = [0.0, 0.0, -9.81]
    blocks: list[FluidBlock] = []
    spheres: list[FluidSphere] = []
    emitters: list[EmitterConfig] = []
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
        description="dfsph: XSPH velocity smoothing coefficient (0: the physical viscosity alone; README: its "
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

    mesh: str | None = None
    scale: PositiveFloat | Annotated[list[PositiveFloat], Field(min_length=3, max_length=3)] = 1.0
    pin_vertices: list[Annotated[int, Field(ge=0)]] = []
    pin_box: Box | None = None
    resolution: Annotated[list[Annotated[int, Field(ge=2, le=4096)]], Field(min_length=2, max_length=2)] = [65, 65]
    size: Vec2 = [1.0, 1.0]
    center: Vec3
    rotation: Vec3 = [0.0, 0.0, 0.0]
    areal_density: PositiveFloat = _SHEET.areal_density
    stretch_stiffness: PositiveFloat = _SHEET.stretch_stiffness
    shear_stiffness: PositiveFloat = _SHEET.shear_stiffness
    damping: NonNegativeFloat = _SHEET.damping
    pin: str | list[Annotated[list[int], Field(min_length=2, max_length=2)]] = "corners"
    material: Literal[MATERIAL_NAMES] | None = None
    solver: str = Field(
        DEFAULTS["cloth_solver"], description="cloth model, a name in sphcloth.registry: mass-spring or xpbd"
    )
    bend_stiffness: NonNegativeFloat = 0.0
    max_strain: Annotated[float, Field(gt=0.0)] = DEFAULT_MAX_STRAIN
    max_compression: Annotated[float, Field(gt=0.0)] = math.inf
    iterations: Annotated[int, Field(ge=1, le=200)] = 10
    strain_iterations: Annotated[int, Field(ge=0, le=200)] = 4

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
    name: str
    description: str = ""
    simulation: SimulationConfig
    domain: DomainConfig
    fluid: FluidConfig
    cloth: list[ClothConfig] = []
    colliders: list[ColliderConfig] = []
    _built_cloth: dict = PrivateAttr(default_factory=dict)
    """Each cloth as built (``scene.built_cloth``), by its table's JSON: a cloth is read and built once per scene."""
