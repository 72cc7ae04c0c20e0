"""Wet cloth: fluid soaks into the cloth, weighs it down, wicks along it, drains down it and drips out of it.

After the porous-flow idea of Lenaerts, Adams and Dutré ("Porous flow in particle-based fluid simulations",
SIGGRAPH 2008), at the cloth's resolution: each cloth vertex holds water W_k [kg] up to its capacity C_k = absorbency
x its dry mass (saturation S_k = W_k / C_k); fluid particles carry a mass of their own (``State.fluid_mass``).

1. Absorption. A particle in contact with the cloth (closer than the rest spacing, on its side) gives
   dm = rate dt m0 (1 - S_q) to the closest point q of its triangle (S_q and the rate interpolated there by the
   barycentric weights w_k), split among the triangle's vertices by w_k; where the particles touching a vertex ask
   for more than its room C_k - W_k, every share is scaled down alike (``compute_absorption_factor``), so no vertex
   takes more than its room. A particle left with less than ``REMOVE_FRACTION`` of the nominal mass m0 gives the
   rest too and is removed at the next cell sort (``grid.UniformGrid.build``, ``alive``). The water absorbed brings
   its momentum: an inelastic merge, v_k <- (M_k v_k + dm v_i) / (M_k + dm).
2. Mass. Each vertex's inverse mass is 1 / (dry mass + W_k) in every cloth phase and in the coupling (pins stay 0).
3. Wicking and drainage, on the triangle edges with the cotangent weights kappa_ij = (cot a + cot b) / 2 of the rest
   shape (negative ones clamped to 0), a finite-volume form of the diffusion equation dc/dt = D lap c for the water
   per area c = rho_cap S (rho_cap = absorbency x areal density [kg/m^2]) plus a downhill flux of speed ``drainage``:
   the flux from i to j is F_ij = rho_cap kappa_ij (D (S_i - S_j) + u [(h_i - h_j)^+ S_i - (h_j - h_i)^+ S_j])
   [kg/s], h the height against gravity. F_ji = -F_ij exactly (the same products in the other order), so water is
   conserved to round-off. Explicit in ``substeps`` sub-steps a step (the diffusion limit dt_sub sum_j D rho_cap
   kappa_ij / C_i <= 1/2, drainage included at twice the rest edge's height), and limited: a vertex whose outflows
   would take more than it holds sends a share W_i / (dt_sub outflow) of each (the limiter of flux-corrected
   transport), so no vertex goes below zero whatever the step. Drainage fills the lowest vertices past saturation.
4. Dripping. A vertex holding more than ``drip_threshold`` x C_k by at least ``DRIP_FRACTION`` m0 releases a particle
   of mass min(excess, m0) one spacing below it (along gravity), with the vertex's velocity, into the next free
   particle slot (emitters and drips share the inactive tail; the model keeps slots for the water the cloth can
   hold). Water with no slot to go to waits in the cloth.

Total water, sum of the particles' masses plus sum_k W_k, is conserved step by step to float32 round-off
(tests/test_wetting.py). A scene whose cloths all have ``absorbency = 0`` builds none of this: no array, no launch,
the frames of a waterproof run unchanged.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import warp as wp

from ..core.surface import (
    FAR,
    ClothArrays,
    FluidContact,
    closest_point_weights,
    side_in_contact,
    side_triangle,
    triangle_points,
)
from .contact import ContactArrays

REMOVE_FRACTION = 0.05
"""A particle with less than this share of the nominal mass left gives the rest to the cloth and is removed."""
DRIP_FRACTION = 0.5
"""A vertex drips once its water above the threshold makes at least this share of a nominal particle: drips are
half a particle to a whole one (a cloth whose vertices hold less than that above the threshold drips only where
drainage gathers water past saturation)."""
MAX_SUBSTEPS = 64


@dataclasses.dataclass
class WetModel:
    """Static arrays of the wet cloth (``build_wet_model``), on the device.

    vertex_capacity C_k [kg], vertex_rate [1/s], vertex_drip [kg] (threshold x C_k): shape (V,). edge_start (V + 1,),
    edge_neighbor, edge_diffusion rho_cap D kappa [kg/s], edge_drainage rho_cap u kappa [kg/(s m)]: per vertex, its
    edges (both directions). substeps: wicking sub-steps a step. drip_slots: particle slots kept for drips.
    """

    vertex_capacity: wp.array
    vertex_rate: wp.array
    vertex_drip: wp.array
    edge_start: wp.array
    edge_neighbor: wp.array
    edge_diffusion: wp.array
    edge_drainage: wp.array
    substeps: int
    drip_slots: int
    capacity_np: np.ndarray


def cotangent_weights(x: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges (i < j) and kappa_ij = (cot a + cot b) / 2 of the angles opposite each (one for a border edge)."""
    edges, kappa = [], []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        u = x[tri[:, a]] - x[tri[:, c]]
        v = x[tri[:, b]] - x[tri[:, c]]
        cot = np.einsum("ij,ij->i", u, v) / np.maximum(np.linalg.norm(np.cross(u, v), axis=1), 1e-30)
        edges.append(np.sort(tri[:, [a, b]], axis=1))
        kappa.append(0.5 * cot)
    edges, kappa = np.concatenate(edges), np.concatenate(kappa)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    return unique, np.bincount(inverse.ravel(), weights=kappa, minlength=len(unique))


