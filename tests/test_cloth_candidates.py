"""The candidate lists of cloth collision (collision/cloth_candidates.py), kept over several steps within a skin, hold
every pair that a search at the step's start positions must find.

The reference is brute force over every vertex-triangle and edge-edge pair: a pair of one cloth is due when it shares
no vertex, lies farther than (REACH + SKIN) h apart in the rest shape, and lies within REACH h at the start of the step
(farther pairs cannot meet within the step, module notes of collision/cloth.py).
"""

import numpy as np
import warp as wp
from test_cloth_collision import heap

from sphcloth.collision.cloth import ClothCollision
from sphcloth.collision.cloth_candidates import (
    EDGE_SLOTS,
    REACH,
    SKIN,
    VERTEX_SLOTS,
    segment_distance,
    triangle_distance,
)


@wp.kernel
def due_pairs(
    x: wp.array(dtype=wp.vec3),
    rest: wp.array(dtype=wp.vec3),
    tri: wp.array(dtype=wp.vec3i),
    edge: wp.array(dtype=wp.vec2i),
    h: float,
    vertex_triangle: wp.array2d(dtype=int),
    edge_edge: wp.array2d(dtype=int),
):
    i, j = wp.tid()
    if i < vertex_triangle.shape[0] and j < vertex_triangle.shape[1]:
        v = tri[j]
        if v[0] != i and v[1] != i and v[2] != i:
            if triangle_distance(rest[i], rest[v[0]], rest[v[1]], rest[v[2]]) >= (REACH + SKIN) * h:
                if triangle_distance(x[i], x[v[0]], x[v[1]], x[v[2]]) <= REACH * h:
                    vertex_triangle[i, j] = 1
    if i < j and j < edge_edge.shape[0]:
        a = edge[i]
        b = edge[j]
        if a[0] != b[0] and a[0] != b[1] and a[1] != b[0] and a[1] != b[1]:
            if segment_distance(rest[a[0]], rest[a[1]], rest[b[0]], rest[b[1]]) >= (REACH + SKIN) * h:
                if segment_distance(x[a[0]], x[a[1]], x[b[0]], x[b[1]]) <= REACH * h:
                    edge_edge[i, j] = 1


def listed(count: np.ndarray, slots: np.ndarray, width: int, columns: int) -> np.ndarray:
    out = np.zeros((len(count), columns), np.int32)
    for row, n in enumerate(count):
        assert n <= width, "slots overflowed: the check would not be complete"
        out[row, slots[row * width : row * width + n]] = 1
    return out


def test_lists_kept_over_steps_hold_every_due_pair():
    sim = heap(True)  # a sheet falling onto the floor in folds: layers meet from about step 700
    col: ClothCollision = sim.cloth_collision
    m = sim.model
    h = float(m.cloth_thickness_np[0])
    nv, nt, ne = m.cloth_vertex_count, len(m.cloth_tri_np), col.edge_count
    solve = col.solve
    seen = {"steps": 0, "due": 0}
    builds = []
    find = col._find_candidates
    col._find_candidates = lambda s: (builds.append(1), find(s))

    def checked_full(s, t, colliders=None):
        builds_before = len(builds)
        solve(s, t, colliders)
        seen["steps"] += 1
        if seen["steps"] < 600 or seen["steps"] % 5:
            return  # every fifth step once the layers near (brute force costs more than the step)
        vt = wp.zeros((nv, nt), dtype=int)
        ee = wp.zeros((ne, ne), dtype=int)
        wp.launch(
            due_pairs,
            dim=(max(nv, ne), max(nt, ne)),
            inputs=[s.cloth_x, col.cloth_rest_x, m.cloth_tri, col.cloth_edge, h],
            outputs=[vt, ee],
        )
        due_vt, due_ee = vt.numpy(), ee.numpy()
        have_vt = listed(col.vertex_candidate_count.numpy(), col.vertex_candidate_tri.numpy(), VERTEX_SLOTS, nt)
        have_ee = listed(col.edge_candidate_count.numpy(), col.edge_candidate_edge.numpy(), EDGE_SLOTS, ne)
        assert not np.any(due_vt & ~have_vt.astype(bool)), f"step {seen['steps']}: a due vertex-triangle pair unlisted"
        assert not np.any(due_ee & ~have_ee.astype(bool)), f"step {seen['steps']}: a due edge-edge pair unlisted"
        if len(builds) == builds_before:  # due pairs held by lists found at an earlier step
            seen["due"] += int(due_vt.sum() + due_ee.sum())

    col.solve = checked_full
    for _ in range(1300):
        sim.step()
    # the heap brings layers within reach, so the kept lists had due pairs to hold; and they were found again rarely
    assert seen["due"] > 0
    assert 1 < len(builds) < seen["steps"]
