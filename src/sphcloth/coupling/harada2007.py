"""Two-way fluid-cloth coupling of Harada, Koshizuka and Kawaguchi 2007, sections 5 and 6.4.

1. Cloth grid (5.1): triangle centroids are binned in a second uniform grid (built by ``grid.UniformGrid``).
2. Approximate distance (5.2): the closest triangle is the one whose centroid is nearest among the 27 voxels around
   the particle (eq. 5); the distance is that to the triangle's plane, with a unit normal (eq. 6).
3. Fluid reaction (5.3): penalty m (eps - d) n / dt^2 when d < eps (eq. 7), wall viscosity (eq. 8) and wall density
   (eq. 9) from the precomputed tables shared with the box walls.

Penalty mass. Eq. 7 moves the particle back to eps in one step as if the sheet did not move. Its reaction (eq. 10-11)
moves the sheet too, and when the fluid touching a triangle weighs as much as the triangle's vertices the pair
overshoots and the contact goes unstable (measured: a 0.36 m sheet of 1 kg/m^2 under a block of 1 cm particles blew up
within 500 steps). The penalty therefore uses the pair's reduced mass, m_i / (1 + m_i w_t), where w_t is the inverse
mass the triangle offers one contact: sum_k w_k n_k / 9, a third of the force to each vertex and a third of each
vertex's motion seen at the centroid, with vertex k's inverse mass w_k shared among the n_k contacts pushing it this
step (``compute_cloth_contact_count``), as a Jacobi solver splits a vertex among its constraints. A pinned triangle
has w_t = 0 and gets eq. 7 exactly; the force on the fluid and its reaction stay equal and opposite.
4. Cloth reaction (5.4): the negative of each particle's coupling force goes to its triangle, a third to each vertex
   (eq. 10-11), accumulated with atomics (the paper scatters point sprites for the same purpose).

Keeping the side. Each particle remembers which side of which sheet it was on (``fluid_cloth_side``: 2 t + 1 on the
side the normal of its last nearest triangle t points to, 2 t on the other, or -1; t also seeds the next step's
search, see ``find_closest_triangle``). The side is observed (taken from the sign of the plane distance) only while
the particle is farther than h from the sheet or beyond its border, where no force acts; while it is within h and
inside the sheet's footprint the remembered side is kept, and the penalty always pushes towards it, so a particle that
was pushed slightly past the plane is pushed back rather than adopted by the other side. A particle found inside the
footprint on the other side of the plane from its remembered side has leaked; such events are counted
(``fluid_cloth_leak``).

Footprint. Beyond a sheet's border the plane of the closest (border) triangle extends into empty space; a particle
there whose projection falls outside a border edge of its closest triangle feels no force, so fluid falls freely
past the edges of a sheet. The paper leaves this edge discontinuity alone.
"""

import warp as wp

from ..fluid.wcsph import FluidParams, wall_penalty, wall_pressure, wall_viscosity
from ..grid import GridParams, grid_cell_coord, grid_row_span

NO_SIDE = -1
FAR = 1.0e9


@wp.kernel
def compute_cloth_centroids(
    index_offset: int,
    cloth_x: wp.array(dtype=wp.vec3),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_tri_centroid: wp.array(dtype=wp.vec3),
):
    t = wp.tid() + index_offset
    v = cloth_tri[t]
    cloth_tri_centroid[t] = (cloth_x[v[0]] + cloth_x[v[1]] + cloth_x[v[2]]) / 3.0


@wp.kernel
def compute_cloth_bounds(cloth_tri_centroid: wp.array(dtype=wp.vec3), cloth_bounds: wp.array(dtype=float)):
    """Axis-aligned bounds of the centroids (min x, y, z, max x, y, z); reset by the caller. Atomics: never split."""
    t = wp.tid()
    c = cloth_tri_centroid[t]
    for k in range(3):
        wp.atomic_min(cloth_bounds, k, c[k])
        wp.atomic_max(cloth_bounds, 3 + k, c[k])


@wp.func
def near_cloth_bounds(cloth_bounds: wp.array(dtype=float), x: wp.vec3, margin: float):
    for k in range(3):
        if x[k] < cloth_bounds[k] - margin or x[k] > cloth_bounds[3 + k] + margin:
            return False
    return True


@wp.func
def cell_gap(f: float, d: int):
    """Distance [cells] from a point at fraction f of its cell to the neighbour cell d (-1, 0, 1) along one axis."""
    if d < 0:
        return wp.max(f, 0.0)
    if d > 0:
        return wp.max(1.0 - f, 0.0)
    return 0.0


