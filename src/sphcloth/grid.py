"""Uniform grid built on the device (Harada 2007, sections 5.1 and 6.2).

Points (fluid particles or cloth triangle centroids) are sorted by the linear index of the cell they lie in
(``wp.utils.radix_sort_pairs``, stable), and ``cell_start[c]`` holds the first sorted position whose cell is ``>= c``
for every cell ``c`` plus one sentinel: a prefix table, so the points of cells ``a..b`` are the contiguous sorted
range ``[cell_start[a], cell_start[b + 1])``. A 27-cell neighbour search is therefore nine contiguous rows of three
cells each. Every entry of the table is written by exactly one thread, so no clearing pass is needed.

Points beyond ``active_count`` get the sentinel key ``cell_count`` and sort, in their original order, to the end.
"""

import math

import numpy as np
import warp as wp

from .parallel import RowLauncher, row_kernel


@wp.struct
class GridParams:
    """Geometry of a uniform grid: ``origin`` [m], ``inv_cell_size`` [1/m], ``dims`` (cells per axis)."""

    origin: wp.vec3
    inv_cell_size: float
    dims: wp.vec3i


@wp.func
def grid_cell_coord(grid: GridParams, x: wp.vec3):
    """Integer cell coordinate of point ``x``, clamped into the grid."""
    q = (x - grid.origin) * grid.inv_cell_size
    return wp.vec3i(
        wp.clamp(int(wp.floor(q[0])), 0, grid.dims[0] - 1),
        wp.clamp(int(wp.floor(q[1])), 0, grid.dims[1] - 1),
        wp.clamp(int(wp.floor(q[2])), 0, grid.dims[2] - 1),
    )


@wp.func
def grid_row_start(grid: GridParams, c: wp.vec3i, dy: int, dz: int):
    """Linear index of the first cell of the three-cell row at (c.x - 1 .. c.x + 1, c.y + dy, c.z + dz), or -1."""
    y = c[1] + dy
    z = c[2] + dz
    if y < 0 or y >= grid.dims[1] or z < 0 or z >= grid.dims[2]:
        return -1
    return (z * grid.dims[1] + y) * grid.dims[0] + wp.max(c[0] - 1, 0)


@wp.func
def grid_row_end(grid: GridParams, c: wp.vec3i, dy: int, dz: int):
    """One past the linear index of the last cell of the row that ``grid_row_start`` opens."""
    y = c[1] + dy
    z = c[2] + dz
    return (z * grid.dims[1] + y) * grid.dims[0] + wp.min(c[0] + 1, grid.dims[0] - 1) + 1


@wp.kernel
def compute_cell_keys(
    index_offset: int,
    grid: GridParams,
    points: wp.array(dtype=wp.vec3),
    active_count: wp.array(dtype=int),
    cell_count: int,
    keys: wp.array(dtype=int),
    values: wp.array(dtype=int),
):
    i = wp.tid() + index_offset
    if i < active_count[0]:
        c = grid_cell_coord(grid, points[i])
        keys[i] = (c[2] * grid.dims[1] + c[1]) * grid.dims[0] + c[0]
    else:
        keys[i] = cell_count
    values[i] = i


@wp.kernel
def compute_cell_start(
    index_offset: int,
    keys: wp.array(dtype=int),
    active_count: wp.array(dtype=int),
    cell_count: int,
    cell_start: wp.array(dtype=int),
):
    i = wp.tid() + index_offset
    n = active_count[0]
    if n == 0:
        if i == 0:
            for c in range(cell_count + 1):
                cell_start[c] = 0
        return
    if i >= n:
        return
    k = keys[i]
    previous = -1
    if i > 0:
        previous = keys[i - 1]
    for c in range(previous + 1, k + 1):
        cell_start[c] = i
    if i == n - 1:
        for c in range(k + 1, cell_count + 1):
            cell_start[c] = n


row_kernel(compute_cell_keys)
row_kernel(compute_cell_start)


class UniformGrid:
    """A device-built uniform grid over a box, for up to ``capacity`` points.

    Attributes:
        params: grid geometry passed to kernels.
        cell_count: number of cells.
        cell_start: prefix table of sorted positions [index], shape (cell_count + 1,), dtype int32.
        sorted_index: original index of each sorted point, shape (2 * capacity,) (radix-sort scratch), dtype int32.
    """

    def __init__(self, lower, upper, cell_size: float, capacity: int, device):
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        dims = np.maximum(np.ceil((upper - lower) / cell_size - 1e-9).astype(int), 1)
        self.cell_size = float(cell_size)
        self.dims = tuple(int(d) for d in dims)
        self.cell_count = int(math.prod(self.dims))
        self.capacity = int(capacity)
        self.device = device
        self.params = GridParams()
        self.params.origin = wp.vec3(*lower.tolist())
        self.params.inv_cell_size = 1.0 / self.cell_size
        self.params.dims = wp.vec3i(*self.dims)
        n = max(self.capacity, 1)
        self.keys = wp.zeros(2 * n, dtype=int, device=device)
        self.sorted_index = wp.zeros(2 * n, dtype=int, device=device)
        self.cell_start = wp.zeros(self.cell_count + 1, dtype=int, device=device)

    def build(self, points: wp.array, active_count: wp.array, launcher: RowLauncher):
        """Sort ``points[:active_count]`` by cell and fill ``cell_start``; no host synchronisation.

        Both kernels are row kernels: a thread writes its own key, and each table entry is written by the one thread
        whose key range covers it, so the launcher may split them over CPU threads.
        """
        n = max(self.capacity, 1)
        launcher.launch(
            compute_cell_keys,
            self.capacity,
            inputs=[self.params, points, active_count, self.cell_count],
            outputs=[self.keys, self.sorted_index],
        )
        wp.utils.radix_sort_pairs(self.keys, self.sorted_index, n)
        launcher.launch(
            compute_cell_start,
            n,
            inputs=[self.keys, active_count, self.cell_count],
            outputs=[self.cell_start],
        )

    @property
    def nbytes(self) -> int:
        return self.keys.capacity + self.sorted_index.capacity + self.cell_start.capacity
