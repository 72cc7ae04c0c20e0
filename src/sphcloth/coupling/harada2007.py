"""Two-way fluid-cloth coupling of Harada, Koshizuka and Kawaguchi 2007, sections 5 and 6.4.

1. Cloth grid (5.1): triangle centroids are binned in a second uniform grid (built by ``grid.UniformGrid``).
2. Approximate distance (5.2): the closest triangle is the one whose centroid is nearest among the 27 voxels around
   the particle (eq. 5); the distance is that to the triangle's plane, with a unit normal (eq. 6).
3. Fluid reaction (5.3): penalty m (eps - d) n / dt^2 when d < eps (eq. 7), wall viscosity (eq. 8) and wall density
   (eq. 9) from the precomputed tables shared with the box walls, at the triangle's plane (``contact``).
4. Cloth reaction (5.4): the negative of each particle's coupling force goes to its triangle, a third to each vertex
   (eq. 10-11), accumulated with atomics (the paper scatters point sprites for the same purpose).

Penalty mass. Eq. 7 moves the particle back to eps in one step as if the sheet did not move. Its reaction moves the
sheet too, and when the fluid touching a triangle weighs as much as the triangle's vertices the pair overshoots and the
contact goes unstable. The penalty therefore uses the pair's reduced mass (``contact``), with the inverse mass the
triangle offers one contact: sum_k n_k / (9 m_k), a third of the force to each vertex and a third of each vertex's
motion seen at the centroid, vertex k's inverse mass 1 / m_k shared among the n_k contacts pushing it this step.

Keeping the side. Each particle remembers which side of which sheet it was on (``fluid_cloth_side`` = 4 t + 2 c + s:
t its last nearest triangle, which also seeds the next step's search (``find_closest_triangle``); s = 1 on the side
t's normal points to, else 0; c = 1 if it was in contact, within h and inside the sheet's footprint; or -1 when no
centroid lies within a voxel, too far for contact). The side is observed (taken from the sign of the plane distance)
while the particle is out of contact, farther than h from the sheet or beyond its border, where no force acts, and on
the step it comes into contact; while it stays in contact the remembered side is kept, and the penalty always pushes
towards it, so a particle that was pushed slightly past the plane is pushed back rather than adopted by the other
side. When its nearest triangle changes, the side is kept only if the particle is past the old triangle's plane too:
where the sheet folds or bends sharply, two neighbouring centroids can have planes that disagree by more than h about
the particle, and keeping the side would push it through the sheet. A side observed out of contact is not kept on
entering for the same reason: beyond a border the particle was seen against the extended plane of a border triangle,
which a curved sheet's next triangle need not share. Neither lets a real crossing go unseen: a particle cannot cross
the band of h around the sheet in one step (at the CFL limit it moves at most 0.4 h a step at the speed of sound), so
one entering contact has not crossed the cloth, and one that crosses while in contact is past both planes.

Per particle the step keeps only ``fluid_cloth_distance``: the plane distance of eq. 6 signed towards the kept side
while in contact (within h, inside the footprint; the triangle is ``fluid_cloth_side // 4``), else ``FAR``. A particle
in contact at a negative distance lies on the other side of the plane from its remembered side: it has leaked, and
``eval_cloth_reaction`` counts it. The coupling force is written as an acceleration into ``fluid_acceleration``, to
which the fluid forces then add: no per-particle array of its own (12 B per particle).

Footprint. Beyond a sheet's border the plane of the closest (border) triangle extends into empty space; a particle
there whose projection falls outside a border edge of its closest triangle feels no force, so fluid falls freely
past the edges of a sheet. The paper leaves this edge discontinuity alone.
"""

import warp as wp

from ..core.surface import (
    DEGENERATE_NORMAL,
    NO_SIDE,
    ClothArrays,
    FluidContact,
    outside_border,
    side_bit,
    side_code,
    side_in_contact,
    side_triangle,
    start_cloth_distance,
    triangle_points,
    triangle_unit_normal,
)
from ..grid import GridTable, grid_cell_coord, grid_row_span
from .contact import ContactCoupling


@wp.kernel
def compute_cloth_centroids(index_offset: int, cloth: ClothArrays, cloth_tri_centroid: wp.array(dtype=wp.vec3)):
    t = wp.tid() + index_offset
    v = cloth.tri[t]
    cloth_tri_centroid[t] = (cloth.x[v[0]] + cloth.x[v[1]] + cloth.x[v[2]]) / 3.0


