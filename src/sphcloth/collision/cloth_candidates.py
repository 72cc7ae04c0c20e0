"""Candidate pairs of cloth collision (``collision.cloth``, step 2 of its notes), kept over several steps.

A vertex's candidate triangles and its edges' candidate edges are those within (REACH + SKIN) h at the positions where
they were last found (``build_x``), h the pair's thickness. While every vertex's move since then, less the move c
common to all (the centre of their box), stays within SKIN h_i / 2, a pair has closed by less than SKIN h (pairs near
each other move alike; c changes no distance), so no pair left out can have come within its reach REACH h: the lists
hold every pair a search at this step's start would find. They are found again only when a vertex has moved that far;
the check rides on the step-limit launch as one flag. On CPU the flag is read on the host and the search is not
launched while it is clear; on CUDA it always runs and returns at once (a frame is one captured graph).

A flat sheet meets its own triangles around every vertex, so most pairs a search meets are rest neighbours: the rest
distance is bounded first by the distances of the two features' vertices, and boxes are compared before distances.
The skin widens the rest neighbourhood that is never tested from REACH h to (REACH + SKIN) h, as otherwise the lists
would hold the next ring of a sheet's own features and every sweep would visit them.
"""

from __future__ import annotations

import warp as wp

from ..core.surface import closest_point_weights
from ..parallel import row_kernel

STEP_LIMIT = 0.25
"""The most a vertex moves in a step, as a fraction of its cloth's thickness (see step 1 of the module notes)."""
REACH = 1.0 + 2.0 * STEP_LIMIT
"""Candidate pairs lie within REACH h at the start of the step: farther ones cannot come within h in the step."""
SKIN = 0.5
"""The skin of the candidate lists, as a fraction of the pair's thickness: they are found again after a vertex has moved
half of its own. A wider skin searches less often but fills more slots (tests/test_cloth_candidates.py)."""
VERTEX_SLOTS = 64
"""Candidate triangles kept per vertex: three sheets pressed together within their thickness give a vertex up to about
40 triangles within reach, each sheet a dozen or more; a pair that finds no slot is not tested (counted at each
frame's end in stats as ``cloth_candidates_dropped``)."""
EDGE_SLOTS = 128
"""Candidate edges kept per edge (up to about 90 between three sheets pressed together)."""


@wp.func
def segment_closest_params(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3):
    """Parameters (s, t) in [0, 1] of the closest points of segments p1q1 and p2q2 (Ericson 2005, 5.1.9)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    s = float(0.0)
    t = float(0.0)
    if a <= 1.0e-20 and e <= 1.0e-20:
        return s, t
    if a <= 1.0e-20:
        t = wp.clamp(f / e, 0.0, 1.0)
        return s, t
    c = wp.dot(d1, r)
    if e <= 1.0e-20:
        s = wp.clamp(-c / a, 0.0, 1.0)
        return s, t
    b = wp.dot(d1, d2)
    denom = a * e - b * b
    if denom > 1.0e-12 * a * e:
        s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = wp.clamp(-c / a, 0.0, 1.0)
    elif t > 1.0:
        t = 1.0
        s = wp.clamp((b - c) / a, 0.0, 1.0)
    return s, t


@wp.func
def segment_distance(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3):
    st = segment_closest_params(p1, q1, p2, q2)
    return wp.length(p1 + st[0] * (q1 - p1) - p2 - st[1] * (q2 - p2))


@wp.func
def triangle_distance(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    w = closest_point_weights(a, b, c, p)
    return wp.length(p - (w[0] * a + w[1] * b + w[2] * c))


@wp.func
def rest_close_vertex_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3, reach: float):
    """Whether p lies within ``reach`` of triangle abc; a vertex within it settles this without the exact distance."""
    r2 = reach * reach
    if wp.length_sq(p - a) < r2 or wp.length_sq(p - b) < r2 or wp.length_sq(p - c) < r2:
        return True
    return triangle_distance(p, a, b, c) < reach


@wp.func
def rest_close_edge_edge(p0: wp.vec3, p1: wp.vec3, q0: wp.vec3, q1: wp.vec3, reach: float):
    """Whether segments p0p1 and q0q1 lie within ``reach``; two end points within it settle this at once."""
    r2 = reach * reach
    if wp.length_sq(p0 - q0) < r2 or wp.length_sq(p0 - q1) < r2:
        return True
    if wp.length_sq(p1 - q0) < r2 or wp.length_sq(p1 - q1) < r2:
        return True
    return segment_distance(p0, p1, q0, q1) < reach


@wp.func
def sheet_pair_excluded(sheet_a: int, sheet_b: int, sheet_self_collision: wp.array(dtype=int)):
    """0: a pair of two cloths (always tested); 1: of one cloth without self-collision (never); 2: of one cloth with
    self-collision (tested unless the two lie within the reach in the rest shape)."""
    if sheet_a != sheet_b:
        return 0
    if sheet_self_collision[sheet_a] == 0:
        return 1
    return 2


@wp.func
def boxes_apart(lower_a: wp.vec3, upper_a: wp.vec3, lower_b: wp.vec3, upper_b: wp.vec3):
    return (
        lower_a[0] > upper_b[0]
        or lower_a[1] > upper_b[1]
        or lower_a[2] > upper_b[2]
        or lower_b[0] > upper_a[0]
        or lower_b[1] > upper_a[1]
        or lower_b[2] > upper_a[2]
    )


@wp.struct
class ClothFeatures:
    """The cloths' features as collision sees them (static): triangles (``tri``), the edges each triangle owns
    (``tri_edge``, -1 where another owns it), the unique edges (``edge``, from their lower vertex), each vertex's rows
    of those (``vertex_edge_start``), each vertex's cloth (``vertex_sheet``), thickness h [m], friction and rest
    position [m], and each cloth's self-collision flag (``sheet_self_collision``)."""

    tri: wp.array(dtype=wp.vec3i)
    tri_edge: wp.array(dtype=wp.vec3i)
    edge: wp.array(dtype=wp.vec2i)
    vertex_edge_start: wp.array(dtype=int)
    vertex_sheet: wp.array(dtype=int)
    thickness: wp.array(dtype=float)
    friction: wp.array(dtype=float)
    rest_x: wp.array(dtype=wp.vec3)
    sheet_self_collision: wp.array(dtype=int)


