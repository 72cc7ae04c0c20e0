"""Colliders on the host: their description, placement, kinematic motion and a triangle mesh of each for display.

A collider is a solid obstacle that cloth and fluid collide with (``collision.colliders`` holds the device side).
Its shape is given in a body frame: centred at ``center``, turned by the rest rotation ``R0``:

    sphere   radius r                                     d(p) = |p| - r
    box      half extents b (from lower/upper)            d(p) = |max(q, 0)| + min(max_k q_k, 0),  q = |p| - b
    capsule  radius r, half_height a, axis along body z   d(p) = |p - (0, 0, clamp(p_z, -a, a))| - r
    plane    the half-space below the body's x-y plane    d(p) = p_z  (the body's z is the given normal)
    mesh     a closed triangle mesh (placed as cloth meshes are: scaled, turned, its bounding-box centre at
             ``center``), d(p) from the closest point and the sign of the angle-weighted pseudo-normal

d > 0 outside, d < 0 inside, and the normal is the gradient of d. Kinematic motion: from ``start`` to ``stop`` [s]
the centre moves at ``velocity`` [m/s] and the body turns at ``angular_velocity`` [rad/s] about its centre; before
``start`` it is at rest where it was placed and after ``stop`` at rest where it stopped:

    tau(t) = clamp(t - start, 0, stop - start),  c(t) = c0 + v tau,  R(t) = Rot(omega tau) R0
    surface velocity at x (start <= t < stop):   v + omega x (x - c(t))

The pose is a function of time alone, computed on the device from the step counter (no state to save, capturable
as a CUDA graph) and here, in float64, for the preview, the viewer and the exports (``posed_vertices``).

Every problem raises ``ValueError`` with one line that starts with the field's name.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..cloth.mesh import mesh_edges, orient_triangles, read_mesh
from ..cloth.sheet import rotation_matrix

SHAPE_NAMES = ("sphere", "box", "capsule", "plane", "mesh")
"""Collider shapes by the name a scene gives; their codes on the device are their indices here."""
NEVER = 1.0e30
"""``stop`` of a collider that never stops [s] (float32-safe)."""


@dataclasses.dataclass
class Collider:
    """A solid obstacle (see the module docstring). Lengths in m, angles in degrees, speeds in m/s and rad/s.

    ``center``: sphere, capsule and mesh centre, or a point on a plane; a box is given by ``lower`` and ``upper``
    (axis-aligned before ``rotation``). ``radius``: sphere and capsule; ``half_height``: capsule (half the distance
    between its two hemisphere centres); ``normal``: plane (pointing out of the solid); ``mesh``, ``scale``: a mesh
    file and its scale, as for cloth meshes. ``friction``: Coulomb's coefficient mu against cloth.
    """

    shape: str
    center: tuple = (0.0, 0.0, 0.0)
    rotation: tuple = (0.0, 0.0, 0.0)
    radius: float = 0.0
    lower: tuple | None = None
    upper: tuple | None = None
    half_height: float = 0.0
    normal: tuple = (0.0, 0.0, 1.0)
    mesh: str | Path | None = None
    scale: float | tuple = 1.0
    friction: float = 0.5
    velocity: tuple = (0.0, 0.0, 0.0)
    angular_velocity: tuple = (0.0, 0.0, 0.0)
    start: float = 0.0
    stop: float = math.inf


@dataclasses.dataclass
class BuiltCollider:
    """A collider ready for the device: its body frame, its shape's sizes and, for display, its triangles.

    shape_code: index into SHAPE_NAMES. center [m], rotation (3, 3): the rest pose R0. size [m]: sphere (r, 0, 0),
    box (b_x, b_y, b_z), capsule (r, a, 0), plane and mesh (0, 0, 0). bound [m]: radius of a ball about the centre
    holding the shape (inf for a plane). vertices (V, 3), triangles (T, 3): a mesh collider's own surface in the body
    frame, outward-wound; for the other shapes a tessellation for display only. friction, velocity, angular_velocity,
    start, stop: as in ``Collider`` (stop = NEVER when it never stops).
    """

    shape: str
    shape_code: int
    center: np.ndarray
    rotation: np.ndarray
    size: np.ndarray
    bound: float
    vertices: np.ndarray
    triangles: np.ndarray
    friction: float
    velocity: np.ndarray
    angular_velocity: np.ndarray
    start: float
    stop: float

    @property
    def moves(self) -> bool:
        return bool(np.any(self.velocity != 0.0) or np.any(self.angular_velocity != 0.0))


def _vec(name: str, value) -> np.ndarray:
    v = np.broadcast_to(np.asarray(value, np.float64), (3,)).copy()
    if not np.isfinite(v).all():
        raise ValueError(f"{name}: {list(value)} is not finite")
    return v


def rotation_to(normal: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) that takes +z to the unit vector ``normal`` (the shortest arc)."""
    n = normal / np.linalg.norm(normal)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, n)
    s, c = np.linalg.norm(axis), float(n @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return axis_angle_matrix(axis / s, math.atan2(s, c))


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation by ``angle`` [rad] about the unit vector ``axis``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def uv_sphere(radius: float, rings: int = 16, segments: int = 32, half_height: float = 0.0):
    """Vertices and outward triangles of a sphere of ``radius`` [m]; with ``half_height`` its two hemispheres are
    moved apart along z into a capsule (the equator ring twice, at -half_height and +half_height)."""
    ring_z, ring_r = [], []
    for i in range(1, rings):
        theta = math.pi * i / rings - math.pi / 2
        z, r = radius * math.sin(theta), radius * math.cos(theta)
        if half_height > 0.0 and 2 * i == rings:
            ring_z += [z - half_height, z + half_height]
            ring_r += [r, r]
            continue
        ring_z.append(z + (half_height if 2 * i > rings else -half_height))
        ring_r.append(r)
    phi = 2 * math.pi * np.arange(segments) / segments
    rings_xyz = [
        np.stack([r * np.cos(phi), r * np.sin(phi), np.full(segments, z)], 1)
        for z, r in zip(ring_z, ring_r, strict=True)
    ]
    verts = np.concatenate([[[0.0, 0.0, -radius - half_height]], *rings_xyz, [[0.0, 0.0, radius + half_height]]])
    j = np.arange(segments)
    j1 = (j + 1) % segments
    tris = [np.stack([np.zeros(segments, int), 1 + j1, 1 + j], 1)]
    for k in range(len(ring_z) - 1):
        a, b = 1 + k * segments, 1 + (k + 1) * segments
        tris += [np.stack([a + j, a + j1, b + j1], 1), np.stack([a + j, b + j1, b + j], 1)]
    top, last = len(verts) - 1, 1 + (len(ring_z) - 1) * segments
    tris.append(np.stack([np.full(segments, top), last + j, last + j1], 1))
    return verts, np.concatenate(tris).astype(np.int32)


def box_mesh(half: np.ndarray):
    corners = np.array([[(-1) ** (1 + ((k >> a) & 1)) * half[a] for a in range(3)] for k in range(8)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tris = [[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads]
    return corners, np.array(tris, np.int32)


def signed_volume(x: np.ndarray, tri: np.ndarray) -> float:
    """Volume [m^3] enclosed by a closed triangle mesh, positive when its triangles wind outward."""
    return float(np.einsum("ij,ij->i", x[tri[:, 0]], np.cross(x[tri[:, 1]], x[tri[:, 2]])).sum() / 6.0)


def _closed_mesh(path, scale, rotation: np.ndarray):
    """A mesh file's surface placed as cloth meshes are (body frame: its bounding-box centre at the origin), checked
    closed and non-degenerate, its triangles wound outward."""
    scale = np.broadcast_to(np.asarray(scale, np.float64), (3,))
    if np.any(scale <= 0) or not np.isfinite(scale).all():
        raise ValueError(f"scale: {scale.tolist()} must be positive")
    points, tris = read_mesh(path)
    used = np.unique(tris)
    index = np.full(len(points), -1, np.int64)
    index[used] = np.arange(len(used))
    tri = index[tris]
    x = (points[used] * scale) @ rotation.T
    x -= (x.min(axis=0) + x.max(axis=0)) / 2
    area = 0.5 * np.linalg.norm(np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]]), axis=1)
    diagonal = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0)))
    if np.any(area <= 1e-12 * diagonal**2):
        raise ValueError(f"mesh: '{path}' triangle {int(np.argmax(area <= 1e-12 * diagonal**2))} is degenerate")
    edges, _, counts, _ = mesh_edges(tri)
    if np.any(counts != 2):
        e = int(np.argmax(counts != 2))
        a, b = (int(used[v]) for v in edges[e])
        raise ValueError(
            f"mesh: '{path}' edge ({a}, {b}) belongs to {counts[e]} triangle(s), not 2: a collider must be a closed "
            "surface (its inside is what fluid and cloth are kept out of)"
        )
    tri = orient_triangles(tri)
    if signed_volume(x, tri) < 0.0:
        tri = tri[:, [0, 2, 1]]
    return x, tri.astype(np.int32)


