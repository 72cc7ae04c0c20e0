"""Kernel launches for the step: row-split over CPU threads, and replayed from recorded launch commands.

Warp runs a CPU launch on one thread but releases the GIL while it runs, so a launch split into index ranges and
issued from several Python threads runs in parallel. That is only correct for kernels whose thread ``i`` writes rows
``i`` alone (gathers). Such kernels take ``index_offset: int`` as their first argument and are declared here with
``row_kernel``; ``StepLauncher.launch_rows`` refuses any other kernel, so a scatter (atomics, shared counters), whose
read-modify-writes are not atomic on CPU, cannot be split by mistake; scatters go through ``launch_whole``.

Overheads, measured on this project's 2-core CPU machine (``benchmarks/launch_overhead.py``): a plain ``wp.launch``
costs about 28 us of Python argument packing, a replayed ``wp.Launch`` command about 5 us, and handing one chunk to a
worker thread (submit, wake, join) about 80-100 us. So on CPU every launch is recorded once per distinct argument list
and replayed, the calling thread runs its share itself, and a launch is split only into chunks of at least
``min_split_rows`` rows (a kernel of a few nanoseconds a row declares ``LIGHT_SPLIT_ROWS``: the fluid's symplectic
Euler over 65,536 rows took 0.69 ms whole and 0.44 in two halves, over 16,384 rows 0.19 either way). A split launch
is dealt round-robin in a few chunks per thread (``CHUNKS_PER_THREAD``, or the kernel's own): rows in order are cells
in order, and the work of a row depends on where it lies (the fluid near the cloth searches for its triangle, the
fluid in the bulk has more neighbours), so contiguous halves left one thread the heavy layers (pour at 65,536: the
eq. 5 search 3.64 ms in halves, 2.68 dealt in eighths; the density 27.0 -> 23.2 in quarters). Each chunk costs a
replayed launch, so kernels of evenly spread work take one chunk per thread and the neighbour passes two. ``run_beside``
runs two independent stretches of the step side by side, each on one thread (the fluid's radix sort beside the cloth's
grid; the fluid's and the cloth's integration side by side measured no gain).
The key of a recorded command holds each array's data pointer and shape, each int's value and each struct's ctypes
object, so a reallocated array or another struct records anew. A float argument (the step's dt, which the CFL limit
changes every step) is not in the key: a replay whose float differs from the recorded one sets it into the commands
(``Launch.set_param_at_index``, a few microseconds), and a struct needs nothing, since a CPU launch passes its ctypes
object by value when it runs and so sees its fields as they are then (``Simulator.set_dt`` writes dt into the
parameter struct). Keyed by their values, both recorded the step's dt-dependent launches anew every step: 33 commands
of 28 us or more each, and a full table cleared every few steps, at pour's 65,536 particles. On CUDA each launch is
issued whole, as ``wp.launch`` (a frame of steps is captured as a CUDA graph there).
"""

from __future__ import annotations

import ctypes
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import warp as wp

_ROW_KERNELS: dict[int, tuple[int | None, int | None]] = {}
_MAX_RECORDED = 512
CHUNKS_PER_THREAD = 2
LIGHT_SPLIT_ROWS = 8192


def _launch_all(commands: list):
    for command in commands:
        command.launch()


def row_kernel(kernel, min_split_rows: int | None = None, chunks_per_thread: int | None = None):
    """Declare ``kernel`` safe to split by rows: its thread i writes only row i of its outputs (or rows of its own).

    ``min_split_rows`` overrides the launcher's smallest chunk for a kernel whose rows are much more or less work than
    usual; ``chunks_per_thread`` (default ``CHUNKS_PER_THREAD``) how many chunks each thread is dealt: 1 where every
    row is the same work, more where the work gathers in a few layers of cells.
    """
    args = list(kernel.adj.args)
    if not args or args[0].label != "index_offset":
        raise TypeError(f"row kernel {kernel.key} must take 'index_offset: int' as its first argument")
    _ROW_KERNELS[id(kernel)] = (min_split_rows, chunks_per_thread)
    return kernel


def default_thread_count() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def _arg_key(value):
    """What of a launch argument selects its recorded commands (see the module notes); ``float`` for a float."""
    if isinstance(value, wp.array):
        return (value.ptr, value.shape)
    if isinstance(value, float):
        return float
    if isinstance(value, (int, bool)):
        return (type(value), value)
    if isinstance(value, ctypes.Array):  # Warp vectors and matrices: their bytes (iterating one costs ~10 us)
        return (type(value), bytes(value))
    ctype = getattr(value, "_ctype", None)
    if ctype is not None:  # a wp.struct instance: its ctypes object, which the recorded commands hold (so its id
        return ("struct", id(ctype))  # stays unique while they exist) and pass as it is at each launch
    return id(value)


