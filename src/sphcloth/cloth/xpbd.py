"""The cloth's constraint phase: XPBD (Macklin, Müller, Chentanez, "XPBD: Position-Based Simulation of Compliant
Constrained Dynamics", MIG 2016) and strain limiting (Provot, "Deformation Constraints in a Mass-Spring Model to
Describe Rigid Cloth Behavior", Graphics Interface 1995).

After the cloth's integration (``mass_spring.integrate_cloth``, which for an XPBD cloth has no springs and is the
prediction x* = x + dt (d v + dt a_ext), with the fluid's forces in a_ext), each step

1. writes the step's displacement dx = v dt;
2. XPBD cloths: ``iterations`` Gauss-Seidel sweeps over their springs as distance constraints of compliance 1 / k
   [m/N] and their bending stencils (``bending``) as linear constraints of compliance A_v / D, with the Lagrange
   multipliers zeroed each step (Macklin 2016, eq. 18): stiff springs need no smaller step;
3. strain limiting, for every cloth with a finite ``max_strain`` or ``max_compression``: ``strain_iterations`` sweeps
   that shorten each triangle edge longer than (1 + max_strain) x rest (and lengthen one shorter than
   (1 - max_compression) x rest) to that bound, moving its two vertices against each other in proportion to their
   inverse masses, so the corrections carry no linear momentum; pinned vertices never move;
4. writes x = x0 + dx (held in the box) and v = dx / dt, so the velocity follows every correction.

The solver works on dx, not on x: float32 positions 1.5 m from the origin are 0.12 um apart, a step's g dt^2 is 0.4 um.
Constraints are coloured so that no two in a colour share a vertex; each colour is one launch and may be split over
CPU threads.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .mass_spring import clamp_to_box


def color_constraints(vertices: np.ndarray, vertex_count: int) -> np.ndarray:
    """A colour per constraint such that no two of one colour share a vertex (vertices (m, k), -1 for unused slots).

    Each colour is a maximal independent set, grown in rounds: among the constraints still free to take the colour,
    those that are the lowest-numbered at every vertex they touch take it (the set of winners shares no vertex).
    """
    m = len(vertices)
    color = np.full(m, -1, np.int64)
    v = np.where(vertices < 0, vertex_count, vertices)
    c = 0
    while np.any(color < 0):
        taken = np.zeros(vertex_count + 1, bool)
        candidates = np.flatnonzero(color < 0)
        while len(candidates):
            vc = v[candidates]
            free = ~np.any(taken[vc] & (vc < vertex_count), axis=1)
            candidates, vc = candidates[free], vc[free]
            if not len(candidates):
                break
            lowest = np.full(vertex_count + 1, m)
            np.minimum.at(lowest, vc.ravel(), np.repeat(candidates, vc.shape[1]))
            wins = np.all((lowest[vc] == candidates[:, None]) | (vc == vertex_count), axis=1)
            winners = candidates[wins]
            color[winners] = c
            taken[v[winners].ravel()] = True
            candidates = candidates[~wins]
        c += 1
    return color


def color_order(color: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Constraints sorted by colour (stable) and the colours' offsets into that order."""
    order = np.argsort(color, kind="stable")
    counts = np.bincount(color, minlength=int(color.max(initial=-1)) + 1)
    return order, [0, *np.cumsum(counts).tolist()]


@wp.struct
class ClothDisplacement:
    """The cloth under its constraints: start positions ``x`` [m], inverse masses ``inv_mass`` [1/kg] and the step's
    displacement ``dx`` [m], which the sweeps correct."""

    x: wp.array(dtype=wp.vec3)
    inv_mass: wp.array(dtype=float)
    dx: wp.array(dtype=wp.vec3)


@wp.struct
class EdgeList:
    """Edges between two vertices (``pair``) with their rest lengths [m] (``rest``), in colour order."""

    pair: wp.array(dtype=wp.vec2i)
    rest: wp.array(dtype=float)


@wp.struct
class DistanceConstraints:
    """XPBD distance constraints: their edges, compliance 1 / k [m/N] and the step's Lagrange multipliers
    [N s^2]."""

    edges: EdgeList
    compliance: wp.array(dtype=float)
    multiplier: wp.array(dtype=float)


@wp.struct
class StrainLimits:
    """Strain-limited edges and each one's largest stretch and compression (fractions of its rest length)."""

    edges: EdgeList
    max_strain: wp.array(dtype=float)
    max_compression: wp.array(dtype=float)


@wp.struct
class Tethers:
    """Long-range attachments: vertex i's pins ``pin[start[i]:start[i + 1]]`` and the farthest it may be from each
    [m]."""

    start: wp.array(dtype=int)
    pin: wp.array(dtype=int)
    length: wp.array(dtype=float)


