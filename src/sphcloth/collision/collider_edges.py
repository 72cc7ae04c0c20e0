"""Cloth edges against the sharp edges of box and mesh colliders: a thin collider edge cannot pass between vertices.

The colliders' vertex pass (``colliders.solve_cloth_colliders``) keeps every cloth vertex its thickness h from each
collider's surface, but a collider edge or corner narrower than the cloth's triangles (a knife edge, a table's rim)
can pass between the vertices and through the cloth. Here each cloth edge is tested against each convex feature edge
of a box or mesh collider (a mesh edge whose two faces meet at more than ``FEATURE_ANGLE``; a box's twelve edges), as
cloth edges are tested against each other (``collision.cloth``, Bridson, Fedkiw and Anderson 2002, edge-edge
proximity): in the collider's body frame, the closest points of the two segments at the step's start give the side
n0, and at the end a pair closer than h on that side (or through it, crossed) is pushed apart along the end normal
to h. The collider is immovable: the correction lambda = depth / ((1 - s)^2 w_i + s^2 w_j) goes to the cloth edge's
two vertices with their weights (1 - s) w_i and s w_j; a vertex in c such contacts takes the mean of its
corrections. Contacts at a cloth edge's end (s = 0 or 1) are the vertex pass's. The corrections are an external
impulse, added to the colliders' ``cloth_impulse``. Friction is not applied along these contacts.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ..cloth.mesh import mesh_edges
from .cloth_candidates import segment_closest_params
from .colliders import ColliderCloth, ColliderSet, collider_pose_center, collider_pose_rotation, step_end_time

FEATURE_ANGLE = 30.0
"""The least angle [degrees] between the normals of a collider mesh's two faces at an edge for it to be tested."""


@wp.struct
class ColliderEdges:
    """Every collider's feature edges, segments a-b in its body frame [m]: collider k owns ``start[k]`` to
    ``start[k] + count[k]``."""

    a: wp.array(dtype=wp.vec3)
    b: wp.array(dtype=wp.vec3)
    start: wp.array(dtype=int)
    count: wp.array(dtype=int)


@wp.struct
class EdgeContactSums:
    """Each cloth vertex's summed edge-contact correction [m] and its count."""

    correction: wp.array(dtype=wp.vec3)
    count: wp.array(dtype=int)


