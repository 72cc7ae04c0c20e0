"""Kernel launches for the step: row-split over CPU threads, and replayed from recorded launch commands.

Warp runs a CPU launch on one thread but releases the GIL while it runs, so a launch split into index ranges and
issued from several Python threads runs in parallel. That is only correct for kernels whose thread ``i`` writes rows
``i`` alone (gathers). Such kernels take ``index_offset: int`` as their first argument and are declared here with
``row_kernel``; ``StepLauncher.launch_rows`` refuses any other kernel, so a scatter (atomics, shared counters), whose
read-modify-writes are not atomic on CPU, cannot be split by mistake; scatters go through ``launch_whole``.

Overheads (``benchmarks/launch_overhead.py`` measures them): a plain ``wp.launch`` costs tens of microseconds of
Python argument packing, a replayed ``wp.Launch`` command a few, and handing half a launch to a worker thread and
joining it about a hundred. So on CPU every launch is recorded once per distinct argument list and replayed, the
calling thread runs its share itself, and a launch is split only into ranges of at least ``min_split_rows`` rows (a
kernel of a few nanoseconds a row declares ``LIGHT_SPLIT_ROWS``).

Balance. A split launch gives each thread one contiguous range of rows, and where the ranges are cut follows the
threads' times on the kernel's last launch (``_Balance``): the work of a row depends on where it lies (rows in order
are cells in order; the fluid near the cloth searches for its triangle, a pool has more neighbours than a jet), a
worker starts some 50-150 us after the calling thread, and on a shared host one core may lose time to the host
(steal) for seconds. Each launch measures each thread's start and end, takes the cost of a thread's rows as even over
them, and moves each cut half way to where all threads would have ended together. ``run_beside`` runs two
independent stretches of the step side by side, each on one thread (the fluid's radix sort beside the cloth's grid).

Recording. The key of a recorded command holds each array's data pointer and shape, each int's value and each
struct's ctypes object, so a reallocated array or another struct records anew. A float argument (the step's dt, which
the CFL limit changes every step) is not in the key: a replay whose float differs from the recorded one sets it into
the commands (``Launch.set_param_at_index``, a few microseconds), and a struct needs nothing, since a CPU launch passes
its ctypes object by value when it runs and so sees its fields as they are then (``Simulator.set_dt`` writes dt into
the parameter struct); keyed by their values, the step's dt-dependent launches would record anew every step. The
ranges are not in the key either: a command whose range moved gets its new start and size
(``set_param_at_index``, ``set_dim``). On CUDA each launch is issued whole, as ``wp.launch`` (a frame of steps is
captured as a CUDA graph there).
"""

from __future__ import annotations

import ctypes
import os
import threading
import time

import warp as wp

_ROW_KERNELS: dict[int, int | None] = {}
_MAX_RECORDED = 512
LIGHT_SPLIT_ROWS = 8192
BALANCE_DAMPING = 0.5
"""The share of the way to the balanced cuts that one launch moves them (``_Balance``): at 1 a single slowed launch
would throw the next one's ranges as far off."""


def row_kernel(kernel, min_split_rows: int | None = None):
    """Declare ``kernel`` safe to split by rows: its thread i writes only row i of its outputs (or rows of its own).

    ``min_split_rows`` overrides the launcher's smallest range for a kernel whose rows are much more or less work
    than usual.
    """
    args = list(kernel.adj.args)
    if not args or args[0].label != "index_offset":
        raise TypeError(f"row kernel {kernel.key} must take 'index_offset: int' as its first argument")
    _ROW_KERNELS[id(kernel)] = min_split_rows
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
    """A launch's recorded commands, one per range, the ranges they are set to, and the float arguments they hold by
    position."""

    __slots__ = ("commands", "ranges", "floats")

    def __init__(self, commands: list, ranges: list[tuple[int, int]], args: list):
        self.commands = commands
        self.ranges = list(ranges)
        self.floats = {k: v for k, v in enumerate(args) if isinstance(v, float)}

    def update(self, ranges: list[tuple[int, int]], args: list, offset: bool) -> list:
        """The commands moved to ``ranges`` (a row kernel's ``index_offset`` and the launch's size) and with any float
        argument that differs from theirs set into them."""
        for k, (start, n) in enumerate(ranges):
            old_start, old_n = self.ranges[k]
            if old_start != start:
                self.commands[k].set_param_at_index(0, start)
            if old_n != n:
                self.commands[k].set_dim(n)
            self.ranges[k] = (start, n)
        shift = int(offset)
        for k, old in self.floats.items():
            value = args[k]
            if value != old:
                for command in self.commands:
                    command.set_param_at_index(k + shift, value)
                self.floats[k] = value
        return self.commands


def _timed_launch(command, spans: list, k: int):
    start = time.perf_counter()
    command.launch()
    spans[k] = (start, time.perf_counter())


