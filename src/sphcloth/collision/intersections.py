"""A per-frame check of cloth against cloth: how many of its edges pass through its triangles (``cloth_intersections``).

Cloth collision (``collision.cloth``) keeps features a thickness apart; once a sheet has been pushed through another
(or through itself) it no longer sees the crossing, and nothing in the positions alone says so. This counts the
(edge, triangle) pairs that share no vertex and where the edge's segment meets the closed triangle, over every unique
edge and every triangle of all cloths (a cloth against itself and against every other): 0 for cloth that does not
intersect, and for a crossing of two sheets about twice the number of triangle pairs it cuts (each cut runs from an
edge of one sheet through the other to an edge of the other, or out again). It is a reading, not a step phase: it
copies the positions into its own BVH (a ``wp.Mesh`` over all cloth triangles, refit on each call) and writes only
its count, so a run's frames are the same with it as without.

Broad phase: each edge's box queries the BVH (``wp.mesh_query_aabb``). Narrow phase: the Moller-Trumbore segment-
triangle test (Moller and Trumbore, "Fast, minimum storage ray-triangle intersection", J. Graphics Tools 2(1), 1997)
in float64 on the float32 positions, which is exact but for a hit within about 1e-9 of the triangle's border or the
segment's ends; a segment in the triangle's plane (determinant 0) does not count. Warp's own ``intersect_tri_tri`` is
a float32 triangle-triangle test, which a float64 reference over the same pairs cannot match exactly.
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from ..cloth.solver import triangle_edges

__all__ = ["ClothIntersections", "compute_cloth_intersections"]

BOX_PAD = 1.0e-3
"""How much each edge's query box is widened, as a fraction of the edge's length (plus 1e-9 m): a segment that meets
a triangle has a box that meets the triangle's, and the margin keeps float32 rounding of the BVH's boxes from losing
one that only touches."""


@wp.func
def to_vec3d(p: wp.vec3):
    return wp.vec3d(wp.float64(p[0]), wp.float64(p[1]), wp.float64(p[2]))


@wp.func
def segment_meets_triangle(p: wp.vec3d, q: wp.vec3d, a: wp.vec3d, b: wp.vec3d, c: wp.vec3d):
    """Whether segment pq meets the closed triangle abc (Moller-Trumbore in float64; a segment in its plane: no)."""
    d = q - p
    e1 = b - a
    e2 = c - a
    s = wp.cross(d, e2)
    det = wp.dot(e1, s)
    if wp.abs(det) <= wp.float64(1.0e-18):
        return False
    inv = wp.float64(1.0) / det
    r = p - a
    u = wp.dot(r, s) * inv
    qv = wp.cross(r, e1)
    v = wp.dot(d, qv) * inv
    t = wp.dot(e2, qv) * inv
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    return u >= zero and v >= zero and u + v <= one and t >= zero and t <= one


@wp.kernel
def compute_cloth_intersections(
    mesh: wp.uint64,
    cloth_x: wp.array(dtype=wp.vec3),
    tri: wp.array(dtype=wp.vec3i),
    edge: wp.array(dtype=wp.vec2i),
    vertex_sheet: wp.array(dtype=int),
    count: wp.array(dtype=int),
    other_tri: wp.array(dtype=int),
):
    """For edge e: how many triangles (of the BVH ``mesh`` over ``cloth_x`` [m]) that share no vertex with it its
    segment meets (``count[e]``), and the first of them on another cloth (``other_tri[e]``, -1 for none). One thread
    an edge, each writing its own rows."""
    e = wp.tid()
    ev = edge[e]
    p32 = cloth_x[ev[0]]
    q32 = cloth_x[ev[1]]
    pad = wp.vec3(BOX_PAD * wp.length(q32 - p32) + 1.0e-9)
    query = wp.mesh_query_aabb(mesh, wp.min(p32, q32) - pad, wp.max(p32, q32) + pad)
    p = to_vec3d(p32)
    q = to_vec3d(q32)
    found = int(0)
    other = int(-1)
    t = int(0)
    while wp.mesh_query_aabb_next(query, t):
        v = tri[t]
        if v[0] == ev[0] or v[1] == ev[0] or v[2] == ev[0] or v[0] == ev[1] or v[1] == ev[1] or v[2] == ev[1]:
            continue  # a triangle at either end of the edge: adjacent in the mesh
        a = to_vec3d(cloth_x[v[0]])
        b = to_vec3d(cloth_x[v[1]])
        c = to_vec3d(cloth_x[v[2]])
        if segment_meets_triangle(p, q, a, b, c):
            found += 1
            if other < 0 and vertex_sheet[v[0]] != vertex_sheet[ev[0]]:
                other = t
    count[e] = found
    other_tri[e] = other


class ClothIntersections:
    """The check over one model's cloth: its unique edges, its triangles and a BVH over a copy of the positions.

    ``tri`` (T, 3): every cloth's triangles, vertex indices into one array of ``vertex_count`` positions, and
    ``vertex_sheet`` (V,) each vertex's cloth (all 0 if not given); built once (``Run`` builds one where the scene has
    cloth, ``collision.untangle`` another), then ``check(cloth_x)`` and its ``count()`` or ``other_tri``.
    """

    def __init__(self, tri: np.ndarray, vertex_count: int, device, vertex_sheet: np.ndarray | None = None):
        tri = np.asarray(tri, np.int32).reshape(-1, 3)
        self.device = wp.get_device(device)
        self.tri_count = len(tri)
        """Triangles checked, all cloths together."""
        self.edge_count = 0
        """Unique edges checked, all cloths together."""
        if self.tri_count == 0:
            return
        # compiled here, where the model is built, not at the first frame's reading under the run's watchdog
        wp.load_module(sys.modules[__name__], device=self.device)
        self.edges_np = triangle_edges(tri).astype(np.int32)
        self.edge_count = len(self.edges_np)
        self.edge = wp.array(self.edges_np, dtype=wp.vec2i, device=self.device)
        """Unique edges (lower vertex first), shape (edge_count,), dtype vec2i."""
        self.tri = wp.array(tri, dtype=wp.vec3i, device=self.device)
        """Triangles, shape (tri_count,), dtype vec3i."""
        sheet = np.zeros(vertex_count, np.int32) if vertex_sheet is None else np.asarray(vertex_sheet, np.int32)
        self.vertex_sheet = wp.array(sheet, dtype=int, device=self.device)
        self.x = wp.zeros(vertex_count, dtype=wp.vec3, device=self.device)
        """The positions of the last call [m], shape (vertex_count,), dtype vec3: the BVH's own copy."""
        self.mesh = wp.Mesh(points=self.x, indices=wp.array(tri.ravel(), dtype=wp.int32, device=self.device))
        self.edge_crossings = wp.zeros(self.edge_count, dtype=int, device=self.device)
        """The last check's count of triangles through each edge, shape (edge_count,), int32."""
        self.other_tri = wp.zeros(self.edge_count, dtype=int, device=self.device)
        """The last check's first triangle of another cloth through each edge (-1: none), shape (edge_count,)."""

    def check(self, cloth_x: wp.array):
        """Test every edge at positions ``cloth_x`` [m] (shape (vertex_count,), vec3, on this device); reads
        ``cloth_x`` only."""
        wp.copy(self.x, cloth_x)
        self.mesh.refit()
        wp.launch(
            compute_cloth_intersections,
            dim=self.edge_count,
            inputs=[self.mesh.id, self.x, self.tri, self.edge, self.vertex_sheet],
            outputs=[self.edge_crossings, self.other_tri],
            device=self.device,
        )

    def count(self, cloth_x: wp.array) -> int:
        """The (edge, triangle) pairs sharing no vertex whose segment meets the triangle, at positions ``cloth_x``
        [m]; reads ``cloth_x`` only. Synchronises: the counts come back."""
        if self.tri_count == 0:
            return 0
        self.check(cloth_x)
        return int(self.edge_crossings.numpy().sum())
