"""DFSPH (fluid/dfsph.py): schema, boundary tables, the adaptive step landing on frame times, incompressibility."""

import math

import numpy as np
import pytest
from helpers import fluid_scene

from sphcloth import Run, SceneError, parse_scene
from sphcloth.sph_kernels import cubic_spline_gradient_np, cubic_spline_np
from sphcloth.wall_tables import (
    compute_edge_tables,
    compute_wall_gradient_table,
    compute_wall_tables,
    lattice_kernel_sum,
)

G = 9.81


def dfsph_scene(**fluid):
    return fluid_scene(simulation={"frames": 3, "frame_rate": 10.0, "dt": 2e-3}, fluid={"pressure": "dfsph", **fluid})


def test_water_viscosity_is_valid_for_dfsph_only():
    parse_scene(dfsph_scene(viscosity=0.001))
    # WCSPH keeps its floor of 0.002 rho0 c h (0.6 Pa s here)
    with pytest.raises(SceneError, match=r"fluid.viscosity: 0.001 Pa s is below"):
        parse_scene(fluid_scene(fluid={"viscosity": 0.001}))
    # DFSPH's parameters are refused, in one line naming the key, under WCSPH
    with pytest.raises(SceneError, match=r"max_density_error applies to pressure = 'dfsph' only"):
        parse_scene(fluid_scene(fluid={"max_density_error": 0.001}))
    with pytest.raises(SceneError, match=r"fluid.cfl"):
        parse_scene(dfsph_scene(cfl=2.0))


def test_boundary_tables_are_the_gradients_of_the_density_tables():
    # the solver's boundary gradient must be the derivative of the boundary density it sums (same kernel): a plane
    # wall's grad_wall(d) = -d rho_wall / dd, and an edge overlap's grad_edge(da, db) = -d rho_edge / d da
    s, h = 0.01, 0.02
    m = 1000.0 / lattice_kernel_sum(s, h, cubic_spline_np)
    d, rho, _, _ = compute_wall_tables(s, h, m, 1000.0, cubic_spline_np)
    grad = compute_wall_gradient_table(s, h, m, cubic_spline_gradient_np)
    numeric = -np.gradient(rho, d)
    inner = slice(2, -3)  # central differences; the table's ends are one-sided
    assert np.allclose(grad[inner], numeric[inner], rtol=0.02, atol=0.002 * grad.max())
    rho_edge, grad_edge = compute_edge_tables(s, h, m, cubic_spline_np, cubic_spline_gradient_np)
    numeric_edge = -np.gradient(rho_edge, d, axis=0)
    assert np.allclose(grad_edge[inner, inner], numeric_edge[inner, inner], rtol=0.03, atol=0.003 * grad.max())
    # beyond either wall's reach the overlap is empty
    assert np.all(rho_edge[-1, :] == 0.0) and np.all(rho_edge[:, -1] == 0.0)


def test_adaptive_step_lands_on_frame_times_and_keeps_the_fluid_incompressible():
    scene = parse_scene(dfsph_scene(viscosity=0.001))
    run = Run(scene, device="cpu")
    h = run.model.fluid_spacing
    times = []
    for _ in range(3):
        frame = run.advance_frame()
        times.append(float(frame["time"]))
    # frames on exact frame times (0.1 s apart) whatever the steps were
    assert times == pytest.approx([0.1, 0.2, 0.3], abs=1e-12)
    for f in run.stats["frames"]:
        # every step within the cap (simulation.dt) and the CFL limit cfl spacing / max speed
        assert f["dt"] <= 2e-3 * (1 + 1e-9)
        assert f["dt_min"] <= 0.4 * h / max(f["max_speed"], 1e-9) * 1.5
        assert f["steps"] * f["dt"] == pytest.approx(0.1, rel=1e-9)
        assert f["solver_iterations"] >= 3  # at least one divergence and two density iterations
        # the solver's tolerance, 0.1 % mean compression, against WCSPH's several per cent
        assert f["compression_mean"] < 0.002
        # single particles compress more (measured up to 6 %, in the bottom corners, whose octant the edge tables
        # leave out)
        assert f["compression_max"] < 0.1


@pytest.mark.xfail(
    strict=True,
    reason="known: at water's viscosity the box walls' mirrored pressure lacks the gradient along the wall, so fluid "
    "sinks along the walls and rises in the middle (a convection of ~0.3 m/s); see fluid/dfsph.py",
)
def test_column_at_water_viscosity_is_at_rest():
    scene = parse_scene(dfsph_scene(viscosity=0.001))
    run = Run(scene, device="cpu")
    for _ in range(3):
        frame = run.advance_frame()
    height = len(frame["fluid_x"]) * run.model.fluid_particle_mass / 1000.0 / (0.12 * 0.12)
    speed = np.linalg.norm(frame["fluid_v"], axis=1)
    # "no boiling": every particle slower than 1 % of the speed of a fall from the column's height
    assert speed.max() < 0.01 * math.sqrt(2 * G * height)
