"""Smoothing kernels of Müller 2003: normalisation, zero net gradient, gradient against finite differences."""

import numpy as np
import pytest
import warp as wp

from sphcloth.sph_kernels import (
    kernel_coefficients,
    poly6,
    poly6_np,
    spiky_gradient,
    spiky_gradient_np,
    viscosity_laplacian,
    viscosity_laplacian_np,
)


def lattice(spacing, h, offset=(0.0, 0.0, 0.0)):
    k = int(np.ceil(h / spacing)) + 1
    r = np.arange(-k, k + 1) * spacing
    g = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    return g + np.asarray(offset)


@pytest.mark.parametrize("ratio", [3.0, 4.0])
@pytest.mark.parametrize("offset", [(0, 0, 0), (0.3, 0.1, 0.7)])
def test_poly6_partition_of_unity(ratio, offset):
    # sum_j W(x - x_j) V_j = 1 for a uniform lattice (the kernel integrates to 1); the midpoint-rule error of the
    # lattice sum is far below 1 % once h spans 3 or more spacings
    s = 1.0
    h = ratio * s
    pts = lattice(s, h, np.asarray(offset) * s)
    total = poly6_np(np.linalg.norm(pts, axis=1), h).sum() * s**3
    assert abs(total - 1.0) < 0.01


@pytest.mark.parametrize("offset", [(0, 0, 0), (0.5, 0.5, 0.5)])
def test_spiky_gradient_sums_to_zero_on_symmetric_lattice(offset):
    # a lattice point (or cell centre) is a centre of symmetry, so sum_j grad W(x - x_j) = 0 exactly
    s, h = 1.0, 2.0
    pts = lattice(s, h, np.asarray(offset) * s)
    g = spiky_gradient_np(-pts, h).sum(axis=0)
    assert np.all(np.abs(g) < 1e-9 * np.abs(spiky_gradient_np(-pts, h)).sum())


@wp.kernel
def eval_kernels(
    r: wp.array(dtype=wp.vec3),
    h: float,
    c6: float,
    cs: float,
    cv: float,
    w: wp.array(dtype=float),
    g: wp.array(dtype=wp.vec3),
    lap: wp.array(dtype=float),
):
    i = wp.tid()
    x = r[i]
    d = wp.length(x)
    w[i] = poly6(wp.dot(x, x), h * h, c6)
    g[i] = spiky_gradient(x, d, h, cs)
    lap[i] = viscosity_laplacian(d, h, cv)


def test_warp_kernels_match_numpy_and_finite_differences():
    h = 0.02
    rng = np.random.default_rng(1)
    r = rng.uniform(-h, h, (200, 3))
    r = r[(np.linalg.norm(r, axis=1) > 0.05 * h) & (np.linalg.norm(r, axis=1) < 0.95 * h)]
    c6, cs, cv = kernel_coefficients(h)
    w = wp.zeros(len(r), dtype=float)
    g = wp.zeros(len(r), dtype=wp.vec3)
    lap = wp.zeros(len(r), dtype=float)
    wp.launch(eval_kernels, len(r), inputs=[wp.array(r, dtype=wp.vec3), h, c6, cs, cv], outputs=[w, g, lap])
    d = np.linalg.norm(r, axis=1)
    np.testing.assert_allclose(w.numpy(), poly6_np(d, h), rtol=1e-4)
    np.testing.assert_allclose(g.numpy(), spiky_gradient_np(r, h), rtol=1e-4, atol=1e-6 * np.abs(g.numpy()).max())
    np.testing.assert_allclose(lap.numpy(), viscosity_laplacian_np(d, h), rtol=1e-4)
    # the spiky gradient is the derivative of W_spiky = 15 / (pi h^6) (h - r)^3: central differences, O(e^2)
    e = 1e-7

    def spiky(x):
        rr = np.linalg.norm(x, axis=-1)
        return 15.0 / (np.pi * h**6) * np.clip(h - rr, 0, None) ** 3

    fd = np.stack([(spiky(r + e * np.eye(3)[k]) - spiky(r - e * np.eye(3)[k])) / (2 * e) for k in range(3)], axis=1)
    np.testing.assert_allclose(spiky_gradient_np(r, h), fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
