"""Colliders on the device: signed distances, kinematic poses, the fluid's boundary and the cloth's contact.

Shapes, their signed distance d (> 0 outside) and their motion are described in ``collision.shapes``; here they are
Warp functions: ``collider_pose_center`` and ``collider_pose_rotation`` (c(t), R(t) at a time),
``collider_distance`` (d and the outward unit normal n at a world point: analytic for sphere, box, capsule and plane,
and for a mesh the closest point of a ``wp.Mesh`` in the body frame with the sign of
``wp.mesh_query_point_sign_normal``'s angle-weighted pseudo-normal), ``eval_collider_distance`` (d and n from the pose
at a time) and ``collider_surface_velocity``.

The fluid sees a collider as it sees the box walls (Harada 2007, section 3.3, and ``fluid.wcsph``): a particle at
distance d < h gets the wall density of eq. 9, rho_wall(d), added to its own before its pressure is computed
(``compute_collider_density``), and, with it, the penalty of eq. 7 (made inelastic as in ``wcsph.wall_penalty``, the
approach speed taken relative to the collider's surface), the wall viscosity of eq. 8 with the surface's velocity and
the wall pressure term -(p_i / rho_i^2) grad rho_wall. These need only the particle's own density, pressure and
velocity, so they are summed in the same pass, kept per particle (``fluid_collider_acceleration``) and applied after
the fluid's symplectic Euler step (``solve_fluid_colliders``): v += a dt, x += a dt^2 is exactly the part of
v' = v + a dt, x' = x + v' dt that a brings. Then any particle closer than ``FLUID_GAP`` of the spacing to a collider
(or inside it) is put back at that distance along n and its velocity into the surface, relative to it, removed: no
particle ends a step inside a collider. Under DFSPH the colliders are the pressure solve's boundary instead
(``fluid.dfsph_boundary.compute_fluid_collider_boundary``) and only this projection stays; the poses then come from the
host's clock (``host_time``), since the step varies.

Cloth (``solve_cloth_colliders``, one pass of the cloth's contact solve, ``collision.cloth``, which alternates it with
the cloth-cloth contacts so that stacked sheets are pushed apart against the collider): a vertex closer than its
thickness to a collider is put back at the thickness along n; if it was moving into the surface, that normal velocity
(relative to the surface) is removed, and Coulomb friction removes up to mu times that change from the tangential
relative velocity, stopping it when it is smaller (static friction) and undoing the tangential motion it stopped, so a
sheet on a slope below the friction angle, tan(theta) < mu, does not creep. A moving collider pushes fluid and cloth
through the relative velocities. Cloth edges against the colliders' sharp edges are ``collision.collider_edges``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..core.fluid_params import FluidParams
from ..core.walls import WallTables, tait_pressure, wall_penalty
from ..wall_tables import lookup_wall_table
from .shapes import BuiltCollider

FAR = 1.0e9
"""Distance [m] reported where a mesh collider has no surface within the query's reach."""
FLUID_GAP = 0.5
"""Least distance a particle keeps from a collider after a step, as a fraction of the spacing (eq. 7's rest
distance is one spacing; the penalty keeps particles there, the projection is a backstop)."""
SPHERE, BOX, CAPSULE, PLANE, MESH = range(5)


@wp.struct
class ColliderParams:
    """One collider on the device (SI units; see ``shapes.BuiltCollider``)."""

    shape: int
    center: wp.vec3
    rotation: wp.quat
    size: wp.vec3
    bound: float
    friction: float
    velocity: wp.vec3
    angular_velocity: wp.vec3
    start: float
    stop: float
    mesh: wp.uint64


@wp.func
def collider_pose_center(c: ColliderParams, time: float):
    tau = wp.clamp(time - c.start, 0.0, c.stop - c.start)
    return c.center + c.velocity * tau


@wp.func
def collider_pose_rotation(c: ColliderParams, time: float):
    tau = wp.clamp(time - c.start, 0.0, c.stop - c.start)
    w = wp.length(c.angular_velocity)
    if w == 0.0:
        return c.rotation
    return wp.quat_from_axis_angle(c.angular_velocity / w, w * tau) * c.rotation


