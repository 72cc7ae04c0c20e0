"""Diagnostics of DFSPH on the column at rest of tests/test_dfsph.py (the notes of ``sphcloth.fluid.dfsph``).

    python tools/dfsph_column.py [--steps 100] [--viscosity 0.001] [--gravity 9.81]

Prints (1) the largest eigenvalue of the density solve's Jacobi iteration matrix D^-1 A on the rest lattice, by power
iteration on the kernels' linear response (Jacobi without relaxation converges only below 2), and (2) per 10 steps the
mean vertical velocity (a bounce of the whole column), the mean speed (any flow) and the density solve's iterations.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers import fluid_scene  # noqa: E402

from sphcloth.runtime import init_warp  # noqa: E402

init_warp(verbose=False)

import warp as wp  # noqa: E402

from sphcloth import Run, parse_scene  # noqa: E402
from sphcloth.fluid.dfsph import DENSITY  # noqa: E402


def jacobi_eigenvalue(run, iterations: int = 40) -> float:
    """lambda_max(D^-1 A): k -> -(change of the predicted density) alpha / dt^2, every particle made compressed so
    that no clamp acts and the response is linear."""
    sim, m = run.sim, run.model
    fs = sim.fluid_solver
    s, t = sim.state_0, sim.state_1
    sim.emit_fluid(s, t)
    sim.build_grids(s, t)
    sim.compute_cloth_distance(s, t)
    sim.compute_fluid_density(s, t)
    cap = m.fluid_particle_capacity
    n = int(t.fluid_active_count.numpy()[0])
    dt = sim.dt
    density = sim.fluid_density.numpy().copy()
    density[:n] += 50.0
    wp.copy(sim.fluid_density, wp.array(density, dtype=float))
    v0 = wp.clone(t.fluid_v)

    zero = wp.zeros(cap, dtype=float)

    def predicted():
        fs._eval(t, DENSITY, zero)  # the error, max(rho*, rho0) / rho0 - 1: every particle compressed, no clamp acts
        return fs.fluid_error.numpy()[:n].astype(np.float64) * m.fluid_rest_density

    base = predicted()
    alpha = fs.fluid_alpha.numpy()[:n].astype(np.float64)
    k = np.random.default_rng(0).standard_normal(n)
    eigenvalue = 0.0
    for _ in range(iterations):
        k /= np.abs(k).max()
        increment = np.zeros(cap)
        increment[:n] = 1e-4 * k
        wp.copy(fs.stiffness_increment, wp.array(increment, dtype=float))
        fs._apply(t, wp.zeros(cap, dtype=float))
        response = -(predicted() - base) * alpha / dt**2 / 1e-4
        eigenvalue = float(response @ k / (k @ k))
        wp.copy(t.fluid_v, v0)
        k = response
    return eigenvalue


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--viscosity", type=float, default=0.001)
    parser.add_argument("--gravity", type=float, default=9.81)
    parser.add_argument("--dt", type=float, default=2e-3)
    parser.add_argument("--fluid", default="{}", help="more [fluid] keys, as JSON")
    parser.add_argument("--no-eigenvalue", action="store_true")
    a = parser.parse_args()
    fluid = {"pressure": "dfsph", "viscosity": a.viscosity, "gravity": [0.0, 0.0, -a.gravity], **json.loads(a.fluid)}
    scene = parse_scene(fluid_scene(simulation={"frames": 3, "frame_rate": 10.0, "dt": 2e-3}, fluid=fluid))
    if not a.no_eigenvalue:
        print(f"lambda_max(D^-1 A) on the rest lattice: {jacobi_eigenvalue(Run(scene, device='cpu')):.3f}")
    run = Run(scene, device="cpu")
    sim = run.sim
    n = int(sim.state_0.fluid_active_count.numpy()[0])
    for step in range(a.steps):
        sim.set_dt(a.dt)
        sim.step()
        if step % 10 == 9:
            v = sim.state_0.fluid_v.numpy()[:n]
            x = sim.state_0.fluid_x.numpy()[:n]
            speed = np.linalg.norm(v, axis=1)
            print(
                f"step {step + 1:4d}: mean v_z {1e3 * v[:, 2].mean():+8.2f} mm/s, mean speed "
                f"{1e3 * np.linalg.norm(v, axis=1).mean():7.2f} mm/s, "
                f"density iterations {sim.fluid_solver.iterations[1]}, min z {x[:, 2].min():.4f} m, "
                f"mean z {x[:, 2].mean():.5f} m, speed median {1e3 * np.median(speed):.1f} "
                f"p99 {1e3 * np.percentile(speed, 99):.0f} max {1e3 * speed.max():.0f} mm/s "
                f"at {np.round(x[np.argmax(speed)], 3)}"
            )


if __name__ == "__main__":
    main()
