"""Scene files: TOML validated strictly (pydantic, unknown keys rejected), then built into a ModelBuilder.

Every error becomes one line naming the field and the value (``SceneError``). A scene states its fluid resolution as
``fluid.particle_count`` at ``fluid.spacing`` with time step ``simulation.dt``; asking for another particle count
(``--particles``) keeps the geometry and rescales the spacing by (N0 / N)^(1/3), and the time step with it, since the
CFL limit 0.4 h / c scales with the spacing.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .cloth.sheet import PIN_NAMES, ClothSheet, max_stable_dt
from .model import ModelBuilder

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)]
CFL_NUMBER = 0.4
# measured on a column at rest (h = 2 cm, c = 15 m/s): stable at mu = 1 Pa s (0.0033 rho0 c h), violent at 0.2
MIN_VISCOSITY_NUMBER = 0.002


class SceneError(ValueError):
    """A scene that cannot be run; the message is one line naming the field and the value."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class SimulationConfig(Strict):
    dt: PositiveFloat = Field(description="time step [s] at fluid.particle_count particles")
    frame_rate: PositiveFloat = Field(30.0, description="output frames per second of simulated time [1/s]")
    frames: Annotated[int, Field(gt=0)] = Field(150, description="output frames of a run")
    seed: int = Field(0, description="seed of the initial position jitter")
    jitter: Annotated[float, Field(ge=0, le=0.5)] = Field(0.0, description="initial jitter, fraction of the spacing")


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
    pressure: Literal["wcsph"] = "wcsph"


class ClothConfig(Strict):
    resolution: Annotated[list[Annotated[int, Field(ge=2, le=4096)]], Field(min_length=2, max_length=2)] = [65, 65]
    size: Vec2 = [1.0, 1.0]
    center: Vec3
    rotation: Vec3 = [0.0, 0.0, 0.0]
    areal_density: PositiveFloat = 2.0
    stretch_stiffness: PositiveFloat = 2000.0
    shear_stiffness: PositiveFloat = 1000.0
    damping: NonNegativeFloat = 1.0
    pin: str | list[Annotated[list[int], Field(min_length=2, max_length=2)]] = "corners"

    @field_validator("pin")
    @classmethod
    def _pin(cls, v):
        if isinstance(v, str) and v not in PIN_NAMES:
            raise ValueError(f"'{v}' is not one of {', '.join(PIN_NAMES)} or a list of [i, j]")
        return v


class Scene(Strict):
    name: str
    description: str = ""
    simulation: SimulationConfig
    domain: DomainConfig
    fluid: FluidConfig
    cloth: list[ClothConfig] = []


def _format_validation_error(err: ValidationError, source: str) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"])
    msg = e["msg"].removeprefix("Value error, ")
    value = e.get("input")
    if e["type"] == "extra_forbidden":
        return f"{source}: unknown key '{loc}'"
    if e["type"] == "missing":
        return f"{source}: missing key '{loc}'"
    return f"{source}: {loc}: {msg} (got {value!r})"


def shipped_scenes() -> dict[str, Path]:
    """Scenes shipped with the package, by name."""
    folder = resources.files("sphcloth") / "scenes"
    return {p.name.removesuffix(".toml"): Path(str(p)) for p in folder.iterdir() if p.name.endswith(".toml")}


def load_scene(name_or_path: str | Path) -> Scene:
    """Load a shipped scene by name, or a TOML file by path, and validate it (raises SceneError)."""
    path = Path(name_or_path)
    shipped = shipped_scenes()
    if not path.exists() and str(name_or_path) in shipped:
        path = shipped[str(name_or_path)]
    if not path.exists():
        raise SceneError(
            f"scene: '{name_or_path}' is neither a file nor a shipped scene ({', '.join(sorted(shipped))})"
        )
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML: {e}") from None
    return parse_scene(data, source=str(path))


def parse_scene(data: dict, source: str = "scene") -> Scene:
    try:
        scene = Scene.model_validate(data)
    except ValidationError as e:
        raise SceneError(_format_validation_error(e, source)) from None
    check_scene(scene, source)
    return scene