@wp.func
def collider_surface_velocity(c: ColliderParams, time: float, x: wp.vec3):
    """Velocity [m/s] of the collider's material point at x: v + omega x (x - c(t)) while it moves, else zero."""
    if time < c.start or time >= c.stop:
        return wp.vec3(0.0)
    return c.velocity + wp.cross(c.angular_velocity, x - collider_pose_center(c, time))


@wp.func
def box_distance(p: wp.vec3, b: wp.vec3):
    q = wp.vec3(wp.abs(p[0]) - b[0], wp.abs(p[1]) - b[1], wp.abs(p[2]) - b[2])
    k = int(0)
    if q[1] > q[k]:
        k = 1
    if q[2] > q[k]:
        k = 2
    if q[k] <= 0.0:  # inside: the nearest face
        n = wp.vec3(0.0)
        n[k] = wp.sign(p[k])
        return q[k], n
    outside = wp.vec3(
        wp.max(q[0], 0.0) * wp.sign(p[0]), wp.max(q[1], 0.0) * wp.sign(p[1]), wp.max(q[2], 0.0) * wp.sign(p[2])
    )
    d = wp.length(outside)
    return d, outside / d


@wp.func
def radial_distance(r: wp.vec3, radius: float):
    length = wp.length(r)
    if length < 1.0e-12:
        return -radius, wp.vec3(0.0, 0.0, 1.0)
    return length - radius, r / length


@wp.func
def mesh_distance(mesh: wp.uint64, p: wp.vec3, reach: float):
    query = wp.mesh_query_point_sign_normal(mesh, p, reach)
    if not query.result:
        return FAR, wp.vec3(0.0, 0.0, 1.0)
    r = p - wp.mesh_eval_position(mesh, query.face, query.u, query.v)
    length = wp.length(r)
    if length < 1.0e-9:
        return 0.0, wp.mesh_eval_face_normal(mesh, query.face)
    return query.sign * length, (query.sign / length) * r


@wp.func
def collider_distance(c: ColliderParams, center: wp.vec3, rotation: wp.quat, x: wp.vec3, reach: float):
    """Signed distance [m] from the posed collider to x and the outward unit normal there (world frame); beyond
    ``reach`` a bounded shape may report FAR instead."""
    p = wp.quat_rotate_inv(rotation, x - center)
    if c.shape != PLANE and wp.length(p) - c.bound > reach:
        return FAR, wp.vec3(0.0, 0.0, 1.0)
    d = float(0.0)
    n = wp.vec3(0.0, 0.0, 1.0)
    if c.shape == SPHERE:
        d, n = radial_distance(p, c.size[0])
    elif c.shape == BOX:
        d, n = box_distance(p, c.size)
    elif c.shape == CAPSULE:
        axis_point = wp.vec3(0.0, 0.0, wp.clamp(p[2], -c.size[1], c.size[1]))
        d, n = radial_distance(p - axis_point, c.size[0])
    elif c.shape == PLANE:
        d = p[2]
    else:
        d, n = mesh_distance(c.mesh, p, reach)
    return d, wp.quat_rotate(rotation, n)


@wp.func
def eval_collider_distance(c: ColliderParams, time: float, x: wp.vec3, reach: float):
    """``collider_distance`` from the collider at its pose at ``time`` [s]: signed distance [m] and outward normal."""
    d, n = collider_distance(c, collider_pose_center(c, time), collider_pose_rotation(c, time), x, reach)
    return d, n


@wp.struct
class ColliderSet:
    """The colliders (``params``), the step counter their poses follow (``step_index``) and the wall tables by
    distance through which the fluid sees them (eq. 7-9: density, viscosity and pressure)."""

    params: wp.array(dtype=ColliderParams)
    step_index: wp.array(dtype=int)
    walls: WallTables


@wp.struct
class ColliderFluid:
    """One state's fluid as the colliders see it: the active count, positions [m] and velocities [m/s], and the
    step's density [kg/m^3], pressure [Pa] and the colliders' acceleration on each particle [m/s^2]."""

    active_count: wp.array(dtype=int)
    x: wp.array(dtype=wp.vec3)
    v: wp.array(dtype=wp.vec3)
    density: wp.array(dtype=float)
    pressure: wp.array(dtype=float)
    collider_acceleration: wp.array(dtype=wp.vec3)


