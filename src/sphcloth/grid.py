"""Uniform grid built on the device (Harada 2007, sections 5.1 and 6.2), with a compact, wrapped cell table.

Points (fluid particles or cloth triangle centroids) are sorted by the key of the cell they lie in
(``wp.utils.radix_sort_pairs``, stable). The table is a prefix table, the first sorted position whose key is ``>= k``
for every key ``k`` plus a sentinel, so the points of keys ``a..b`` are the contiguous sorted range ``[start(a),
start(b + 1))``. It is stored by rows of cells (fixed y and z): ``row_start[r]`` (int32) and, for each of the row's
nx + 1 cell boundaries, its ``cell_offset`` from that start (uint16), half the bytes of an int32 per cell; a row may
then hold at most MAX_ROW_POINTS = 65,535 points (about 500 per cell of a 134-cell row, 60 times the fluid's rest
density: only a collapsed, unstable run gets there, and a build that finds one sets ``row_overflow`` so the run
stops). Every entry is written by exactly one thread, so no clearing pass is needed, and a row empty now and at the
last build is not rewritten. Points beyond ``active_count`` get the sentinel key and sort, in their original order,
to the end.

Cell keys. The key of cell (x, y, z) is ``r nx + x`` with row ``r = (z mod Pz) Py + (y mod Py)``, so the three cells
x - 1 .. x + 1 of a row are consecutive and a 27-cell neighbour search is nine contiguous ranges (``grid_row_range``).
While the box has at most ``dense_limit`` cells (default 32 per point), Py = ny and Pz = nz: the dense index, one
table entry per cell (the 1.6 x 1.6 x 1 m pour box at h = 1.2 cm has 1.5 M cells, 47 B per particle of 65,536). Above
that, z wraps with a period Pz < nz, a power of two, and the table has at most ``dense_limit`` entries (y wraps too
only if a layer of cells alone is over the limit), so a box much larger than its fluid does not cost memory in
proportion. Cells Pz apart in z (or Py in y) then share keys, so a range may hold points of a distant cell, which a
search rejects by distance: by a kernel's support, or (the nearest-centroid search) by ``unshared_distance2``, since
such a cell is at least P - 2 cells away and the 27 cells reach at most 2 sqrt(3). The periods are at least 8, so the
nine rows around a cell never share keys and no point is visited twice. Shared keys cost time where fluid lies Pz
cells apart in z, so the default limit keeps the shipped scenes dense (``benchmarks/cell_table.py`` times both).
"""

import math

import numpy as np
import warp as wp

from .parallel import LIGHT_SPLIT_ROWS, StepLauncher, row_kernel


@wp.struct
class GridParams:
    """Geometry of a uniform grid: ``origin`` [m], ``inv_cell_size`` [1/m], ``dims`` (cells per axis) and ``period``
    and ``period_mask`` (the wrap periods Py, Pz of the cell keys, powers of two, and their masks Py - 1, Pz - 1; for
    a dense table ny, nz and masks of all ones). A point of a searched range nearer than ``sqrt(unshared_distance2)``
    [m] to the searching point lies in one of its 27 cells."""

    origin: wp.vec3
    inv_cell_size: float
    dims: wp.vec3i
    period: wp.vec2i
    period_mask: wp.vec2i
    unshared_distance2: float


@wp.struct
class GridTable:
    """A ``UniformGrid`` as a search reads it: its geometry and, after each build's sort, each row's first point and
    each cell's offset in its row (the grid's own arrays, so a recorded CPU launch sees each build)."""

    params: GridParams
    row_start: wp.array(dtype=int)
    cell_offset: wp.array(dtype=wp.uint16)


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
def grid_row_index(grid: GridParams, y: int, z: int):
    """Row of cell (0, y, z) in the (wrapped) table: ``(z mod Pz) Py + (y mod Py)``."""
    # a mask, not a modulo: an integer division per row would cost more than the rest of the lookup
    return ((z & grid.period_mask[1]) * grid.period[0]) + (y & grid.period_mask[0])


