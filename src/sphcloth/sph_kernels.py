"""Smoothing kernels of Müller, Charypar and Gross 2003 ("Particle-based fluid simulation for interactive
applications"), the model the Harada 2007 paper uses for its fluid (section 3).

All kernels have compact support ``h`` [m] and are normalised over 3D space:

- poly6 (density):            W(r) = 315 / (64 pi h^9) (h^2 - r^2)^3
- spiky gradient (pressure):  grad W(r) = -45 / (pi h^6) (h - r)^2 r / |r|
- viscosity Laplacian:        lap W(r) = 45 / (pi h^6) (h - r)

The ``@wp.func`` versions are used inside kernels and take their normalisation constant as an argument, computed
once on the host (``kernel_coefficients``), so no ``pow`` runs in a neighbour loop. The numpy twins serve the
precomputed wall tables (eq. 8-9) and the tests.
"""

import math

import numpy as np
import warp as wp


def kernel_coefficients(h: float) -> tuple[float, float, float]:
    """Normalisation constants (poly6, spiky gradient, viscosity Laplacian) for support ``h`` [m]."""
    return (315.0 / (64.0 * math.pi * h**9), -45.0 / (math.pi * h**6), 45.0 / (math.pi * h**6))


@wp.func
def poly6(r2: float, h2: float, coefficient: float):
    """Poly6 kernel value for squared distance ``r2`` [m^2]; ``h2`` = h^2, zero outside the support."""
    if r2 >= h2:
        return 0.0
    d = h2 - r2
    return coefficient * d * d * d


@wp.func
def spiky_gradient(r: wp.vec3, d: float, h: float, coefficient: float):
    """Gradient of the spiky kernel at offset ``r = x_i - x_j`` [m] with ``d = |r|``; zero at r = 0 and outside."""
    if d >= h or d < 1.0e-9 * h:
        return wp.vec3(0.0)
    q = h - d
    return (coefficient * q * q / d) * r


@wp.func
def viscosity_laplacian(d: float, h: float, coefficient: float):
    """Laplacian of the viscosity kernel at distance ``d`` [m]."""
    if d >= h:
        return 0.0
    return coefficient * (h - d)


def poly6_np(r: np.ndarray, h: float) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    w = 315.0 / (64.0 * math.pi * h**9) * np.clip(h * h - r * r, 0.0, None) ** 3
    return w


def spiky_gradient_np(r_vec: np.ndarray, h: float) -> np.ndarray:
    r_vec = np.asarray(r_vec, dtype=np.float64)
    d = np.linalg.norm(r_vec, axis=-1, keepdims=True)
    q = np.clip(h - d, 0.0, None)
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(d > 1e-12, -45.0 / (math.pi * h**6) * q * q / d * r_vec, 0.0)
    return g


def viscosity_laplacian_np(r: np.ndarray, h: float) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    return 45.0 / (math.pi * h**6) * np.clip(h - r, 0.0, None)


# The cubic spline (Monaghan 1992) with support h, the kernel of SPlisHSPlasH's DFSPH: a pressure solver that
# predicts the density change from the kernel's gradient needs the density summed with the same kernel
# (``fluid.dfsph``).
#   W(q) = 8 / (pi h^3) (6 q^3 - 6 q^2 + 1) for q = r / h <= 1/2, 16 / (pi h^3) (1 - q)^3 for q <= 1
#   grad W = 48 / (pi h^4) (q (3 q - 2) or -(1 - q)^2) r / |r|


def cubic_coefficients(h: float) -> tuple[float, float]:
    """Normalisation constants (cubic spline value, its gradient) for support ``h`` [m]."""
    return (8.0 / (math.pi * h**3), 48.0 / (math.pi * h**4))


@wp.func
def cubic_spline(d: float, h: float, coefficient: float):
    """Cubic spline value at distance ``d`` [m]."""
    q = d / h
    if q >= 1.0:
        return 0.0
    if q <= 0.5:
        return coefficient * (6.0 * q * q * (q - 1.0) + 1.0)
    f = 1.0 - q
    return coefficient * 2.0 * f * f * f


@wp.func
def cubic_spline_gradient_scale(d: float, h: float, coefficient: float):
    """The cubic spline's gradient over its offset, grad W = s r for r = x_i - x_j with ``d = |r|`` [m]: s [1/m^5],
    zero at r = 0 and outside (a neighbour list stores s, and its passes form s r from the positions)."""
    if d >= h or d < 1.0e-9 * h:
        return 0.0
    q = d / h
    g = float(0.0)
    if q <= 0.5:
        g = q * (3.0 * q - 2.0)
    else:
        f = 1.0 - q
        g = -f * f
    return coefficient * g / d


def cubic_spline_np(r: np.ndarray, h: float) -> np.ndarray:
    q = np.asarray(r, dtype=np.float64) / h
    w = np.where(q <= 0.5, 6.0 * q**3 - 6.0 * q**2 + 1.0, 2.0 * np.clip(1.0 - q, 0.0, None) ** 3)
    return 8.0 / (math.pi * h**3) * w


def cubic_spline_gradient_np(r_vec: np.ndarray, h: float) -> np.ndarray:
    r_vec = np.asarray(r_vec, dtype=np.float64)
    d = np.linalg.norm(r_vec, axis=-1, keepdims=True)
    q = d / h
    g = np.where(q <= 0.5, q * (3.0 * q - 2.0), -(np.clip(1.0 - q, 0.0, None) ** 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(d > 1e-12, 48.0 / (math.pi * h**4) * g / d * r_vec, 0.0)