def build_collider(c: Collider, *, display_size: float = 1.0) -> BuiltCollider:
    """Validate and place a collider (``display_size`` [m]: the side of the square that shows a plane)."""
    if c.shape not in SHAPE_NAMES:
        raise ValueError(f"shape: '{c.shape}' is not one of {', '.join(SHAPE_NAMES)}")
    rotation = rotation_matrix(_vec("rotation", c.rotation))
    center = _vec("center", c.center)
    size = np.zeros(3)
    if c.shape in ("sphere", "capsule"):
        if not (math.isfinite(c.radius) and c.radius > 0):
            raise ValueError(f"radius: {c.radius!r} must be a positive length")
        size[0] = c.radius
    if c.shape == "sphere":
        vertices, triangles = uv_sphere(c.radius)
        bound = c.radius
    elif c.shape == "capsule":
        if not (math.isfinite(c.half_height) and c.half_height > 0):
            raise ValueError(f"half_height: {c.half_height!r} must be a positive length")
        size[1] = c.half_height
        vertices, triangles = uv_sphere(c.radius, half_height=c.half_height)
        bound = c.radius + c.half_height
    elif c.shape == "box":
        lower, upper = _vec("lower", c.lower), _vec("upper", c.upper)
        if np.any(upper <= lower):
            raise ValueError(f"upper: {upper.tolist()} must be above lower {lower.tolist()} on every axis")
        center = 0.5 * (lower + upper)
        size = 0.5 * (upper - lower)
        vertices, triangles = box_mesh(size)
        bound = float(np.linalg.norm(size))
    elif c.shape == "plane":
        normal = _vec("normal", c.normal)
        if np.linalg.norm(normal) == 0.0:
            raise ValueError("normal: [0, 0, 0] has no direction")
        rotation = rotation_to(normal)
        half = 0.5 * display_size
        vertices = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
        triangles = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
        bound = math.inf
    else:
        if c.mesh is None:
            raise ValueError("mesh: a mesh collider needs a mesh file")
        vertices, triangles = _closed_mesh(c.mesh, c.scale, rotation)
        rotation = np.eye(3)  # baked into the vertices: a scaled mesh's distance is only exact unscaled
        bound = float(np.linalg.norm(vertices, axis=1).max())
    if not (math.isfinite(c.friction) and c.friction >= 0):
        raise ValueError(f"friction: {c.friction!r} must be a non-negative coefficient")
    stop = NEVER if math.isinf(c.stop) else float(c.stop)
    if not 0.0 <= c.start < stop:
        raise ValueError(f"stop: {c.stop!r} must come after start {c.start!r}")
    return BuiltCollider(
        shape=c.shape,
        shape_code=SHAPE_NAMES.index(c.shape),
        center=center,
        rotation=rotation,
        size=size,
        bound=bound,
        vertices=np.asarray(vertices, np.float64),
        triangles=np.asarray(triangles, np.int32),
        friction=float(c.friction),
        velocity=_vec("velocity", c.velocity),
        angular_velocity=_vec("angular_velocity", c.angular_velocity),
        start=float(c.start),
        stop=stop,
    )