@wp.struct
class ColliderCloth:
    """One state's cloth as the colliders see it: inverse masses [1/kg], thickness [m], positions [m] and velocities
    [m/s], and each vertex's impulse from the colliders [N s], summed until the run reads and zeroes it."""

    inv_mass: wp.array(dtype=float)
    thickness: wp.array(dtype=float)
    x: wp.array(dtype=wp.vec3)
    v: wp.array(dtype=wp.vec3)
    impulse: wp.array(dtype=wp.vec3)


@wp.func
def step_end_time(host_time: float, colliders: ColliderSet, dt: float):
    """The step's end [s]: the host's where an adaptive solver varies the step (``host_time`` >= 0), else from the
    step counter, which the emitter phase has advanced to this step's end already."""
    if host_time >= 0.0:
        return host_time
    return float(colliders.step_index[0]) * dt


@wp.func
def push_out_of_collider(c: ColliderParams, time: float, x: wp.vec3, gap: float, reach: float):
    """x put back at ``gap`` [m] from collider c along its outward normal n if it is closer (or inside): the new x,
    whether it moved (1) or not (0), and n."""
    d, n = eval_collider_distance(c, time, x, reach)
    if d < gap:
        return x + (gap - d) * n, 1, n
    return x, 0, n


@wp.kernel
def compute_collider_density(index_offset: int, p: FluidParams, colliders: ColliderSet, fluid: ColliderFluid):
    """Eq. 9 of the colliders added to each particle's density (and its pressure recomputed), and the colliders'
    eq. 7-8 and wall pressure [m/s^2] kept for ``solve_fluid_colliders``; the poses at the step's start."""
    i = wp.tid() + index_offset
    fluid.collider_acceleration[i] = wp.vec3(0.0)
    if i >= fluid.active_count[0]:
        return
    time = float(colliders.step_index[0] - 1) * p.dt  # the emitter phase has counted this step already
    x = fluid.x[i]
    v = fluid.v[i]
    rho = fluid.density[i]
    penalty = wp.vec3(0.0)
    viscous = wp.vec3(0.0)
    pressure_direction = wp.vec3(0.0)
    near = int(0)
    for k in range(colliders.params.shape[0]):
        c = colliders.params[k]
        d, n = eval_collider_distance(c, time, x, p.h)
        if d < p.h:
            near = 1
            relative_v = collider_surface_velocity(c, time, x) - v
            rho += lookup_wall_table(colliders.walls.density_table, d, p.wall_table_inv_step)
            penalty += wall_penalty(p, d, n, wp.dot(relative_v, n))
            viscous += lookup_wall_table(colliders.walls.viscosity_table, d, p.wall_table_inv_step) * relative_v
            pressure_direction += lookup_wall_table(colliders.walls.pressure_table, d, p.wall_table_inv_step) * n
    if near == 0:
        return
    pressure = tait_pressure(p, rho)
    fluid.density[i] = rho
    fluid.pressure[i] = pressure
    fluid.collider_acceleration[i] = (
        penalty + (p.viscosity / rho) * viscous + (pressure / (rho * rho)) * pressure_direction
    )


@wp.kernel
def solve_fluid_colliders(
    index_offset: int, p: FluidParams, gap: float, host_time: float, colliders: ColliderSet, fluid: ColliderFluid
):
    """The colliders' share of the symplectic Euler step, then no particle closer than ``gap`` [m] to a collider
    (poses at the step's end: ``host_time`` [s] where the step varies, else from the step counter)."""
    i = wp.tid() + index_offset
    if i >= fluid.active_count[0]:
        return
    time = step_end_time(host_time, colliders, p.dt)
    a = fluid.collider_acceleration[i]
    v = fluid.v[i] + a * p.dt
    x = fluid.x[i] + a * (p.dt * p.dt)
    for k in range(colliders.params.shape[0]):
        c = colliders.params[k]
        x, pushed, n = push_out_of_collider(c, time, x, gap, gap)
        if pushed != 0:
            approach = wp.dot(v - collider_surface_velocity(c, time, x), n)
            if approach < 0.0:
                v = v - approach * n
    fluid.x[i] = x
    fluid.v[i] = v


