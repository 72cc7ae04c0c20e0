"""Scene files: TOML validated strictly (pydantic, unknown keys rejected), then built into a ModelBuilder.

Every error becomes one line naming the field and the value (``SceneError``). A scene states its fluid resolution as
``fluid.particle_count`` at ``fluid.spacing`` with time step ``simulation.dt``; asking for another particle count
(``--particles``) keeps the geometry and rescales the spacing by (N0 / N)^(1/3), and the time step with it, since the
CFL limit 0.4 h / c scales with the spacing. The schema itself is ``scene_schema``.
"""

from __future__ import annotations

import functools
import math
import os
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from . import registry
from .builder import ModelBuilder
from .cloth.bending import explicit_bending_stable_dt
from .cloth.mesh import ClothMesh, build_mesh, max_stable_dt_mesh
from .cloth.sheet import BuiltSheet, ClothSheet, build_sheet, max_stable_dt, pinned_mask, sheet_corners
from .cloth.spec import PlacedClothSpec, spec_keys
from .collision.config import check_colliders, resolve_paths, to_collider
from .scene_schema import (  # noqa: F401 (the schema is part of this module's interface)
    BASE_BYTES,
    BYTES_PER_CLOTH_VERTEX,
    BYTES_PER_PARTICLE,
    CFL_NUMBER,
    DEFAULT_MAX_STRAIN,
    DFSPH_ONLY,
    MAX_SCENE_FILE_BYTES,
    MAX_SHEET_VERTICES,
    MESH_ONLY,
    MIN_VISCOSITY_NUMBER,
    SHEET_ONLY,
    Box,
    ClothConfig,
    DomainConfig,
    EmitterConfig,
    FiniteFloat,
    FluidBlock,
    FluidConfig,
    FluidSphere,
    NonNegativeFloat,
    PositiveFloat,
    Scene,
    SceneError,
    SimulationConfig,
    Strict,
    Vec2,
    Vec3,
)


def _format_validation_error(err: ValidationError, source: str) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"])
    msg = e["msg"].removeprefix("Value error, ")
    value = e.get("input")
    if e["type"] == "extra_forbidden":
        return f"{source}: unknown key '{loc}'"
    if e["type"] == "missing":
        return f"{source}: missing key '{loc}'"
    if isinstance(value, dict):  # a check across a table's fields: the message names them
        return f"{source}: {loc}: {msg}"
    return f"{source}: {loc}: {msg} (got {value!r})"


def shipped_scenes() -> dict[str, Path]:
    """Scenes shipped with the package, by name."""
    folder = resources.files("sphcloth") / "scenes"
    return {p.name.removesuffix(".toml"): Path(str(p)) for p in folder.iterdir() if p.name.endswith(".toml")}


def load_scene(name_or_path: str | Path) -> Scene:
    """Load a shipped scene by name, or a TOML file by path, and validate it (raises SceneError)."""
    path = Path(name_or_path)
    shipped = shipped_scenes()
    if not path.is_file() and str(name_or_path) in shipped:
        path = shipped[str(name_or_path)]
    if not path.exists():
        raise SceneError(
            f"scene: '{name_or_path}' is neither a file nor a shipped scene ({', '.join(sorted(shipped))})"
        )
    data = parse_toml(path)
    return parse_scene(data, source=str(path), base_dir=path.resolve().parent)


