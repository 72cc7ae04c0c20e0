"""Rectangular cloth sheets: vertices, triangles and the two kinds of springs of Harada 2007, Fig. 2 and eq. 4."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .spec import PlacedClothSpec

PIN_NAMES = ("none", "corners", "all", "edge-x0", "edge-x1", "edge-y0", "edge-y1", "edges")


@dataclasses.dataclass
class ClothSheet(PlacedClothSpec):
    """A sheet of ``resolution = (nx, ny)`` vertices spanning ``size`` [m] in its local x-y plane.

    The sheet is centred at ``center`` [m] and turned by ``rotation`` (Euler angles about x, then y, then z, in
    degrees); unrotated, its normal is +z. ``areal_density`` [kg/m^2] sets the vertex masses; ``stretch_stiffness``
    and ``shear_stiffness`` [N/m] are k_adj and k_diag of eq. 4; ``damping`` [1/s] is the rate of eq. 3's velocity
    damping (the paper's factor d = exp(-damping * dt)). ``pin`` is one of PIN_NAMES or a list of [i, j] vertex
    indices. ``solver``, ``bend_stiffness`` [N m], ``max_strain``, ``max_compression``, ``iterations`` and
    ``strain_iterations``: the cloth model (``cloth.solver.ClothModelSpec``); the defaults are the paper's.
    ``self_collision``, ``thickness`` [m] (None: half the mean edge length) and ``friction`` (Coulomb's
    coefficient) set its collision with itself and with other cloth (``collision.cloth``).
    """

    resolution: tuple[int, int] = (65, 65)
    size: tuple[float, float] = (1.0, 1.0)
    pin: str | list = "corners"


@dataclasses.dataclass
class BuiltSheet:
    x: np.ndarray
    mass: np.ndarray
    pinned: np.ndarray
    tri: np.ndarray
    tri_boundary: np.ndarray
    spring_i: np.ndarray
    spring_j: np.ndarray
    spring_rest: np.ndarray
    spring_k: np.ndarray
    damping: float
    centroid_spacing: float
    resolution: tuple[int, int]
    normal: np.ndarray
    center: np.ndarray
    axes: np.ndarray
    size: tuple[float, float]


def rotation_matrix(degrees) -> np.ndarray:
    ax, ay, az = (math.radians(float(a)) for a in degrees)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def pinned_mask(pin, nx: int, ny: int) -> np.ndarray:
    mask = np.zeros((nx, ny), dtype=bool)
    if isinstance(pin, str):
        if pin == "corners":
            mask[[0, 0, -1, -1], [0, -1, 0, -1]] = True
        elif pin == "all":
            mask[:] = True
        elif pin == "edges":
            mask[0, :] = mask[-1, :] = mask[:, 0] = mask[:, -1] = True
        elif pin == "edge-x0":
            mask[0, :] = True
        elif pin == "edge-x1":
            mask[-1, :] = True
        elif pin == "edge-y0":
            mask[:, 0] = True
        elif pin == "edge-y1":
            mask[:, -1] = True
        elif pin != "none":
            raise ValueError(f"cloth.pin: '{pin}' is not one of {', '.join(PIN_NAMES)} or a list of [i, j]")
    else:
        for ij in pin:
            i, j = int(ij[0]), int(ij[1])
            if not (0 <= i < nx and 0 <= j < ny):
                raise ValueError(f"cloth.pin: vertex [{i}, {j}] is outside the {nx} x {ny} sheet")
            mask[i, j] = True
    return mask.ravel()


def build_sheet(sheet: ClothSheet) -> BuiltSheet:
    """Vertices (index i * ny + j), two triangles per quad with normals along the sheet's +z, and springs."""
    nx, ny = (int(r) for r in sheet.resolution)
    lx, ly = (float(s) for s in sheet.size)
    dx, dy = lx / (nx - 1), ly / (ny - 1)
    R = rotation_matrix(sheet.rotation)
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    local = np.stack([ii.ravel() * dx - lx / 2, jj.ravel() * dy - ly / 2, np.zeros(nx * ny)], axis=1)
    x = local @ R.T + np.asarray(sheet.center, float)

    def vid(i, j):
        return i * ny + j

    quads_i, quads_j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    qi, qj = quads_i.ravel(), quads_j.ravel()
    v00, v10, v11, v01 = vid(qi, qj), vid(qi + 1, qj), vid(qi + 1, qj + 1), vid(qi, qj + 1)
    tri = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)]).astype(np.int32)

    # edge opposite vertex k of a triangle is on the sheet's border when no other triangle shares it
    edges = np.concatenate([np.sort(tri[:, [1, 2]], 1), np.sort(tri[:, [2, 0]], 1), np.sort(tri[:, [0, 1]], 1)])
    _, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    border = (counts[inverse.ravel()] == 1).reshape(3, -1).T
    tri_boundary = (border * np.array([1, 2, 4])).sum(1).astype(np.int32)

    area = lx * ly
    mass = np.full(nx * ny, sheet.areal_density * area / (nx * ny))

    def springs_between(a, b, k):
        return a, b, np.linalg.norm(x[b] - x[a], axis=1), np.full(len(a), float(k))

    adjacent = [
        springs_between(
            vid(ii[:-1, :].ravel(), jj[:-1, :].ravel()),
            vid(ii[1:, :].ravel(), jj[1:, :].ravel()),
            sheet.stretch_stiffness,
        ),
        springs_between(
            vid(ii[:, :-1].ravel(), jj[:, :-1].ravel()),
            vid(ii[:, 1:].ravel(), jj[:, 1:].ravel()),
            sheet.stretch_stiffness,
        ),
    ]
    diagonal = [
        springs_between(v00, v11, sheet.shear_stiffness),
        springs_between(v10, v01, sheet.shear_stiffness),
    ]
    parts = adjacent + diagonal
    return BuiltSheet(
        x=x,
        mass=mass,
        pinned=pinned_mask(sheet.pin, nx, ny),
        tri=tri,
        tri_boundary=tri_boundary,
        spring_i=np.concatenate([p[0] for p in parts]).astype(np.int64),
        spring_j=np.concatenate([p[1] for p in parts]).astype(np.int64),
        spring_rest=np.concatenate([p[2] for p in parts]),
        spring_k=np.concatenate([p[3] for p in parts]),
        damping=float(sheet.damping),
        centroid_spacing=max(dx, dy),
        resolution=(nx, ny),
        normal=R[:, 2].copy(),
        center=np.asarray(sheet.center, float),
        axes=R.copy(),
        size=(lx, ly),
    )


