"""The boundaries of ``fluid.dfsph``: the box walls, the cloth and the colliders as Akinci-style virtual particles
(Akinci et al. 2012) of the fluid's mass on the rest lattice behind each surface, summed once into tables by distance.

Per surface the tables give the density (eq. 9, ``wall_tables``) and the gradient sum_b m grad W_ib
(``wall_tables.compute_wall_gradient_table``). The boundary's pressure mirrors the particle's own
(``core.walls.BOUNDARY_PRESSURE``), with no extrapolation along gravity: the one tried moved the column at rest faster
(benchmarks/RESULTS.md).

The box sums the six planes, takes back each edge's quarter space (counted twice by its two planes) and adds each
corner's octant back (counted three times by the planes, taken back three times by the edges): inclusion-exclusion
over the nearer wall per axis.

A collider is a plane at its signed distance d along its outward normal n, as the cloth is
(``compute_fluid_collider_boundary``): density rho_wall(d), gradient -grad_wall(d) n, summed over the colliders within
h, with the surface's velocity in the density change; it is kinematic, so nothing reacts on it. A curved or cornered
collider is its tangent plane at the closest point: a convex one's virtual particles are over-counted there (more
boundary density than the shape has), a concave corner's under-counted, by the share of the support the plane
misplaces.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..collision.colliders import (
    ColliderParams,
    collider_surface_velocity,
    eval_collider_distance,
)
from ..core.fluid_params import FluidParams
from ..core.surface import FAR
from ..core.walls import WallTables, box_wall_density, wall_penalty
from ..wall_tables import lookup_edge_table, lookup_wall_table

CORNER_TABLE_SIZE = 24
"""Samples per axis of the corner tables over [0, h]: the octant's contribution is small (a few per cent of W(0) at
its nearest), so a coarse table is enough."""


@wp.struct
class DFSPHBoundary:
    """The boundaries of the DFSPH solve: per particle (capacity rows) what the step's density pass and the coupling
    leave for its iterations, and the tables by distance they read. Built once (``DFSPHSolver``); the cloth's arrays
    are stubs of one row without cloth, the colliders' without colliders."""

    wall_gradient: wp.array(dtype=wp.vec3)
    """The box walls' sum_b Psi_b grad W_ib [kg/m^4] (``compute_dfsph_density``)."""
    cloth_distance: wp.array(dtype=float)
    """Distance [m] to the closest cloth point, FAR where none is within reach (the coupling's)."""
    cloth_normal: wp.array(dtype=wp.vec3)
    """The cloth's unit normal towards the particle (``coupling.boundary.compute_fluid_cloth_boundary``)."""
    cloth_inv_mass: wp.array(dtype=float)
    """sum_c w_c^2 / m_c [1/kg] of the closest point's vertices: how the cloth yields to the particle's pressure."""
    cloth_velocity: wp.array(dtype=wp.vec3)
    """The cloth's velocity [m/s] at the closest point with what the solvers' pressure has given it so far."""
    has_colliders: int
    collider_density: wp.array(dtype=float)
    """The colliders' boundary density [kg/m^3] (``compute_fluid_collider_boundary``)."""
    collider_gradient: wp.array(dtype=wp.vec3)
    """The colliders' sum_b Psi_b grad W_ib [kg/m^4]."""
    collider_flux: wp.array(dtype=float)
    """The colliders' B . v_b [kg/(m^3 s)], with each one's surface velocity."""
    walls: WallTables
    """A plane wall's tables by distance, and an edge's overlap of its two planes (``wall_tables``)."""
    corner_table: wp.array4d(dtype=float)
    corner_inv_step: float
    """A corner's octant (``compute_corner_tables``) and its samples per metre [1/m]."""


