"""The boundaries of ``fluid.dfsph``: the box walls and the cloth as Akinci-style virtual particles (Akinci et al.
2012) of the fluid's mass on the rest lattice behind each surface, summed once into tables by distance.

Per surface the tables give the density (eq. 9, ``wall_tables``), the gradient sum_b m grad W_ib
(``wall_tables.compute_wall_gradient_table``) and, here, the moment tensor

    M(d) = sum_b m grad W_ib (x_b - x_i)^T          [kg/m^3]

which the hydrostatic extrapolation of the boundary's pressure needs. Mirroring the particle's pressure onto the
boundary (p_b = p_i) gives a wall no pressure gradient along it, so a particle beside a vertical wall has only its
fluid neighbours' share of the hydrostatic support: it sinks, and the column overturns in a slow convection that
water's viscosity does not stop. The boundary's pressure is therefore extrapolated with the hydrostatic gradient
(as in Band, Gissler and Teschner 2018, "Pressure boundaries for implicit incompressible SPH", with the gravity term
only): k_b = k_i + g . (x_b - x_i) / M_bulk, M_bulk the moment of a full rest lattice (1.02 rho0 I for the cubic
spline at h = 2 s). Its extra part does not depend on the solver's stiffness, so it is one acceleration per step,
-M(x) g / M_bulk, beside gravity: with M_fluid + M_boundary = M_bulk at rest the linear stiffness field that holds the
bulk holds the particles at the walls too.

The box sums the six planes, takes back each edge's quarter space (counted twice by its two planes) and adds each
corner's octant back (counted three times by the planes, taken back three times by the edges): inclusion-exclusion
over the nearer wall per axis.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..coupling.harada2007 import FAR
from ..wall_tables import TABLE_SIZE, lookup_edge_table, lookup_wall_table
from .wcsph import FluidParams, box_wall_density

CORNER_TABLE_SIZE = 24
"""Samples per axis of the corner tables over [0, h]: the octant's contribution is small (a few per cent of W(0) at
its nearest), so a coarse table is enough."""


BOUNDARY_PRESSURE = wp.constant(1.0)
"""The boundary's virtual particles act with the particle's own stiffness once: a_i gets -k_i sum_b Psi_b grad W_ib
(Akinci et al. 2012's pressure mirroring in DFSPH's symmetric form, as SPlisHSPlasH applies it), so the Jacobi operator
stays symmetric. The fluid then rests with its wall layer at 0.6 spacings from a wall instead of 1.0 (SPlisHSPlasH
2.19's Akinci boundary at 0.8, ``benchmarks/splishsplash_column.py``); twice k_i (a pressure that balances at 1.0) with
a hydrostatic extrapolation was tried and left the column moving faster (the notes of ``fluid.dfsph``)."""


# -- tables (numpy, built once) ---------------------------------------------------------------------------------------
def bulk_moment(spacing: float, h: float, particle_mass: float, gradient) -> float:
    """M_bulk: the diagonal of sum_j m grad W_ij (x_j - x_i)^T over a full rest lattice [kg/m^3]."""
    k = int(np.ceil(h / spacing)) + 1
    r = np.arange(-k, k + 1) * spacing
    lattice = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    grad = gradient(-lattice, h)
    return float(particle_mass * np.einsum("ni,ni->", grad, lattice) / 3.0)


def compute_wall_moment_tables(spacing: float, h: float, particle_mass: float, gradient) -> np.ndarray:
    """(2, TABLE_SIZE): a plane wall's moment M(d) [kg/m^3] along its normal (row 0) and along the wall (row 1), over
    the distances of ``wall_tables`` (the same virtual lattice, averaged over lateral offsets)."""
    distances = np.linspace(0.0, h, TABLE_SIZE)
    k = int(np.ceil(h / spacing)) + 1
    lateral = np.arange(-k, k + 1) * spacing
    depth = -np.arange(0, k + 1) * spacing
    wall = np.stack(np.meshgrid(lateral, lateral, depth, indexing="ij"), axis=-1).reshape(-1, 3)
    offsets = (np.arange(4) + 0.5) / 4.0 * spacing
    table = np.zeros((2, TABLE_SIZE))
    for ox in offsets:
        for oy in offsets:
            x = np.stack([np.full_like(distances, ox), np.full_like(distances, oy), distances], axis=-1)
            r = x[:, None, :] - wall[None]  # x_i - x_b
            grad = gradient(r, h)
            table[0] -= (grad[..., 2] * r[..., 2]).sum(-1)
            table[1] -= 0.5 * (grad[..., 0] * r[..., 0] + grad[..., 1] * r[..., 1]).sum(-1)
    table *= particle_mass / len(offsets) ** 2
    table[:, -1] = 0.0
    return table


def compute_edge_moment_tables(spacing: float, h: float, particle_mass: float, gradient) -> np.ndarray:
    """(3, TABLE_SIZE, TABLE_SIZE): the moment of an edge's quarter space behind walls a and b at distances (d_a, d_b)
    [kg/m^3]: M_aa, M_ab (for the walls' normals) and M_cc (along the edge); M_bb(d_a, d_b) = M_aa(d_b, d_a)."""
    distances = np.linspace(0.0, h, TABLE_SIZE)
    k = int(np.ceil(h / spacing)) + 1
    depth = -np.arange(0, k + 1) * spacing
    lateral = np.arange(-k, k + 1) * spacing
    wall = np.stack(np.meshgrid(depth, depth, lateral, indexing="ij"), axis=-1).reshape(-1, 3)
    offsets = (np.arange(4) + 0.5) / 4.0 * spacing
    da, db = np.meshgrid(distances, distances, indexing="ij")
    table = np.zeros((3, TABLE_SIZE, TABLE_SIZE))
    for oz in offsets:
        r = np.stack([da, db, np.full_like(da, oz)], axis=-1)[:, :, None, :] - wall[None, None]
        grad = gradient(r, h)
        table[0] -= (grad[..., 0] * r[..., 0]).sum(-1)
        table[1] -= (grad[..., 0] * r[..., 1]).sum(-1)
        table[2] -= (grad[..., 2] * r[..., 2]).sum(-1)
    table *= particle_mass / len(offsets)
    table[:, -1, :] = table[:, :, -1] = 0.0
    return table


def compute_corner_tables(spacing: float, h: float, particle_mass: float, kernel, gradient) -> np.ndarray:
    """(4, C, C, C), C = CORNER_TABLE_SIZE: a corner's octant behind three walls at distances (d_a, d_b, d_c) over
    [0, h]: density [kg/m^3], gradient along a's normal [kg/m^4] (as ``wall_tables``: -m sum grad W . n_a), moments
    M_aa and M_ab [kg/m^3]. The other components follow by permuting the distances (the octant is symmetric)."""
    distances = np.linspace(0.0, h, CORNER_TABLE_SIZE)
    k = int(np.ceil(h / spacing)) + 1
    depth = -np.arange(0, k + 1) * spacing
    octant = np.stack(np.meshgrid(depth, depth, depth, indexing="ij"), axis=-1).reshape(-1, 3)
    x = np.stack(np.meshgrid(distances, distances, distances, indexing="ij"), axis=-1)
    r = x[..., None, :] - octant  # (C, C, C, n, 3)
    table = np.zeros((4, CORNER_TABLE_SIZE, CORNER_TABLE_SIZE, CORNER_TABLE_SIZE))
    table[0] = kernel(np.linalg.norm(r, axis=-1), h).sum(-1)
    grad = gradient(r, h)
    table[1] = -grad[..., 0].sum(-1)
    table[2] = -(grad[..., 0] * r[..., 0]).sum(-1)
    table[3] = -(grad[..., 0] * r[..., 1]).sum(-1)
    table *= particle_mass
    table[:, -1, :, :] = table[:, :, -1, :] = table[:, :, :, -1] = 0.0
    return table


# -- lookups and boundary sums (Warp) ---------------------------------------------------------------------------------
@wp.func
def lookup_corner_table(
    table: wp.array4d(dtype=float), component: int, da: float, db: float, dc: float, inv_step: float
):
    """Trilinear interpolation of a corner table at distances (da, db, dc) [m]; zero at and beyond the support."""
    last = table.shape[1] - 1
    qa = wp.max(da, 0.0) * inv_step
    qb = wp.max(db, 0.0) * inv_step
    qc = wp.max(dc, 0.0) * inv_step
    if qa >= float(last) or qb >= float(last) or qc >= float(last):
        return 0.0
    ka = int(qa)
    kb = int(qb)
    kc = int(qc)
    ta = qa - float(ka)
    tb = qb - float(kb)
    tc = qc - float(kc)
    value = float(0.0)
    for i in range(2):
        wa = wp.where(i == 0, 1.0 - ta, ta)
        for j in range(2):
            wb = wp.where(j == 0, 1.0 - tb, tb)
            for k in range(2):
                wc = wp.where(k == 0, 1.0 - tc, tc)
                value += wa * wb * wc * table[component, ka + i, kb + j, kc + k]
    return value


@wp.func
def cloth_normal_at(fluid_cloth_normal: wp.array(dtype=wp.vec3), i: int, cloth_distance: float):
    """The cloth's normal at particle i, zero where no cloth is within reach (the array may then be a stub)."""
    if cloth_distance < FAR:
        return fluid_cloth_normal[i]
    return wp.vec3(0.0)


@wp.func
def nearer_wall(p: FluidParams, x: wp.vec3, k: int):
    """Distance [m] to the nearer box wall across axis k, and the sign of that wall's normal (towards the fluid)."""
    d_lo = x[k] - p.domain_lower[k]
    d_hi = p.domain_upper[k] - x[k]
    if d_lo <= d_hi:
        return d_lo, 1.0
    return d_hi, -1.0


@wp.func
def corner_distances(p: FluidParams, x: wp.vec3):
    """Distances [m] to the nearer wall across each axis, and those walls' normal signs."""
    d0, s0 = nearer_wall(p, x, 0)
    d1, s1 = nearer_wall(p, x, 1)
    d2, s2 = nearer_wall(p, x, 2)
    return wp.vec3(d0, d1, d2), wp.vec3(s0, s1, s2)


@wp.func
def box_density(
    p: FluidParams,
    x: wp.vec3,
    density_table: wp.array(dtype=float),
    edge_density_table: wp.array2d(dtype=float),
    corner_table: wp.array4d(dtype=float),
    corner_inv_step: float,
):
    """The box walls' density [kg/m^3]: the six planes (eq. 9), less each edge's overlap, plus the corner's octant."""
    rho = box_wall_density(p, x, density_table)
    d, s = corner_distances(p, x)
    for a in range(3):
        for b in range(a + 1, 3):
            rho -= lookup_edge_table(edge_density_table, d[a], d[b], p.wall_table_inv_step)
    rho += lookup_corner_table(corner_table, 0, d[0], d[1], d[2], corner_inv_step)
    return rho


@wp.func
def boundary_gradient(
    p: FluidParams,
    x: wp.vec3,
    cloth_distance: float,
    cloth_normal: wp.vec3,
    gradient_table: wp.array(dtype=float),
    edge_gradient_table: wp.array2d(dtype=float),
    corner_table: wp.array4d(dtype=float),
    corner_inv_step: float,
):
    """sum_b Psi_b grad W_ib over the box walls and the cloth [kg/m^4]: -grad_wall(d) n per surface, n towards x,
    each edge's overlap taken back once (``wall_tables.compute_edge_tables``) and each corner's octant added."""
    g = wp.vec3(0.0)
    for k in range(3):
        g[k] = lookup_wall_table(gradient_table, p.domain_upper[k] - x[k], p.wall_table_inv_step) - lookup_wall_table(
            gradient_table, x[k] - p.domain_lower[k], p.wall_table_inv_step
        )
    d, s = corner_distances(p, x)
    for a in range(3):
        for b in range(a + 1, 3):
            g[a] = g[a] + s[a] * lookup_edge_table(edge_gradient_table, d[a], d[b], p.wall_table_inv_step)
            g[b] = g[b] + s[b] * lookup_edge_table(edge_gradient_table, d[b], d[a], p.wall_table_inv_step)
    g[0] = g[0] - s[0] * lookup_corner_table(corner_table, 1, d[0], d[1], d[2], corner_inv_step)
    g[1] = g[1] - s[1] * lookup_corner_table(corner_table, 1, d[1], d[0], d[2], corner_inv_step)
    g[2] = g[2] - s[2] * lookup_corner_table(corner_table, 1, d[2], d[0], d[1], corner_inv_step)
    if cloth_distance < FAR:
        g -= lookup_wall_table(gradient_table, cloth_distance, p.wall_table_inv_step) * cloth_normal
    return g


@wp.func
def plane_moment(moment_table: wp.array2d(dtype=float), d: float, n: wp.vec3, inv_step: float):
    """A plane's moment tensor at distance d [m] from it, n its unit normal [kg/m^3]."""
    normal = lookup_edge_table_row(moment_table, 0, d, inv_step)
    along = lookup_edge_table_row(moment_table, 1, d, inv_step)
    nn = wp.outer(n, n)
    return normal * nn + along * (wp.identity(n=3, dtype=float) - nn)


@wp.func
def lookup_edge_table_row(table: wp.array2d(dtype=float), row: int, d: float, inv_step: float):
    """Linear interpolation of row ``row`` of a (rows, TABLE_SIZE) table at distance d [m]; zero beyond it."""
    last = table.shape[1] - 1
    q = wp.max(d, 0.0) * inv_step
    if q >= float(last):
        return 0.0
    k = int(q)
    t = q - float(k)
    return table[row, k] * (1.0 - t) + table[row, k + 1] * t


@wp.func
def unit(k: int):
    e = wp.vec3(0.0)
    e[k] = 1.0
    return e


@wp.func
def box_moment(
    p: FluidParams,
    x: wp.vec3,
    moment_table: wp.array2d(dtype=float),
    edge_moment_table: wp.array3d(dtype=float),
    corner_table: wp.array4d(dtype=float),
    corner_inv_step: float,
):
    """The box walls' moment tensor sum_b m grad W_ib (x_b - x_i)^T at x [kg/m^3], by inclusion-exclusion."""
    inv = p.wall_table_inv_step
    m = wp.mat33(0.0)
    for k in range(3):
        e = unit(k)
        m += plane_moment(moment_table, x[k] - p.domain_lower[k], e, inv)
        m += plane_moment(moment_table, p.domain_upper[k] - x[k], e, inv)
    d, s = corner_distances(p, x)
    for a in range(3):
        for b in range(a + 1, 3):
            c = 3 - a - b
            ea = unit(a)
            eb = unit(b)
            ec = unit(c)
            aa = lookup_edge_moment(edge_moment_table, 0, d[a], d[b], inv)
            bb = lookup_edge_moment(edge_moment_table, 0, d[b], d[a], inv)
            ab = s[a] * s[b] * lookup_edge_moment(edge_moment_table, 1, d[a], d[b], inv)
            cc = lookup_edge_moment(edge_moment_table, 2, d[a], d[b], inv)
            m -= aa * wp.outer(ea, ea) + bb * wp.outer(eb, eb) + cc * wp.outer(ec, ec)
            m -= ab * (wp.outer(ea, eb) + wp.outer(eb, ea))
    for a in range(3):
        b = (a + 1) % 3
        c = (a + 2) % 3
        ea = unit(a)
        eb = unit(b)
        m += lookup_corner_table(corner_table, 2, d[a], d[b], d[c], corner_inv_step) * wp.outer(ea, ea)
        ab = s[a] * s[b] * lookup_corner_table(corner_table, 3, d[a], d[b], d[c], corner_inv_step)
        m += ab * (wp.outer(ea, eb) + wp.outer(eb, ea))
    return m


@wp.func
def lookup_edge_moment(table: wp.array3d(dtype=float), component: int, da: float, db: float, inv_step: float):
    """Bilinear interpolation of an edge moment table (``compute_edge_moment_tables``) at (da, db) [m]."""
    last = table.shape[1] - 1
    qa = wp.max(da, 0.0) * inv_step
    qb = wp.max(db, 0.0) * inv_step
    if qa >= float(last) or qb >= float(last):
        return 0.0
    ka = int(qa)
    kb = int(qb)
    ta = qa - float(ka)
    tb = qb - float(kb)
    low = table[component, ka, kb] * (1.0 - tb) + table[component, ka, kb + 1] * tb
    high = table[component, ka + 1, kb] * (1.0 - tb) + table[component, ka + 1, kb + 1] * tb
    return low * (1.0 - ta) + high * ta


@wp.kernel
def apply_boundary_hydrostatic(
    index_offset: int,
    p: FluidParams,
    active_count: wp.array(dtype=int),
    dt: float,
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_cloth_distance: wp.array(dtype=float),
    fluid_cloth_normal: wp.array(dtype=wp.vec3),
    moment_table: wp.array2d(dtype=float),
    edge_moment_table: wp.array3d(dtype=float),
    corner_table: wp.array4d(dtype=float),
    corner_inv_step: float,
    fluid_v: wp.array(dtype=wp.vec3),
):
    """v += dt a_b with a_b = -M(x) g / M_bulk, the extrapolated part of the boundaries' pressure (module notes); the
    tables come divided by M_bulk."""
    i = wp.tid() + index_offset
    if i >= active_count[0]:
        return
    x = fluid_x[i]
    m = box_moment(p, x, moment_table, edge_moment_table, corner_table, corner_inv_step)
    d_cloth = fluid_cloth_distance[i]
    if d_cloth < FAR:
        m += plane_moment(moment_table, d_cloth, fluid_cloth_normal[i], p.wall_table_inv_step)
    fluid_v[i] = fluid_v[i] - dt * (m * p.gravity)


class BoundaryTables:
    """The DFSPH boundary's tables on ``device``: the corner octant (density, gradient, moments) and the plane and
    edge moments, the moments divided by M_bulk."""

    def __init__(self, spacing: float, h: float, particle_mass: float, kernel, gradient, device):
        bulk = bulk_moment(spacing, h, particle_mass, gradient)
        self.bulk_moment = bulk
        corner = compute_corner_tables(spacing, h, particle_mass, kernel, gradient)
        corner[2:] /= bulk
        self.corner_inv_step = (CORNER_TABLE_SIZE - 1) / h
        self.corner = wp.array(corner, dtype=float, device=device)
        self.moment = wp.array(
            compute_wall_moment_tables(spacing, h, particle_mass, gradient) / bulk, dtype=float, device=device
        )
        self.edge_moment = wp.array(
            compute_edge_moment_tables(spacing, h, particle_mass, gradient) / bulk, dtype=float, device=device
        )
