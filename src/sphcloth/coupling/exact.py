"""Exact particle-cloth coupling: the closest point of the cloth surface, forces at that point, and no crossing.

The method of Harada 2007 (``harada2007.py``) approximates a particle's distance to the cloth by the plane of the
triangle whose centroid is nearest (eq. 5-6), which assumes small, nearly uniform triangles. Here:

1. Distance. Warp's BVH over the cloth's current triangles (a ``wp.Mesh`` per state, refit every step) gives the
   closest triangle within h (``wp.mesh_query_point_no_sign``); the closest point q of that triangle to the particle
   x, on its face, an edge or a vertex, and its barycentric weights w come from ``closest_point_weights`` (Ericson,
   *Real-Time Collision Detection*, 2005, 5.1.5). The distance is |x - q|, signed towards the particle's kept side.
2. Forces (the kernels of ``contact``, shared with ``harada2007``). Eq. 7-9 act along n = (x - q) / |x - q| (the
   face normal where x lies on the face), oriented towards the kept side; the cloth's velocity at q is sum_k w_k v_k.
   The reaction -f goes to the triangle's vertices by the same weights (eq. 10-11 with w_k instead of a third each), so
   linear momentum is exchanged exactly and the normal force acts along the line from q to x (no torque). The penalty
   uses the reduced mass of the particle and the point q, whose inverse mass is sum_k w_k^2 / m_k (each vertex shared
   among its contacts, as in ``harada2007``).
3. No crossing. After the fluid's integration, each particle that had a triangle within h moves, in the frame of the
   cloth, from x_old + (cloth displacement at q) to x_new; a ray cast along that segment against the cloth at its new
   positions finds any triangle the particle would pass through within the step. Such a particle is stopped just
   short of the surface on its side (``CROSSING_GAP`` of the spacing) and its velocity into the surface, relative to
   the cloth there, is removed by an inelastic impulse whose opposite goes to the hit triangle's vertices. A particle
   farther than h cannot reach the cloth in one step (CFL: |v| dt <= 0.4 h). Crossings back towards the kept side (a
   particle that leaked being pushed home) are let through.

Sides (``fluid_cloth_side`` = 4 t + 2 c + s, as in ``harada2007``): the side is observed from the angle-weighted
pseudo-normal at q (right on faces, edges and vertices alike, where one face's plane may disagree at a fold), and kept
while the particle stays in contact. Across a change of closest triangle it is kept only if the particle is past the
kept triangle's plane too (as in ``harada2007``) and the two triangles face the same way: a mesh made consistently
oriented (``cloth.mesh``) has two sides as a whole, and the swept test keeps particles from crossing, but where the
sheet bends sharply or a flap has turned over onto it a particle can face the other side of the new triangle without
having crossed anything; there it is observed anew. A particle observed on the other side than its kept one has leaked
(negative distance, counted) if it is near enough to have crossed within the step (``LEAK_REACH``); farther, the kept
side was wrong, and it is observed anew. As in ``harada2007`` a particle whose projection falls beyond a border edge of
its closest triangle feels no force (fluid falls past a sheet's edges). Both methods give the same per-particle
outputs (``fluid_cloth_distance``, ``fluid_cloth_side``) to the density and the fluid forces.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..core.fluid_params import FluidParams, fluid_particle_mass
from ..core.surface import (
    DEGENERATE_NORMAL,
    NO_SIDE,
    ClothArrays,
    FluidContact,
    closest_point_weights,
    outside_border,
    side_bit,
    side_code,
    side_in_contact,
    side_normal,
    side_triangle,
    start_cloth_distance,
    triangle_points,
    triangle_unit_normal,
    weighted,
)
from .contact import ContactCoupling

CROSSING_GAP = 0.05
"""How far short of the surface a particle stopped at the cloth is left, as a fraction of the spacing."""

LEAK_REACH = wp.constant(0.5)
"""How far past the cloth [fraction of h] a particle on the other side from its kept one can be and still have
crossed within the step: at the CFL bound a particle moves 0.4 h a step at the speed of sound. Farther, its kept side
was not what it faces (see ``compute_closest_cloth_point``) and it is observed anew."""


@wp.kernel
def compute_closest_cloth_point(index_offset: int, h: float, mesh: wp.uint64, cloth: ClothArrays, fluid: FluidContact):
    """Closest cloth triangle within h, the exact distance [m] signed towards the kept side, and the side code (into
    ``fluid``)."""
    i = wp.tid() + index_offset
    active, x, kept = start_cloth_distance(fluid, i)
    if not active:
        return
    # the side from the angle-weighted pseudo-normal at the closest point (Baerentzen and Aanaes 2005): right at edges
    # and vertices too, where one face's normal can disagree with the other side of a fold
    query = wp.mesh_query_point_sign_normal(mesh, x, h)
    if not query.result:
        fluid.cloth_side[i] = NO_SIDE
        return
    t = query.face
    a, b, c = triangle_points(cloth.x, cloth.tri[t])
    n, n_len = triangle_unit_normal(a, b, c)
    if n_len < DEGENERATE_NORMAL:
        return
    wq = closest_point_weights(a, b, c, x)
    q = weighted(wq, a, b, c)
    r = x - q
    observed = int(0)
    if query.sign >= 0.0:
        observed = 1
    if wp.length(r) >= h or outside_border(a, b, c, n, x - wp.dot(n, x - a) * n, cloth.tri_boundary[t]):
        fluid.cloth_side[i] = side_code(t, 0, observed)
        return
    # While the particle stays in contact it keeps its side (the swept test stops it crossing), and a particle observed
    # on the other side has leaked; but only where it could have crossed. When the closest triangle changes, the side
    # carries over only if the particle is past the kept triangle's plane too (as in harada2007) and the two triangles
    # face the same way: where the sheet bends sharply or has folded over (a flap turned onto the sheet), a particle
    # can face the other side of the new triangle without having crossed anything, and kept, that side would read as a
    # leak that the penalty pushes through the cloth. On the same triangle, where q lies on an edge or a vertex and the
    # pseudo-normal disagrees with the kept side, it is observed anew too: in a crumpled region the pseudo-normal
    # averages faces of opposite orientation, and its sign can flip from one step to the next for a particle that
    # stays put. A particle that did cross the face itself is past its plane with q inside: that is a leak (the swept
    # test should have stopped it), kept and counted. But only within the reach of one step (``LEAK_REACH``): a side
    # adopted at an edge of a fold, where the pseudo-normal averages faces of opposite orientation, can disagree with
    # the face that the particle then faces, with no crossing.
    side = observed
    if kept >= 0 and side_in_contact(kept) == 1 and cloth.tri_sheet[side_triangle(kept)] == cloth.tri_sheet[t]:
        kt = side_triangle(kept)
        if kt == t:
            if wp.min(wq[0], wp.min(wq[1], wq[2])) > 0.0 or side_bit(kept) == observed:
                side = side_bit(kept)
        else:
            kv = cloth.tri[kt]
            ka = cloth.x[kv[0]]
            kn = wp.cross(cloth.x[kv[1]] - ka, cloth.x[kv[2]] - ka)
            past_kept = (wp.dot(kn, x - ka) >= 0.0) != (side_bit(kept) == 1)
            if past_kept and wp.dot(kn, n) > 0.0:
                side = side_bit(kept)
    d = wp.length(r)
    if side != observed and d >= LEAK_REACH * h:
        side = observed
    fluid.cloth_side[i] = side_code(t, 1, side)
    if side != observed:
        d = -d  # on the far side from the kept one: a leak
    fluid.cloth_distance[i] = d


@wp.kernel
def compute_fluid_cloth_crossing(
    index_offset: int,
    dt: float,
    gap: float,
    mesh: wp.uint64,
    active_count: wp.array(dtype=int),
    fluid_cloth_side: wp.array(dtype=int),
    cloth_x_old: wp.array(dtype=wp.vec3),
    cloth_x_new: wp.array(dtype=wp.vec3),
    cloth_tri: wp.array(dtype=wp.vec3i),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_crossing_face: wp.array(dtype=int),
):
    """Each particle that would pass through the cloth within the step is stopped just short of it, on its side, and
    the triangle it hit is kept for ``solve_fluid_cloth_crossing`` (-1 if none). Thread i writes row i only."""
    i = wp.tid() + index_offset
    fluid_crossing_face[i] = -1
    if i >= active_count[0]:
        return
    code = fluid_cloth_side[i]
    if code < 0:
        return
    x_new = fluid_x[i]
    x_old = x_new - fluid_v[i] * dt  # symplectic Euler moved it by v dt
    v = cloth_tri[side_triangle(code)]
    a0, b0, c0 = triangle_points(cloth_x_old, v)
    a1, b1, c1 = triangle_points(cloth_x_new, v)
    moved = weighted(closest_point_weights(a0, b0, c0, x_old), a1 - a0, b1 - b0, c1 - c0)
    start = x_old + moved  # where the particle would be had it moved with the cloth
    segment = x_new - start
    length = wp.length(segment)
    if length < 1.0e-12:
        return
    direction = segment / length
    hit = wp.mesh_query_ray(mesh, start, direction, length)
    if not hit.result:
        return
    # which side of the hit face the particle comes from; crossings towards the kept side are let through
    from_side = wp.sign(-wp.dot(direction, hit.normal))
    n_from = hit.normal * from_side
    if wp.dot(n_from, side_normal(cloth_x_old, v, code)) < 0.0:
        return
    p0, p1, p2 = triangle_points(cloth_x_new, cloth_tri[hit.face])
    surface = weighted(closest_point_weights(p0, p1, p2, start + hit.t * direction), p0, p1, p2)
    fluid_x[i] = surface + n_from * gap
    fluid_crossing_face[i] = hit.face


@wp.kernel
def solve_fluid_cloth_crossing(
    p: FluidParams,
    fluid_mass: wp.array(dtype=float),
    active_count: wp.array(dtype=int),
    fluid_crossing_face: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    cloth: ClothArrays,
    cloth_inv_mass: wp.array(dtype=float),
    fluid_v: wp.array(dtype=wp.vec3),
    cloth_v: wp.array(dtype=wp.vec3),
    crossing_count: wp.array(dtype=int),
):
    """The velocity into the surface, relative to the cloth there, that each stopped particle loses to an inelastic
    impulse; its opposite goes to the hit triangle's vertices by the hit point's weights (momentum conserved). A
    scatter into shared vertices, in particle order: never split."""
    i = wp.tid()
    if i >= active_count[0]:
        return
    face = fluid_crossing_face[i]
    if face < 0:
        return
    wp.atomic_add(crossing_count, 0, 1)
    f = cloth.tri[face]
    p0, p1, p2 = triangle_points(cloth.x, f)
    x = fluid_x[i]
    # the particle was left on the face's normal through the hit point: the closest point gives back its weights
    w = closest_point_weights(p0, p1, p2, x)
    n_from = x - weighted(w, p0, p1, p2)
    n_len = wp.length(n_from)
    if n_len < 1.0e-20:
        return
    n_from = n_from / n_len
    vel = fluid_v[i]
    particle_mass = fluid_particle_mass(p, fluid_mass, i)
    approach = wp.dot(vel - weighted(w, cloth_v[f[0]], cloth_v[f[1]], cloth_v[f[2]]), n_from)
    if approach < 0.0:
        # an inelastic impact of the particle on the point of the cloth it hits: the impulse [kg m/s] that stops the
        # approach, through the pair's reduced mass (the point's inverse mass is sum_k w_k^2 / m_k)
        point_inv_mass = float(0.0)
        for k in range(3):
            point_inv_mass += w[k] * w[k] * cloth_inv_mass[f[k]]
        impulse = (-approach / (1.0 / particle_mass + point_inv_mass)) * n_from
        fluid_v[i] = vel + impulse / particle_mass
        for k in range(3):
            wp.atomic_sub(cloth_v, f[k], impulse * (w[k] * cloth_inv_mass[f[k]]))


class ExactCoupling(ContactCoupling):
    """The exact coupling's arrays and launches from its ``StepContext``: the BVHs, distance, forces, crossings.

    One ``wp.Mesh`` per state, over that state's cloth positions (no copy): each is refit when its positions are read.
    """

    name = "exact"
    kernel_modules = ("sphcloth.coupling.exact", "sphcloth.coupling.contact")
    closest_point = True
    """The distance is to the true closest point of the cloth surface, with its side (``contracts.Coupling``)."""

    def __init__(self, ctx):
        super().__init__(ctx)
        m = ctx.model
        indices = wp.array(m.cloth_tri_np.reshape(-1).astype(np.int32), dtype=int, device=ctx.device)
        self.meshes = {id(s): wp.Mesh(points=s.cloth_x, indices=indices) for s in (ctx.states)}
        self._indices = indices
        self.fluid_crossing_face = wp.zeros(m.fluid_particle_capacity, dtype=int, device=ctx.device)

    def mesh(self, state) -> wp.Mesh:
        return self.meshes[id(state)]

    def build(self, state_in, state_out):
        """Refit the BVH of the cloth in ``state_in`` (after a restore or a viewer's reset it may have moved)."""
        self.mesh(state_in).refit()

    def compute_distance(self, state_in, state_out):
        """The closest point of the cloth in ``state_in`` (its BVH) to each particle of the cell-ordered fluid in
        ``state_out``: distance and side."""
        cloth = [self.mesh(state_in).id, self.contact_arrays.cloth(state_in)]
        self.launch_distance(compute_closest_cloth_point, cloth, state_out)

    def solve_crossings(self, state_in, state_out):
        """After the fluid's integration: no particle of ``state_out`` passes through the cloth moved from
        ``state_in`` to ``state_out``."""
        ctx, m = self.ctx, self.ctx.model
        mesh = self.mesh(state_out)
        mesh.refit()
        cloth_new = self.contact_arrays.cloth(state_out)
        # the ray casts split over threads, the impulses into shared vertices in one launch
        ctx.launcher.launch_rows(
            compute_fluid_cloth_crossing,
            m.fluid_particle_capacity,
            inputs=[
                ctx.dt,
                CROSSING_GAP * m.fluid_spacing,
                mesh.id,
                state_out.fluid_active_count,
                state_out.fluid_cloth_side,
                state_in.cloth_x,
                state_out.cloth_x,
                m.cloth_tri,
                state_out.fluid_v,
            ],
            outputs=[state_out.fluid_x, self.fluid_crossing_face],
        )
        fluid = [state_out.fluid_active_count, self.fluid_crossing_face, state_out.fluid_x]
        ctx.launcher.launch_whole(
            solve_fluid_cloth_crossing,
            m.fluid_particle_capacity,
            inputs=[ctx.params, ctx.masses(state_out), *fluid, cloth_new, ctx.cloth_inv_mass],
            outputs=[state_out.fluid_v, state_out.cloth_v, ctx.stat_crossing_count],
        )

    def grids(self) -> tuple:
        """The uniform grids kept here (their overflow is checked every frame)."""
        return ()