# -- tables (numpy, built once) ---------------------------------------------------------------------------------------
def compute_corner_tables(spacing: float, h: float, particle_mass: float, kernel, gradient) -> np.ndarray:
    """(2, C, C, C), C = CORNER_TABLE_SIZE: a corner's octant behind three walls at distances (d_a, d_b, d_c) over
    [0, h]: density [kg/m^3] and gradient along a's normal [kg/m^4] (as ``wall_tables``: -m sum grad W . n_a). The
    other components follow by permuting the distances (the octant is symmetric)."""
    distances = np.linspace(0.0, h, CORNER_TABLE_SIZE)
    k = int(np.ceil(h / spacing)) + 1
    depth = -np.arange(0, k + 1) * spacing
    octant = np.stack(np.meshgrid(depth, depth, depth, indexing="ij"), axis=-1).reshape(-1, 3)
    x = np.stack(np.meshgrid(distances, distances, distances, indexing="ij"), axis=-1)
    r = x[..., None, :] - octant  # (C, C, C, n, 3)
    table = np.zeros((2, CORNER_TABLE_SIZE, CORNER_TABLE_SIZE, CORNER_TABLE_SIZE))
    table[0] = kernel(np.linalg.norm(r, axis=-1), h).sum(-1)
    table[1] = -gradient(r, h)[..., 0].sum(-1)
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
def collider_gradient_at(b: DFSPHBoundary, i: int):
    """The colliders' boundary gradient at particle i [kg/m^4], zero without colliders (the array is then a stub)."""
    if b.has_colliders != 0:
        return b.collider_gradient[i]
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
def box_density(p: FluidParams, boundary: DFSPHBoundary, x: wp.vec3):
    """The box walls' density [kg/m^3]: the six planes (eq. 9), less each edge's overlap, plus the corner's octant."""
    rho = box_wall_density(p, boundary.walls, x)
    d, s = corner_distances(p, x)
    for a in range(3):
        for b in range(a + 1, 3):
            rho -= lookup_edge_table(boundary.walls.edge_density_table, d[a], d[b], p.wall_table_inv_step)
    rho += lookup_corner_table(boundary.corner_table, 0, d[0], d[1], d[2], boundary.corner_inv_step)
    return rho


@wp.func
def box_gradient(p: FluidParams, boundary: DFSPHBoundary, x: wp.vec3):
    """sum_b Psi_b grad W_ib over the box walls [kg/m^4]: -grad_wall(d) n per wall, n towards x, each edge's overlap
    taken back once (``wall_tables.compute_edge_tables``) and each corner's octant added. The positions do not move
    within a step's solves, so ``fluid.dfsph`` sums it once a step (``compute_dfsph_density``)."""
    walls = boundary.walls
    g = wp.vec3(0.0)
    for k in range(3):
        g[k] = lookup_wall_table(
            walls.gradient_table, p.domain_upper[k] - x[k], p.wall_table_inv_step
        ) - lookup_wall_table(walls.gradient_table, x[k] - p.domain_lower[k], p.wall_table_inv_step)
    d, s = corner_distances(p, x)
    for a in range(3):
        for b in range(a + 1, 3):
            g[a] = g[a] + s[a] * lookup_edge_table(walls.edge_gradient_table, d[a], d[b], p.wall_table_inv_step)
            g[b] = g[b] + s[b] * lookup_edge_table(walls.edge_gradient_table, d[b], d[a], p.wall_table_inv_step)
    corner, corner_inv_step = boundary.corner_table, boundary.corner_inv_step
    g[0] = g[0] - s[0] * lookup_corner_table(corner, 1, d[0], d[1], d[2], corner_inv_step)
    g[1] = g[1] - s[1] * lookup_corner_table(corner, 1, d[1], d[0], d[2], corner_inv_step)
    g[2] = g[2] - s[2] * lookup_corner_table(corner, 1, d[2], d[0], d[1], corner_inv_step)
    return g


@wp.func
def add_cloth_gradient(p: FluidParams, b: DFSPHBoundary, i: int, g: wp.vec3):
    """``g`` with the cloth's sum_b Psi_b grad W_ib [kg/m^4] at particle i added, -grad_wall(d) n (n towards the
    particle), where the cloth is within reach (the cloth's arrays may else be stubs)."""
    d = b.cloth_distance[i]
    if d < FAR:
        return g - lookup_wall_table(b.walls.gradient_table, d, p.wall_table_inv_step) * b.cloth_normal[i]
    return g