def collider_pose(c: BuiltCollider, time: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre [m] and rotation (3, 3) of the collider at ``time`` [s] (the module docstring's c(t), R(t))."""
    tau = min(max(time - c.start, 0.0), c.stop - c.start)
    center = c.center + c.velocity * tau
    w = float(np.linalg.norm(c.angular_velocity))
    rotation = c.rotation if w == 0.0 else axis_angle_matrix(c.angular_velocity / w, w * tau) @ c.rotation
    return center, rotation


def collider_surface_speed(c: BuiltCollider, reach: float) -> float:
    """The fastest the collider's surface moves [m/s] while it moves: |v| + |omega| r, r its bound, or ``reach`` [m]
    (the domain's size) where that is smaller (a plane is unbounded)."""
    return float(np.linalg.norm(c.velocity) + np.linalg.norm(c.angular_velocity) * min(c.bound, reach))


def posed_vertices(c: BuiltCollider, time: float) -> np.ndarray:
    """The collider's display (or mesh) vertices in the world at ``time`` [s], float32 (V, 3)."""
    center, rotation = collider_pose(c, time)
    return (c.vertices @ rotation.T + center).astype(np.float32)


def world_bounds(c: BuiltCollider, time: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Axis-aligned bounds [m] of the posed collider, None for a plane (unbounded)."""
    if c.shape == "plane":
        return None
    x = posed_vertices(c, time).astype(np.float64)
    if c.shape in ("sphere", "capsule"):  # the tessellation lies inside the true surface
        center, rotation = collider_pose(c, time)
        axis = rotation[:, 2] * c.size[1]
        ends = np.stack([center - axis, center + axis])
        return ends.min(0) - c.size[0], ends.max(0) + c.size[0]
    return x.min(0), x.max(0)


def collider_surfaces(colliders: list[BuiltCollider], time: float) -> tuple[np.ndarray, np.ndarray]:
    """Every collider's surface at ``time`` [s] as one triangle mesh: vertices float32 (V, 3) [m], triangles int32
    (T, 3) (the frame keys ``collider_x`` and ``collider_tri``); ranges per collider in ``collider_ranges``."""
    xs, tris, offset = [], [], 0
    for c in colliders:
        xs.append(posed_vertices(c, time))
        tris.append(c.triangles + offset)
        offset += len(c.vertices)
    if not xs:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    return np.concatenate(xs), np.concatenate(tris).astype(np.int32)


def collider_ranges(colliders: list[BuiltCollider]) -> list[dict]:
    """For run info: each collider's shape, whether it moves, and its vertex and triangle ranges in the frame keys."""
    out, v0, t0 = [], 0, 0
    for c in colliders:
        out.append(
            {
                "shape": c.shape,
                "moves": c.moves,
                "vertices": [v0, v0 + len(c.vertices)],
                "triangles": [t0, t0 + len(c.triangles)],
            }
        )
        v0 += len(c.vertices)
        t0 += len(c.triangles)
    return out