@wp.func
def find_closest_triangle(
    grid: GridParams,
    cell_start: wp.array(dtype=int),
    sorted_tri: wp.array(dtype=int),
    sorted_centroid: wp.array(dtype=wp.vec3),
    centroid: wp.array(dtype=wp.vec3),
    hint: int,
    x: wp.vec3,
):
    """Eq. 5: the triangle whose centroid is closest to x among the 27 voxels around it, or -1.

    ``sorted_centroid`` holds the centroids in grid order, so the candidates of a row are read contiguously. ``hint``
    (any value; the last step's answer) bounds the search when its centroid lies in the 27 voxels: a row, or an end
    cell of a row, that lies farther from x than the best centroid so far cannot hold a closer one and is skipped. The
    answer does not depend on the hint, except for exact ties.
    """
    c = grid_cell_coord(grid, x)
    f = (x - grid.origin) * grid.inv_cell_size - wp.vec3(float(c[0]), float(c[1]), float(c[2]))
    cell2 = 1.0 / (grid.inv_cell_size * grid.inv_cell_size)
    best = int(-1)
    best_d2 = grid.unshared_distance2  # nearer than this, a centroid is one of the 27 voxels' (see grid)
    if hint >= 0 and hint < centroid.shape[0]:
        q = centroid[hint]
        qc = grid_cell_coord(grid, q) - c
        if wp.abs(qc[0]) <= 1 and wp.abs(qc[1]) <= 1 and wp.abs(qc[2]) <= 1:
            r = x - q
            best_d2 = wp.min(best_d2, wp.dot(r, r))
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
            span = grid_row_span(grid, cell_start, c, lo, hi, dy, dz)
            for s in range(span[0], span[1]):
                r = x - sorted_centroid[s]
                d2 = wp.dot(r, r)
                if d2 < best_d2:
                    best_d2 = d2
                    best = sorted_tri[s]
    return best