@wp.func
def grid_row_span(table: GridTable, c: wp.vec3i, lo: int, hi: int, dy: int, dz: int):
    """Sorted positions [begin, end) of the points keyed like cells (c.x + lo .. c.x + hi, c.y + dy, c.z + dz)."""
    grid = table.params
    y = c[1] + dy
    z = c[2] + dz
    if y < 0 or y >= grid.dims[1] or z < 0 or z >= grid.dims[2]:
        return wp.vec2i(0, 0)
    r = grid_row_index(grid, y, z)
    base = table.row_start[r]
    o = r * (grid.dims[0] + 1)
    return wp.vec2i(
        base + int(table.cell_offset[o + wp.max(c[0] + lo, 0)]),
        base + int(table.cell_offset[o + wp.min(c[0] + hi, grid.dims[0] - 1) + 1]),
    )


@wp.func
def grid_row_range(table: GridTable, c: wp.vec3i, dy: int, dz: int):
    """Sorted positions [begin, end) of the points keyed like cells (c.x - 1 .. c.x + 1, c.y + dy, c.z + dz)."""
    return grid_row_span(table, c, -1, 1, dy, dz)


vec9i = wp.types.vector(length=9, dtype=int)


@wp.func
def grid_neighbor_spans(table: GridTable, c: wp.vec3i):
    """The nine ``grid_row_range`` spans around cell c, as begin and end vectors (row k: dy = k % 3 - 1, dz = k / 3
    - 1).

    Gathered before the points are visited, so the table's loads for all nine rows are in flight at once rather than
    each waiting behind the last row's points.
    """
    begin = vec9i()
    end = vec9i()
    for k in range(9):
        span = grid_row_range(table, c, k % 3 - 1, k / 3 - 1)
        begin[k] = span[0]
        end[k] = span[1]
    return begin, end


@wp.kernel
def compute_cell_keys(
    index_offset: int,
    grid: GridParams,
    points: wp.array(dtype=wp.vec3),
    active_count: wp.array(dtype=int),
    key_count: int,
    keys: wp.array(dtype=int),
    values: wp.array(dtype=int),
):
    i = wp.tid() + index_offset
    if i < active_count[0]:
        c = grid_cell_coord(grid, points[i])
        keys[i] = grid_row_index(grid, c[1], c[2]) * grid.dims[0] + c[0]
    else:
        keys[i] = key_count
    values[i] = i


@wp.kernel
def apply_removed_keys(
    index_offset: int,
    active_count: wp.array(dtype=int),
    alive: wp.array(dtype=float),
    key_count: int,
    keys: wp.array(dtype=int),
):
    """Active points whose ``alive`` is not positive (a fluid particle soaked up by the cloth) get the sentinel key:
    they sort to the end with the inactive ones."""
    i = wp.tid() + index_offset
    if i < active_count[0] and alive[i] <= 0.0:
        keys[i] = key_count


@wp.kernel
def compute_live_count(key_count: int, keys: wp.array(dtype=int), active_count: wp.array(dtype=int)):
    """After the sort: the active count becomes the first sorted position holding the sentinel (binary search)."""
    lo = int(0)
    hi = active_count[0]
    while lo < hi:
        mid = (lo + hi) / 2
        if keys[mid] < key_count:
            lo = mid + 1
        else:
            hi = mid
    active_count[0] = lo


CELL_START_CHUNKS = 256
MAX_ROW_POINTS = 65535  # most points a row of cells may hold: cell offsets are uint16


@wp.kernel
def compute_cell_start(
    index_offset: int,
    keys: wp.array(dtype=int),
    active_count: wp.array(dtype=int),
    row_count: int,
    nx: int,
    rows_per_chunk: int,
    row_start: wp.array(dtype=int),
    cell_offset: wp.array(dtype=wp.uint16),
    row_overflow: wp.array(dtype=int),
):
    """Rows [c rows_per_chunk, (c + 1) rows_per_chunk) of the table for thread c: a binary search for the row's first
    point, then for each row its start and the offsets of its nx + 1 cell boundaries.

    Split by rows rather than by points, so the threads share the work however the points fill the table (a
    point-driven fill leaves the empty table above the fluid, most of it, to the thread of the last point). A row of
    more than MAX_ROW_POINTS points sets ``row_overflow`` (a plain store of 1: racing threads agree).
    """
    chunk = wp.tid() + index_offset
    n = active_count[0]
    r_begin = chunk * rows_per_chunk
    r_end = wp.min(r_begin + rows_per_chunk, row_count + 1)
    lo = int(0)
    hi = n
    while lo < hi:
        mid = (lo + hi) / 2
        if keys[mid] < r_begin * nx:
            lo = mid + 1
        else:
            hi = mid
    j = lo
    for r in range(r_begin, r_end):
        row_start[r] = j
        if r == row_count:  # the sentinel row: only its start, the active count
            break
        start = j
        key_begin = r * nx
        o = r * (nx + 1)
        empty = j >= n
        if not empty:
            empty = keys[j] >= key_begin + nx
        # offsets rise from 0 to the row's count, so a row empty now whose stored count is 0 holds zeros already:
        # most of the table lies in empty space, and reading one entry beats writing nx + 1
        if empty and cell_offset[o + nx] == wp.uint16(0):
            continue
        # boundaries up to each point's cell, and from the last, get that point's offset: plain store loops
        x = int(0)
        while j < n:
            cell = keys[j] - key_begin
            if cell >= nx:
                break
            for e in range(x, cell + 1):
                cell_offset[o + e] = wp.uint16(j - start)
            x = cell + 1
            while j < n:
                if keys[j] != key_begin + cell:
                    break
                j += 1
        if j - start > MAX_ROW_POINTS:
            row_overflow[0] = 1
        for e in range(x, nx + 1):
            cell_offset[o + e] = wp.uint16(j - start)


