"""Isometric bending for grid sheets and meshes alike (Bergou, Wardetzky, Harmon, Zorin, Grinspun, "A Quadratic
Bending Model for Inextensible Surfaces", SGP 2006; Wardetzky et al., "Discrete Quadratic Curvature Energies", 2007).

An inextensible sheet of bending stiffness D [N m] stores E = 1/2 D integral |Laplacian x|^2 dA (a cylinder of radius
R: D A / (2 R^2); a strip bent along its length: the beam energy 1/2 D b integral w''^2 ds). With the cotangent
Laplacian L_v = sum_j 1/2 (cot a_vj + cot b_vj) (x_j - x_v) at each interior vertex v, which is A_v times the pointwise
Laplacian (exactly the 5-point stencil on a right-triangle grid), and A_v the vertex's barycentric area,

    E = 1/2 sum_v (D / A_v) |L_v|^2.

The weights come from the rest shape, so E is quadratic in the positions and zero for the rest shape and every rigid
motion of a flat rest shape (Bergou's isometric model). The mass-spring solver adds its force -dE/dx explicitly;
the XPBD solver treats each L_v as a linear vector constraint of compliance A_v / D, which it meets exactly. Border
vertices carry no stencil: the energy misses a strip half an edge wide along free borders (a stated
discretisation error: D b is effectively D (b - dy) for a strip of width b and edge dy across it).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp


@dataclasses.dataclass
class BendingStencils:
    """One stencil per interior vertex: ``start`` (m + 1,) CSR offsets into ``vertex`` (int32) and ``weight``
    (dimensionless cotangent weights, the centre's first), ``stiffness`` (m,) [N/m]: D / A_v."""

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


def bending_stencils(x: np.ndarray, tri: np.ndarray, bend_stiffness: float) -> BendingStencils:
    """The stencils of the triangle mesh (x (V, 3) rest positions [m], tri (T, 3)) for bending stiffness D [N m]."""
    x = np.asarray(x, np.float64)
    tri = np.asarray(tri, np.int64)
    if bend_stiffness <= 0.0 or len(tri) == 0:
        return BendingStencils(np.zeros(1, np.int32), np.zeros(0, np.int32), np.zeros(0), np.zeros(0))
    n = len(x)
    # each triangle's corner c gives the edge opposite it (a, b) the weight cot(angle at c) / 2
    rows, cols, vals = [], [], []
    area = np.zeros(n)
    for c in range(3):
        a, b, o = tri[:, (c + 1) % 3], tri[:, (c + 2) % 3], tri[:, c]
        u, v = x[a] - x[o], x[b] - x[o]
        cross = np.linalg.norm(np.cross(u, v), axis=1)
        cot = np.sum(u * v, axis=1) / np.maximum(cross, 1e-300)
        rows += [a, b]
        cols += [b, a]
        vals += [0.5 * cot, 0.5 * cot]
        np.add.at(area, o, cross / 6.0)
    rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    # border vertices: on an edge used by one triangle only
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    key, counts = np.unique(edges, axis=0, return_counts=True)
    border = np.zeros(n, bool)
    border[key[counts == 1].ravel()] = True
    # sum the weights per (row, col) pair
    order = np.lexsort((cols, rows))
    rows, cols, vals = rows[order], cols[order], vals[order]
    first = np.concatenate([[True], (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])])
    group = np.cumsum(first) - 1
    w = np.bincount(group, weights=vals)
    r, c = rows[first], cols[first]
    keep = ~border[r]
    r, c, w = r[keep], c[keep], w[keep]
    centres = np.unique(r)
    size = np.bincount(r, minlength=n)[centres] + 1
    start = np.concatenate([[0], np.cumsum(size)]).astype(np.int32)
    vertex = np.empty(start[-1], np.int64)
    weight = np.empty(start[-1])
    vertex[start[:-1]] = centres
    weight[start[:-1]] = -np.bincount(r, weights=w, minlength=n)[centres]
    # r is sorted: the neighbours of each centre are consecutive, after the centre's own slot
    run_start = np.flatnonzero(np.concatenate([[True], r[1:] != r[:-1]]))
    slot = np.arange(len(r)) - np.repeat(run_start, size - 1)
    pos = np.repeat(start[:-1], size - 1) + 1 + slot
    vertex[pos] = c
    weight[pos] = w
    return BendingStencils(start, vertex.astype(np.int32), weight, bend_stiffness / area[centres])