class _Balance:
    """Where a kernel's rows are cut between the threads, as fractions of its rows (see the module notes)."""

    __slots__ = ("cuts",)

    def __init__(self, parts: int):
        self.cuts = [k / parts for k in range(parts + 1)]

    def ranges(self, dim: int) -> list[tuple[int, int]]:
        """(start, rows) of each thread, the calling thread's first: the cuts at multiples of dim / 256, every range
        at least a row."""
        parts = len(self.cuts) - 1
        quantum = max(1, dim >> 8)
        bounds = [0]
        for k in range(1, parts):
            row = int(round(self.cuts[k] * dim / quantum)) * quantum
            bounds.append(min(max(row, bounds[-1] + 1), dim - (parts - k)))
        bounds.append(dim)
        return [(bounds[k], bounds[k + 1] - bounds[k]) for k in range(parts)]

    def update(self, dim: int, ranges: list[tuple[int, int]], spans: list[tuple[float, float]]):
        """Move the cuts after a launch on ``ranges`` in which thread k ran from ``spans[k][0]`` to ``spans[k][1]``
        [s]."""
        parts = len(ranges)
        busy = [end - start for start, end in spans]
        total = sum(busy)
        if total <= 0.0:
            return
        # each thread's share of the work such that all would end together, given when each started
        lag = [start - spans[0][0] for start, _ in spans]
        finish = (total + sum(lag)) / parts
        budget = [max(finish - late, 0.0) for late in lag]
        scale = total / max(sum(budget), 1e-12)
        # cut where the cumulative cost, even over each thread's rows, reaches the budgets before the cut
        k, before, reach = 0, 0.0, 0.0
        for j in range(1, parts):
            reach += budget[j - 1] * scale
            while k < parts - 1 and before + busy[k] < reach:
                before += busy[k]
                k += 1
            start, n = ranges[k]
            inside = min(max((reach - before) / busy[k], 0.0), 1.0) if busy[k] > 0.0 else 0.5
            self.cuts[j] += BALANCE_DAMPING * ((start + inside * n) / dim - self.cuts[j])


class _Worker:
    """A thread that runs one task at a time, handed over and joined through two locks (see the module notes)."""

    def __init__(self):
        self._go = threading.Lock()
        self._go.acquire()
        self._done = threading.Lock()
        self._done.acquire()
        self._task = None
        self._error = None
        self._thread = threading.Thread(target=self._loop, name="sphcloth-launch", daemon=True)
        self._thread.start()

    def _loop(self):
        while True:
            self._go.acquire()
            task = self._task
            if task is None:
                return
            try:
                task()
            except BaseException as e:  # raised again on the calling thread by wait()
                self._error = e
            self._done.release()

    def submit(self, task):
        """Run ``task()`` on this worker; the caller must ``wait()`` before the next submit."""
        self._task = task
        self._go.release()

    def wait(self):
        """Block until the task submitted last has returned; raise what it raised."""
        try:
            self._done.acquire()
        except BaseException:
            # interrupted (Ctrl-C) while the task runs: let it end first, so that the next wait waits for the next task
            self._done.acquire()
            self._task = None
            raise
        self._task = None
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def close(self):
        self._task = None
        self._go.release()
        self._thread.join()


class StepLauncher:
    """Launches the step's kernels: row kernels split into up to ``threads`` contiguous, balanced ranges on CPU.

    Args:
        device: the Warp device.
        threads: CPU threads, the calling one included (default: the cores available); 1 on CUDA.
        min_split_rows: a row launch is split only into ranges of at least this many rows.
    """

    def __init__(self, device, threads: int | None = None, min_split_rows: int = 2048):
        self.device = wp.get_device(device)
        self.threads = 1 if self.device.is_cuda else max(1, int(threads or default_thread_count()))
        self.min_split_rows = max(1, int(min_split_rows))
        self._workers = [_Worker() for _ in range(self.threads - 1)]
        self._recorded: dict[tuple, _Recorded] = {}
        self._balance: dict[tuple, _Balance] = {}
        self._local = threading.local()  # .whole: this thread runs a side task, its row launches are not split

    def _commands(self, kernel, ranges: list[tuple[int, int]], inputs: list, outputs: list, offset: bool) -> list:
        """Recorded commands of ``kernel``, one per range (with ``offset``, a row kernel's: each gets its start as
        ``index_offset``)."""
        args = [*inputs, *outputs]
        key = (id(kernel), len(ranges), *map(_arg_key, args))
        recorded = self._recorded.get(key)
        if recorded is not None:
            return recorded.update(ranges, args, offset)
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
            for start, n in ranges
        ]
        self._recorded[key] = _Recorded(commands, ranges, args)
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
        parts = 1
        if not getattr(self._local, "whole", False):
            parts = max(1, min(self.threads, dim // (_ROW_KERNELS[id(kernel)] or self.min_split_rows)))
        if parts == 1:
            self._commands(kernel, [(0, dim)], inputs, outputs, offset=True)[0].launch()
            return
        # a balance per kernel and size class: the fluid's rows and the cloth's, say, share no cuts
        key = (id(kernel), parts, dim.bit_length())
        balance = self._balance.get(key)
        if balance is None:
            balance = self._balance[key] = _Balance(parts)
        ranges = balance.ranges(dim)
        commands = self._commands(kernel, ranges, inputs, outputs, offset=True)
        spans = [None] * parts
        for k in range(1, parts):
            self._workers[k - 1].submit(lambda k=k: _timed_launch(commands[k], spans, k))
        try:
            _timed_launch(commands[0], spans, 0)
        finally:
            for k in range(1, parts):
                self._workers[k - 1].wait()
        balance.update(dim, ranges, spans)

    def run_beside(self, main, side):
        """Call ``side()`` on a worker thread while ``main()`` runs on this one, and return when both are done.

        For two independent stretches of the step that are each little work or single-threaded (a radix sort): both
        run their row launches whole (a side task's ranges would wait behind the task itself, main's would wait for
        it). Sequential on CUDA or with one thread.
        """
        if not self._workers:
            main()
            side()
            return
        self._workers[0].submit(lambda: self._run_whole(side))
        try:
            self._run_whole(main)
        finally:
            self._workers[0].wait()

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
        for worker in self._workers:
            worker.close()
        self._workers = []
        self._recorded.clear()
