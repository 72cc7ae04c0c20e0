"""Precomputed wall contributions of Harada 2007, eq. 8 (wall viscosity) and eq. 9 (wall density), section 6.4.

A wall, a box face or a cloth sheet seen from one side, is modelled as virtual particles on a square lattice of the
fluid's rest spacing ``s``, in layers at depths 0, s, 2s, ... behind the surface. Their distribution is fixed once the
distance ``d`` of a fluid particle to the surface is known, so the kernel sums depend on ``d`` alone:

    rho_wall(d)   = m * sum_j W_poly6(|x - x_j|)                              (eq. 9)   [kg/m^3]
    visc_wall(d)  = (m / rho0) * sum_j lap W_visc(|x - x_j|)                  (eq. 8)   [1/m^2]

so the viscous force on a particle of mass m_i and density rho_i is
``m_i / rho_i * mu * (v_wall - v_i) * visc_wall(d)``. A third table, press_wall(d) = -d rho_wall / dd [kg/m^4], gives
the pressure term that belongs with the wall density: the particle's own half of the symmetric pressure force,
-(p_i / rho_i^2) grad rho_wall (beyond the paper; see ``fluid.wcsph``).

Filling the layers from the surface inward makes a particle held at the penalty distance d = s (eq. 7) see the
lattice continued, so a fluid at rest against a wall has its rest density there instead of the deficit that would
pull particles toward the wall. The sums are averaged over lateral
offsets of the particle against the lattice and sampled at ``TABLE_SIZE`` distances in [0, h]; kernels read them by
linear interpolation (``lookup_wall_table``).
"""

import numpy as np
import warp as wp

from .sph_kernels import poly6_np, spiky_gradient_np, viscosity_laplacian_np

TABLE_SIZE = 64


def lattice_kernel_sum(spacing: float, h: float, kernel=poly6_np) -> float:
    """sum_j W over an infinite cubic lattice of ``spacing`` around a lattice site (self included) [1/m^3]; W is
    poly6 unless ``kernel`` (a numpy kernel of (r, h)) says otherwise."""
    k = int(np.ceil(h / spacing)) + 1
    r = np.arange(-k, k + 1) * spacing
    gx, gy, gz = np.meshgrid(r, r, r, indexing="ij")
    return float(kernel(np.sqrt(gx**2 + gy**2 + gz**2), h).sum())


def wall_lattice(spacing: float, h: float):
    """What every plane table sums over: the ``TABLE_SIZE`` distances [m] in [0, h] it is sampled at, the virtual
    particles [m] of a wall at z = 0 (layers at depths 0, s, 2s, ... behind it, reaching h laterally), shape (n, 3),
    and the lateral offsets [m] of the fluid particle against that lattice that the table averages over."""
    distances = np.linspace(0.0, h, TABLE_SIZE)
    k = int(np.ceil(h / spacing)) + 1
    lateral = np.arange(-k, k + 1) * spacing
    depth = -np.arange(0, k + 1) * spacing
    gx, gy, gz = np.meshgrid(lateral, lateral, depth, indexing="ij")
    wall = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    offsets = (np.arange(4) + 0.5) / 4.0 * spacing
    return distances, wall, offsets


def compute_wall_tables(spacing: float, h: float, particle_mass: float, rest_density: float, kernel=poly6_np):
    """Return (distances [m], rho_wall [kg/m^3], visc_wall [1/m^2], press_wall [kg/m^4]), each (TABLE_SIZE,); the
    density with ``kernel`` (poly6 unless a numpy kernel of (r, h) is given)."""
    distances, wall, offsets = wall_lattice(spacing, h)
    density = np.zeros(TABLE_SIZE)
    viscosity = np.zeros(TABLE_SIZE)
    for ox in offsets:
        for oy in offsets:
            for t, d in enumerate(distances):
                r = np.linalg.norm(np.array([ox, oy, d]) - wall, axis=1)
                density[t] += kernel(r, h).sum()
                viscosity[t] += viscosity_laplacian_np(r, h).sum()
    samples = len(offsets) ** 2
    density *= particle_mass / samples
    viscosity *= particle_mass / rest_density / samples
    density[-1] = viscosity[-1] = 0.0
    pressure = -np.gradient(density, distances)
    return distances, density, viscosity, pressure