def build_wet_model(
    built, specs, vertex_offsets, vertex_mass, particle_mass: float, dt: float, fluid_budget: int, device
):
    """The WetModel of cloths ``built`` (``cloth.sheet.BuiltSheet`` and meshes) with ``specs`` (their ClothSpec), or
    None if every cloth is waterproof. Drip slots: enough for the water the cloth holds in the lightest drips, at most
    a quarter of the fluid's own particle budget (``fluid_budget``); water with no free row waits in the cloth."""
    if not any(s.absorbency > 0.0 for s in specs):
        return None
    nv = len(vertex_mass)
    capacity, rate, drip = np.zeros(nv), np.zeros(nv), np.zeros(nv)
    pairs, diffusion, drainage = [], [], []
    for b, offset, s in zip(built, vertex_offsets, specs, strict=True):
        rows = slice(offset, offset + len(b.x))
        capacity[rows] = s.absorbency * vertex_mass[rows]
        rate[rows] = s.absorption_rate
        drip[rows] = s.drip_threshold * capacity[rows]
        edges, kappa = cotangent_weights(b.x.astype(np.float64), b.tri)
        corners = b.x[b.tri].astype(np.float64)
        area = (
            0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).sum()
        )
        rho_cap = s.absorbency * float(np.sum(vertex_mass[rows])) / max(area, 1e-30)  # [kg/m^2]
        kappa = np.maximum(kappa, 0.0)
        pairs.append(edges + offset)
        diffusion.append(rho_cap * s.wicking * kappa)
        drainage.append(rho_cap * s.drainage * kappa)
    pairs = np.concatenate(pairs)
    diffusion, drainage = np.concatenate(diffusion), np.concatenate(drainage)
    src = np.concatenate([pairs[:, 0], pairs[:, 1]])
    dst = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.argsort(src, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=nv))]).astype(np.int32)
    both = lambda a: np.concatenate([a, a])[order].astype(np.float32)  # noqa: E731
    # sub-steps from the explicit limit, drainage at a height difference of twice the rest edge
    x_all = np.concatenate([b.x for b in built]).astype(np.float64)
    length = np.linalg.norm(x_all[pairs[:, 1]] - x_all[pairs[:, 0]], axis=1)
    rate_out = np.bincount(src, weights=np.concatenate([diffusion + 2 * drainage * length] * 2), minlength=nv)
    wet = capacity > 0
    worst = float(np.max(rate_out[wet] / capacity[wet])) if wet.any() else 0.0
    substeps = int(min(MAX_SUBSTEPS, max(1, math.ceil(2.0 * dt * worst))))
    held = float(capacity.sum())
    # every row is sorted and visited each step: a quarter of the fluid's budget at most (soaked-up particles free
    # their rows too)
    drip_slots = min(int(math.ceil(held / (DRIP_FRACTION * particle_mass))), int(fluid_budget) // 4) + 64
    f = lambda a: wp.array(np.asarray(a, np.float32), dtype=float, device=device)  # noqa: E731
    return WetModel(
        vertex_capacity=f(capacity),
        vertex_rate=f(rate),
        vertex_drip=f(drip),
        edge_start=wp.array(start, dtype=int, device=device),
        edge_neighbor=wp.array(dst[order].astype(np.int32), dtype=int, device=device),
        edge_diffusion=wp.array(both(diffusion), dtype=float, device=device),
        edge_drainage=wp.array(both(drainage), dtype=float, device=device),
        substeps=substeps,
        drip_slots=drip_slots,
        capacity_np=capacity,
    )


@wp.func
def saturation(water: float, capacity: float):
    """W / C; a waterproof vertex (C = 0) reads as full, so it takes nothing."""
    if capacity <= 0.0:
        return 1.0
    return water / capacity


@wp.func
def contact_weights(i: int, spacing: float, fluid: FluidContact, cloth: ClothArrays):
    """The vertices of the particle's triangle and the closest point's weights on it where it touches the cloth
    (0 <= d < spacing, on its side), else zero weights."""
    d = fluid.cloth_distance[i]
    code = fluid.cloth_side[i]
    if d >= spacing or d < 0.0 or d >= FAR or code < 0 or side_in_contact(code) == 0:
        return wp.vec3i(0), wp.vec3(0.0)
    v = cloth.tri[side_triangle(code)]
    a, b, c = triangle_points(cloth.x, v)
    return v, closest_point_weights(a, b, c, fluid.x[i])


@wp.kernel
def compute_absorption_demand(
    dt: float,
    nominal_mass: float,
    spacing: float,
    fluid: FluidContact,
    fluid_mass: wp.array(dtype=float),
    cloth: ClothArrays,
    cloth_water: wp.array(dtype=float),
    vertex_capacity: wp.array(dtype=float),
    vertex_rate: wp.array(dtype=float),
    fluid_absorb: wp.array(dtype=float),
    vertex_demand: wp.array(dtype=float),
):
    """Each touching particle's wish dm [kg] for the step, and its shares w_k dm summed per vertex (a scatter)."""
    i = wp.tid()
    fluid_absorb[i] = 0.0
    if i >= fluid.active_count[0]:
        return
    v, w = contact_weights(i, spacing, fluid, cloth)
    if w[0] + w[1] + w[2] <= 0.0:
        return
    s_q = float(0.0)
    r_q = float(0.0)
    for k in range(3):
        s_q += w[k] * saturation(cloth_water[v[k]], vertex_capacity[v[k]])
        r_q += w[k] * vertex_rate[v[k]]
    dm = wp.min(fluid_mass[i], r_q * dt * nominal_mass * wp.max(1.0 - s_q, 0.0))
    if dm <= 0.0:
        return
    fluid_absorb[i] = dm
    for k in range(3):
        wp.atomic_add(vertex_demand, v[k], w[k] * dm)


@wp.kernel
def compute_absorption_factor(
    index_offset: int,
    cloth_water: wp.array(dtype=float),
    vertex_capacity: wp.array(dtype=float),
    vertex_demand: wp.array(dtype=float),
    vertex_factor: wp.array(dtype=float),
):
    """The share of the asked water each vertex takes: all of it while there is room, else its room / the ask."""
    k = wp.tid() + index_offset
    demand = vertex_demand[k]
    room = wp.max(vertex_capacity[k] - cloth_water[k], 0.0)
    f = float(1.0)
    if demand > room:
        f = room / demand
    vertex_factor[k] = f


@wp.kernel
def apply_absorption(
    nominal_mass: float,
    spacing: float,
    fluid: FluidContact,
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_absorb: wp.array(dtype=float),
    cloth: ClothArrays,
    vertex_factor: wp.array(dtype=float),
    fluid_mass: wp.array(dtype=float),
    cloth_water: wp.array(dtype=float),
    vertex_gain: wp.array(dtype=float),
    vertex_momentum: wp.array(dtype=wp.vec3),
    absorbed_count: wp.array(dtype=int),
):
    """Move the granted water from each particle to its triangle's vertices, with its momentum; a particle left
    nearly empty gives all it has (a scatter: never split)."""
    i = wp.tid()
    if i >= fluid.active_count[0]:
        return
    dm = fluid_absorb[i]
    if dm <= 0.0:
        return
    v, w = contact_weights(i, spacing, fluid, cloth)
    give = wp.vec3(0.0)
    for k in range(3):
        give[k] = w[k] * dm * vertex_factor[v[k]]
    mass = fluid_mass[i]
    left = mass - (give[0] + give[1] + give[2])
    if left < REMOVE_FRACTION * nominal_mass:
        # the rest too, by the weights, so that what the particle loses is exactly what the vertices gain
        give = w * mass
        give[2] = mass - give[0] - give[1]
        left = 0.0
        wp.atomic_add(absorbed_count, 0, 1)
    fluid_mass[i] = left
    vel = fluid_v[i]
    for k in range(3):
        wp.atomic_add(cloth_water, v[k], give[k])
        wp.atomic_add(vertex_gain, v[k], give[k])
        wp.atomic_add(vertex_momentum, v[k], give[k] * vel)


@wp.kernel
def apply_absorbed_momentum(
    index_offset: int,
    cloth_dry_mass: wp.array(dtype=float),
    cloth_pinned_inv_mass: wp.array(dtype=float),
    cloth_water: wp.array(dtype=float),
    vertex_gain: wp.array(dtype=float),
    vertex_momentum: wp.array(dtype=wp.vec3),
    cloth_v: wp.array(dtype=wp.vec3),
):
    """v_k <- (M v_k + sum dm v_i) / (M + sum dm), M the vertex's mass before the step's water (pins stay put)."""
    k = wp.tid() + index_offset
    gain = vertex_gain[k]
    if gain <= 0.0 or cloth_pinned_inv_mass[k] == 0.0:
        return
    total = cloth_dry_mass[k] + cloth_water[k]
    cloth_v[k] = ((total - gain) * cloth_v[k] + vertex_momentum[k]) / total


@wp.struct
class WickingEdges:
    """The wet cloth's edges as the wicking kernels read them (``WetModel``): C_k [kg] per vertex, and per vertex its
    edges (both directions) from ``start[k]``, their other ends, rho_cap D kappa [kg/s] and rho_cap u kappa
    [kg/(s m)]."""

    vertex_capacity: wp.array(dtype=float)
    start: wp.array(dtype=int)
    neighbor: wp.array(dtype=int)
    diffusion: wp.array(dtype=float)
    drainage: wp.array(dtype=float)


@wp.func
def wicking_flux(
    i: int,
    e: int,
    down: wp.vec3,
    cloth_x: wp.array(dtype=wp.vec3),
    water: wp.array(dtype=float),
    edges: WickingEdges,
):
    """F_ij [kg/s] along edge e, from i to its other end j (see the module notes); F_ji = -F_ij exactly."""
    j = edges.neighbor[e]
    capacity = edges.vertex_capacity
    s_i = saturation(water[i], capacity[i])
    s_j = saturation(water[j], capacity[j])
    if capacity[i] <= 0.0 or capacity[j] <= 0.0:
        return 0.0
    dh = wp.dot(down, cloth_x[j] - cloth_x[i])  # h_i - h_j: how far i lies above j
    return edges.diffusion[e] * (s_i - s_j) + edges.drainage[e] * (wp.max(dh, 0.0) * s_i - wp.max(-dh, 0.0) * s_j)


@wp.kernel
def compute_wicking_limit(
    index_offset: int,
    dt: float,
    down: wp.vec3,
    cloth_x: wp.array(dtype=wp.vec3),
    water: wp.array(dtype=float),
    edges: WickingEdges,
    vertex_factor: wp.array(dtype=float),
):
    """The share of its outflows each vertex can send in the sub-step without going below zero."""
    i = wp.tid() + index_offset
    out = float(0.0)
    for e in range(edges.start[i], edges.start[i + 1]):
        out += wp.max(wicking_flux(i, e, down, cloth_x, water, edges), 0.0)
    share = float(1.0)
    if out * dt > water[i]:
        share = water[i] / (out * dt)
    vertex_factor[i] = share


@wp.kernel
def apply_wicking(
    index_offset: int,
    dt: float,
    down: wp.vec3,
    cloth_x: wp.array(dtype=wp.vec3),
    water: wp.array(dtype=float),
    edges: WickingEdges,
    vertex_factor: wp.array(dtype=float),
    water_out: wp.array(dtype=float),
):
    """One explicit sub-step of the limited fluxes, gathered per vertex (each edge's flux scaled by its donor's)."""
    i = wp.tid() + index_offset
    change = float(0.0)
    for e in range(edges.start[i], edges.start[i + 1]):
        f = wicking_flux(i, e, down, cloth_x, water, edges)
        if f > 0.0:
            change -= f * vertex_factor[i]
        else:
            change -= f * vertex_factor[edges.neighbor[e]]
    water_out[i] = water[i] + dt * change


@wp.kernel
def apply_drips(
    nominal_mass: float,
    spacing: float,
    down: wp.vec3,
    capacity: int,
    vertex_drip: wp.array(dtype=float),
    cloth_x: wp.array(dtype=wp.vec3),
    cloth_v: wp.array(dtype=wp.vec3),
    cloth_water: wp.array(dtype=float),
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_mass: wp.array(dtype=float),
    fluid_cloth_side: wp.array(dtype=int),
    drip_count: wp.array(dtype=int),
):
    """A particle of the water a vertex holds above its threshold, released one spacing below it (a scatter into the
    slot counter: never split)."""
    k = wp.tid()
    if vertex_drip[k] <= 0.0:
        return
    excess = cloth_water[k] - vertex_drip[k]
    if excess < DRIP_FRACTION * nominal_mass:
        return
    slot = wp.atomic_add(active_count, 0, 1)
    if slot >= capacity:
        wp.atomic_sub(active_count, 0, 1)
        return
    mass = wp.min(excess, nominal_mass)
    cloth_water[k] = cloth_water[k] - mass
    fluid_x[slot] = cloth_x[k] + down * spacing
    fluid_v[slot] = cloth_v[k]
    fluid_mass[slot] = mass
    fluid_cloth_side[slot] = -1
    wp.atomic_add(drip_count, 0, 1)


@wp.kernel
def compute_wet_inverse_mass(
    index_offset: int,
    cloth_dry_mass: wp.array(dtype=float),
    cloth_pinned_inv_mass: wp.array(dtype=float),
    cloth_water: wp.array(dtype=float),
    cloth_inv_mass: wp.array(dtype=float),
):
    """1 / (dry mass + water) [1/kg]; a dry vertex keeps the model's value (so a cloth that stays dry steps as a
    waterproof one does, bit for bit), a pinned one 0."""
    k = wp.tid() + index_offset
    inv = cloth_pinned_inv_mass[k]
    if inv > 0.0 and cloth_water[k] > 0.0:
        inv = 1.0 / (cloth_dry_mass[k] + cloth_water[k])
    cloth_inv_mass[k] = inv


@wp.kernel
def apply_mass_order(
    index_offset: int,
    nominal_mass: float,
    sorted_index: wp.array(dtype=int),
    active_count: wp.array(dtype=int),
    fluid_mass: wp.array(dtype=float),
    fluid_mass_out: wp.array(dtype=float),
    fluid_mass_share: wp.array(dtype=float),
):
    """The particles' masses in cell order, every free slot a nominal particle for the emitters, and each one's share
    m / m0 for the neighbour sums (one division a particle, not one a neighbour; exactly 1.0 for a whole one)."""
    i = wp.tid() + index_offset
    mass = nominal_mass
    if i < active_count[0]:
        mass = fluid_mass[sorted_index[i]]
    fluid_mass_out[i] = mass
    fluid_mass_share[i] = mass / nominal_mass


class Wetting:
    """The wet cloth's scratch arrays and launches from its ``StepContext`` whose model has a WetModel."""

    def __init__(self, ctx):
        self.ctx = ctx
        m, d = ctx.model, ctx.device
        self.wm: WetModel = m.wet
        nv, n = m.cloth_vertex_count, m.fluid_particle_capacity
        self.fluid_absorb = wp.zeros(n, dtype=float, device=d)
        self.fluid_mass_share = wp.ones(n, dtype=float, device=d)
        """m / m0 of each row after the step's cell sort, for the density and force sums."""
        self.vertex_demand = wp.zeros(nv, dtype=float, device=d)
        self.vertex_factor = wp.zeros(nv, dtype=float, device=d)
        self.vertex_gain = wp.zeros(nv, dtype=float, device=d)
        self.vertex_momentum = wp.zeros(nv, dtype=wp.vec3, device=d)
        self.water_scratch = wp.zeros(nv, dtype=float, device=d)
        self.absorbed_count = wp.zeros(1, dtype=int, device=d)
        self.drip_count = wp.zeros(1, dtype=int, device=d)
        g = np.asarray(m.gravity, float)
        self.down = wp.vec3(*(g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, 0.0, -1.0])))
        self.inv_mass = wp.clone(m.cloth_inv_mass)
        """The cloth's inverse masses with the water it holds (the simulator's ``cloth_inv_mass``)."""
        self.contact_arrays = ContactArrays(ctx)
        self.edges = WickingEdges()
        self.edges.vertex_capacity = self.wm.vertex_capacity
        self.edges.start = self.wm.edge_start
        self.edges.neighbor = self.wm.edge_neighbor
        self.edges.diffusion = self.wm.edge_diffusion
        self.edges.drainage = self.wm.edge_drainage

    def update_inverse_mass(self, s):
        m = self.ctx.model
        self.ctx.launcher.launch_rows(
            compute_wet_inverse_mass,
            m.cloth_vertex_count,
            inputs=[m.cloth_vertex_mass, m.cloth_inv_mass, s.cloth_water],
            outputs=[self.inv_mass],
        )

    def order_masses(self, state_in, state_out):
        """After the cell sort: the masses of ``state_in`` in the cell order of ``state_out``."""
        ctx, m = self.ctx, self.ctx.model
        ctx.launcher.launch_rows(
            apply_mass_order,
            m.fluid_particle_capacity,
            inputs=[
                m.fluid_particle_mass,
                ctx.fluid_grid.sorted_index,
                state_out.fluid_active_count,
                state_in.fluid_mass,
            ],
            outputs=[state_out.fluid_mass, self.fluid_mass_share],
        )

    def solve(self, state_in, state_out):
        """The step's absorption, wicking, drainage and drips on ``state_out`` (its cloth water starts from
        ``state_in``'s)."""
        ctx, m, wm = self.ctx, self.ctx.model, self.wm
        lr, lw = ctx.launcher.launch_rows, ctx.launcher.launch_whole
        wp.copy(state_out.cloth_water, state_in.cloth_water)
        for a in (self.vertex_demand, self.vertex_gain, self.vertex_momentum):
            a.zero_()
        fluid, cloth = self.contact_arrays.fluid(state_out), self.contact_arrays.cloth(state_out)
        n, nv = m.fluid_particle_capacity, m.cloth_vertex_count
        lw(
            compute_absorption_demand,
            n,
            inputs=[
                ctx.dt,
                m.fluid_particle_mass,
                m.fluid_spacing,
                fluid,
                state_out.fluid_mass,
                cloth,
                state_out.cloth_water,
            ]
            + [wm.vertex_capacity, wm.vertex_rate],
            outputs=[self.fluid_absorb, self.vertex_demand],
        )
        lr(
            compute_absorption_factor,
            nv,
            inputs=[state_out.cloth_water, wm.vertex_capacity, self.vertex_demand],
            outputs=[self.vertex_factor],
        )
        lw(
            apply_absorption,
            n,
            inputs=[
                m.fluid_particle_mass,
                m.fluid_spacing,
                fluid,
                state_out.fluid_v,
                self.fluid_absorb,
                cloth,
                self.vertex_factor,
            ],
            outputs=[
                state_out.fluid_mass,
                state_out.cloth_water,
                self.vertex_gain,
                self.vertex_momentum,
                self.absorbed_count,
            ],
        )
        lr(
            apply_absorbed_momentum,
            nv,
            inputs=[
                m.cloth_vertex_mass,
                m.cloth_inv_mass,
                state_out.cloth_water,
                self.vertex_gain,
                self.vertex_momentum,
            ],
            outputs=[state_out.cloth_v],
        )
        dt_sub = ctx.dt / wm.substeps  # the step's: an adaptive solver's is at most the model's
        water, other = state_out.cloth_water, self.water_scratch
        for _ in range(wm.substeps):
            lr(
                compute_wicking_limit,
                nv,
                inputs=[dt_sub, self.down, state_out.cloth_x, water, self.edges],
                outputs=[self.vertex_factor],
            )
            lr(
                apply_wicking,
                nv,
                inputs=[dt_sub, self.down, state_out.cloth_x, water, self.edges, self.vertex_factor],
                outputs=[other],
            )
            water, other = other, water
        if water is not state_out.cloth_water:
            wp.copy(state_out.cloth_water, water)
        lw(
            apply_drips,
            nv,
            inputs=[
                m.fluid_particle_mass,
                m.fluid_spacing,
                self.down,
                n,
                wm.vertex_drip,
                state_out.cloth_x,
                state_out.cloth_v,
            ]
            + [state_out.cloth_water],
            outputs=[
                state_out.fluid_active_count,
                state_out.fluid_x,
                state_out.fluid_v,
                state_out.fluid_mass,
                state_out.fluid_cloth_side,
                self.drip_count,
            ],
        )
        self.update_inverse_mass(state_out)

    # -- checkpoint (``contracts.Checkpointed``) --
    def state_arrays(self) -> dict:
        """The counters of particles soaked up and dripped so far (the water itself is in the states)."""
        return {"absorbed": self.absorbed_count, "dripped": self.drip_count}

    def state_values(self) -> dict:
        return {}

    def load_state(self, values: dict):
        """The inverse masses follow from the water each vertex holds in the restored state."""
        self.update_inverse_mass(self.ctx.states[0])