def parse_toml(path: Path) -> dict:
    """The TOML table in ``path``; a file that cannot be read, is not UTF-8 text or not TOML raises SceneError."""
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SceneError(f"scene: '{path}' cannot be read: {e.strerror or e}") from None
    if len(raw) > MAX_SCENE_FILE_BYTES:
        raise SceneError(f"scene: '{path}' is {len(raw):,} bytes, more than a scene file's {MAX_SCENE_FILE_BYTES:,}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(
            f"scene: '{path}' is not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); a scene is a TOML file"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML: {e}") from None


def parse_scene(data: dict, source: str = "scene", base_dir=None) -> Scene:
    """Validate a scene table; cloth mesh paths are taken relative to ``base_dir`` (default: the current folder)."""
    try:
        scene = Scene.model_validate(data)
    except ValidationError as e:
        raise SceneError(_format_validation_error(e, source)) from None
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    for c in scene.cloth:
        if c.mesh is not None:
            c.mesh = str((base / c.mesh).resolve())
    resolve_paths(scene.colliders, base)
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
        cloth_limit = 0.9 * min(cloth_stable_dt(scene, k) for k in range(len(scene.cloth)))
        dt = max(scene.simulation.dt, min(dt, cloth_limit))
    return n, spacing, dt


def _fill_count(shapes: tuple, spacing: float) -> int:
    domain, blocks, spheres = shapes
    builder = ModelBuilder(domain_lower=domain[0], domain_upper=domain[1], spacing=spacing, dt=1.0)
    for lower, upper in blocks:
        builder.add_fluid_block(lower, upper)
    for center, radius in spheres:
        builder.add_fluid_sphere(center, radius)
    return builder.fluid_initial_count


def _spacing_for_count(scene: Scene, n: int, guess: float) -> float:
    f = scene.fluid
    shapes = (
        (tuple(scene.domain.lower), tuple(scene.domain.upper)),
        tuple((tuple(b.lower), tuple(b.upper)) for b in f.blocks),
        tuple((tuple(s.center), s.radius) for s in f.spheres),
    )
    return _spacing_for_shapes(shapes, n, guess)


@functools.lru_cache(maxsize=64)
def _spacing_for_shapes(shapes: tuple, n: int, guess: float) -> float:
    """Bisection on the spacing for the fill count nearest n (the count falls as the spacing grows). A pure function
    of the fluid's shapes, cached: a run checks its scene several times, and a sweep checks every variant, each
    bisection building up to 25 lattices (0.1 s at 65,536 particles)."""
    lo, hi = 0.8 * guess, 1.25 * guess
    best = (abs(_fill_count(shapes, guess) - n), guess)
    for _ in range(24):
        if best[0] == 0:
            break
        mid = 0.5 * (lo + hi)
        count = _fill_count(shapes, mid)
        if abs(count - n) < best[0]:
            best = (abs(count - n), mid)
        if count > n:
            lo = mid
        else:
            hi = mid
    return best[1]


LIMIT_WORDS = {
    "speed_of_sound": "the speed of sound (0.4 h / c)",
    "gravity": "gravity (0.25 sqrt(h / g))",
    "viscosity": "the viscosity (0.125 h^2 rho0 / mu)",
}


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
    for k in range(len(scene.cloth)):
        limits[f"cloth.{k}"] = cloth_stable_dt(scene, k)
    return limits


def _round_down(x: float, digits: int = 3) -> float:
    """``x`` > 0 cut to ``digits`` significant digits, never above it: a step a message suggests must pass."""
    scale = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    return math.floor(x / scale * (1.0 + 1e-12)) * scale


def _inside(point, lower, upper) -> bool:
    return all(lower[k] <= point[k] <= upper[k] for k in range(3))


def check_scene(scene: Scene, source: str = "scene", particles: int | None = None):
    """Cross-field checks: objects inside the domain, a time step within the stable limit."""
    if particles is not None and particles <= 0:
        raise SceneError(f"particles: {particles} must be a positive count")
    lo, hi = scene.domain.lower, scene.domain.upper
    f = scene.fluid
    for k, c in enumerate(scene.cloth):
        nx, ny = c.resolution
        if c.mesh is None and nx * ny > MAX_SHEET_VERTICES:
            raise SceneError(
                f"{source}: cloth.{k}.resolution: {c.resolution} is {nx * ny:,} vertices, more than a sheet's "
                f"{MAX_SHEET_VERTICES:,} (1024 x 1024 takes seconds to build, 2048 x 2048 over half a minute)"
            )
    check_memory(scene, source, particles)
    check_fill(scene, source)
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
        try:
            if c.mesh is None:
                pinned_mask(c.pin, *c.resolution)
                corners = sheet_corners(cloth_of(c))
            else:
                x = built_cloth(scene, k).x
                corners = np.array([x.min(0), x.max(0)])
        except ValueError as e:
            raise SceneError(f"{source}: cloth.{k}.{e}") from None
        outside = [p for p in corners if not _inside(p, lo, hi)]
        if outside:
            raise SceneError(f"{source}: cloth.{k}: corner {np.round(outside[0], 4).tolist()} is outside the domain")
    try:
        check_colliders(scene.colliders, lo, hi, scene.simulation.frames / scene.simulation.frame_rate, source)
    except ValueError as e:
        raise SceneError(str(e)) from None
    n, spacing, dt = resolution(scene, particles)
    h = spacing * f.smoothing_ratio
    viscosity_floor = MIN_VISCOSITY_NUMBER * f.rest_density * f.speed_of_sound * h
    # the floor is WCSPH's: DFSPH has no acoustic modes to damp
    if f.pressure == "wcsph" and f.viscosity < viscosity_floor:
        raise SceneError(
            f"{source}: fluid.viscosity: {f.viscosity:.4g} Pa s is below {viscosity_floor:.3g} Pa s = "
            f"{MIN_VISCOSITY_NUMBER} rho0 c h, under which the weakly compressible fluid does not damp its own "
            f"acoustic modes and goes unstable" + (f" at {n} particles" if particles is not None else "")
        )
    for name, limit in stable_dt_limits(scene, spacing).items():
        # DFSPH has no speed of sound in its step (it adapts dt to the flow) and substeps the cloth
        if f.pressure == "dfsph" and (name == "speed_of_sound" or name.startswith("cloth.")):
            continue
        if dt > limit * (1.0 + 1e-9):
            scaled = "" if dt == scene.simulation.dt else f" ({dt:.4g} s at {n} particles, spacing {spacing:.4g} m)"
            words = LIMIT_WORDS.get(name) or f"the springs of {name}"
            # the step scales with simulation.dt, except where a finer fluid clamps it to the scene's (resolution)
            largest = _round_down(limit if dt >= scene.simulation.dt else limit * scene.simulation.dt / dt)
            fix = f"set simulation.dt <= {largest:.3g} s"
            if name.startswith("cloth."):
                fix += f', or solver = "xpbd" in {name} (its [[cloth]] table), which is stable at any step'
            raise SceneError(
                f"{source}: simulation.dt: {scene.simulation.dt:.4g} s{scaled} exceeds {limit:.4g} s, the stable "
                f"limit set by {words}; {fix}"
            )
    if not f.blocks and not f.spheres and not f.emitters:
        raise SceneError(f"{source}: fluid: no blocks, spheres or emitters (got none)")
    check_speeds(scene, source, h, dt)


def check_speeds(scene: Scene, source: str, h: float, dt: float):
    """Initial and emitter speeds the time step can carry: |v| dt <= 0.4 h (CFL) and |v| below the speed of sound
    (above it the run stops as unstable); and fluid falling the domain's height stays below the speed of sound."""
    f = scene.fluid
    limit = min(CFL_NUMBER * h / dt, f.speed_of_sound) if f.pressure == "wcsph" else f.speed_of_sound
    why = (
        f"the most the time step carries: min(0.4 h / dt, c) = min({CFL_NUMBER * h / dt:.4g}, {f.speed_of_sound:.4g})"
        " m/s"
    )
    if f.pressure == "dfsph":
        why = f"fluid.speed_of_sound = {f.speed_of_sound:.4g} m/s, above which a run stops as unstable"
    speeds = [(f"fluid.blocks.{k}.velocity", float(np.linalg.norm(b.velocity))) for k, b in enumerate(f.blocks)]
    speeds += [(f"fluid.spheres.{k}.velocity", float(np.linalg.norm(s.velocity))) for k, s in enumerate(f.spheres)]
    speeds += [(f"fluid.emitters.{k}.speed", float(e.speed)) for k, e in enumerate(f.emitters)]
    for name, speed in speeds:
        if speed > limit:
            raise SceneError(f"{source}: {name}: {speed:.4g} m/s is above {why}")
    g = float(np.linalg.norm(f.gravity))
    height = scene.domain.upper[2] - scene.domain.lower[2]
    fastest = max((s for _, s in speeds), default=0.0)
    falling = math.sqrt(fastest**2 + 2.0 * g * height)
    if falling >= f.speed_of_sound:
        raise SceneError(
            f"{source}: fluid.speed_of_sound: {f.speed_of_sound:.4g} m/s is below {falling:.4g} m/s, the speed of "
            f"fluid falling the domain's height {height:.4g} m from {fastest:.4g} m/s; the run would stop as unstable"
        )


FILL_FACTOR = 4.0
"""How far the particles that blocks and spheres hold at fluid.spacing may be from fluid.particle_count."""


def check_fill(scene: Scene, source: str):
    """``fluid.particle_count`` and ``fluid.spacing`` describe the same fluid: the blocks and spheres hold about that
    many particles at that spacing (by volume, before any lattice is built: a wrong spacing could ask for 10^20)."""
    f = scene.fluid
    volume = sum(float(np.prod(np.subtract(b.upper, b.lower))) for b in f.blocks)
    volume += sum(4.0 / 3.0 * math.pi * s.radius**3 for s in f.spheres)
    fill = volume / f.spacing**3
    n = f.particle_count
    too_many = fill > FILL_FACTOR * n + 1000
    too_few = not f.emitters and fill < n / FILL_FACTOR
    if too_many or too_few:
        raise SceneError(
            f"{source}: fluid.spacing: {f.spacing:.4g} m puts about {fill:.3g} particles in the blocks and spheres, "
            f"not the {n:,} of fluid.particle_count (they must agree within a factor of {FILL_FACTOR:g})"
        )


def sheet_vertex_count(scene: Scene) -> int:
    """Vertices of the scene's grid sheets (a mesh's count is known once read; ``cloth.mesh`` bounds it)."""
    return sum(c.resolution[0] * c.resolution[1] for c in scene.cloth if c.mesh is None)


def estimated_bytes(scene: Scene, particles: int | None = None) -> int:
    """Host memory a run of ``scene`` needs at its peak [B], from its particle and cloth vertex counts."""
    n = scene.fluid.particle_count if particles is None else int(particles)
    vertices = sheet_vertex_count(scene)
    return BASE_BYTES + n * BYTES_PER_PARTICLE + vertices * BYTES_PER_CLOTH_VERTEX


def available_bytes() -> int:
    """Memory this process may still use [B]: MemAvailable where Linux tells it, else the free physical pages."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 1 << 62


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"


def check_memory(scene: Scene, source: str, particles: int | None = None):
    """Refuse a run whose estimated memory exceeds what the machine has available, before allocating any of it."""
    need, have = estimated_bytes(scene, particles), available_bytes()
    if need > have:
        n = scene.fluid.particle_count if particles is None else particles
        field = "--particles" if particles is not None else f"{source}: fluid.particle_count"
        raise SceneError(
            f"{field}: {n:,} particles and {sheet_vertex_count(scene):,} cloth "
            f"vertices need about {_size(need)}, more than the {_size(have)} of memory available"
        )


def built_cloth(scene: Scene, k: int) -> BuiltSheet:
    """Cloth ``k`` of ``scene`` as built (vertices, triangles, springs): read and built once, then kept on the scene
    for every check and for the model (a table changed since is built anew)."""
    c = scene.cloth[k]
    key = c.model_dump_json()
    if key not in scene._built_cloth:
        sheet = cloth_of(c)
        scene._built_cloth[key] = build_mesh(sheet) if isinstance(sheet, ClothMesh) else build_sheet(sheet)
    return scene._built_cloth[key]


def cloth_stable_dt(scene: Scene, k: int) -> float:
    """The largest stable time step [s] of cloth ``k``'s explicit forces: springs (``cloth.sheet.max_stable_dt`` or
    its mesh form) and bending, which add in quadrature. A cloth of constraints (XPBD) has no such limit (inf)."""
    c = scene.cloth[k]
    if not registry.get("cloth_solver", c.solver).explicit_forces:
        return math.inf
    springs = max_stable_dt(cloth_of(c)) if c.mesh is None else max_stable_dt_mesh(built_cloth(scene, k))
    if c.bend_stiffness == 0.0:
        return springs
    bend = explicit_bending_stable_dt(built_cloth(scene, k), c.bend_stiffness)
    return 1.0 / math.sqrt(1.0 / springs**2 + 1.0 / bend**2)


def cloth_of(c: ClothConfig) -> ClothSheet | ClothMesh:
    """The ``[[cloth]]`` table as the builder's input: a ``ClothMesh`` (with ``mesh``) or a ``ClothSheet``."""
    if c.mesh is not None:
        box = None if c.pin_box is None else (list(c.pin_box.lower), list(c.pin_box.upper))
        return ClothMesh(
            path=c.mesh,
            scale=c.scale if isinstance(c.scale, float) else tuple(c.scale),
            pin_vertices=list(c.pin_vertices),
            pin_box=box,
            **spec_keys(c, PlacedClothSpec),
        )
    return ClothSheet(
        resolution=c.resolution,
        size=c.size,
        pin=c.pin if isinstance(c.pin, str) else [list(p) for p in c.pin],
        **spec_keys(c, PlacedClothSpec),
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
        coupling=scene.simulation.coupling,
        cloth_collision=scene.simulation.cloth_collision,
        pressure=f.pressure,
        max_density_error=f.max_density_error,
        max_divergence_error=f.max_divergence_error,
        max_iterations=f.max_iterations,
        cfl=f.cfl,
        xsph=f.xsph,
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
    for k, c in enumerate(scene.cloth):
        builder.add_cloth_sheet(cloth_of(c), built=built_cloth(scene, k))
    for c in scene.colliders:
        builder.add_collider(to_collider(c))
    return builder
