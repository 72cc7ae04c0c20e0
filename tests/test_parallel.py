"""The CPU launcher (``parallel.StepLauncher``): every row exactly once, scatters refused, split steps bit-identical."""

import numpy as np
import pytest
import warp as wp

from sphcloth import load_scene, parallel
from sphcloth.bench import bench_builder
from sphcloth.parallel import StepLauncher, row_kernel
from sphcloth.simulator import Simulator


@wp.kernel
def count_row_visits(index_offset: int, visits: wp.array(dtype=int)):
    i = wp.tid() + index_offset
    visits[i] = visits[i] + 1


@wp.kernel
def count_all(visits: wp.array(dtype=int)):
    wp.atomic_add(visits, 0, 1)


@wp.struct
class Scale:
    factor: float


@wp.kernel
def apply_scaled_add(index_offset: int, amount: float, scale: Scale, flag: int, values: wp.array(dtype=float)):
    i = wp.tid() + index_offset
    values[i] = values[i] + amount * scale.factor + float(flag)


row_kernel(count_row_visits)
row_kernel(apply_scaled_add)


@pytest.mark.parametrize("threads", [1, 2])
def test_replayed_launch_sees_new_floats_and_struct_fields(threads):
    # a float that changes every launch (the CFL step's dt) is set into the recorded commands, and a struct's fields
    # are read when the launch runs: each launch adds its own amount * factor (+ flag), with one recording per int
    launcher = StepLauncher("cpu", threads, min_split_rows=64)
    values = wp.zeros(1000, dtype=float, device="cpu")
    scale = Scale()
    expected = 0.0
    for k in range(6):
        scale.factor = float(k % 3 + 1)
        amount, flag = 0.25 * (k + 1), k % 2
        launcher.launch_rows(apply_scaled_add, 1000, inputs=[amount, scale, flag], outputs=[values])
        expected += amount * scale.factor + flag
        np.testing.assert_array_equal(values.numpy(), np.full(1000, expected, dtype=np.float32))
    # one recording per flag value (ints select commands, floats and the struct's fields do not)
    assert len(launcher._recorded) == 2
    launcher.close()


@pytest.mark.parametrize("threads", [1, 2, 3])
@pytest.mark.parametrize("dim", [1, 63, 64, 65, 1000, 4097])
def test_every_row_launched_once(threads, dim):
    # the threads' ranges must tile [0, dim) with no gap and no overlap wherever the balance cuts: each row once
    launcher = StepLauncher("cpu", threads, min_split_rows=64)
    visits = wp.zeros(dim, dtype=int, device="cpu")
    for _ in range(3):  # the recorded commands are replayed from the second launch on, at the balance's ranges
        launcher.launch_rows(count_row_visits, dim, inputs=[], outputs=[visits])
    launcher.close()
    np.testing.assert_array_equal(visits.numpy(), np.full(dim, 3))


def test_balance_moves_the_cut_towards_equal_end_times():
    # two threads on halves of 1,024 rows, the worker three times slower a row: the rows' cost is even within each
    # half (1 ms over rows 0-511, 3 ms over 512-1023), so both end together with the cut where the cost reaches half of
    # the 4 ms, at row 512 + 512 / 3; one launch moves the cut half way there
    balance = parallel._Balance(2)
    ranges = balance.ranges(1024)
    assert ranges == [(0, 512), (512, 512)]
    balance.update(1024, ranges, [(0.0, 1.0e-3), (0.0, 3.0e-3)])
    target = (512 + 512 / 3) / 1024
    assert balance.cuts[1] == pytest.approx(0.5 + parallel.BALANCE_DAMPING * (target - 0.5))


def test_balance_gives_a_late_worker_fewer_rows():
    # even work, 2 us a row, on a worker that starts 1 ms after the calling thread: both end together when the calling
    # thread has 1 ms of rows more, 512 + 250 of 1,024 (the fixed point of the cuts)
    balance = parallel._Balance(2)
    for _ in range(40):
        ranges = balance.ranges(1024)
        (_, n0), (_, n1) = ranges
        balance.update(1024, ranges, [(0.0, n0 * 2.0e-6), (1.0e-3, 1.0e-3 + n1 * 2.0e-6)])
    start = balance.ranges(1024)[1][0]
    assert abs(start - 762) <= 4  # within the cuts' quantum, 1,024 / 256 rows


