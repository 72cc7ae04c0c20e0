"""The device-built cell grid finds exactly the neighbours an all-pairs search finds, before and after reordering."""

import numpy as np
import pytest
import warp as wp

from sphcloth.builder import ModelBuilder
from sphcloth.grid import GridTable, UniformGrid, grid_cell_coord, grid_neighbor_spans
from sphcloth.parallel import StepLauncher
from sphcloth.simulator import Simulator


@wp.kernel
def compute_neighbour_signature(
    grid: GridTable,
    active_count: wp.array(dtype=int),
    x: wp.array(dtype=wp.vec3),
    ids: wp.array(dtype=int),
    h: float,
    count: wp.array(dtype=int),
    id_sum: wp.array(dtype=wp.int64),
    id_square_sum: wp.array(dtype=wp.int64),
):
    i = wp.tid()
    if i >= active_count[0]:
        return
    c = grid_cell_coord(grid.params, x[i])
    n = int(0)
    s = wp.int64(0)
    s2 = wp.int64(0)
    begin, end = grid_neighbor_spans(grid, c)
    for k in range(9):
        for j in range(begin[k], end[k]):
            r = x[i] - x[j]
            if j != i and wp.dot(r, r) < h * h:
                n += 1
                s += wp.int64(ids[j])
                s2 += wp.int64(ids[j]) * wp.int64(ids[j])
    count[i] = n
    id_sum[i] = s
    id_square_sum[i] = s2


def brute_force(x, ids, h):
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    mask = (d2 < h * h) & ~np.eye(len(x), dtype=bool)
    return mask.sum(1), (mask * ids[None, :]).sum(1), (mask * ids[None, :] ** 2).sum(1)


def signature(grid, pts, n, h, threads):
    """Neighbour count, id sum and id^2 sum per point (in input order), via the grid on cell-ordered copies."""
    active = wp.array([n], dtype=int)
    grid.build(wp.array(pts, dtype=wp.vec3), active, StepLauncher("cpu", threads))
    perm = grid.sorted_index.numpy()[: len(pts)]
    x_sorted = wp.array(pts[perm], dtype=wp.vec3)
    ids_sorted = wp.array(perm.astype(np.int32), dtype=int)
    out = [wp.zeros(len(pts), dtype=t) for t in (int, wp.int64, wp.int64)]
    wp.launch(
        compute_neighbour_signature,
        len(pts),
        inputs=[grid.table, active, x_sorted, ids_sorted, h],
        outputs=out,
    )
    order = np.argsort(perm[:n])
    return [o.numpy()[:n][order] for o in out]


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("dense_limit", [None, 64])
def test_grid_neighbours_equal_all_pairs(threads, dense_limit):
    # dense_limit=64: 8 x 6 x 12 cells, z wrapped at 8 cells, so key ranges also hold points 8 cells away in z, which
    # the distance test must reject; the neighbour sets must still equal the all-pairs ones exactly
    rng = np.random.default_rng(3)
    h = 0.05
    lower, upper = np.zeros(3), np.array([0.4, 0.3, 0.6])
    n, capacity = 1500, 1700
    pts = np.zeros((capacity, 3), np.float32)
    pts[:n] = rng.uniform(lower, upper, (n, 3))
    pts[:40] = pts[0] + rng.normal(0, 0.2 * h, (40, 3))  # a dense clump in one cell
    pts[:n] = np.clip(pts[:n], lower, upper)
    grid = UniformGrid(lower, upper, h, capacity, "cpu", dense_limit=dense_limit)
    assert grid.wrapped == (dense_limit is not None)
    got = signature(grid, pts, n, h, threads)
    want = brute_force(pts[:n].astype(np.float64), np.arange(n, dtype=np.int64), h)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    # the table (row starts + uint16 offsets) is the prefix table of the sorted keys: entry k = number of keys < k
    sorted_keys = grid.keys.numpy()[:n]
    want_start = np.searchsorted(sorted_keys, np.arange(grid.key_count + 1), side="left")
    np.testing.assert_array_equal(grid.cell_start(), want_start)
    assert grid.row_overflow.numpy()[0] == 0


def test_neighbours_survive_cell_reordering():
    b = ModelBuilder(
        domain_lower=(0, 0, 0),
        domain_upper=(0.2, 0.2, 0.2),
        spacing=0.02,
        dt=1e-4,
        jitter=0.3,
        seed=5,
        coupling="harada2007",
        cloth_collision=False,
        viscosity=0.5,
    )
    b.add_fluid_block((0.0, 0.0, 0.0), (0.2, 0.2, 0.12))
    model = b.finalize("cpu")
    sim = Simulator(model, threads=1)
    h = model.fluid_smoothing_length
    n = model.fluid_initial_count
    before_x = sim.state.fluid_x.numpy()[:n].astype(np.float64)
    want = brute_force(before_x, np.arange(n, dtype=np.int64), h)
    s, t = sim.state_0, sim.state_1
    sim.build_fluid_grid(s, t)
    x_sorted = t.fluid_x.numpy()[:n]
    ids_sorted = t.fluid_id.numpy()[:n]
    # the reorder is a permutation that sorts by cell and carries ids along
    np.testing.assert_array_equal(np.sort(ids_sorted), np.arange(n))
    np.testing.assert_array_equal(x_sorted, before_x[ids_sorted].astype(np.float32))
    keys = sim.fluid_grid.keys.numpy()[:n]
    assert np.all(np.diff(keys) >= 0)
    got = [wp.zeros(model.fluid_particle_capacity, dtype=tp) for tp in (int, wp.int64, wp.int64)]
    wp.launch(
        compute_neighbour_signature,
        model.fluid_particle_capacity,
        inputs=[sim.fluid_grid.table, t.fluid_active_count, t.fluid_x, t.fluid_id, h],
        outputs=got,
    )
    order = np.argsort(ids_sorted)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g.numpy()[:n][order], w)


def test_radix_sort_keeps_inactive_slots_in_creation_order():
    # inactive rows all share the sentinel key; a stable sort keeps their creation order, so emitters hand out ids
    # in order
    grid = UniformGrid((0, 0, 0), (1, 1, 1), 0.1, 64, "cpu")
    rng = np.random.default_rng(0)
    x = wp.array(rng.uniform(0, 1, (64, 3)).astype(np.float32), dtype=wp.vec3)
    grid.build(x, wp.array([20], dtype=int), StepLauncher("cpu", 2))
    tail = grid.sorted_index.numpy()[20:64]
    np.testing.assert_array_equal(tail, np.arange(20, 64))


def test_row_of_more_points_than_uint16_offsets_is_flagged():
    # the table stores a row's cell boundaries as uint16 offsets from its start: 65,535 points in one row still fit
    # (the prefix table is exact), one more wraps the row's count and must raise the flag that stops a run
    lower, upper = np.zeros(3), np.full(3, 0.1)
    for n, flagged in ((65535, 0), (65536, 1)):
        grid = UniformGrid(lower, upper, 0.01, n, "cpu")
        pts = np.full((n, 3), 0.005, np.float32)
        pts[: n // 2, 0] = 0.055  # two cells of one row
        grid.build(wp.array(pts, dtype=wp.vec3), wp.array([n], dtype=int), StepLauncher("cpu", 2))
        assert grid.row_overflow.numpy()[0] == flagged
        if not flagged:
            want = np.searchsorted(grid.keys.numpy()[:n], np.arange(grid.key_count + 1), side="left")
            np.testing.assert_array_equal(grid.cell_start(), want)
