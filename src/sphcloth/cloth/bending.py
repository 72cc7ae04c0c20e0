"""Bending for grid sheets and meshes alike: a quadratic energy in the positions, after the isometric bending of
Bergou, Wardetzky, Harmon, Zorin, Grinspun ("A Quadratic Bending Model for Inextensible Surfaces", SGP 2006), with the
full second derivative instead of its trace.

A flat sheet of bending stiffness D [N m] bent without stretching (isometrically) stores the energy of a Kirchhoff
plate with Poisson's ratio 0, E = 1/2 D integral (kappa_1^2 + kappa_2^2) dA, and for such a bending the second
derivatives of the position x(u, v) over the rest coordinates are the second fundamental form along the normal, so

    E = 1/2 D integral |x_uu|^2 + 2 |x_uv|^2 + |x_vv|^2 dA                                        (quadratic in x)

(a cylinder of radius R: D A / (2 R^2); a strip bent along its length: the beam energy 1/2 D b integral w''^2 ds).
Each interior triangle (three neighbours across its edges) fits the quadratic through its three vertices and the
three opposite ones in its rest plane; x_uu, x_uv and x_vv are then fixed linear combinations of those six positions
(``weight`` [1/m^2], summing to zero), so E = 1/2 sum_s k_s |L_s|^2 over three stencils a triangle, k_s = D A_T
(twice that for x_uv) [J m^2]. It is zero for the rest shape and every rigid motion of it. The trace alone (Bergou's
Laplacian, Poisson's ratio 1) leaves saddle-shaped bending free, which makes a cantilevered strip far too soft. The
mass-spring solver adds -dE/dx explicitly; the XPBD solver treats each L_s as a linear constraint of compliance
1 / k_s, which it meets exactly. Triangles on a free border carry no stencil: the energy misses a strip about a third
of an edge wide along it (a stated discretisation error: D is effectively D A_interior / A). The rest shape must be
flat (as the shipped sheets and meshes are); a curved rest mesh would be bent towards flat.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import warp as wp

from .xpbd import ClothDisplacement

ROWS_PER_ELEMENT = wp.constant(3)
"""Stencils per interior triangle: x_uu, x_uv, x_vv, consecutive."""


@dataclasses.dataclass
class BendingStencils:
    """Linear stencils L_s = sum_k w_k x_k: ``start`` (m + 1,) CSR offsets into ``vertex`` (int32) and ``weight``
    [1/m^2] (summing to zero over a stencil), ``stiffness`` (m,) k_s [J m^2]."""

    start: np.ndarray
    vertex: np.ndarray
    weight: np.ndarray
    stiffness: np.ndarray

    def __len__(self):
        return len(self.stiffness)

    def padded(self) -> np.ndarray:
        """Stencil vertices as an (m, K) array, -1 past each stencil's end (for colouring)."""
        size = np.diff(self.start)
        out = np.full((len(self), int(size.max(initial=1))), -1, np.int64)
        rows = np.repeat(np.arange(len(self)), size)
        cols = np.arange(len(self.vertex)) - np.repeat(self.start[:-1], size)
        out[rows, cols] = self.vertex
        return out


def _opposite_vertices(tri: np.ndarray) -> np.ndarray:
    """(T, 3): the vertex across edge k (opposite corner k) of each triangle, -1 on a border or a non-manifold edge."""
    edges = np.concatenate([tri[:, [1, 2]], tri[:, [2, 0]], tri[:, [0, 1]]])
    owner = np.tile(np.arange(len(tri)), 3)
    corner = np.repeat(np.arange(3), len(tri))
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, owner, corner = key[order], owner[order], corner[order]
    opposite = np.full((len(tri), 3), -1, np.int64)
    same = np.all(key[1:] == key[:-1], axis=1)
    # an edge shared by exactly two triangles (not three)
    pair = np.flatnonzero(same)
    pair = pair[~np.isin(pair, pair + 1) & ~np.isin(pair + 1, pair)]
    a, b = pair, pair + 1
    opposite[owner[a], corner[a]] = tri[owner[b], corner[b]]
    opposite[owner[b], corner[b]] = tri[owner[a], corner[a]]
    return opposite


