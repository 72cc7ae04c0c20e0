"""Wicking and drainage (``coupling.wetting``, step 3): on the triangle edges with the cotangent weights kappa_ij of the
rest shape, the flux from i to j is F_ij = rho_cap kappa_ij (D (S_i - S_j) + u [(h_i - h_j)^+ S_i - (h_j - h_i)^+ S_j])
[kg/s], explicit in ``WetModel.substeps`` sub-steps a step and limited so that no vertex sends more than it holds."""

import warp as wp

from ...core.structs import fill_struct
from ...parallel import row_kernel
from .model import WetCloth, WickingEdges, saturation


@wp.struct
class WickingFlux:
    """What a sub-step's fluxes read: the wet cloth (its vertices' capacities, the direction of gravity), its edges,
    the cloth's positions [m] and the water each vertex holds [kg] (one of the two buffers the sub-steps alternate
    between)."""

    wet: WetCloth
    edges: WickingEdges
    cloth_x: wp.array(dtype=wp.vec3)
    water: wp.array(dtype=float)


@wp.func
def wicking_flux(flux: WickingFlux, i: int, e: int):
    """F_ij [kg/s] along edge e, from i to its other end j (see the module notes); F_ji = -F_ij exactly."""
    j = flux.edges.neighbor[e]
    water = flux.water
    capacity = flux.wet.capacity
    s_i = saturation(water[i], capacity[i])
    s_j = saturation(water[j], capacity[j])
    if capacity[i] <= 0.0 or capacity[j] <= 0.0:
        return 0.0
    dh = wp.dot(flux.wet.down, flux.cloth_x[j] - flux.cloth_x[i])  # h_i - h_j: how far i lies above j
    edges = flux.edges
    return edges.diffusion[e] * (s_i - s_j) + edges.drainage[e] * (wp.max(dh, 0.0) * s_i - wp.max(-dh, 0.0) * s_j)


@wp.kernel
def compute_wicking_limit(index_offset: int, dt: float, flux: WickingFlux, vertex_factor: wp.array(dtype=float)):
    """The share of its outflows each vertex can send in the sub-step without going below zero."""
    i = wp.tid() + index_offset
    out = float(0.0)
    for e in range(flux.edges.start[i], flux.edges.start[i + 1]):
        out += wp.max(wicking_flux(flux, i, e), 0.0)
    water = flux.water[i]
    share = float(1.0)
    if out * dt > water:
        share = water / (out * dt)
    vertex_factor[i] = share


@wp.kernel
def apply_wicking(
    index_offset: int,
    dt: float,
    flux: WickingFlux,
    vertex_factor: wp.array(dtype=float),
    water_out: wp.array(dtype=float),
):
    """One explicit sub-step of the limited fluxes, gathered per vertex (each edge's flux scaled by its donor's)."""
    i = wp.tid() + index_offset
    change = float(0.0)
    for e in range(flux.edges.start[i], flux.edges.start[i + 1]):
        f = wicking_flux(flux, i, e)
        if f > 0.0:
            change -= f * vertex_factor[i]
        else:
            change -= f * vertex_factor[flux.edges.neighbor[e]]
    water_out[i] = flux.water[i] + dt * change


row_kernel(compute_wicking_limit)
row_kernel(apply_wicking)


def wick(wetting, state_out):
    """The step's wicking and drainage of ``state_out``'s cloth water, in ``WetModel.substeps`` sub-steps, with the
    scratch arrays of ``wetting`` (``coupling.wetting.Wetting``)."""
    ctx = wetting.ctx
    nv = ctx.model.cloth_vertex_count
    dt_sub = ctx.dt / wetting.wm.substeps  # the step's: an adaptive solver's is at most the model's
    water, other = state_out.cloth_water, wetting.water_scratch
    factor = wetting.absorption.factor  # the absorption's scratch, free again
    for _ in range(wetting.wm.substeps):
        flux = wicking_flux_of(wetting, state_out, water)
        ctx.launcher.launch_rows(compute_wicking_limit, nv, inputs=[dt_sub, flux], outputs=[factor])
        ctx.launcher.launch_rows(apply_wicking, nv, inputs=[dt_sub, flux, factor], outputs=[other])
        water, other = other, water
    if water is not state_out.cloth_water:
        wp.copy(state_out.cloth_water, water)


def wicking_flux_of(wetting, state, water) -> WickingFlux:
    """The ``WickingFlux`` of ``state``'s cloth reading ``water``, built once for each and kept in ``wetting.fluxes``
    (a launch that gets the same struct each step replays its recorded commands)."""
    key = (id(state), water.ptr)
    flux = wetting.fluxes.get(key)
    if flux is None:
        flux = wetting.fluxes[key] = fill_struct(
            WickingFlux, wet=wetting.wet, edges=wetting.edges, cloth_x=state.cloth_x, water=water
        )
    return flux