@wp.kernel
def compute_cloth_bounds(
    cloth_tri_centroid: wp.array(dtype=wp.vec3),
    cloth_tri_sheet: wp.array(dtype=int),
    cloth_sheet_axes: wp.array(dtype=wp.mat33),
    cloth_bounds: wp.array(dtype=float),
):
    """Bounds of the centroids: all of them along x, y, z (min x, y, z, max x, y, z), then each sheet's along its own
    axes (min u, v, w, max u, v, w; w along the sheet's rest normal), so a tilted sheet, or two sheets apart, are
    bounded by thin boxes rather than by one tall axis-aligned box; reset by the caller. Atomics: never split."""
    t = wp.tid()
    c = cloth_tri_centroid[t]
    s = cloth_tri_sheet[t]
    u = cloth_sheet_axes[s] * c
    for k in range(3):
        wp.atomic_min(cloth_bounds, k, c[k])
        wp.atomic_max(cloth_bounds, 3 + k, c[k])
        wp.atomic_min(cloth_bounds, 6 * (s + 1) + k, u[k])
        wp.atomic_max(cloth_bounds, 6 * (s + 1) + 3 + k, u[k])


@wp.struct
class CentroidGrid:
    """The cloth grid as eq. 5's search reads it: the grid over the triangle centroids (``grid.GridTable``), in its
    sorted order each point's triangle and centroid [m], each triangle's centroid [m], and the centroids' bounds
    (``compute_cloth_bounds``) with each sheet's axes; ``sheet_boxes`` 0 where only the box of all is tested."""

    table: GridTable
    sorted_tri: wp.array(dtype=int)
    sorted_centroid: wp.array(dtype=wp.vec3)
    centroid: wp.array(dtype=wp.vec3)
    bounds: wp.array(dtype=float)
    sheet_axes: wp.array(dtype=wp.mat33)
    sheet_boxes: int


@wp.func
def near_cloth_bounds(grid: CentroidGrid, x: wp.vec3, margin: float):
    """True when x lies within ``margin`` [m] of the cloth's bounds and, with ``sheet_boxes``, of some sheet's
    (``compute_cloth_bounds``)."""
    cloth_bounds = grid.bounds
    cloth_sheet_axes = grid.sheet_axes
    # the axis-aligned box of all first: six comparisons turn most of the fluid away
    for k in range(3):
        if x[k] < cloth_bounds[k] - margin or x[k] > cloth_bounds[3 + k] + margin:
            return False
    if grid.sheet_boxes == 0:
        return True
    for s in range(cloth_sheet_axes.shape[0]):
        a = cloth_sheet_axes[s]
        b = 6 * (s + 1)
        # the normal axis first: a sheet is thin along it, so most points far from it are out at the first test
        w = a[2, 0] * x[0] + a[2, 1] * x[1] + a[2, 2] * x[2]
        if w >= cloth_bounds[b + 2] - margin and w <= cloth_bounds[b + 5] + margin:
            u = a[0, 0] * x[0] + a[0, 1] * x[1] + a[0, 2] * x[2]
            v = a[1, 0] * x[0] + a[1, 1] * x[1] + a[1, 2] * x[2]
            if u >= cloth_bounds[b] - margin and u <= cloth_bounds[b + 3] + margin:
                if v >= cloth_bounds[b + 1] - margin and v <= cloth_bounds[b + 4] + margin:
                    return True
    return False


@wp.func
def cell_gap(f: float, d: int):
    """Distance [cells] from a point at fraction f of its cell to the neighbour cell d (-1, 0, 1) along one axis."""
    if d < 0:
        return wp.max(f, 0.0)
    if d > 0:
        return wp.max(1.0 - f, 0.0)
    return 0.0