def bending_stencils(x: np.ndarray, tri: np.ndarray, bend_stiffness: float) -> BendingStencils:
    """The stencils of the triangle mesh (x (V, 3) rest positions [m], tri (T, 3)) for bending stiffness D [N m]."""
    x = np.asarray(x, np.float64)
    tri = np.asarray(tri, np.int64)
    empty = BendingStencils(np.zeros(1, np.int32), np.zeros(0, np.int32), np.zeros(0), np.zeros(0))
    if bend_stiffness <= 0.0 or len(tri) == 0:
        return empty
    opposite = _opposite_vertices(tri)
    inner = np.all(opposite >= 0, axis=1)
    t, opp = tri[inner], opposite[inner]
    if not len(t):
        return empty
    patch = np.concatenate([t, opp], axis=1)  # (m, 6)
    a, b, c = x[t[:, 0]], x[t[:, 1]], x[t[:, 2]]
    eu = b - a
    eu /= np.linalg.norm(eu, axis=1, keepdims=True)
    n = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(n, axis=1)
    n /= 2.0 * area[:, None]
    ev = np.cross(n, eu)
    r = x[patch] - a[:, None, :]
    u, v = np.einsum("mkd,md->mk", r, eu), np.einsum("mkd,md->mk", r, ev)
    # quadratic basis 1, u, v, u^2/2, uv, v^2/2 at the six points; its inverse's last rows give x_uu, x_uv, x_vv
    basis = np.stack([np.ones_like(u), u, v, 0.5 * u * u, u * v, 0.5 * v * v], axis=2)
    scale = np.sqrt(area)[:, None]  # conditioning: solve in units of the triangle's size
    power = np.array([0, 1, 1, 2, 2, 2])
    sb = basis / scale[:, :, None] ** power
    cond = np.linalg.cond(sb)
    ok = cond < 1e6  # six points on a conic: no unique quadratic (skipped)
    inv = np.zeros_like(sb)
    inv[ok] = np.linalg.inv(sb[ok])
    hessian = inv[:, 3:6, :] / scale[:, :, None] ** 2  # (m, 3, 6) [1/m^2]
    hessian[:, :, 0] -= hessian.sum(axis=2)  # exact zero sum (rounding): constants carry no energy
    keep = np.flatnonzero(ok)
    m = len(keep)
    vertex = np.repeat(patch[keep], 3, axis=0)  # (3m, 6): uu, uv, vv of each triangle
    weight = hessian[keep].reshape(3 * m, 6)
    stiffness = bend_stiffness * np.repeat(area[keep], 3) * np.tile([1.0, 2.0, 1.0], m)
    start = np.arange(0, 6 * 3 * m + 1, 6, dtype=np.int32)
    return BendingStencils(start, vertex.ravel().astype(np.int32), weight.ravel(), stiffness)


def explicit_bending_stable_dt(built, bend_stiffness: float) -> float:
    """The largest stable step [s] of the explicit bending force on a built cloth (``x``, ``tri``, ``mass``,
    ``pinned``): Verlet is stable while omega dt < 2, and omega^2 is at most the largest Gershgorin row sum of the
    bending Hessian sum_s k_s w_s w_s^T over the vertex's mass (row j: sum_s k_s |w_sj| sum_i |w_si|); like the
    springs' limit (``sheet.max_stable_dt``) it keeps omega dt < sqrt(3) for a fluid contact. inf without bending."""
    st = bending_stencils(built.x, built.tri, bend_stiffness)
    free = ~np.asarray(built.pinned, bool)
    if not len(st) or not free.any():
        return math.inf
    size = np.diff(st.start)
    row = np.repeat(st.stiffness * np.add.reduceat(np.abs(st.weight), st.start[:-1]), size) * np.abs(st.weight)
    bound = np.bincount(st.vertex, weights=row, minlength=len(built.x))
    omega2 = float(np.max(bound[free] / np.asarray(built.mass)[free]))
    return math.sqrt(3.0 / omega2) if omega2 > 0.0 else math.inf


def bending_energy(stencils: BendingStencils, x: np.ndarray) -> float:
    """E [J] of the positions x (V, 3) [m] (host, float64; for tests)."""
    x = np.asarray(x, np.float64)
    size = np.diff(stencils.start)
    L = np.add.reduceat(stencils.weight[:, None] * x[stencils.vertex], stencils.start[:-1], axis=0) if len(size) else 0
    return float(0.5 * np.sum(stencils.stiffness * np.sum(np.asarray(L) ** 2, axis=1)))