@wp.struct
class ClothCandidates:
    """The candidate lists and what keeps them: per vertex its triangles (a count and VERTEX_SLOTS slots), per edge
    its edges (a count and EDGE_SLOTS slots), the positions they were found at (``build_x`` [m]), the box of every
    vertex's move since (``moved_lower``, ``moved_upper`` [m]) and the flag that they are to be found again
    (``rebuild``)."""

    vertex_candidate_count: wp.array(dtype=int)
    vertex_candidate_tri: wp.array(dtype=int)
    edge_candidate_count: wp.array(dtype=int)
    edge_candidate_edge: wp.array(dtype=int)
    build_x: wp.array(dtype=wp.vec3)
    moved_lower: wp.array(dtype=wp.vec3)
    moved_upper: wp.array(dtype=wp.vec3)
    rebuild: wp.array(dtype=int)


@wp.struct
class ClothSheetBVH:
    """One state's BVH of each cloth's triangles (``mesh``), each cloth's first triangle and its thickness [m]."""

    mesh: wp.array(dtype=wp.uint64)
    tri_start: wp.array(dtype=int)
    thickness: wp.array(dtype=float)


@wp.kernel
def compute_cloth_candidates(
    index_offset: int,
    sheets: ClothSheetBVH,
    skin: float,
    cloth_x: wp.array(dtype=wp.vec3),
    features: ClothFeatures,
    lists: ClothCandidates,
):
    """The triangles within (REACH + skin) h of vertex i, and the edges of higher index within it of each edge that
    vertex i owns (its edges to vertices of higher index, rows vertex_edge_start[i] on), from one query of each
    cloth's BVH of triangles with that pair's reach: an edge f within reach of edge e is owned by a triangle whose box
    meets e's box grown by the reach. Vertex i writes its own slots and those of its own edges only."""
    i = wp.tid() + index_offset
    if lists.rebuild[0] == 0:
        return
    p = cloth_x[i]
    lists.build_x[i] = p
    h_i = features.thickness[i]
    sheet_i = features.vertex_sheet[i]
    first = features.vertex_edge_start[i]
    last = features.vertex_edge_start[i + 1]
    for e in range(first, last):
        lists.edge_candidate_count[e] = 0
    rest = features.rest_x
    found = int(0)
    for sheet in range(sheets.mesh.shape[0]):
        kind = sheet_pair_excluded(sheet_i, sheet, features.sheet_self_collision)
        if kind == 1:
            continue
        far = (REACH + skin) * 0.5 * (h_i + sheets.thickness[sheet])
        r = wp.vec3(far)
        lower = p - r
        upper = p + r
        for e in range(first, last):
            q = cloth_x[features.edge[e][1]]
            lower = wp.min(lower, q - r)
            upper = wp.max(upper, q + r)
        tri_start = sheets.tri_start[sheet]
        query = wp.mesh_query_aabb(sheets.mesh[sheet], lower, upper)
        local = int(0)
        while wp.mesh_query_aabb_next(query, local):
            t = tri_start + local
            v = features.tri[t]
            a = cloth_x[v[0]]
            b = cloth_x[v[1]]
            c = cloth_x[v[2]]
            t_lower = wp.min(a, wp.min(b, c)) - r
            t_upper = wp.max(a, wp.max(b, c)) + r
            near = not boxes_apart(t_lower, t_upper, p, p)
            if near and v[0] != i and v[1] != i and v[2] != i:
                excluded = False
                if kind == 2:
                    excluded = rest_close_vertex_triangle(rest[i], rest[v[0]], rest[v[1]], rest[v[2]], far)
                if not excluded:
                    if triangle_distance(p, a, b, c) <= far:
                        if found < VERTEX_SLOTS:
                            lists.vertex_candidate_tri[i * VERTEX_SLOTS + found] = t
                        found += 1
            owned = features.tri_edge[t]
            for e in range(first, last):
                ev = features.edge[e]
                q = cloth_x[ev[1]]
                if boxes_apart(t_lower, t_upper, wp.min(p, q), wp.max(p, q)):
                    continue  # the triangle's box grown by the reach misses the edge's
                for k in range(3):
                    f = owned[k]
                    if f <= e:
                        continue
                    fv = features.edge[f]
                    if fv[0] == ev[0] or fv[0] == ev[1] or fv[1] == ev[0] or fv[1] == ev[1]:
                        continue
                    if kind == 2:
                        if rest_close_edge_edge(rest[ev[0]], rest[ev[1]], rest[fv[0]], rest[fv[1]], far):
                            continue
                    if segment_distance(p, cloth_x[ev[1]], cloth_x[fv[0]], cloth_x[fv[1]]) > far:
                        continue
                    n = lists.edge_candidate_count[e]
                    if n < EDGE_SLOTS:
                        lists.edge_candidate_edge[e * EDGE_SLOTS + n] = f
                    lists.edge_candidate_count[e] = n + 1
    lists.vertex_candidate_count[i] = found


row_kernel(compute_cloth_candidates)
