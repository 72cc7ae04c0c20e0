"""Row-split kernel launches over CPU threads.

Warp runs a CPU launch on one thread but releases the GIL while it runs, so a launch split into index ranges and
issued from several Python threads runs in parallel. That is only correct for kernels whose thread ``i`` writes rows
``i`` alone (gathers). Such kernels take ``index_offset: int`` as their first argument and are declared here with
``row_kernel``; ``RowLauncher.launch`` refuses any other kernel, so a scatter (atomics, shared counters), whose
read-modify-writes are not atomic on CPU, cannot be split by mistake. On CUDA the launcher issues one launch.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import warp as wp

_ROW_KERNELS: set[int] = set()


def row_kernel(kernel):
    """Declare ``kernel`` safe to split by rows: its thread i writes only row i of its outputs."""
    args = list(kernel.adj.args)
    if not args or args[0].label != "index_offset":
        raise TypeError(f"row kernel {kernel.key} must take 'index_offset: int' as its first argument")
    _ROW_KERNELS.add(id(kernel))
    return kernel


def default_thread_count() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


class RowLauncher:
    """Launches row kernels split into ``threads`` contiguous ranges on CPU, whole on CUDA."""

    def __init__(self, device, threads: int | None = None):
        self.device = wp.get_device(device)
        self.threads = 1 if self.device.is_cuda else max(1, int(threads or default_thread_count()))
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def launch(self, kernel, dim: int, inputs: list, outputs: list):
        if id(kernel) not in _ROW_KERNELS:
            raise ValueError(f"kernel {kernel.key} is not declared with row_kernel and must not be split")
        dim = int(dim)
        if dim == 0:
            return
        if self._pool is None or dim < 2 * self.threads:
            wp.launch(kernel, dim=dim, inputs=[0, *inputs], outputs=outputs, device=self.device)
            return
        chunk = (dim + self.threads - 1) // self.threads
        futures = [
            self._pool.submit(
                wp.launch,
                kernel,
                dim=min(chunk, dim - start),
                inputs=[start, *inputs],
                outputs=outputs,
                device=self.device,
            )
            for start in range(0, dim, chunk)
        ]
        for f in futures:
            f.result()

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
