"""The cost of particles with masses of their own: the density and force passes of ``wet`` against ``pour`` (the same
fluid on the same sheet in ``sphcloth bench``'s state, one absorbent, one not), timed in turn in one process.

    python benchmarks/wet_mass_cost.py [PARTICLES] [ROUNDS]     # default 16384 40

Prints each scene's particle rows, active particles and the median ms of each pass.
"""

import sys
import time

import numpy as np

from sphcloth.bench import bench_builder
from sphcloth.runtime import init_warp
from sphcloth.scene import load_scene
from sphcloth.simulator import Simulator


def main(particles: int = 16384, rounds: int = 40):
    init_warp(verbose=False)
    sims = {}
    for name in ("pour", "wet"):
        sim = Simulator(bench_builder(load_scene(name), particles).finalize("cpu"))
        for _ in range(6):  # compile and settle
            sim.step()
        sims[name] = sim
    times = {name: {"density": [], "forces": []} for name in sims}
    for _ in range(rounds):
        for name, sim in sims.items():
            for phase, call in (("density", sim.compute_fluid_density), ("forces", sim.eval_fluid_forces)):
                start = time.perf_counter()
                call(sim.state_0)
                times[name][phase].append(time.perf_counter() - start)
    for name, sim in sims.items():
        active = int(sim.state_0.fluid_active_count.numpy()[0])
        medians = ", ".join(f"{phase} {1e3 * np.median(t):.3f} ms" for phase, t in times[name].items())
        print(f"{name}: {sim.model.fluid_particle_capacity} rows, {active} active: {medians}")
        sim.close()


if __name__ == "__main__":
    main(*map(int, sys.argv[1:3]))
