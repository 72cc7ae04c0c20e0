"""The independent leak check (tests/leak_check.py) on motions whose answer is known by construction."""

from __future__ import annotations

import numpy as np
from leak_check import closest_faces, closest_on_triangles, swept_crossings

# two triangles making the unit square in z = 0, sharing the edge (0, 0, 0) - (1, 1, 0)
SQUARE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
TRI = np.array([[0, 1, 2], [0, 2, 3]])


def test_a_particle_through_a_still_sheet_is_seen_and_one_beside_it_is_not():
    x0 = np.array([[0.3, 0.6, 0.1], [1.2, 0.5, 0.1], [0.5, 0.5, 0.1], [0.7, 0.2, 0.1], [0.2, 0.2, 0.3]])
    x1 = np.array([[0.3, 0.6, -0.1], [1.2, 0.5, -0.1], [0.5, 0.5, -0.1], [0.7, 0.2, 0.05], [0.2, 0.2, 0.3]])
    # through a face; beside the border; exactly through the shared edge; stopping above; at rest
    assert swept_crossings(x0, x1, SQUARE, SQUARE, TRI, 0.25).tolist() == [0, 2]


def test_a_sheet_moving_through_a_resting_particle_is_seen():
    x = np.array([[0.4, 0.5, 0.0], [0.4, 0.5, 0.5]])
    y0, y1 = SQUARE + [0.0, 0.0, 0.2], SQUARE - [0.0, 0.0, 0.2]
    assert swept_crossings(x, x, y0, y1, TRI, 0.25).tolist() == [0]
    # a corner lifted under a particle above the sheet, which stays above the moving face at all times
    y1 = SQUARE.copy()
    y1[1, 2] = 0.3
    above = np.array([[0.9, 0.1, 0.5]])
    assert swept_crossings(above, above, SQUARE, y1, TRI, 0.25).tolist() == []
    # and the same corner lifted past a particle near it: the tilting face sweeps through it
    near = np.array([[0.9, 0.1, 0.1]])
    assert swept_crossings(near, near, SQUARE, y1, TRI, 0.25).tolist() == [0]


def test_a_particle_round_the_border_crosses_nothing_and_nan_rows_are_skipped():
    x0 = np.array([[0.5, 0.5, 0.1], [1.1, 0.5, 0.1], [np.nan] * 3])
    x1 = np.array([[1.1, 0.5, 0.1], [1.1, 0.5, -0.1], [0.5, 0.5, -0.1]])
    assert swept_crossings(x0, x1, SQUARE, SQUARE, TRI, 0.25).tolist() == []


def test_closest_points_against_a_dense_sampling_of_each_triangle():
    rng = np.random.default_rng(3)
    a, b, c = (rng.normal(size=(200, 3)) for _ in range(3))
    p = rng.normal(size=(200, 3)) * 2.0
    q, _ = closest_on_triangles(p, a, b, c)
    u, v = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    keep = (u + v) <= 1.0
    u, v = u[keep], v[keep]
    samples = a[:, None] + u[None, :, None] * (b - a)[:, None] + v[None, :, None] * (c - a)[:, None]
    sampled = np.linalg.norm(samples - p[:, None], axis=2).min(1)
    exact = np.linalg.norm(p - q, axis=1)
    assert np.all(exact <= sampled + 1e-12) and np.all(sampled - exact < 2e-2)


def test_sides_only_inside_a_face():
    x = np.array([[0.3, 0.6, 0.05], [0.7, 0.2, -0.05], [1.05, 0.5, 0.02], [0.5, 0.5, 0.5]])
    i, j, side = closest_faces(x, SQUARE, TRI, 0.1, 0.25)
    got = dict(zip(i.tolist(), zip(j.tolist(), side.tolist(), strict=True), strict=True))
    # above face 1, below face 0, past the border (an edge is closest: no side), out of reach
    assert got == {0: (1, 1), 1: (0, -1), 2: (0, 0)}