def test_balanced_ranges_tile_the_rows():
    # whatever the cuts, the ranges cover [0, dim) in order, each at least a row
    balance = parallel._Balance(3)
    for cuts in ([0.0, 0.0, 0.0, 1.0], [0.0, 1.0, 1.0, 1.0], [0.0, 0.2, 0.9, 1.0], [0.0, 0.5, 0.4, 1.0]):
        balance.cuts = cuts
        for dim in (3, 4, 257, 65536):
            ranges = balance.ranges(dim)
            assert [start for start, _ in ranges] == [0] + [s + n for s, n in ranges[:-1]]
            assert sum(n for _, n in ranges) == dim and min(n for _, n in ranges) >= 1


def test_scatter_kernel_cannot_be_split():
    launcher = StepLauncher("cpu", 2)
    visits = wp.zeros(1, dtype=int, device="cpu")
    with pytest.raises(ValueError, match="count_all"):
        launcher.launch_rows(count_all, 10, inputs=[], outputs=[visits])
    launcher.launch_whole(count_all, 10, inputs=[], outputs=[visits])
    launcher.close()
    assert visits.numpy()[0] == 10


def test_split_coupled_steps_are_bit_identical(monkeypatch):
    # every row kernel split into ranges of at least 64 rows over three threads (cut where the balance moves them),
    # against one thread: a gather computes each row alone, so the frames must agree to the bit (a split scatter or a
    # missed row would not)
    for kernel_id in list(parallel._ROW_KERNELS):
        monkeypatch.setitem(parallel._ROW_KERNELS, kernel_id, 64)
    model = bench_builder(load_scene("two-sheets"), 4096).finalize("cpu")
    states = []
    for threads in (1, 3):
        sim = Simulator(model, threads=1)
        sim.launcher = StepLauncher("cpu", threads, min_split_rows=64)
        for _ in range(10):
            sim.step()
        s = sim.state
        states.append([a.numpy().copy() for a in (s.fluid_x, s.fluid_v, s.fluid_cloth_side, s.cloth_x)])
        assert int(sim.stat_near_count.numpy()[0]) > 0  # the fluid is on the cloth: coupling was exercised
        sim.close()
    for a, b in zip(*states, strict=True):
        np.testing.assert_array_equal(a, b)


def test_side_task_runs_beside_without_deadlock():
    # with two threads the side task holds the only worker: its row launches must run whole (a chunk queued behind
    # itself would never run), and main's split launches wait for the worker instead of hanging
    import threading

    launcher = StepLauncher("cpu", 2, min_split_rows=64)
    a = wp.zeros(10000, dtype=int, device="cpu")
    b = wp.zeros(10000, dtype=int, device="cpu")

    def main():
        launcher.launch_rows(count_row_visits, 10000, inputs=[], outputs=[a])

    def side():
        launcher.launch_rows(count_row_visits, 10000, inputs=[], outputs=[b])

    worker = threading.Thread(target=lambda: [launcher.run_beside(main, side) for _ in range(5)], daemon=True)
    worker.start()
    worker.join(60)
    assert not worker.is_alive(), "run_beside deadlocked"
    launcher.close()
    np.testing.assert_array_equal(a.numpy(), np.full(10000, 5))
    np.testing.assert_array_equal(b.numpy(), np.full(10000, 5))


def test_radix_sorts_on_two_threads_at_once_are_both_right():
    # run_beside sorts the cloth's centroid keys while the fluid's keys sort on the other thread: Warp's host radix
    # sort must keep no shared scratch (a shared histogram would mix the two)
    import threading

    rng = np.random.default_rng(0)
    cases = []
    for n, bits in ((65536, 21), (8192, 17)):
        keys = rng.integers(0, 2**bits, n).astype(np.int32)
        cases.append((keys, bits, wp.zeros(2 * n, dtype=int, device="cpu"), wp.zeros(2 * n, dtype=int, device="cpu")))
    for _ in range(40):
        for keys, _, k, v in cases:
            k.assign(np.r_[keys, np.zeros_like(keys)])
            v.assign(np.r_[np.arange(len(keys), dtype=np.int32), np.zeros_like(keys)])
        threads = [
            threading.Thread(target=wp.utils.radix_sort_pairs, args=(k, v, len(keys), 0, bits))
            for keys, bits, k, v in cases
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for keys, _, k, v in cases:
            order = np.argsort(keys, kind="stable")
            np.testing.assert_array_equal(v.numpy()[: len(keys)], order)
            np.testing.assert_array_equal(k.numpy()[: len(keys)], keys[order])


def test_worker_raises_its_task_error_on_the_caller_and_runs_the_next_task():
    worker = parallel._Worker()
    worker.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        worker.wait()
    done = []
    worker.submit(lambda: done.append(1))
    worker.wait()
    worker.close()
    assert done == [1]