def compute_wall_gradient_table(
    spacing: float, h: float, particle_mass: float, gradient=spiky_gradient_np
) -> np.ndarray:
    """grad_wall(d) = -m sum_j grad W_spiky(x - x_j) . n [kg/m^4], (TABLE_SIZE,), over the same virtual lattice.

    The boundary term of a pressure solver that uses the spiky gradient (``fluid.dfsph``): the wall's particles
    contribute sum_j m grad W = -grad_wall(d) n to a fluid particle at distance d along the wall's normal n (towards
    the fluid), so the wall pushes back along n. Consistent with that solver's fluid-fluid gradient, where
    ``press_wall`` is the derivative of the poly6 density.
    """
    distances, wall, offsets = wall_lattice(spacing, h)
    table = np.zeros(TABLE_SIZE)
    for ox in offsets:
        for oy in offsets:
            for t, d in enumerate(distances):
                table[t] -= gradient(np.array([ox, oy, d]) - wall, h)[:, 2].sum()
    table *= particle_mass / len(offsets) ** 2
    table[-1] = 0.0
    return table


@wp.func
def lookup_wall_table(table: wp.array(dtype=float), d: float, inv_step: float):
    """Linear interpolation of a wall table at distance ``d`` [m]; zero at and beyond the support."""
    q = wp.max(d, 0.0) * inv_step
    last = table.shape[0] - 1
    if q >= float(last):
        return 0.0
    k = int(q)
    t = q - float(k)
    return table[k] * (1.0 - t) + table[k + 1] * t


def compute_edge_tables(spacing: float, h: float, particle_mass: float, kernel=poly6_np, gradient=spiky_gradient_np):
    """Where two box walls meet, the overlap of their virtual lattices: the quarter space behind both, which the two
    plane tables count twice. Returns (rho_edge [kg/m^3], grad_edge [kg/m^4]), each (TABLE_SIZE, TABLE_SIZE) over the
    distances (d_a, d_b) to the two walls in [0, h]: the overlap's density, and -m sum grad W_spiky . n_a, its
    gradient along wall a's normal (along b's it is grad_edge[j, i] by symmetry). A particle near an edge has
    rho = rho_wall(d_a) + rho_wall(d_b) - rho_edge(d_a, d_b), and the gradients likewise (``fluid.dfsph``). The
    three-wall corner's octant, counted once too few, is left out: its nearest point lies 0.87 h from a particle at
    rest in the corner, 1.6 % of W(0)."""
    distances = np.linspace(0.0, h, TABLE_SIZE)
    k = int(np.ceil(h / spacing)) + 1
    depth = -np.arange(0, k + 1) * spacing
    lateral = np.arange(-k, k + 1) * spacing
    ga, gb, gz = np.meshgrid(depth, depth, lateral, indexing="ij")
    wall = np.stack([ga.ravel(), gb.ravel(), gz.ravel()], axis=1)
    offsets = (np.arange(4) + 0.5) / 4.0 * spacing
    da, db = np.meshgrid(distances, distances, indexing="ij")
    density = np.zeros((TABLE_SIZE, TABLE_SIZE))
    grad = np.zeros((TABLE_SIZE, TABLE_SIZE))
    for oz in offsets:
        x = np.stack([da, db, np.full_like(da, oz)], axis=-1)[:, :, None, :] - wall[None, None]
        density += kernel(np.linalg.norm(x, axis=-1), h).sum(-1)
        grad -= gradient(x, h)[..., 0].sum(-1)
    density *= particle_mass / len(offsets)
    grad *= particle_mass / len(offsets)
    density[-1, :] = density[:, -1] = 0.0
    grad[-1, :] = grad[:, -1] = 0.0
    return density, grad


@wp.func
def lookup_edge_table(table: wp.array2d(dtype=float), da: float, db: float, inv_step: float):
    """Bilinear interpolation of an edge table at distances (da, db) [m]; zero at and beyond the support."""
    last = table.shape[0] - 1
    qa = wp.max(da, 0.0) * inv_step
    qb = wp.max(db, 0.0) * inv_step
    if qa >= float(last) or qb >= float(last):
        return 0.0
    ka = int(qa)
    kb = int(qb)
    ta = qa - float(ka)
    tb = qb - float(kb)
    low = table[ka, kb] * (1.0 - tb) + table[ka, kb + 1] * tb
    high = table[ka + 1, kb] * (1.0 - tb) + table[ka + 1, kb + 1] * tb
    return low * (1.0 - ta) + high * ta