def feature_edges(vertices: np.ndarray, triangles: np.ndarray, angle: float = FEATURE_ANGLE) -> np.ndarray:
    """The convex edges (E, 2, 3) of an outward-wound closed mesh whose faces meet at more than ``angle`` degrees,
    and its boundary edges."""
    v = np.asarray(vertices, np.float64)
    tri = np.asarray(triangles, np.int64)
    if len(tri) == 0:
        return np.zeros((0, 2, 3))
    edges, inverse, counts, _ = mesh_edges(tri)
    normals = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    n = len(tri)
    slot_tri = np.arange(3 * n) % n
    slot_opposite = tri[slot_tri, np.arange(3 * n) // n]  # slot k*T + t lies opposite vertex k of triangle t
    keep = counts == 1
    order = np.argsort(inverse, kind="stable")
    first = np.cumsum(counts) - counts
    shared = np.flatnonzero(counts == 2)
    s1, s2 = order[first[shared]], order[first[shared] + 1]
    n1, n2 = normals[slot_tri[s1]], normals[slot_tri[s2]]
    sharp = np.einsum("ij,ij->i", n1, n2) < math.cos(math.radians(angle))
    # convex: the second face's far vertex lies behind the first face's plane
    a = v[edges[shared, 0]]
    convex = np.einsum("ij,ij->i", v[slot_opposite[s2]] - a, n1) < 0.0
    keep[shared] = sharp & convex
    return v[edges[keep]]


@wp.func
def body_point(center: wp.vec3, rotation: wp.quat, x: wp.vec3):
    return wp.quat_rotate_inv(rotation, x - center)


@wp.kernel
def solve_cloth_collider_edges(
    dt: float,
    host_time: float,
    colliders: ColliderSet,
    edges: ColliderEdges,
    cloth_edge: wp.array(dtype=wp.vec2i),
    cloth_x0: wp.array(dtype=wp.vec3),
    cloth: ColliderCloth,
    sums: EdgeContactSums,
):
    """Each cloth edge against every collider's feature edges (module notes): the corrections summed into ``sums``.
    A scatter into the edges' vertices: never split."""
    e = wp.tid()
    i = cloth_edge[e][0]
    j = cloth_edge[e][1]
    wi = cloth.inv_mass[i]
    wj = cloth.inv_mass[j]
    if wi == 0.0 and wj == 0.0:
        return
    h = 0.5 * (cloth.thickness[i] + cloth.thickness[j])
    end = step_end_time(host_time, colliders, dt)
    for k in range(colliders.params.shape[0]):
        if edges.count[k] == 0:
            continue
        c = colliders.params[k]
        center1 = collider_pose_center(c, end)
        rotation1 = collider_pose_rotation(c, end)
        p1 = body_point(center1, rotation1, cloth.x[i])
        q1 = body_point(center1, rotation1, cloth.x[j])
        if wp.length(0.5 * (p1 + q1)) > c.bound + 0.5 * wp.length(q1 - p1) + h:
            continue
        center0 = collider_pose_center(c, end - dt)
        rotation0 = collider_pose_rotation(c, end - dt)
        p0 = body_point(center0, rotation0, cloth_x0[i])
        q0 = body_point(center0, rotation0, cloth_x0[j])
        for f in range(edges.start[k], edges.start[k] + edges.count[k]):
            a = edges.a[f]
            b = edges.b[f]
            st1 = segment_closest_params(p1, q1, a, b)
            s = st1[0]
            if s <= 0.0 or s >= 1.0:
                continue
            r1 = wp.lerp(p1, q1, s) - wp.lerp(a, b, st1[1])
            if wp.length(r1) >= h:
                continue
            st0 = segment_closest_params(p0, q0, a, b)
            r0 = wp.lerp(p0, q0, st0[0]) - wp.lerp(a, b, st0[1])
            d0 = wp.length(r0)
            if d0 < 1.0e-9:
                continue
            n = r0 / d0
            d1 = wp.dot(r1, n)
            if d1 > 0.0:
                d1 = wp.length(r1)
                n = r1 / d1
            depth = h - d1
            inv_sum = (1.0 - s) * (1.0 - s) * wi + s * s * wj
            if depth <= 0.0 or inv_sum <= 0.0:
                continue
            dx = wp.quat_rotate(rotation1, n) * (depth / inv_sum)
            if wi > 0.0:
                wp.atomic_add(sums.correction, i, ((1.0 - s) * wi) * dx)
                wp.atomic_add(sums.count, i, 1)
            if wj > 0.0:
                wp.atomic_add(sums.correction, j, (s * wj) * dx)
                wp.atomic_add(sums.count, j, 1)


@wp.kernel
def apply_cloth_collider_edges(index_offset: int, dt: float, sums: EdgeContactSums, cloth: ColliderCloth):
    """x += the mean of a vertex's edge corrections, v by that move / dt, and the impulse it is [N s] counted."""
    i = wp.tid() + index_offset
    count = sums.count[i]
    if count == 0:
        return
    dx = sums.correction[i] / float(count)
    sums.correction[i] = wp.vec3(0.0)
    sums.count[i] = 0
    cloth.x[i] = cloth.x[i] + dx
    dv = dx / dt
    cloth.v[i] = cloth.v[i] + dv
    cloth.impulse[i] = cloth.impulse[i] + dv / cloth.inv_mass[i]


def upload_feature_edges(built: list, device) -> tuple[ColliderEdges, int]:
    """The box and mesh colliders' feature edges as a ``ColliderEdges``, and how many there are in all."""
    segments, counts = [], []
    for b in built:
        found = feature_edges(b.vertices, b.triangles) if b.shape in ("box", "mesh") else np.zeros((0, 2, 3))
        segments.append(found)
        counts.append(len(found))
    flat = np.concatenate(segments) if segments else np.zeros((0, 2, 3))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32) if counts else np.zeros(0, np.int32)
    out = ColliderEdges()
    out.a = wp.array(flat[:, 0].astype(np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
    out.b = wp.array(flat[:, 1].astype(np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
    out.start = wp.array(starts, dtype=int, device=device)
    out.count = wp.array(np.asarray(counts, np.int32), dtype=int, device=device)
    return out, int(len(flat))