def resolution(scene: Scene, particles: int | None = None) -> tuple[int, float, float]:
    """(particle_count, spacing [m], dt [s]) for ``particles`` (default: the scene's own count).

    The spacing scales as (N0 / N)^(1/3); in a scene without emitters it is then tuned so the blocks and spheres
    hold as close to N particles as the lattice allows. The time step scales with the spacing (CFL) but never above
    90 % of a cloth sheet's own stability limit, which does not depend on the fluid.
    """
    n0 = scene.fluid.particle_count
    n = n0 if particles is None else int(particles)
    spacing = scene.fluid.spacing * (n0 / n) ** (1.0 / 3.0)
    if not scene.fluid.emitters:
        spacing = _spacing_for_count(scene, n, spacing)
    scale = spacing / scene.fluid.spacing
    dt = scene.simulation.dt * scale
    if scale > 1.0 and scene.cloth:
        cloth_limit = 0.9 * min(max_stable_dt(_sheet(c)) for c in scene.cloth)
        dt = max(scene.simulation.dt, min(dt, cloth_limit))
    return n, spacing, dt


def _fill_count(scene: Scene, spacing: float) -> int:
    f = scene.fluid
    builder = ModelBuilder(domain_lower=scene.domain.lower, domain_upper=scene.domain.upper, spacing=spacing, dt=1.0)
    for b in f.blocks:
        builder.add_fluid_block(b.lower, b.upper)
    for s in f.spheres:
        builder.add_fluid_sphere(s.center, s.radius)
    return builder.fluid_initial_count


def _spacing_for_count(scene: Scene, n: int, guess: float) -> float:
    """Bisection on the spacing for the fill count nearest n (the count falls as the spacing grows)."""
    lo, hi = 0.8 * guess, 1.25 * guess
    best = (abs(_fill_count(scene, guess) - n), guess)
    for _ in range(24):
        if best[0] == 0:
            break
        mid = 0.5 * (lo + hi)
        count = _fill_count(scene, mid)
        if abs(count - n) < best[0]:
            best = (abs(count - n), mid)
        if count > n:
            lo = mid
        else:
            hi = mid
    return best[1]


def stable_dt_limits(scene: Scene, spacing: float) -> dict[str, float]:
    """Upper bounds on the time step [s]: CFL on the speed of sound, gravity, viscosity and each sheet's springs."""
    f = scene.fluid
    h = spacing * f.smoothing_ratio
    g = float(np.linalg.norm(f.gravity))
    limits = {"speed_of_sound": CFL_NUMBER * h / f.speed_of_sound}
    if g > 0:
        limits["gravity"] = 0.25 * math.sqrt(h / g)
    if f.viscosity > 0:
        limits["viscosity"] = 0.125 * h * h * f.rest_density / f.viscosity
    for k, c in enumerate(scene.cloth):
        limits[f"cloth[{k}]"] = max_stable_dt(_sheet(c))
    return limits


def _inside(point, lower, upper) -> bool:
    return all(lower[k] <= point[k] <= upper[k] for k in range(3))


