"""The fluid step's constants, the search of the grid its neighbour sums run over and the per-particle mass helpers
every package with SPH sums shares (the pressure solvers in ``fluid``, the cloth couplings in ``coupling``, the
colliders in ``collision``)."""

import warp as wp

from ..grid import GridTable, grid_cell_coord, grid_neighbor_spans


@wp.struct
class FluidParams:
    """Constants of the fluid step (SI units)."""

    particle_mass: float
    spacing: float
    h: float
    rest_density: float
    stiffness: float
    viscosity: float
    gravity: wp.vec3
    domain_lower: wp.vec3
    domain_upper: wp.vec3
    dt: float
    contact_speed: float
    poly6_coefficient: float
    spiky_coefficient: float
    viscosity_coefficient: float
    wall_table_inv_step: float
    variable_mass: int
    """1 where particles have masses of their own (``fluid_mass``, wet cloth), else 0: all particle_mass."""
    cubic_coefficient: float
    cubic_gradient_coefficient: float


@wp.func
def neighbor_mass_share(p: FluidParams, fluid_mass_share: wp.array(dtype=float), j: int):
    """m_j / particle_mass (``fluid_mass_share``, computed once a step): exactly 1.0 (an exact factor) unless particles
    have masses of their own."""
    if p.variable_mass != 0:
        return fluid_mass_share[j]
    return 1.0


@wp.func
def fluid_particle_mass(p: FluidParams, fluid_mass: wp.array(dtype=float), i: int):
    """m_i [kg]."""
    if p.variable_mass != 0:
        return fluid_mass[i]
    return p.particle_mass


@wp.func
def fluid_neighbor_spans(grid: GridTable, x: wp.vec3):
    """The nine row spans of grid points around x [m] (``grid.grid_neighbor_spans``)."""
    c = grid_cell_coord(grid.params, x)
    begin, end = grid_neighbor_spans(grid, c)
    return begin, end