@wp.func
def triangle_normal(a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """Unit normal of triangle abc (right-handed); the same bits wherever it is evaluated."""
    n = wp.cross(b - a, c - a)
    return n / wp.length(n)


@wp.func
def outside_border(a: wp.vec3, b: wp.vec3, c: wp.vec3, n: wp.vec3, p: wp.vec3, border: int):
    """True when p (in the triangle's plane) lies beyond one of the triangle's border edges."""
    # barycentric coordinate of vertex k is the signed area of the sub-triangle opposite it
    area = wp.dot(wp.cross(b - a, c - a), n)
    wa = wp.dot(wp.cross(c - b, p - b), n) / area
    wb = wp.dot(wp.cross(a - c, p - c), n) / area
    wc = 1.0 - wa - wb
    if (border & 1) != 0 and wa < 0.0:
        return True
    if (border & 2) != 0 and wb < 0.0:
        return True
    if (border & 4) != 0 and wc < 0.0:
        return True
    return False


@wp.kernel
def compute_closest_triangle(
    index_offset: int,
    h: float,
    grid: GridParams,
    cell_start: wp.array(dtype=int),
    sorted_tri: wp.array(dtype=int),
    sorted_centroid: wp.array(dtype=wp.vec3),
    cloth_tri_centroid: wp.array(dtype=wp.vec3),
    cloth_x: wp.array(dtype=wp.vec3),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_tri_sheet: wp.array(dtype=int),
    cloth_tri_boundary: wp.array(dtype=int),
    cloth_bounds: wp.array(dtype=float),
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_cloth_side: wp.array(dtype=int),
    fluid_closest_tri: wp.array(dtype=int),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_leak: wp.array(dtype=int),
):
    i = wp.tid() + index_offset
    fluid_closest_tri[i] = -1
    fluid_cloth_distance[i] = FAR
    fluid_cloth_leak[i] = 0
    if i >= active_count[0]:
        return
    x = fluid_x[i]
    kept = fluid_cloth_side[i]  # 2 * triangle + side bit, or NO_SIDE
    t = int(-1)
    # the 27 voxels reach at most two cells from the particle: beyond that from every centroid, none is found
    if near_cloth_bounds(cloth_bounds, x, 2.0 / grid.inv_cell_size):
        hint = int(-1)
        if kept >= 0:
            hint = kept / 2
        t = find_closest_triangle(grid, cell_start, sorted_tri, sorted_centroid, cloth_tri_centroid, hint, x)
    if t < 0:
        fluid_cloth_side[i] = NO_SIDE
        return
    v = cloth_tri[t]
    a = cloth_x[v[0]]
    b = cloth_x[v[1]]
    c = cloth_x[v[2]]
    # triangle_normal's two steps, split to catch a degenerate triangle before the division: the same bits
    n = wp.cross(b - a, c - a)
    n_len = wp.length(n)
    if n_len < 1.0e-20:
        return
    n = n / n_len
    d_signed = wp.dot(n, x - a)  # eq. 6 with a unit normal
    observed = int(0)
    if d_signed >= 0.0:
        observed = 1
    if wp.abs(d_signed) >= h or outside_border(a, b, c, n, x - d_signed * n, cloth_tri_boundary[t]):
        fluid_cloth_side[i] = 2 * t + observed
        return
    side = observed
    if kept >= 0 and cloth_tri_sheet[kept / 2] == cloth_tri_sheet[t]:
        side = kept % 2
        if side != observed:
            fluid_cloth_leak[i] = 1
    fluid_cloth_side[i] = 2 * t + side
    sign = float(-1.0)
    if side == 1:
        sign = 1.0
    fluid_closest_tri[i] = t
    fluid_cloth_distance[i] = sign * d_signed


@wp.kernel
def eval_fluid_cloth_forces(
    index_offset: int,
    p: FluidParams,
    active_count: wp.array(dtype=int),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_density: wp.array(dtype=float),
    fluid_pressure: wp.array(dtype=float),
    fluid_closest_tri: wp.array(dtype=int),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_side: wp.array(dtype=int),
    cloth_x: wp.array(dtype=wp.vec3),
    cloth_x_prev: wp.array(dtype=wp.vec3),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_inv_mass: wp.array(dtype=float),
    cloth_contact_count: wp.array(dtype=int),
    wall_viscosity_table: wp.array(dtype=float),
    wall_pressure_table: wp.array(dtype=float),
    fluid_coupling_force: wp.array(dtype=wp.vec3),
):
    i = wp.tid() + index_offset
    fluid_coupling_force[i] = wp.vec3(0.0)
    if i >= active_count[0]:
        return
    t = fluid_closest_tri[i]
    if t < 0:
        return
    v = cloth_tri[t]
    cloth_v = (
        cloth_x[v[0]] - cloth_x_prev[v[0]] + cloth_x[v[1]] - cloth_x_prev[v[1]] + cloth_x[v[2]] - cloth_x_prev[v[2]]
    ) / (3.0 * p.dt)
    d = fluid_cloth_distance[i]
    # eq. 7 with the reduced mass of the particle and its share of the triangle (see the module notes)
    w = 0.0
    for k in range(3):
        w += cloth_inv_mass[v[k]] * float(wp.max(cloth_contact_count[v[k]], 1))
    reduced_mass = p.particle_mass / (1.0 + p.particle_mass * w / 9.0)
    # the unit normal towards the kept side, recomputed rather than stored (12 B per particle)
    n = triangle_normal(cloth_x[v[0]], cloth_x[v[1]], cloth_x[v[2]])
    if fluid_cloth_side[i] % 2 == 0:
        n = -n
    relative_v = cloth_v - fluid_v[i]
    f = reduced_mass * wall_penalty(p, d, n, wp.dot(relative_v, n))
    rho = fluid_density[i]
    a = wall_viscosity(p, d, relative_v, rho, wall_viscosity_table)
    a += wall_pressure(p, d, n, rho, fluid_pressure[i], wall_pressure_table)
    f += p.particle_mass * a
    fluid_coupling_force[i] = f


@wp.kernel
def compute_cloth_contact_count(
    eps: float,
    active_count: wp.array(dtype=int),
    fluid_closest_tri: wp.array(dtype=int),
    fluid_cloth_distance: wp.array(dtype=float),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_contact_count: wp.array(dtype=int),
):
    """Penalty contacts per vertex this step; a scatter into shared vertices, so never split."""
    i = wp.tid()
    if i >= active_count[0]:
        return
    t = fluid_closest_tri[i]
    if t < 0 or fluid_cloth_distance[i] >= eps:
        return
    v = cloth_tri[t]
    wp.atomic_add(cloth_contact_count, v[0], 1)
    wp.atomic_add(cloth_contact_count, v[1], 1)
    wp.atomic_add(cloth_contact_count, v[2], 1)


@wp.kernel
def eval_cloth_reaction(
    active_count: wp.array(dtype=int),
    fluid_closest_tri: wp.array(dtype=int),
    fluid_coupling_force: wp.array(dtype=wp.vec3),
    cloth_tri: wp.array(dtype=wp.vec3i),
    cloth_fluid_force: wp.array(dtype=wp.vec3),
):
    """Eq. 10-11; threads of different particles add into shared vertices, so this kernel is never split."""
    i = wp.tid()
    if i >= active_count[0]:
        return
    t = fluid_closest_tri[i]
    if t < 0:
        return
    f = fluid_coupling_force[i] * (-1.0 / 3.0)
    v = cloth_tri[t]
    wp.atomic_add(cloth_fluid_force, v[0], f)
    wp.atomic_add(cloth_fluid_force, v[1], f)
    wp.atomic_add(cloth_fluid_force, v[2], f)


@wp.kernel
def compute_coupling_stats(
    eps: float,
    active_count: wp.array(dtype=int),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_coupling_force: wp.array(dtype=wp.vec3),
    fluid_cloth_leak: wp.array(dtype=int),
    near_count: wp.array(dtype=int),
    leak_count: wp.array(dtype=int),
    force_on_cloth: wp.array(dtype=wp.vec3),
):
    """Counters for the frame statistics; shared accumulators, so never split."""
    i = wp.tid()
    if i >= active_count[0]:
        return
    if fluid_cloth_distance[i] < eps:
        wp.atomic_add(near_count, 0, 1)
    if fluid_cloth_leak[i] != 0:
        wp.atomic_add(leak_count, 0, 1)
    wp.atomic_add(force_on_cloth, 0, -fluid_coupling_force[i])
