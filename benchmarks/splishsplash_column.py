"""SPlisHSPlasH's DFSPH on a column like tests/test_dfsph.py's: does a reference DFSPH rest at water's viscosity?

    pip install pysplishsplash==2.19.0   # a separate environment; not a dependency of sphcloth
    LD_PRELOAD=/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0 python benchmarks/splishsplash_column.py OUT \\
        [--boundary 0] [--viscosity 1e-6] [--settle 1.0] [--settle-viscosity 0.01] [--time 2.0]

0.12 x 0.16 x 0.12 m of fluid at spacing 0.01 m (particle radius 5 mm), its first particles 2 cm from the walls and the
floor of a 0.14 m box (y up; a block filling the box exactly left the box), DFSPH with SPlisHSPlasH's dam-break solver
settings but max_error 0.1 %, sphcloth's cfl 0.4 step up to 2 ms. Its "Standard" viscosity is ``--settle-viscosity``
until ``--settle`` seconds, then ``--viscosity`` (``--settle 0``: ``--viscosity`` from the start). ``--boundary``: 0
Akinci 2012, 2 Bender 2019 volume maps. Every 0.1 s it prints the speeds against 1 % of sqrt(2 g H), the mean
compression and the lowest and highest particle. pysplishsplash segfaults when numpy is imported first, and without the
LD_PRELOAD where the system's libGLX clashes with the wheel's."""

import pysplishsplash as sph  # noqa: I001 (before numpy: see above)

import argparse
import math
import time

import numpy as np
from splishsplash_common import add_data_argument, box_walls, configuration, start


def scene(a) -> dict:
    viscosity = a.settle_viscosity if a.settle > 0 else a.viscosity
    return {
        "Configuration": configuration(0.005, a.boundary, a.time),
        "Materials": [
            {"id": "Fluid", "density0": 1000, "viscosityMethod": 1, "Standard viscosity": {"viscosity": viscosity}}
        ],
        "RigidBodies": [box_walls(a.data, [0, 0.14, 0], [0.14, 0.3, 0.14], [24, 60, 24])],
        "FluidBlocks": [{"denseMode": 0, "start": [-0.06, 0.0, -0.06], "end": [0.06, 0.16, 0.06]}],
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--boundary", type=int, default=0)
    parser.add_argument("--viscosity", type=float, default=1e-6)
    parser.add_argument("--settle", type=float, default=1.0)
    parser.add_argument("--settle-viscosity", type=float, default=0.01)
    parser.add_argument("--time", type=float, default=2.0)
    add_data_argument(parser)
    a = parser.parse_args()
    base, fm, clock = start(a.out, scene(a))
    n = fm.numActiveParticles()
    height = n * 0.01**3 / 0.14**2
    criterion = 0.01 * math.sqrt(2 * 9.81 * height)
    state = {"next": 0.0, "switched": a.settle <= 0, "start": time.time()}

    def report(*_):
        if clock.getTime() < state["next"]:
            return
        state["next"] += 0.1
        if not state["switched"] and clock.getTime() >= a.settle:
            fm.getViscosityBase().setValueFloat(sph.Viscosity_Standard.VISCOSITY_COEFFICIENT, a.viscosity)
            state["switched"] = True
        v = np.array([np.array(fm.getVelocity(i)) for i in range(n)])
        y = np.array([np.array(fm.getPosition(i))[1] for i in range(n)])
        rho = np.array([fm.getDensity(i) for i in range(n)])
        speed = np.linalg.norm(v, axis=1)
        print(
            f"t {clock.getTime():.2f} s: speed mean {1e3 * speed.mean():.1f} p99 {1e3 * np.percentile(speed, 99):.0f} "
            f"max {1e3 * speed.max():.0f} mm/s (1 % of sqrt(2 g H): {1e3 * criterion:.1f}); compression mean "
            f"{100 * np.maximum(rho / 1000 - 1, 0).mean():.3f} %; lowest {100 * (y.min() + 0.01):.2f} cm above the "
            f"floor, highest {100 * (y.max() + 0.01):.2f} cm; {time.time() - state['start']:.0f} s",
            flush=True,
        )

    base.setTimeStepCB(report)
    base.runSimulation()
    base.cleanup()


if __name__ == "__main__":
    main()
