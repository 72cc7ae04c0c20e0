"""Host-side cost of one CPU kernel launch: plain ``wp.launch``, a replayed recorded command, a launch split into
halves over two threads (the calling thread runs one half) through a ``ThreadPoolExecutor`` and through the
launcher's two-lock worker (``parallel._Worker``), and ``StepLauncher.launch_rows``, for a kernel that does almost
nothing; then the bare round trip of handing an empty task to the other thread and joining it, both ways.

Usage: python benchmarks/launch_overhead.py [REPEATS]   (prints microseconds per launch, median of 5 batches)
"""

import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import warp as wp

from sphcloth.parallel import StepLauncher, _Worker, row_kernel


@wp.kernel
def apply_increment(index_offset: int, a: wp.array(dtype=float)):
    i = wp.tid() + index_offset
    a[i] = a[i] + 1.0


row_kernel(apply_increment)


def per_call_us(fn, repeats: int) -> float:
    fn()
    batches = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        batches.append((time.perf_counter() - start) / repeats * 1e6)
    return statistics.median(batches)


def measure(n: int, repeats: int, pool: ThreadPoolExecutor) -> str:
    a = wp.zeros(n, dtype=float, device="cpu")
    half = max(n // 2, 1)
    whole = wp.launch(apply_increment, dim=n, inputs=[0], outputs=[a], device="cpu", record_cmd=True)
    first = wp.launch(apply_increment, dim=half, inputs=[0], outputs=[a], device="cpu", record_cmd=True)
    second = wp.launch(apply_increment, dim=n - half, inputs=[half], outputs=[a], device="cpu", record_cmd=True)

    def split():
        f = pool.submit(second.launch)
        first.launch()
        f.result()

    worker = _Worker()

    def split_worker():
        worker.submit(second.launch)
        first.launch()
        worker.wait()

    launcher = StepLauncher("cpu", 2, min_split_rows=1)
    plain = per_call_us(lambda: wp.launch(apply_increment, dim=n, inputs=[0], outputs=[a], device="cpu"), repeats)
    replay = per_call_us(whole.launch, repeats)
    halves = per_call_us(split, repeats) if n > 1 else float("nan")
    halves_worker = per_call_us(split_worker, repeats) if n > 1 else float("nan")
    worker.close()
    rows = per_call_us(lambda: launcher.launch_rows(apply_increment, n, [], [a]), repeats)
    launcher.close()
    return f"{n:<9} {plain:15.1f}  {replay:8.1f}  {halves:13.1f}  {halves_worker:13.1f}  {rows:20.1f}"


def round_trips(repeats: int, pool: ThreadPoolExecutor) -> str:
    worker = _Worker()

    def through_worker():
        worker.submit(_nothing)
        worker.wait()

    locks = per_call_us(through_worker, repeats)
    worker.close()
    pooled = per_call_us(lambda: pool.submit(_nothing).result(), repeats)
    return f"an empty task handed over and joined: {pooled:.1f} us through the pool, {locks:.1f} us through the worker"


def _nothing():
    return None


def main(repeats: int) -> None:
    wp.init()
    pool = ThreadPoolExecutor(1)
    print("                                   split in 2 through")
    print("rows      plain wp.launch  recorded  the pool       the worker     StepLauncher.launch_rows (2 threads)")
    for n in (2, 4096, 16384, 65536):
        print(measure(n, repeats, pool))
    print(round_trips(repeats, pool))
    pool.shutdown()


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1000)