class _Recorded:
    """A launch's recorded commands, one per chunk, and the float arguments they hold by position."""

    __slots__ = ("commands", "floats")

    def __init__(self, commands: list, args: list):
        self.commands = commands
        self.floats = {k: v for k, v in enumerate(args) if isinstance(v, float)}

    def update(self, args: list, shift: int) -> list:
        """The commands, with any float argument that differs from theirs set into them (``shift``: the kernel's
        arguments before ``args``)."""
        for k, old in self.floats.items():
            value = args[k]
            if value != old:
                for command in self.commands:
                    command.set_param_at_index(k + shift, value)
                self.floats[k] = value
        return self.commands


class StepLauncher:
    """Launches the step's kernels: row kernels split into up to ``threads`` contiguous ranges on CPU.

    Args:
        device: the Warp device.
        threads: CPU worker threads (default: the cores available); 1 on CUDA.
        min_split_rows: a row launch is split only into chunks of at least this many rows.
    """

    def __init__(self, device, threads: int | None = None, min_split_rows: int = 2048):
        self.device = wp.get_device(device)
        self.threads = 1 if self.device.is_cuda else max(1, int(threads or default_thread_count()))
        self.min_split_rows = max(1, int(min_split_rows))
        self._pool = ThreadPoolExecutor(self.threads - 1) if self.threads > 1 else None
        self._recorded: dict[tuple, list] = {}
        self._local = threading.local()  # .whole: this thread runs a side task, its row launches are not split

    def _chunks(self, dim: int, min_rows: int, per_thread: int) -> list[tuple[int, int]]:
        parts = max(1, min(self.threads * per_thread, dim // min_rows))
        size = (dim + parts - 1) // parts
        return [(start, min(size, dim - start)) for start in range(0, dim, size)]

    def _commands(self, kernel, chunks, inputs: list, outputs: list, offset: bool) -> list:
        args = [*inputs, *outputs]
        key = (id(kernel), tuple(chunks), *map(_arg_key, args))
        recorded = self._recorded.get(key)
        if recorded is not None:
            return recorded.update(args, int(offset))
        if len(self._recorded) >= _MAX_RECORDED:
            self._recorded.clear()
        commands = [
            wp.launch(
                kernel,
                dim=n,
                inputs=[start, *inputs] if offset else inputs,
                outputs=outputs,
                device=self.device,
                record_cmd=True,
            )
            for start, n in chunks
        ]
        self._recorded[key] = _Recorded(commands, args)
        return commands

    def launch_rows(self, kernel, dim: int, inputs: list, outputs: list):
        """Launch a ``row_kernel`` over ``dim`` rows (``index_offset`` is supplied here)."""
        if id(kernel) not in _ROW_KERNELS:
            raise ValueError(f"kernel {kernel.key} is not declared with row_kernel and must not be split")
        dim = int(dim)
        if dim == 0:
            return
        if self.device.is_cuda:
            wp.launch(kernel, dim=dim, inputs=[0, *inputs], outputs=outputs, device=self.device)
            return
        min_rows, per_thread = _ROW_KERNELS[id(kernel)]
        if getattr(self._local, "whole", False):
            chunks = [(0, dim)]
        else:
            chunks = self._chunks(dim, min_rows or self.min_split_rows, per_thread or CHUNKS_PER_THREAD)
        commands = self._commands(kernel, chunks, inputs, outputs, offset=True)
        # chunk c to thread c mod threads (see the module notes)
        groups = min(self.threads, len(commands))
        futures = [self._pool.submit(_launch_all, commands[j::groups]) for j in range(1, groups)]
        _launch_all(commands[::groups])
        for f in futures:
            f.result()

    def run_beside(self, main, side):
        """Call ``side()`` on a worker thread while ``main()`` runs on this one, and return when both are done.

        For two independent stretches of the step that are each little work or single-threaded (a radix sort): both
        run their row launches whole (a side task's chunks would queue behind the task itself, main's would wait for
        it). Sequential on CUDA or with one thread.
        """
        if self._pool is None:
            main()
            side()
            return
        future = self._pool.submit(self._run_whole, side)
        try:
            self._run_whole(main)
        finally:
            future.result()

    def _run_whole(self, task):
        self._local.whole = True
        try:
            task()
        finally:
            self._local.whole = False

    def launch_whole(self, kernel, dim: int, inputs: list, outputs: list):
        """Launch any kernel over ``dim`` threads as one launch (scatters, counters)."""
        dim = int(dim)
        if dim == 0:
            return
        if self.device.is_cuda:
            wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=self.device)
            return
        self._commands(kernel, [(0, dim)], inputs, outputs, offset=False)[0].launch()

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._recorded.clear()
