"""``[[colliders]]`` in scene files: the schema, its cross-field checks and the ``shapes.Collider`` each becomes.

    [[colliders]]
    shape = "sphere"            # sphere | box | capsule | plane | mesh
    center = [0.0, 0.0, 0.3]    # sphere, capsule, mesh (its bounding-box centre), plane (a point on it) [m]
    radius = 0.2                # sphere, capsule [m]
    # lower, upper = [...]      # box [m] (axis-aligned before rotation)
    # half_height = 0.1         # capsule: half the distance between its hemisphere centres, along its z [m]
    # normal = [0, 0, 1]        # plane: out of the solid half-space
    # mesh = "meshes/cup.obj"   # mesh: a closed surface, relative to the scene file; scale as for cloth meshes
    rotation = [0.0, 0.0, 0.0]  # box, capsule, mesh: Euler angles [deg] as for cloth
    friction = 0.5              # Coulomb's mu against cloth
    velocity = [0.0, 0.0, 0.0]  # kinematic motion from start to stop [m/s]
    angular_velocity = [0.0, 0.0, 0.0]  # about the centre [rad/s]
    start = 0.0                 # [s]
    stop = 1.0                  # [s], default never

Each error is one line naming the field and the value (``scene.SceneError``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .shapes import SHAPE_NAMES, Collider, build_collider, collider_pose, world_bounds

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]

FIELDS = {
    "sphere": ({"center", "radius"}, set()),
    "box": ({"lower", "upper"}, {"rotation"}),
    "capsule": ({"center", "radius", "half_height"}, {"rotation"}),
    "plane": ({"normal"}, {"center"}),
    "mesh": ({"mesh", "center"}, {"scale", "rotation"}),
}
"""Per shape: the fields it needs and those it may have besides (friction and motion apply to every shape)."""
SHAPE_FIELDS = {"center", "radius", "lower", "upper", "half_height", "normal", "mesh", "scale", "rotation"}


class ColliderConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    shape: Literal["sphere", "box", "capsule", "plane", "mesh"] = Field(description="the solid's shape")
    center: Vec3 = Field(
        [0.0, 0.0, 0.0],
        description="sphere, capsule: centre; mesh: where its bounding-box centre goes; plane: a point on it [m]",
    )
    radius: PositiveFloat | None = Field(None, description="sphere, capsule: radius [m]")
    lower: Vec3 | None = Field(None, description="box: lower corner before rotation [m]")
    upper: Vec3 | None = Field(None, description="box: upper corner before rotation [m]")
    half_height: PositiveFloat | None = Field(
        None, description="capsule: half the distance between its hemisphere centres, along its z [m]"
    )
    normal: Vec3 | None = Field(
        None, description="plane: normal pointing out of the solid half-space (any length, not zero)"
    )
    mesh: str | None = Field(None, description="mesh: a closed triangle mesh file, relative to the scene file")
    scale: PositiveFloat | Annotated[list[PositiveFloat], Field(min_length=3, max_length=3)] = Field(
        1.0, description="mesh: scale factor, one or per axis [x, y, z]"
    )
    rotation: Vec3 = Field(
        [0.0, 0.0, 0.0], description="box, capsule, mesh: Euler angles about x, then y, then z [deg]"
    )
    friction: NonNegativeFloat = Field(0.5, description="Coulomb friction coefficient against cloth")
    velocity: Vec3 = Field([0.0, 0.0, 0.0], description="kinematic motion from start to stop [m/s]")
    angular_velocity: Vec3 = Field([0.0, 0.0, 0.0], description="rotation about its centre from start to stop [rad/s]")
    start: NonNegativeFloat = Field(0.0, description="time the motion starts [s]")
    stop: PositiveFloat | None = Field(None, description="time the motion stops [s]; unset: never")

    @model_validator(mode="after")
    def _fields_of_shape(self):
        needed, allowed = FIELDS[self.shape]
        given = self.model_fields_set & SHAPE_FIELDS
        missing = sorted(needed - given)
        if missing:
            raise ValueError(f"a {self.shape} collider needs {missing[0]}")
        extra = sorted(given - needed - allowed)
        if extra:
            raise ValueError(f"{extra[0]} does not apply to a {self.shape} collider")
        if self.shape == "box":
            for k, axis in enumerate("xyz"):
                if self.upper[k] <= self.lower[k]:
                    raise ValueError(f"upper.{axis} = {self.upper[k]} must be above lower.{axis} = {self.lower[k]}")
        if self.shape == "plane" and all(c == 0.0 for c in self.normal):
            raise ValueError("normal must not be [0, 0, 0]")
        if self.stop is not None and self.stop <= self.start:
            raise ValueError(f"stop = {self.stop} must come after start = {self.start}")
        return self


def to_collider(c: ColliderConfig) -> Collider:
    return Collider(
        shape=c.shape,
        center=tuple(c.center),
        rotation=tuple(c.rotation),
        radius=c.radius or 0.0,
        lower=None if c.lower is None else tuple(c.lower),
        upper=None if c.upper is None else tuple(c.upper),
        half_height=c.half_height or 0.0,
        normal=(0.0, 0.0, 1.0) if c.normal is None else tuple(c.normal),
        mesh=c.mesh,
        scale=c.scale if isinstance(c.scale, float) else tuple(c.scale),
        friction=c.friction,
        velocity=tuple(c.velocity),
        angular_velocity=tuple(c.angular_velocity),
        start=c.start,
        stop=math.inf if c.stop is None else c.stop,
    )


def resolve_paths(colliders: list[ColliderConfig], base: Path):
    for c in colliders:
        if c.mesh is not None:
            c.mesh = str((base / c.mesh).resolve())


def _inside(lower, upper, lo, hi, slack: float) -> bool:
    return bool(np.all(lower >= np.asarray(lo) - slack) and np.all(upper <= np.asarray(hi) + slack))


def check_colliders(colliders: list[ColliderConfig], lo, hi, end_time: float, source: str):
    """Each collider builds (a mesh file that exists, reads and is closed) and stays inside the domain [lo, hi] from
    its start to the end of the scene's run (``end_time`` [s]); raises ValueError naming the field."""
    slack = 1e-9 * float(np.linalg.norm(np.subtract(hi, lo)))
    for k, c in enumerate(colliders):
        where = f"{source}: colliders.{k}"
        try:
            built = build_collider(to_collider(c))
        except ValueError as e:
            raise ValueError(f"{where}.{e}") from None
        times = sorted({0.0, min(built.stop, end_time)} | ({c.start} if c.start < end_time else set()))
        if built.shape == "plane":
            if not _inside(built.center, built.center, lo, hi, slack):
                raise ValueError(f"{where}.center: {list(c.center)} is outside the domain {list(lo)}..{list(hi)}")
            continue
        for t in times:
            lower, upper = world_bounds(built, t)
            if not _inside(lower, upper, lo, hi, slack):
                when = "" if t == 0.0 else f" at t = {t:.4g} s"
                center, _ = collider_pose(built, t)
                raise ValueError(
                    f"{where}: the {c.shape} at {np.round(center, 4).tolist()} spans {np.round(lower, 4).tolist()}.."
                    f"{np.round(upper, 4).tolist()}{when}, outside the domain {list(lo)}..{list(hi)}"
                )
    return None


__all__ = ["SHAPE_NAMES", "ColliderConfig", "check_colliders", "resolve_paths", "to_collider"]