@wp.kernel
def apply_point_order(
    index_offset: int,
    sorted_index: wp.array(dtype=int),
    points: wp.array(dtype=wp.vec3),
    sorted_points: wp.array(dtype=wp.vec3),
):
    i = wp.tid() + index_offset
    sorted_points[i] = points[sorted_index[i]]


row_kernel(compute_cell_keys, min_split_rows=LIGHT_SPLIT_ROWS)
row_kernel(apply_removed_keys, min_split_rows=LIGHT_SPLIT_ROWS)
row_kernel(compute_cell_start, min_split_rows=1)  # thread c writes the entries of chunk c only
row_kernel(apply_point_order, min_split_rows=LIGHT_SPLIT_ROWS)


def _wrap_period(cells: int, most: int) -> int:
    """The largest power of two <= ``most`` and at least 8, or ``cells`` itself when that is no larger."""
    period = 2 ** max(3, int(math.log2(max(most, 1))))
    return cells if period >= cells else period


class UniformGrid:
    """A device-built uniform grid over a box, for up to ``capacity`` points.

    Args:
        lower, upper: the box [m]; points outside are clamped into its border cells.
        cell_size: edge of a cubic cell [m].
        capacity: most points.
        device: the Warp device.
        dense_limit: the most cells a dense table may have (default ``32 * capacity``); above it keys wrap.

    Attributes:
        params: grid geometry passed to kernels (``table``: with the cell table, as searches read it).
        key_count: number of cell keys, ``row_count * nx``.
        row_start: first sorted position of each row of the table, shape (row_count + 1,), int32 (the last: the active
            count).
        cell_offset: each row's nx + 1 cell boundaries relative to its start, shape (row_count * (nx + 1),), uint16.
        row_overflow: 1 once a build has found a row of more than MAX_ROW_POINTS points (its offsets wrapped; the
            caller must stop), shape (1,), int32.
        sorted_index: original index of each sorted point, shape (2 * capacity,) (radix-sort scratch), dtype int32.
    """

    def __init__(self, lower, upper, cell_size: float, capacity: int, device, dense_limit: int | None = None):
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        dims = np.maximum(np.ceil((upper - lower) / cell_size - 1e-9).astype(int), 1)
        self.cell_size = float(cell_size)
        self.dims = tuple(int(d) for d in dims)
        self.cell_count = int(math.prod(self.dims))
        self.capacity = int(capacity)
        self.device = device
        n = max(self.capacity, 1)
        limit = 32 * n if dense_limit is None else int(dense_limit)
        nx, ny, nz = self.dims
        period = [ny, nz]
        if self.cell_count > limit:
            # z wraps first: fluid under gravity (-z in every scene) spreads in x and y and is thin in z, so a pool
            # shares keys only where it is deeper than Pz cells; y wraps too only for a very fine grid
            period = [ny, _wrap_period(nz, limit // (nx * ny))]
            if nx * ny * period[1] > limit:
                period = [_wrap_period(ny, limit // (nx * 8)), _wrap_period(nz, 8)]
        self.period = tuple(period)
        mask = [-1 if p == d else p - 1 for p, d in zip(period, (ny, nz), strict=True)]
        self.wrapped = self.period != (ny, nz)
        self.row_count = period[0] * period[1]
        self.key_count = nx * self.row_count
        self.key_bits = max(1, int(self.key_count).bit_length())
        # a few hundred chunks: enough to share among threads, few enough that their binary searches cost nothing
        self.rows_per_chunk = max(1, -(-(self.row_count + 1) // CELL_START_CHUNKS))
        self.params = GridParams()
        self.params.origin = wp.vec3(*lower.tolist())
        self.params.inv_cell_size = 1.0 / self.cell_size
        self.params.dims = wp.vec3i(*self.dims)
        self.params.period = wp.vec2i(*period)
        self.params.period_mask = wp.vec2i(*mask)
        # a point keyed like a searched row but Pz (or Py) cells away lies at least P - 2 cells from the searching
        # point, while the 27 cells reach no farther than 2 sqrt(3) < 6 cells
        shared = [p for p, d in zip(period, (ny, nz), strict=True) if p != d]
        self.params.unshared_distance2 = ((min(shared) - 2) * self.cell_size) ** 2 if shared else 1.0e18
        self.keys = wp.zeros(2 * n, dtype=int, device=device)
        self.sorted_index = wp.zeros(2 * n, dtype=int, device=device)
        self.row_start = wp.zeros(self.row_count + 1, dtype=int, device=device)
        self.cell_offset = wp.zeros(self.row_count * (nx + 1), dtype=wp.uint16, device=device)
        self.row_overflow = wp.zeros(1, dtype=int, device=device)
        self.table = GridTable()
        """The grid as a search reads it (``GridTable``): its params and the arrays above, never reallocated."""
        self.table.params, self.table.row_start, self.table.cell_offset = self.params, self.row_start, self.cell_offset

    def build(
        self,
        points: wp.array,
        active_count: wp.array,
        launcher: StepLauncher,
        sorted_points=None,
        beside=None,
        alive=None,
    ):
        """Sort ``points[:active_count]`` by cell key and fill the table (and ``sorted_points`` if given, with the
        points in sorted order); no host synchronisation. ``beside``, if given, is called while the keys sort, on
        another CPU thread (``StepLauncher.run_beside``). With ``alive`` (a float per point), active points whose
        value is not positive are removed: they sort after the others and ``active_count`` drops by their number.

        All are row kernels: a thread writes its own key, its own chunk of the table, or its own sorted point, so the
        launcher may split them over CPU threads.
        """
        n = max(self.capacity, 1)
        launcher.launch_rows(
            compute_cell_keys,
            self.capacity,
            inputs=[self.params, points, active_count, self.key_count],
            outputs=[self.keys, self.sorted_index],
        )
        if alive is not None:
            launcher.launch_rows(
                apply_removed_keys, self.capacity, inputs=[active_count, alive, self.key_count], outputs=[self.keys]
            )

        # keys run up to the sentinel key_count: sorting only the bits that can be set saves radix passes
        def sort():
            wp.utils.radix_sort_pairs(self.keys, self.sorted_index, n, 0, self.key_bits)

        if beside is None:
            sort()
        else:
            launcher.run_beside(sort, beside)
        if alive is not None:
            launcher.launch_whole(compute_live_count, 1, inputs=[self.key_count, self.keys], outputs=[active_count])
        launcher.launch_rows(
            compute_cell_start,
            (self.row_count + self.rows_per_chunk) // self.rows_per_chunk,
            inputs=[self.keys, active_count, self.row_count, self.dims[0], self.rows_per_chunk],
            outputs=[self.row_start, self.cell_offset, self.row_overflow],
        )
        if sorted_points is not None:
            launcher.launch_rows(
                apply_point_order, self.capacity, inputs=[self.sorted_index, points], outputs=[sorted_points]
            )

    @property
    def nbytes(self) -> int:
        return sum(a.capacity for a in (self.keys, self.sorted_index, self.row_start, self.cell_offset))

    def cell_start(self) -> np.ndarray:
        """The prefix table on the host: first sorted position of each key and a sentinel, shape (key_count + 1,)."""
        nx = self.dims[0]
        offsets = self.cell_offset.numpy().reshape(self.row_count, nx + 1).astype(np.int64)
        starts = self.row_start.numpy().astype(np.int64)
        return np.append((starts[:-1, None] + offsets[:, :nx]).ravel(), starts[-1])