def sheet_corners(sheet: ClothSheet) -> np.ndarray:
    """The four corners of a sheet [m], (4, 3), in vertex order 0, ny - 1, nx * ny - ny, nx * ny - 1."""
    lx, ly = (float(s) for s in sheet.size)
    local = np.array([[-lx / 2, -ly / 2, 0.0], [-lx / 2, ly / 2, 0.0], [lx / 2, -ly / 2, 0.0], [lx / 2, ly / 2, 0.0]])
    return local @ rotation_matrix(sheet.rotation).T + np.asarray(sheet.center, float)


def max_stable_dt(sheet: ClothSheet) -> float:
    """Largest stable step [s] of a sheet in contact with fluid.

    Verlet is stable while omega dt < 2; the springs give omega_s^2 <= 2 * sum(k) / m (Gershgorin over a vertex's
    eight springs), and a fluid contact, whose reduced-mass penalty (eq. 7) is a spring with omega_c dt = 1, adds in
    quadrature, so omega_s dt < sqrt(4 - 1).
    """
    nx, ny = sheet.resolution
    m = sheet.areal_density * sheet.size[0] * sheet.size[1] / (nx * ny)
    k_sum = 4.0 * sheet.stretch_stiffness + 4.0 * sheet.shear_stiffness
    return math.sqrt(3.0) / math.sqrt(2.0 * k_sum / m)