@wp.struct
class StencilArrays:
    """``BendingStencils`` on the device: ``start`` offsets into ``vertex`` and ``weight`` [1/m^2]."""

    start: wp.array(dtype=int)
    vertex: wp.array(dtype=int)
    weight: wp.array(dtype=float)


@wp.struct
class ExplicitBending:
    """The stencils of the mass-spring cloths and their ``stiffness`` k_s [J m^2], the gather list of each vertex's
    entries (``vertex_entry_start``, ``vertex_entry``, each entry's stencil ``entry_stencil``) and each stencil's L_s
    [m] (``bend_vector``)."""

    stencils: StencilArrays
    stiffness: wp.array(dtype=float)
    vertex_entry_start: wp.array(dtype=int)
    vertex_entry: wp.array(dtype=int)
    entry_stencil: wp.array(dtype=int)
    bend_vector: wp.array(dtype=wp.vec3)


@wp.struct
class BendingConstraints:
    """The stencils of the XPBD cloths, a triangle's three consecutive and the triangles in colour order, their
    ``compliance`` 1 / k_s [1/(J m^2)] and the step's Lagrange multipliers (``multiplier``)."""

    stencils: StencilArrays
    compliance: wp.array(dtype=float)
    multiplier: wp.array(dtype=wp.vec3)


@wp.kernel
def compute_cloth_bending_vector(index_offset: int, cloth_x: wp.array(dtype=wp.vec3), bending: ExplicitBending):
    """L_s [m^2 / m = m] of each stencil into ``bending.bend_vector`` (its weights sum to zero)."""
    s = wp.tid() + index_offset
    b = bending.stencils.start[s]
    xc = cloth_x[bending.stencils.vertex[b]]
    L = wp.vec3(0.0)
    for k in range(b + 1, bending.stencils.start[s + 1]):
        L += bending.stencils.weight[k] * (cloth_x[bending.stencils.vertex[k]] - xc)
    bending.bend_vector[s] = L


@wp.kernel
def eval_cloth_bending_force(index_offset: int, bending: ExplicitBending, cloth_force: wp.array(dtype=wp.vec3)):
    """-dE/dx_i [N] gathered over the stencils that hold vertex i (each entry k: weight w_k of stencil s)."""
    i = wp.tid() + index_offset
    f = wp.vec3(0.0)
    for e in range(bending.vertex_entry_start[i], bending.vertex_entry_start[i + 1]):
        k = bending.vertex_entry[e]
        s = bending.entry_stencil[k]
        f -= (bending.stiffness[s] * bending.stencils.weight[k]) * bending.bend_vector[s]
    cloth_force[i] = f


@wp.kernel
def solve_cloth_bending(index_offset: int, begin: int, dt: float, c: BendingConstraints, cloth: ClothDisplacement):
    """XPBD for the linear constraints L_s(x + dx) = 0 of compliance 1 / k_s [1/(J m^2)], the three of one triangle
    in turn (one colour of triangles: no shared vertex)."""
    element = wp.tid() + index_offset + begin
    for r in range(ROWS_PER_ELEMENT):
        s = element * ROWS_PER_ELEMENT + r
        b = c.stencils.start[s]
        e = c.stencils.start[s + 1]
        v = c.stencils.vertex[b]
        xc = cloth.x[v]
        dc = cloth.dx[v]
        wc = c.stencils.weight[b]
        w_sum = cloth.inv_mass[v] * wc * wc
        L = wp.vec3(0.0)
        for k in range(b + 1, e):
            j = c.stencils.vertex[k]
            wk = c.stencils.weight[k]
            # relative positions first: float32 positions a metre from the origin would swamp the step's motion
            L += wk * ((cloth.x[j] - xc) + (cloth.dx[j] - dc))
            w_sum += cloth.inv_mass[j] * wk * wk
        alpha = c.compliance[s] / (dt * dt)
        if w_sum + alpha > 0.0:
            dl = (-L - alpha * c.multiplier[s]) / (w_sum + alpha)
            c.multiplier[s] = c.multiplier[s] + dl
            for k in range(b, e):
                j = c.stencils.vertex[k]
                cloth.dx[j] = cloth.dx[j] + (cloth.inv_mass[j] * c.stencils.weight[k]) * dl