def bending_energy(stencils: BendingStencils, x: np.ndarray) -> float:
    """E [J] of the positions x (V, 3) [m] (host, float64; for tests)."""
    x = np.asarray(x, np.float64)
    size = np.diff(stencils.start)
    L = np.add.reduceat(stencils.weight[:, None] * x[stencils.vertex], stencils.start[:-1], axis=0) if len(size) else 0
    return float(0.5 * np.sum(stencils.stiffness * np.sum(np.asarray(L) ** 2, axis=1)))


@wp.kernel
def compute_cloth_bending_vector(
    index_offset: int,
    cloth_x: wp.array(dtype=wp.vec3),
    stencil_start: wp.array(dtype=int),
    stencil_vertex: wp.array(dtype=int),
    stencil_weight: wp.array(dtype=float),
    bend_vector: wp.array(dtype=wp.vec3),
):
    """L_v [m^2 / m = m] of each stencil: the cotangent Laplacian of the positions (sum of weights is zero)."""
    s = wp.tid() + index_offset
    b = stencil_start[s]
    xc = cloth_x[stencil_vertex[b]]
    L = wp.vec3(0.0)
    for k in range(b + 1, stencil_start[s + 1]):
        L += stencil_weight[k] * (cloth_x[stencil_vertex[k]] - xc)
    bend_vector[s] = L


@wp.kernel
def eval_cloth_bending_force(
    index_offset: int,
    vertex_entry_start: wp.array(dtype=int),
    vertex_entry: wp.array(dtype=int),
    entry_stencil: wp.array(dtype=int),
    stencil_weight: wp.array(dtype=float),
    stencil_stiffness: wp.array(dtype=float),
    bend_vector: wp.array(dtype=wp.vec3),
    cloth_force: wp.array(dtype=wp.vec3),
):
    """-dE/dx_i [N] gathered over the stencils that hold vertex i (each entry k: weight w_k of stencil s)."""
    i = wp.tid() + index_offset
    f = wp.vec3(0.0)
    for e in range(vertex_entry_start[i], vertex_entry_start[i + 1]):
        k = vertex_entry[e]
        s = entry_stencil[k]
        f -= (stencil_stiffness[s] * stencil_weight[k]) * bend_vector[s]
    cloth_force[i] = f


@wp.kernel
def solve_cloth_bending(
    index_offset: int,
    begin: int,
    cloth_x: wp.array(dtype=wp.vec3),
    cloth_inv_mass: wp.array(dtype=float),
    stencil_start: wp.array(dtype=int),
    stencil_vertex: wp.array(dtype=int),
    stencil_weight: wp.array(dtype=float),
    stencil_compliance: wp.array(dtype=float),
    dt: float,
    bend_lambda: wp.array(dtype=wp.vec3),
    cloth_dx: wp.array(dtype=wp.vec3),
):
    """XPBD for the linear constraint L_v(x + dx) = 0 of compliance A_v / D [m/N] (one colour: no shared vertex)."""
    s = wp.tid() + index_offset + begin
    b = stencil_start[s]
    e = stencil_start[s + 1]
    c = stencil_vertex[b]
    xc = cloth_x[c]
    dc = cloth_dx[c]
    wc = stencil_weight[b]
    w_sum = cloth_inv_mass[c] * wc * wc
    L = wp.vec3(0.0)
    for k in range(b + 1, e):
        j = stencil_vertex[k]
        wk = stencil_weight[k]
        # relative positions first: float32 positions a metre from the origin would swamp the step's motion
        L += wk * ((cloth_x[j] - xc) + (cloth_dx[j] - dc))
        w_sum += cloth_inv_mass[j] * wk * wk
    alpha = stencil_compliance[s] / (dt * dt)
    if w_sum + alpha <= 0.0:
        return
    dl = (-L - alpha * bend_lambda[s]) / (w_sum + alpha)
    bend_lambda[s] = bend_lambda[s] + dl
    for k in range(b, e):
        j = stencil_vertex[k]
        cloth_dx[j] = cloth_dx[j] + (cloth_inv_mass[j] * stencil_weight[k]) * dl