@wp.func
def find_closest_triangle(centroids: CentroidGrid, hint: int, x: wp.vec3, reach2: float):
    """Eq. 5: the triangle whose centroid is closest to x among the 27 voxels around it and nearer than
    ``sqrt(reach2)`` [m], or -1.

    ``sorted_centroid`` holds the centroids in grid order, so the candidates of a row are read contiguously. ``hint``
    (any value; the last step's answer) bounds the search when its centroid lies in the 27 voxels: a row, or an end
    cell of a row, that lies farther from x than the best centroid so far cannot hold a closer one and is skipped. The
    answer does not depend on the hint, except for exact ties.
    """
    grid = centroids.table.params
    centroid = centroids.centroid
    c = grid_cell_coord(grid, x)
    f = (x - grid.origin) * grid.inv_cell_size - wp.vec3(float(c[0]), float(c[1]), float(c[2]))
    cell2 = 1.0 / (grid.inv_cell_size * grid.inv_cell_size)
    best = int(-1)
    # nearer than unshared_distance2, a centroid is one of the 27 voxels' (see grid)
    best_d2 = wp.min(grid.unshared_distance2, reach2)
    if hint >= 0 and hint < centroid.shape[0]:
        q = centroid[hint]
        qc = grid_cell_coord(grid, q) - c
        r = x - q
        d2 = wp.dot(r, r)
        if wp.abs(qc[0]) <= 1 and wp.abs(qc[1]) <= 1 and wp.abs(qc[2]) <= 1 and d2 < best_d2:
            best_d2 = d2
            best = hint
    gx_lo = cell_gap(f[0], -1)
    gx_hi = cell_gap(f[0], 1)
    # the particle's own row first, then its neighbours: the nearest centroid is found early and bounds the rest
    for kz in range(3):
        dz = (kz + 1) % 3 - 1
        gz = cell_gap(f[2], dz)
        for ky in range(3):
            dy = (ky + 1) % 3 - 1
            gy = cell_gap(f[1], dy)
            row_d2 = (gy * gy + gz * gz) * cell2
            if row_d2 >= best_d2:
                continue
            # an end cell of the row beyond the bound is left out of the range
            lo = int(-1)
            if row_d2 + gx_lo * gx_lo * cell2 >= best_d2:
                lo = 0
            hi = int(1)
            if row_d2 + gx_hi * gx_hi * cell2 >= best_d2:
                hi = 0
            span = grid_row_span(centroids.table, c, lo, hi, dy, dz)
            for s in range(span[0], span[1]):
                r = x - centroids.sorted_centroid[s]
                d2 = wp.dot(r, r)
                if d2 < best_d2:
                    best_d2 = d2
                    best = centroids.sorted_tri[s]
    return best


@wp.func
def kept_side(cloth: ClothArrays, kept_tri: int, kept_bit: int, t: int, observed: int, x: wp.vec3):
    """The side of triangle t a particle in contact with ``kept_tri`` last step is on (see the module notes)."""
    if kept_tri == t:
        return kept_bit
    # the nearest triangle changed: the particle has crossed the cloth only if it is past the kept triangle's plane
    # too; if not, the planes disagree (a fold, a sharp bend) and the side is observed anew
    v = cloth.tri[kept_tri]
    a = cloth.x[v[0]]
    n = wp.cross(cloth.x[v[1]] - a, cloth.x[v[2]] - a)
    d = wp.dot(n, x - a)
    if (d >= 0.0 and kept_bit == 1) or (d < 0.0 and kept_bit == 0):
        return observed
    return kept_bit


@wp.kernel
def compute_closest_triangle(index_offset: int, h: float, grid: CentroidGrid, cloth: ClothArrays, fluid: FluidContact):
    """Eq. 5-6: the triangle of the closest centroid, the distance [m] to its plane signed towards the kept side, and
    the side code (into ``fluid``)."""
    i = wp.tid() + index_offset
    active, x, kept = start_cloth_distance(fluid, i)  # kept: see side_code, or NO_SIDE
    if not active:
        return
    t = int(-1)
    # a particle within h of the sheet has its closest centroid within one voxel (model: cloth_grid_cell_size), so
    # no farther one can put it in contact: the search reaches that far only, and not at all from beyond the bounds
    reach = 1.0 / grid.table.params.inv_cell_size
    if near_cloth_bounds(grid, x, reach):
        hint = int(-1)
        if kept >= 0:
            hint = side_triangle(kept)
        reach2 = reach * reach
        t = find_closest_triangle(grid, hint, x, reach2)
    if t < 0:
        fluid.cloth_side[i] = NO_SIDE
        return
    a, b, c = triangle_points(cloth.x, cloth.tri[t])
    n, n_len = triangle_unit_normal(a, b, c)
    if n_len < DEGENERATE_NORMAL:
        return
    d_signed = wp.dot(n, x - a)  # eq. 6 with a unit normal
    observed = int(0)
    if d_signed >= 0.0:
        observed = 1
    if wp.abs(d_signed) >= h or outside_border(a, b, c, n, x - d_signed * n, cloth.tri_boundary[t]):
        fluid.cloth_side[i] = side_code(t, 0, observed)
        return
    side = observed
    if kept >= 0 and side_in_contact(kept) == 1 and cloth.tri_sheet[side_triangle(kept)] == cloth.tri_sheet[t]:
        side = kept_side(cloth, side_triangle(kept), side_bit(kept), t, observed, x)
    fluid.cloth_side[i] = side_code(t, 1, side)
    sign = float(-1.0)
    if side == 1:
        sign = 1.0
    # negative on the far side of the plane from the kept side: a leak (see the module notes)
    fluid.cloth_distance[i] = sign * d_signed