@wp.func
def add_boundary_density_change(p: FluidParams, b: DFSPHBoundary, i: int, v: wp.vec3, change: float):
    """``change`` with the boundaries' sum_b Psi_b (v_i - v_b) . grad W_ib [kg/(m^3 s)] added for particle i at
    velocity v [m/s]: the walls are at rest; the cloth moves at its velocity at the closest point, with what the
    solvers' pressure has given it so far (``coupling.boundary.apply_cloth_pressure_impulse``); the colliders' B . v_b
    was summed per collider with its own surface velocity (``compute_fluid_collider_boundary``)."""
    total = change + wp.dot(v, b.wall_gradient[i])
    d = b.cloth_distance[i]
    if d < FAR:
        cloth = -lookup_wall_table(b.walls.gradient_table, d, p.wall_table_inv_step) * b.cloth_normal[i]
        total += wp.dot(v - b.cloth_velocity[i], cloth)
    if b.has_colliders != 0:
        total += wp.dot(v, b.collider_gradient[i]) - b.collider_flux[i]
    return total


@wp.kernel
def compute_fluid_collider_boundary(
    index_offset: int,
    p: FluidParams,
    time: float,
    colliders: wp.array(dtype=ColliderParams),
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    boundary: DFSPHBoundary,
    fluid_collider_acceleration: wp.array(dtype=wp.vec3),
):
    """The colliders as the pressure solvers' boundary at ``time`` [s] (the step's start): per particle their density
    [kg/m^3], gradient B = sum_b Psi_b grad W_ib [kg/m^4] and B . v_b [kg/(m^3 s)] with their surfaces' velocity v_b
    (the density change is (v_i - v_b) . B) into ``boundary``'s collider arrays, and the non-pressure acceleration
    [m/s^2] the fluid gets from them: eq. 7's penalty as the guard the box walls have
    (``fluid.dfsph.PENALTY_DISTANCE``) and eq. 8's wall viscosity, taken at rho0 (a DFSPH fluid is within its density
    tolerance of it)."""
    i = wp.tid() + index_offset
    rho = float(0.0)
    gradient = wp.vec3(0.0)
    flux = float(0.0)
    acceleration = wp.vec3(0.0)
    if i < active_count[0]:
        x = fluid_x[i]
        v = fluid_v[i]
        for k in range(colliders.shape[0]):
            c = colliders[k]
            d, n = eval_collider_distance(c, time, x, p.h)
            if d < p.h:
                surface_v = collider_surface_velocity(c, time, x)
                g = -lookup_wall_table(boundary.walls.gradient_table, d, p.wall_table_inv_step) * n
                rho += lookup_wall_table(boundary.walls.density_table, d, p.wall_table_inv_step)
                gradient += g
                flux += wp.dot(surface_v, g)
                relative_v = surface_v - v
                acceleration += wall_penalty(p, d, n, wp.dot(relative_v, n))
                viscous = lookup_wall_table(boundary.walls.viscosity_table, d, p.wall_table_inv_step)
                acceleration += (p.viscosity / p.rest_density * viscous) * relative_v
    boundary.collider_density[i] = rho
    boundary.collider_gradient[i] = gradient
    boundary.collider_flux[i] = flux
    fluid_collider_acceleration[i] = acceleration


class BoundaryTables:
    """The DFSPH boundary's corner octant tables (density, gradient) on ``device``; the planes' and edges' are the
    model's (``wall_tables``)."""

    def __init__(self, spacing: float, h: float, particle_mass: float, kernel, gradient, device):
        corner = compute_corner_tables(spacing, h, particle_mass, kernel, gradient)
        self.corner_inv_step = (CORNER_TABLE_SIZE - 1) / h
        self.corner = wp.array(corner, dtype=float, device=device)
