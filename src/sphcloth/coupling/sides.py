"""A particle's side of the cloth, as both couplings record it, and what follows from it for the fluid's sums.

``fluid_cloth_side`` = 4 t + 2 c + s: t the particle's nearest triangle, c = 1 while it is in contact (within h, its
projection inside the sheet's border), s = 1 on the side the triangle's normal points to. Sheets are consistently
oriented (``cloth.sheet``, ``cloth.mesh``), so s means the same side anywhere on one sheet. This module imports no
other of the package's, so that the fluid's kernels can use it.
"""

import warp as wp

NO_SIDE = -1
FAR = 1.0e9
"""Distance [m] of a particle with no cloth within h."""


@wp.func
def side_code(t: int, in_contact: int, side: int):
    """``fluid_cloth_side`` of a particle whose nearest triangle is t: 4 t + 2 in_contact + side."""
    return 4 * t + 2 * in_contact + side


@wp.func
def side_triangle(code: int):
    return code / 4


@wp.func
def side_in_contact(code: int):
    return (code / 2) % 2


@wp.func
def side_bit(code: int):
    return code % 2


@wp.func
def separated_by_cloth(code_i: int, code_j: int, cloth_tri_sheet: wp.array(dtype=int)):
    """Whether the sheet lies between particles i and j: both in contact with the same sheet, on opposite sides.

    A sheet is a wall to the fluid on each side of it (its virtual particles, the wall tables, fill the half-space
    behind it), so a neighbour across it must not count as well: with fluid on both sides, a particle against the sheet
    summed the far side's particles and the wall's, 1.5 rho0 at rest, and its pressure threw it off at several m/s
    (fold at 65,536 particles, where the loose sheet lands in the water in the lower one's bag). The relation is
    symmetric, so the pressure and viscous forces it leaves out cancel in pairs. Two particles across a sheet less than
    h apart are both within h of it, hence both in contact, unless one is beyond a border edge: fluid going round a
    sheet's edge still mixes."""
    if code_i < 0 or code_j < 0:
        return False
    if side_in_contact(code_i) == 0 or side_in_contact(code_j) == 0 or side_bit(code_i) == side_bit(code_j):
        return False
    return cloth_tri_sheet[side_triangle(code_i)] == cloth_tri_sheet[side_triangle(code_j)]