class Harada2007Coupling(ContactCoupling):
    """The paper's coupling from its ``StepContext``: the centroid grid, eq. 5-11 launches, no crossing phase."""

    name = "harada2007"
    kernel_modules = ("sphcloth.coupling.harada2007", "sphcloth.coupling.contact")
    closest_point = False
    """The distance is to the plane of the closest centroid's triangle, an approximation (``contracts.Coupling``)."""

    def __init__(self, ctx):
        from ..grid import UniformGrid

        super().__init__(ctx)
        m, d = ctx.model, ctx.device
        nt = m.cloth_tri_count
        # a sheet is thin, so its centroid table wraps at 16 keys per triangle (a sheet sagging deeper than Pz cells
        # shares a few keys) rather than staying dense like the fluid's: 8,192 triangles over the pour box need
        # 0.7 MB dense, 11 B per particle of 65,536
        self.cloth_grid = UniformGrid(
            m.domain_lower, m.domain_upper, m.cloth_grid_cell_size, nt, d, dense_limit=16 * nt
        )
        self.cloth_tri_count_array = wp.array([nt], dtype=int, device=d)
        self.cloth_tri_centroid = wp.zeros(nt, dtype=wp.vec3, device=d)
        self.cloth_tri_centroid_sorted = wp.zeros(nt, dtype=wp.vec3, device=d)
        boxes = 1 + max(m.cloth_sheet_count, 1)  # all the cloth, then each sheet (compute_cloth_bounds)
        self.cloth_bounds = wp.zeros(6 * boxes, dtype=float, device=d)
        self.cloth_bounds_reset = wp.array(([1e30] * 3 + [-1e30] * 3) * boxes, dtype=float, device=d)
        self._centroids = (None, None)

    def build(self, state_in, state_out):
        """The cloth grid over the triangle centroids of ``state_in`` (5.1) and the cloth's bounds."""
        ctx, m = self.ctx, self.ctx.model
        ctx.launcher.launch_rows(
            compute_cloth_centroids,
            m.cloth_tri_count,
            inputs=[self.contact_arrays.cloth(state_in)],
            outputs=[self.cloth_tri_centroid],
        )
        self.cloth_grid.build(
            self.cloth_tri_centroid, self.cloth_tri_count_array, ctx.launcher, self.cloth_tri_centroid_sorted
        )
        wp.copy(self.cloth_bounds, self.cloth_bounds_reset)
        ctx.launcher.launch_whole(
            compute_cloth_bounds,
            m.cloth_tri_count,
            inputs=[self.cloth_tri_centroid, m.cloth_tri_sheet, m.cloth_sheet_axes],
            outputs=[self.cloth_bounds],
        )

    def centroid_grid(self) -> CentroidGrid:
        """The grid and bounds ``compute_closest_triangle`` searches, built once for each ``cloth_grid``."""
        grid, c = self._centroids
        if grid is not self.cloth_grid:
            m, c = self.ctx.model, CentroidGrid()
            c.table, c.sorted_tri = self.cloth_grid.table, self.cloth_grid.sorted_index
            c.sorted_centroid, c.centroid = self.cloth_tri_centroid_sorted, self.cloth_tri_centroid
            c.bounds, c.sheet_axes, c.sheet_boxes = self.cloth_bounds, m.cloth_sheet_axes, m.cloth_sheet_boxes
            self._centroids = (self.cloth_grid, c)
        return c

    def compute_distance(self, state_in, state_out):
        """Eq. 5-6 for the cell-ordered fluid in ``state_out`` against the cloth in ``state_in``."""
        cloth = [self.centroid_grid(), self.contact_arrays.cloth(state_in)]
        self.launch_distance(compute_closest_triangle, cloth, state_out)

    def solve_crossings(self, state_in, state_out):
        """The paper has no such phase: its side keeping and penalty are all that stop a crossing."""

    def grids(self) -> tuple:
        """The uniform grids kept here (their overflow is checked every frame)."""
        return (self.cloth_grid,)
