"""The DFSPH column at rest of tests/test_dfsph.py, measured: speeds, compression and the pressure slope.

    python tools/dfsph_rest.py [--steps 6500] [--settle 6000] [--dt 2e-3] [--fluid JSON] [--energy]

The column (0.12 x 0.12 m, spacing 0.01 m, water's viscosity) runs ``--settle`` steps under XSPH 0.1, then the rest at
the scene's settings with ``--fluid``'s keys (e.g. '{"max_density_error": 2e-5, "max_iterations": 1000}'). Every 50
steps it prints the mean and largest speed against 1 % of sqrt(2 g H), the mean speed at the free surface, along the
walls and in the bulk, the centre of mass's height (still sinking while the column compacts), the compression max(rho -
rho0, 0) / rho0 and dp/dz in the interior against rho0 g (the notes of ``sphcloth.fluid.dfsph`` record what it
measured). ``--energy`` adds the energy budget since the settle: the kinetic energy, the change of the potential m g z,
and the work each phase did on the particles summed over the steps (the change of sum m v^2 / 2 across the divergence
solve, across the non-pressure forces with the constant-density solve, and across XSPH).
"""

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers import fluid_scene  # noqa: E402
from test_dfsph import REST_STEPS, SETTLE_STEPS  # noqa: E402 (the test's column: the defaults measure it)

from sphcloth import Run, parse_scene  # noqa: E402

SIDE = 0.12  # the column's base [m] (tests/helpers.fluid_scene)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=SETTLE_STEPS + REST_STEPS)
    parser.add_argument("--settle", type=int, default=SETTLE_STEPS)
    parser.add_argument("--dt", type=float, default=2e-3)
    parser.add_argument("--fluid", default="{}", help="more [fluid] keys, as JSON")
    parser.add_argument("--energy", action="store_true", help="print the energy budget since the settle")
    a = parser.parse_args()
    fluid = {"pressure": "dfsph", "viscosity": 0.001, **json.loads(a.fluid)}
    run = Run(parse_scene(fluid_scene(simulation={"frames": 3, "frame_rate": 10.0, "dt": a.dt}, fluid=fluid)))
    sim, m = run.sim, run.model
    n = int(sim.state_0.fluid_active_count.numpy()[0])
    g = float(np.linalg.norm(m.gravity))
    height = n * m.fluid_particle_mass / m.fluid_rest_density / SIDE**2
    criterion = 0.01 * math.sqrt(2 * g * height)
    xsph, m.fluid_xsph = m.fluid_xsph, (0.1 if a.settle else m.fluid_xsph)
    h, s = m.fluid_smoothing_length, m.fluid_spacing
    budget = EnergyBudget(sim, n, g)
    for k in range(a.steps):
        if k == a.settle:
            m.fluid_xsph = xsph
            if a.energy:
                budget.start()
        sim.set_dt(a.dt)
        sim.step()
        budget.end_step()
        if (k + 1) % 50:
            continue
        x = sim.state_0.fluid_x.numpy()[:n].astype(np.float64)
        speed = np.linalg.norm(sim.state_0.fluid_v.numpy()[:n], axis=1)
        rho = sim.fluid_density.numpy()[:n].astype(np.float64)
        fs = sim.fluid_solver
        p = (fs.divergence_stiffness.numpy()[:n] + fs.density_stiffness.numpy()[:n]) * rho**2
        top = np.percentile(x[:, 2], 99.5)
        wall = np.minimum(x[:, :2], SIDE - x[:, :2]).min(axis=1)
        inner = (wall > h) & (x[:, 2] > h) & (x[:, 2] < top - h)
        slope = np.polyfit(x[inner, 2], p[inner], 1)[0] / -(m.fluid_rest_density * g)
        surface, walls = top - x[:, 2] < 2 * s, wall < 1.5 * s
        bulk = ~surface & ~walls & (x[:, 2] >= 1.5 * s)
        compression = np.maximum(rho / m.fluid_rest_density - 1.0, 0.0)
        print(
            f"step {k + 1} (xsph {m.fluid_xsph:g}): speed mean {1e3 * speed.mean():.1f} max {1e3 * speed.max():.1f} "
            f"mm/s (1 % of sqrt(2 g H): {1e3 * criterion:.1f}); mean at the surface {1e3 * speed[surface].mean():.1f}, "
            f"walls {1e3 * speed[walls].mean():.1f}, bulk {1e3 * speed[bulk].mean():.1f}; centre of mass "
            f"{1e3 * x[:, 2].mean():.3f} mm; compression mean "
            f"{100 * compression.mean():.3f} % max {100 * compression.max():.2f} %; dp/dz {slope:.3f} rho0 g; "
            f"iterations {fs.iterations}",
            flush=True,
        )
        if budget.on:
            print(f"    {budget.report()}", flush=True)


class EnergyBudget:
    """The particles' kinetic energy across the step's fluid phases (``Simulator.phase_hook``), summed over steps."""

    PHASES = {"coupling": "divergence", "cloth": "forces and density", "end": "xsph"}
    """the phase that starts -> the work of the one before it (divergence, then coupling and forces, then integrate)"""

    def __init__(self, sim, n: int, g: float):
        self.sim, self.n, self.g, self.on, self.phase = sim, n, g, False, "end"

    def kinetic(self) -> float:
        # a step works in state_1 from the divergence solve on and swaps the states at its end
        v = self.sim.state_0.fluid_v if self.phase == "end" else self.sim.state_1.fluid_v
        v = v.numpy()[: self.n].astype(np.float64)
        return 0.5 * self.sim.model.fluid_particle_mass * float((v * v).sum())

    def potential(self) -> float:
        z = self.sim.state_0.fluid_x.numpy()[: self.n, 2].astype(np.float64)
        return self.sim.model.fluid_particle_mass * self.g * float(z.sum())

    def start(self):
        self.on, self.phase = True, "end"
        self.work = dict.fromkeys(self.PHASES.values(), 0.0)
        self.kinetic0, self.potential0 = self.kinetic(), self.potential()
        self.sim.phase_hook = self.hook

    def hook(self, name: str):
        if name == "divergence":
            self.phase = name
            self.last = self.kinetic()
        elif name in self.PHASES:
            self.phase = name
            e = self.kinetic()
            self.work[self.PHASES[name]] += e - self.last
            self.last = e

    def end_step(self):
        if self.on:
            self.phase = "end"
            self.hook("end")

    def report(self) -> str:
        kinetic, potential = self.kinetic(), self.potential() - self.potential0
        parts = ", ".join(f"{key} {1e6 * w:+.2f}" for key, w in self.work.items())
        return (
            f"energy since the settle [uJ]: kinetic {1e6 * self.kinetic0:.3f} -> {1e6 * kinetic:.3f}, potential "
            f"{1e6 * potential:+.2f}, kinetic plus potential {1e6 * (kinetic - self.kinetic0 + potential):+.2f}; "
            f"work {parts}"
        )


if __name__ == "__main__":
    main()
