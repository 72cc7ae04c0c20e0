"""Wicking and drainage (``coupling.wetting``, step 3): on the triangle edges with the cotangent weights kappa_ij of the
rest shape, the flux from i to j is F_ij = rho_cap kappa_ij (D (S_i - S_j) + u [(h_i - h_j)^+ S_i - (h_j - h_i)^+ S_j])
[kg/s], explicit in ``WetModel.substeps`` sub-steps a step and limited so that no vertex sends more than it holds."""

import warp as wp

from ...parallel import row_kernel
from .model import WetVertices, WickingEdges, saturation


@wp.func
def wicking_flux(
    i: int,
    e: int,
    down: wp.vec3,
    cloth_x: wp.array(dtype=wp.vec3),
    water: wp.array(dtype=float),
    vertices: WetVertices,
    edges: WickingEdges,
):
    """F_ij [kg/s] along edge e, from i to its other end j (see the module notes); F_ji = -F_ij exactly."""
    j = edges.neighbor[e]
    capacity = vertices.capacity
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
    vertices: WetVertices,
    edges: WickingEdges,
    vertex_factor: wp.array(dtype=float),
):
    """The share of its outflows each vertex can send in the sub-step without going below zero."""
    i = wp.tid() + index_offset
    out = float(0.0)
    for e in range(edges.start[i], edges.start[i + 1]):
        out += wp.max(wicking_flux(i, e, down, cloth_x, water, vertices, edges), 0.0)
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
    vertices: WetVertices,
    edges: WickingEdges,
    vertex_factor: wp.array(dtype=float),
    water_out: wp.array(dtype=float),
):
    """One explicit sub-step of the limited fluxes, gathered per vertex (each edge's flux scaled by its donor's)."""
    i = wp.tid() + index_offset
    change = float(0.0)
    for e in range(edges.start[i], edges.start[i + 1]):
        f = wicking_flux(i, e, down, cloth_x, water, vertices, edges)
        if f > 0.0:
            change -= f * vertex_factor[i]
        else:
            change -= f * vertex_factor[edges.neighbor[e]]
    water_out[i] = water[i] + dt * change


row_kernel(compute_wicking_limit)
row_kernel(apply_wicking)


def wick(wet, state_out):
    """The step's wicking and drainage of ``state_out``'s cloth water, in ``WetModel.substeps`` sub-steps, with the
    scratch arrays of ``wet`` (``coupling.wetting.Wetting``)."""
    ctx = wet.ctx
    nv = ctx.model.cloth_vertex_count
    dt_sub = ctx.dt / wet.wm.substeps  # the step's: an adaptive solver's is at most the model's
    water, other = state_out.cloth_water, wet.water_scratch
    for _ in range(wet.wm.substeps):
        flux = [dt_sub, wet.down, state_out.cloth_x, water, wet.vertices, wet.edges]
        ctx.launcher.launch_rows(compute_wicking_limit, nv, inputs=flux, outputs=[wet.vertex_factor])
        ctx.launcher.launch_rows(apply_wicking, nv, inputs=[*flux, wet.vertex_factor], outputs=[other])
        water, other = other, water
    if water is not state_out.cloth_water:
        wp.copy(state_out.cloth_water, water)
