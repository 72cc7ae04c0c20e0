"""The contact solve's failsafe: no cloth edge ends a step through a cloth triangle it was not through at the start.

After the contact solve's sweeps (``collision.cloth``), each cloth edge is tested against the candidate triangles of
its two vertices (every triangle within the contacts' reach, which the step limit makes every triangle it can meet
in the step): an edge that passes through a triangle at the step's end (the float64 segment-triangle test of
``collision.intersections``) and did not at its start has crossed it. The edge's and the triangle's free vertices are
put back at their start positions, at rest: the last resort of Bridson, Fedkiw and Anderson 2002 in its simplest
form. Their start positions held no such crossing, so repeating the test until none is found ends, at worst with
every vertex at its start. Pairs of a cloth caught on the wrong side of another (``collision.untangle``) and that
cloth are left out: their crossing is the one being undone. The restores are counted (stats ``cloth_restores``);
they take the restored vertices' momentum.
"""

from __future__ import annotations

import warp as wp

from .cloth_candidates import VERTEX_SLOTS, ClothCandidates, ClothFeatures
from .intersections import segment_meets_triangle, to_vec3d
from .untangle import ClothSides

RESTORE_ROUNDS = 64
"""The most test-and-restore rounds in a step on CPU (each restore can uncover an edge that its move crosses; the
rounds stop at the first that finds none); on CUDA a fixed ``DEVICE_ROUNDS``, without reading back."""
DEVICE_ROUNDS = 4


@wp.struct
class ClothRestore:
    """The failsafe's marks (``mark``, 1 where a vertex is to be put back), whether any edge crossed (``crossed[0]``)
    and each vertex's restores since the run last read and zeroed them (``restored``)."""

    mark: wp.array(dtype=int)
    crossed: wp.array(dtype=int)
    restored: wp.array(dtype=int)


@wp.func
def shares_vertex(e: wp.vec2i, v: wp.vec3i):
    return v[0] == e[0] or v[1] == e[0] or v[2] == e[0] or v[0] == e[1] or v[1] == e[1] or v[2] == e[1]


@wp.func
def edge_through_triangle(x: wp.array(dtype=wp.vec3), e: wp.vec2i, v: wp.vec3i):
    return segment_meets_triangle(
        to_vec3d(x[e[0]]), to_vec3d(x[e[1]]), to_vec3d(x[v[0]]), to_vec3d(x[v[1]]), to_vec3d(x[v[2]])
    )


@wp.kernel
def compute_new_crossings(
    index_offset: int,
    cloth_x0: wp.array(dtype=wp.vec3),
    cloth_x1: wp.array(dtype=wp.vec3),
    features: ClothFeatures,
    lists: ClothCandidates,
    sides: ClothSides,
    restore: ClothRestore,
):
    """Mark the vertices of each edge through a triangle at the end (``cloth_x1``) but not at the start
    (``cloth_x0``), and the triangle's; one thread an edge (every writer writes the same 1: the rows may be split)."""
    e = wp.tid() + index_offset
    ev = features.edge[e]
    edge_sheet = features.vertex_sheet[ev[0]]
    for end in range(2):
        owner = ev[end]
        for slot in range(wp.min(lists.vertex_candidate_count[owner], VERTEX_SLOTS)):
            v = features.tri[lists.vertex_candidate_tri[owner * VERTEX_SLOTS + slot]]
            if shares_vertex(ev, v):
                continue
            tri_sheet = features.vertex_sheet[v[0]]
            if sides.sheet[ev[0]] == tri_sheet or sides.sheet[ev[1]] == tri_sheet:
                continue
            if sides.sheet[v[0]] == edge_sheet or sides.sheet[v[1]] == edge_sheet or sides.sheet[v[2]] == edge_sheet:
                continue
            if edge_through_triangle(cloth_x1, ev, v) and not edge_through_triangle(cloth_x0, ev, v):
                restore.mark[ev[0]] = 1
                restore.mark[ev[1]] = 1
                for k in range(3):
                    restore.mark[v[k]] = 1
                restore.crossed[0] = 1


@wp.kernel
def apply_crossing_restore(
    index_offset: int,
    cloth_x0: wp.array(dtype=wp.vec3),
    cloth_inv_mass: wp.array(dtype=float),
    restore: ClothRestore,
    cloth_x1: wp.array(dtype=wp.vec3),
    cloth_v1: wp.array(dtype=wp.vec3),
):
    """A marked free vertex goes back to its start position, at rest (v1 = 0), and is counted in
    ``restore.restored``; a pinned one stays where its motion puts it."""
    i = wp.tid() + index_offset
    if restore.mark[i] == 0:
        return
    restore.mark[i] = 0
    if cloth_inv_mass[i] == 0.0:
        return
    cloth_x1[i] = cloth_x0[i]
    cloth_v1[i] = wp.vec3(0.0)
    restore.restored[i] = restore.restored[i] + 1