def check_scene(scene: Scene, source: str = "scene", particles: int | None = None):
    """Cross-field checks: objects inside the domain, a time step within the stable limit."""
    if particles is not None and particles <= 0:
        raise SceneError(f"particles: {particles} must be a positive count")
    lo, hi = scene.domain.lower, scene.domain.upper
    f = scene.fluid
    for k, b in enumerate(f.blocks):
        for name, p in (("lower", b.lower), ("upper", b.upper)):
            if not _inside(p, lo, hi):
                raise SceneError(
                    f"{source}: fluid.blocks.{k}.{name}: {list(p)} is outside the domain {list(lo)}..{list(hi)}"
                )
    for k, s in enumerate(f.spheres):
        if not (_inside(np.subtract(s.center, s.radius), lo, hi) and _inside(np.add(s.center, s.radius), lo, hi)):
            raise SceneError(
                f"{source}: fluid.spheres.{k}: center {list(s.center)} radius {s.radius} is outside the domain"
            )
    for k, e in enumerate(f.emitters):
        if not _inside(e.position, lo, hi):
            raise SceneError(f"{source}: fluid.emitters.{k}.position: {list(e.position)} is outside the domain")
    for k, c in enumerate(scene.cloth):
        sheet = _sheet(c)
        try:
            from .cloth.sheet import build_sheet

            x = build_sheet(sheet).x
        except ValueError as e:
            raise SceneError(f"{source}: cloth.{k}.{e}") from None
        outside = [p for p in x[[0, c.resolution[1] - 1, -c.resolution[1], -1]] if not _inside(p, lo, hi)]
        if outside:
            raise SceneError(f"{source}: cloth.{k}: corner {np.round(outside[0], 4).tolist()} is outside the domain")
    n, spacing, dt = resolution(scene, particles)
    h = spacing * f.smoothing_ratio
    viscosity_floor = MIN_VISCOSITY_NUMBER * f.rest_density * f.speed_of_sound * h
    if f.viscosity < viscosity_floor:
        raise SceneError(
            f"{source}: fluid.viscosity: {f.viscosity:.4g} Pa s is below {viscosity_floor:.3g} Pa s = "
            f"{MIN_VISCOSITY_NUMBER} rho0 c h, under which the weakly compressible fluid does not damp its own "
            f"acoustic modes and goes unstable" + (f" at {n} particles" if particles is not None else "")
        )
    for name, limit in stable_dt_limits(scene, spacing).items():
        if dt > limit * (1.0 + 1e-9):
            scaled = "" if dt == scene.simulation.dt else f" ({dt:.4g} s at {n} particles, spacing {spacing:.4g} m)"
            raise SceneError(
                f"{source}: simulation.dt: {scene.simulation.dt:.4g} s{scaled} exceeds the stable limit "
                f"{limit:.4g} s set by {name}"
            )
    if not f.blocks and not f.spheres and not f.emitters:
        raise SceneError(f"{source}: fluid: no blocks, spheres or emitters (got none)")


def _sheet(c: ClothConfig) -> ClothSheet:
    return ClothSheet(
        resolution=c.resolution,
        size=c.size,
        center=c.center,
        rotation=c.rotation,
        areal_density=c.areal_density,
        stretch_stiffness=c.stretch_stiffness,
        shear_stiffness=c.shear_stiffness,
        damping=c.damping,
        pin=c.pin if isinstance(c.pin, str) else [list(p) for p in c.pin],
    )


def build_model_builder(scene: Scene, *, particles: int | None = None, seed: int | None = None) -> ModelBuilder:
    """A ModelBuilder holding the scene at ``particles`` fluid particles (default: the scene's count)."""
    check_scene(scene, particles=particles)
    n, spacing, dt = resolution(scene, particles)
    f = scene.fluid
    builder = ModelBuilder(
        domain_lower=scene.domain.lower,
        domain_upper=scene.domain.upper,
        spacing=spacing,
        smoothing_ratio=f.smoothing_ratio,
        rest_density=f.rest_density,
        speed_of_sound=f.speed_of_sound,
        viscosity=f.viscosity,
        gravity=f.gravity,
        dt=dt,
        seed=scene.simulation.seed if seed is None else seed,
        jitter=scene.simulation.jitter,
    )
    for b in f.blocks:
        builder.add_fluid_block(b.lower, b.upper, b.velocity)
    for s in f.spheres:
        builder.add_fluid_sphere(s.center, s.radius, s.velocity)
    remaining = n - builder.fluid_initial_count
    if f.emitters:
        if remaining <= 0:
            raise SceneError(
                f"fluid.particle_count: {n} leaves no particles for the emitters after "
                f"{builder.fluid_initial_count} in blocks and spheres"
            )
        shares = np.array([e.share for e in f.emitters])
        budgets = np.floor(remaining * shares / shares.sum()).astype(int)
        budgets[-1] += remaining - budgets.sum()
        for e, budget in zip(f.emitters, budgets, strict=True):
            builder.add_emitter(
                e.position, e.direction, e.radius, e.speed, int(budget), e.start, math.inf if e.stop is None else e.stop
            )
    for c in scene.cloth:
        builder.add_cloth_sheet(_sheet(c))
    return builder
