"""The wet cloth's static arrays (``WetModel``), built once from the cloths' specs; the wet cloth, its edges and a
state as the wetting kernels read them (``WetCloth``, ``WickingEdges``, ``WetState``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import warp as wp

from ...core.surface import ClothArrays, FluidContact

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


@wp.struct
class WetCloth:
    """The wet cloth as its kernels read it: the nominal particle mass m0 [kg], the rest spacing [m] (a particle
    nearer the cloth touches it; a drip is released this far below its vertex), the unit vector along gravity and the
    fluid's particle capacity (the drips' last slot); per vertex (``WetModel``) its capacity C_k [kg], absorption rate
    [1/s] and drip threshold [kg], and the dry mass [kg] and the model's inverse mass [1/kg] (0 where pinned)."""

    nominal_mass: float
    spacing: float
    down: wp.vec3
    particle_capacity: int
    capacity: wp.array(dtype=float)
    rate: wp.array(dtype=float)
    drip: wp.array(dtype=float)
    dry_mass: wp.array(dtype=float)
    pinned_inv_mass: wp.array(dtype=float)


@wp.struct
class WetState:
    """One state's fluid and cloth as the wet cloth moves water between them: the fluid's contact with the cloth
    (``FluidContact``), its velocities [m/s] and masses [kg], the cloth (``ClothArrays``) and the water its vertices
    hold [kg]."""

    fluid: FluidContact
    fluid_v: wp.array(dtype=wp.vec3)
    fluid_mass: wp.array(dtype=float)
    cloth: ClothArrays
    cloth_water: wp.array(dtype=float)


@wp.struct
class WickingEdges:
    """The wet cloth's edges as the wicking kernels read them (``WetModel``): per vertex its edges (both directions)
    from ``start[k]``, their other ends, rho_cap D kappa [kg/s] and rho_cap u kappa [kg/(s m)]."""

    start: wp.array(dtype=int)
    neighbor: wp.array(dtype=int)
    diffusion: wp.array(dtype=float)
    drainage: wp.array(dtype=float)


@wp.func
def saturation(water: float, capacity: float):
    """W / C; a waterproof vertex (C = 0) reads as full, so it takes nothing."""
    if capacity <= 0.0:
        return 1.0
    return water / capacity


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