@wp.func
def eval_edge(cloth: ClothDisplacement, edges: EdgeList, j: int):
    """Edge j's vertices a, b, their inverse masses, and x_b - x_a [m] after the displacement with its length
    (relative positions first: float32 positions a metre from the origin would swamp the step's motion)."""
    a = edges.pair[j][0]
    b = edges.pair[j][1]
    e = (cloth.x[b] - cloth.x[a]) + (cloth.dx[b] - cloth.dx[a])
    return a, b, cloth.inv_mass[a], cloth.inv_mass[b], e, wp.length(e)


@wp.func
def apply_edge_shift(cloth: ClothDisplacement, a: int, b: int, shift_a: wp.vec3, shift_b: wp.vec3):
    cloth.dx[a] = cloth.dx[a] + shift_a
    cloth.dx[b] = cloth.dx[b] + shift_b


@wp.kernel
def compute_cloth_displacement(
    index_offset: int,
    cloth_v: wp.array(dtype=wp.vec3),
    dt: float,
    cloth_dx: wp.array(dtype=wp.vec3),
):
    """dx = v dt [m] of the integrated step."""
    i = wp.tid() + index_offset
    cloth_dx[i] = cloth_v[i] * dt


@wp.kernel
def solve_cloth_distance(index_offset: int, begin: int, dt: float, c: DistanceConstraints, cloth: ClothDisplacement):
    """XPBD distance constraint |x_b - x_a| = rest [m] of compliance alpha = 1 / k [m/N] (one colour)."""
    j = wp.tid() + index_offset + begin
    a, b, wa, wb, e, length = eval_edge(cloth, c.edges, j)
    alpha = c.compliance[j] / (dt * dt)
    if wa + wb == 0.0 or length < 1.0e-12:
        return
    dl = (c.edges.rest[j] - length - alpha * c.multiplier[j]) / (wa + wb + alpha)
    c.multiplier[j] = c.multiplier[j] + dl
    n = e / length
    apply_edge_shift(cloth, a, b, -((wa * dl) * n), (wb * dl) * n)


@wp.kernel
def solve_cloth_strain_limit(index_offset: int, begin: int, c: StrainLimits, cloth: ClothDisplacement):
    """Provot's correction: an edge outside [(1 - max_compression), (1 + max_strain)] x rest is brought to the bound."""
    j = wp.tid() + index_offset + begin
    a, b, wa, wb, e, length = eval_edge(cloth, c.edges, j)
    if wa + wb == 0.0:
        return
    longest = (1.0 + c.max_strain[j]) * c.edges.rest[j]
    shortest = (1.0 - c.max_compression[j]) * c.edges.rest[j]
    target = length
    if length > longest:
        target = longest
    elif length < shortest:
        target = shortest
    if target == length or length < 1.0e-12:
        return
    # mass-weighted: m_a dx_a + m_b dx_b = 0
    shift = ((length - target) / (wa + wb)) * (e / length)
    apply_edge_shift(cloth, a, b, wa * shift, -(wb * shift))


@wp.kernel
def solve_cloth_tethers(index_offset: int, tethers: Tethers, cloth: ClothDisplacement):
    """Long-range attachments (Kim, Chentanez, Müller, "Long Range Attachments", SCA 2012): a free vertex no farther
    from each of its nearest pins than (1 + max_strain) x their rest distance [m]; only the vertex moves (the pin is
    held), so every vertex is independent and the whole sheet's stretch is bounded in one pass."""
    i = wp.tid() + index_offset
    if cloth.inv_mass[i] == 0.0:
        return
    dx = cloth.dx[i]
    for k in range(tethers.start[i], tethers.start[i + 1]):
        p = tethers.pin[k]
        d = (cloth.x[i] - cloth.x[p]) + (dx - cloth.dx[p])
        length = wp.length(d)
        if length > tethers.length[k]:
            dx = dx - ((length - tethers.length[k]) / length) * d
    cloth.dx[i] = dx


@wp.kernel
def apply_cloth_displacement(
    index_offset: int,
    cloth_x: wp.array(dtype=wp.vec3),
    cloth_dx: wp.array(dtype=wp.vec3),
    domain_lower: wp.vec3,
    domain_upper: wp.vec3,
    dt: float,
    cloth_x_out: wp.array(dtype=wp.vec3),
    cloth_v_out: wp.array(dtype=wp.vec3),
):
    """x = x0 + dx, held in the box as the integration holds it, and v = dx / dt [m/s]."""
    i = wp.tid() + index_offset
    dx = cloth_dx[i]
    x_new = cloth_x[i] + dx
    x_box = clamp_to_box(x_new, domain_lower, domain_upper)
    cloth_x_out[i] = x_box
    cloth_v_out[i] = (dx + (x_box - x_new)) / dt
