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

from .sph_kernels import poly6_np, viscosity_laplacian_np

TABLE_SIZE = 64


def lattice_kernel_sum(spacing: float, h: float) -> float:
    """sum_j W_poly6 over an infinite cubic lattice of ``spacing`` around a lattice site (self included) [1/m^3]."""
    k = int(np.ceil(h / spacing)) + 1
    r = np.arange(-k, k + 1) * spacing
    gx, gy, gz = np.meshgrid(r, r, r, indexing="ij")
    return float(poly6_np(np.sqrt(gx**2 + gy**2 + gz**2), h).sum())


def compute_wall_tables(spacing: float, h: float, particle_mass: float, rest_density: float):
    """Return (distances [m], rho_wall [kg/m^3], visc_wall [1/m^2], press_wall [kg/m^4]), each (TABLE_SIZE,)."""
    distances = np.linspace(0.0, h, TABLE_SIZE)
    k = int(np.ceil(h / spacing)) + 1
    lateral = np.arange(-k, k + 1) * spacing
    depth = -np.arange(0, k + 1) * spacing
    gx, gy, gz = np.meshgrid(lateral, lateral, depth, indexing="ij")
    wall = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    offsets = (np.arange(4) + 0.5) / 4.0 * spacing
    density = np.zeros(TABLE_SIZE)
    viscosity = np.zeros(TABLE_SIZE)
    for ox in offsets:
        for oy in offsets:
            for t, d in enumerate(distances):
                r = np.linalg.norm(np.array([ox, oy, d]) - wall, axis=1)
                density[t] += poly6_np(r, h).sum()
                viscosity[t] += viscosity_laplacian_np(r, h).sum()
    samples = len(offsets) ** 2
    density *= particle_mass / samples
    viscosity *= particle_mass / rest_density / samples
    density[-1] = viscosity[-1] = 0.0
    pressure = -np.gradient(density, distances)
    return distances, density, viscosity, pressure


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
