"""Cloth-surface geometry shared by the couplings, the wet cloth, the cloth's self-collision and the pressure solvers.

A particle's contact with the cloth is kept per particle as a distance [m] (``FAR`` where there is none) and a side
code (``fluid_cloth_side`` = 4 t + 2 c + s: t the particle's nearest triangle, c = 1 while it is in contact, s = 1 on
the side t's normal points to; ``NO_SIDE`` with no triangle near). The functions here read and write that code, and
give the points, weights and normals on a triangle that both couplings' forces and reactions are built from.
"""

import warp as wp

NO_SIDE = -1
"""``fluid_cloth_side`` of a particle with no cloth triangle near."""
FAR = 1.0e9
"""``fluid_cloth_distance`` [m] of a particle out of contact with the cloth."""


@wp.struct
class FluidContact:
    """One state's fluid as the cloth contact kernels read it: the active particle count, positions [m], and each
    particle's distance to the cloth [m] (``FAR`` out of contact) and side code."""

    active_count: wp.array(dtype=int)
    x: wp.array(dtype=wp.vec3)
    cloth_distance: wp.array(dtype=float)
    cloth_side: wp.array(dtype=int)


@wp.struct
class ClothArrays:
    """One state's cloth as the contact kernels read it: vertex positions [m] and velocities [m/s], and the triangles'
    vertex indices, sheets and border edges (``Model.cloth_tri_sheet``, ``cloth_tri_boundary``)."""

    x: wp.array(dtype=wp.vec3)
    v: wp.array(dtype=wp.vec3)
    tri: wp.array(dtype=wp.vec3i)
    tri_sheet: wp.array(dtype=int)
    tri_boundary: wp.array(dtype=int)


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
def in_cloth_contact(i: int, active_count: wp.array(dtype=int), fluid_cloth_distance: wp.array(dtype=float)):
    """True where particle i is active and in contact with the cloth (its distance is not ``FAR``)."""
    if i >= active_count[0]:
        return False
    return not fluid_cloth_distance[i] >= FAR


@wp.func
def start_cloth_distance(fluid: FluidContact, i: int):
    """What a coupling's distance kernel starts row i with: its distance reset to ``FAR`` (no contact until the kernel
    finds one), then whether the row is active, its position [m] and the side code it kept from the last step."""
    fluid.cloth_distance[i] = FAR
    return i < fluid.active_count[0], fluid.x[i], fluid.cloth_side[i]


@wp.func
def triangle_points(cloth_x: wp.array(dtype=wp.vec3), v: wp.vec3i):
    """The corners of the cloth triangle with vertices v [m]."""
    return cloth_x[v[0]], cloth_x[v[1]], cloth_x[v[2]]


@wp.func
def closest_point_weights(a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3):
    """Barycentric weights (wa, wb, wc) of the point of triangle abc closest to p (Ericson 2005, 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return wp.vec3(1.0, 0.0, 0.0)
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return wp.vec3(0.0, 1.0, 0.0)
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return wp.vec3(1.0 - v, v, 0.0)
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return wp.vec3(0.0, 0.0, 1.0)
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return wp.vec3(1.0 - w, 0.0, w)
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return wp.vec3(0.0, 1.0 - w, w)
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return wp.vec3(1.0 - v - w, v, w)


@wp.func
def weighted(w: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    return w[0] * a + w[1] * b + w[2] * c


@wp.func
def triangle_normal(a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """Unit normal of triangle abc (right-handed); the same bits wherever it is evaluated."""
    n = wp.cross(b - a, c - a)
    return n / wp.length(n)


DEGENERATE_NORMAL = wp.constant(1.0e-20)
"""Length of (b - a) x (c - a) below which a triangle has no normal (``triangle_unit_normal``)."""


@wp.func
def triangle_unit_normal(a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """``triangle_normal``'s two steps, split to catch a degenerate triangle before the division (the same bits): the
    unit normal of triangle abc and |(b - a) x (c - a)|; below ``DEGENERATE_NORMAL`` the normal is left undivided and
    the caller skips the triangle."""
    n = wp.cross(b - a, c - a)
    n_len = wp.length(n)
    if n_len < DEGENERATE_NORMAL:
        return n, n_len
    return n / n_len, n_len


@wp.func
def outside_border(a: wp.vec3, b: wp.vec3, c: wp.vec3, n: wp.vec3, p: wp.vec3, border: int):
    """True when p (in the triangle's plane) lies beyond one of the triangle's border edges (bit k of ``border``: the
    edge opposite vertex k is on the sheet's border)."""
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


@wp.func
def contact_normal(x: wp.vec3, q: wp.vec3, d: float, n_side: wp.vec3, h: float):
    """Unit direction from the cloth point q towards the kept side: from q to the particle x while it is on that side
    (d >= 0), the reverse when it has leaked (d < 0), and the face normal turned to that side (``n_side``) where x
    lies on the surface."""
    r = x - q
    length = wp.length(r)
    if length < 1.0e-6 * h:
        return n_side
    if d < 0.0:
        return -r / length
    return r / length


@wp.func
def side_normal(cloth_x: wp.array(dtype=wp.vec3), v: wp.vec3i, code: int):
    """Unit normal of triangle v turned to the side named by ``code``."""
    a = cloth_x[v[0]]
    n = wp.normalize(wp.cross(cloth_x[v[1]] - a, cloth_x[v[2]] - a))
    if side_bit(code) == 0:
        n = -n
    return n