@wp.kernel
def solve_cloth_colliders(index_offset: int, dt: float, host_time: float, colliders: ColliderSet, cloth: ColliderCloth):
    """Each free vertex at least its thickness [m] from every collider, with Coulomb friction (the module notes)."""
    i = wp.tid() + index_offset
    if cloth.inv_mass[i] == 0.0:
        return
    time = step_end_time(host_time, colliders, dt)
    x = cloth.x[i]
    v = cloth.v[i]
    v_in = v
    thickness = cloth.thickness[i]
    # a vertex moved |v| dt this step: a mesh surface it passed within that reach is still found
    reach = thickness + wp.length(v) * dt
    for k in range(colliders.params.shape[0]):
        c = colliders.params[k]
        x, pushed, n = push_out_of_collider(c, time, x, thickness, reach)
        if pushed != 0:
            surface_v = collider_surface_velocity(c, time, x)
            relative_v = v - surface_v
            approach = wp.dot(relative_v, n)
            if approach < 0.0:
                tangential = relative_v - approach * n
                speed = wp.length(tangential)
                kept = float(0.0)
                if speed > 0.0:
                    kept = wp.max(1.0 - c.friction * (-approach) / speed, 0.0)
                # the tangential motion friction stopped this step is taken back from the position too
                x = x + (kept - 1.0) * tangential * dt
                v = surface_v + kept * tangential
    cloth.x[i] = x
    cloth.v[i] = v
    # the only external impulse of the contact solve (the cloth pairs' corrections are equal and opposite)
    cloth.impulse[i] = cloth.impulse[i] + (v - v_in) / cloth.inv_mass[i]


@wp.kernel
def compute_collider_distance_points(
    colliders: wp.array(dtype=ColliderParams),
    points: wp.array(dtype=wp.vec3),
    time: float,
    reach: float,
    distance: wp.array(dtype=float),
    normal: wp.array(dtype=wp.vec3),
):
    """Distance [m] from each point to the nearest collider at ``time`` [s], and that collider's normal there."""
    i = wp.tid()
    best = float(FAR)
    best_n = wp.vec3(0.0, 0.0, 1.0)
    for k in range(colliders.shape[0]):
        d, n = eval_collider_distance(colliders[k], time, points[i], reach)
        if d < best:
            best = d
            best_n = n
    distance[i] = best
    normal[i] = best_n


def _quat(rotation: np.ndarray) -> wp.quat:
    return wp.quat_from_matrix(wp.mat33(*rotation.astype(np.float32).ravel().tolist()))


def upload_colliders(built: list[BuiltCollider], device) -> tuple[wp.array, list]:
    """The colliders as a device array of ``ColliderParams``, and the ``wp.Mesh`` objects it refers to (keep them)."""
    params, meshes = [], []
    for b in built:
        c = ColliderParams()
        c.shape = b.shape_code
        c.center = wp.vec3(*b.center.tolist())
        c.rotation = _quat(b.rotation)
        c.size = wp.vec3(*b.size.tolist())
        c.bound = float(min(b.bound, FAR))
        c.friction = b.friction
        c.velocity = wp.vec3(*b.velocity.tolist())
        c.angular_velocity = wp.vec3(*b.angular_velocity.tolist())
        c.start = b.start
        c.stop = b.stop
        c.mesh = wp.uint64(0)
        if b.shape == "mesh":
            mesh = wp.Mesh(
                points=wp.array(b.vertices, dtype=wp.vec3, device=device),
                indices=wp.array(b.triangles.reshape(-1), dtype=int, device=device),
            )
            meshes.append(mesh)
            c.mesh = mesh.id
        params.append(c)
    return wp.array(params, dtype=ColliderParams, device=device), meshes


def collider_distance_at(colliders: wp.array, points: np.ndarray, time: float, reach: float, device):
    """Distance [m] from each of ``points`` (N, 3) to the nearest collider at ``time`` [s], and its normal: host
    arrays (N,), (N, 3). For the builder (fluid placed inside a collider is dropped) and for tests."""
    n = len(points)
    x = wp.array(np.asarray(points, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
    distance = wp.zeros(n, dtype=float, device=device)
    normal = wp.zeros(n, dtype=wp.vec3, device=device)
    if n:
        inputs = [colliders, x, float(time), float(reach)]
        wp.launch(compute_collider_distance_points, n, inputs=inputs, outputs=[distance, normal], device=device)
    return distance.numpy().copy(), normal.numpy().copy()
