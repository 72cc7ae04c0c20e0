"""SPlisHSPlasH's DFSPH on the dam break of ``dam-break-water`` (Martin and Moyce 1952, n^2 = 2): a second SPH code's
surge front, beside ours, against the measurements (tests/test_dam_break.py).

    pip install pysplishsplash==2.19.0   # a separate environment; not a dependency of sphcloth
    LD_PRELOAD=/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0 python benchmarks/splishsplash_dam_break.py OUT \\
        [--boundary 2] [--viscosity 1e-6] [--radius 0.005]

The column is a = 0.2 m wide (x), 0.4 m high (y, up in SPlisHSPlasH) and 0.18 m deep in a tank 1.0 x 0.6 x 0.2 m. As in
SPlisHSPlasH's own DamBreakModel the fluid starts one spacing from the walls and the floor (a block touching a wall
leaks through it), so the front is measured from that first spacing: Z = (max x + radius - spacing) / a, at T = t sqrt(2
g / a). DFSPH with its dam-break solver settings but max_error 0.1 %, sphcloth's cfl 0.4 step up to 2 ms, its "Standard"
viscosity at water's 1e-6 m^2/s. It prints Z(T) at the measured times, the ratio to the measurement, and wall seconds
per simulated second (less the front's tracking, a Python loop over the particles each step; a first run in OUT also
builds the tank's volume map, about 45 s, within it, so time a second), its steps and iterations. pysplishsplash
segfaults when numpy is imported first, and without the LD_PRELOAD where the system's libGLX clashes with the
wheel's."""

import pysplishsplash  # noqa: F401, I001 (before numpy: see above)

import argparse
import math
import time

import numpy as np
from splishsplash_common import StepCounter, add_data_argument, box_walls, configuration, start

# Martin and Moyce 1952, n^2 = 2, a = 2.25 in (tests/test_dam_break.py gives the provenance): T = t sqrt(2 g / a)
MEASURED_T = [0.41, 0.84, 1.19, 1.43, 1.63, 1.83, 1.98, 2.20, 2.32, 2.51, 2.65, 2.83, 2.98, 3.11, 3.33]
MEASURED_Z = [1.11, 1.22, 1.44, 1.67, 1.89, 2.11, 2.33, 2.56, 2.78, 3.00, 3.22, 3.44, 3.67, 3.89, 4.11]
A = 0.2


def scene(a) -> dict:
    s = 2 * a.radius
    return {
        "Configuration": configuration(a.radius, a.boundary, 3.4 / math.sqrt(2 * 9.81 / A)),
        "Materials": [
            {"id": "Fluid", "density0": 1000, "viscosityMethod": 1, "Standard viscosity": {"viscosity": a.viscosity}}
        ],
        "RigidBodies": [box_walls(a.data, [0.5, 0.3, 0.1], [1.0, 0.6, 0.2], [100, 60, 20])],
        "FluidBlocks": [{"denseMode": 0, "start": [s, s, s], "end": [s + A, s + 2 * A, 0.2 - s]}],
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--boundary", type=int, default=2, help="0 Akinci 2012, 2 Bender 2019 volume maps")
    parser.add_argument("--viscosity", type=float, default=1e-6)
    parser.add_argument("--radius", type=float, default=0.005)
    add_data_argument(parser)
    a = parser.parse_args()
    base, fm, clock = start(a.out, scene(a))
    n = fm.numActiveParticles()
    scale = math.sqrt(2 * 9.81 / A)
    track = []
    tracking = [0.0]  # the front's Python loop over the particles each step, left out of the wall time
    started = time.time()

    def record(*_):
        begun = time.time()
        x = max(np.array(fm.getPosition(i))[0] for i in range(n))
        track.append((clock.getTime() * scale, (x + a.radius - 2 * a.radius) / A))
        tracking[0] += time.time() - begun

    counter = StepCounter(base, then=record)
    base.runSimulation()
    wall = time.time() - started - tracking[0]
    base.cleanup()
    t, z = np.array(track).T
    s = counter.summary()
    print(
        f"{n} particles, {wall:.1f} s wall for {t[-1] / scale:.3f} s simulated: {wall * scale / t[-1]:.0f} s per s; "
        f"{s['steps']} steps, iterations a step {s['divergence_iterations_per_step']:.2f} (divergence) and "
        f"{s['density_iterations_per_step']:.2f} (density)"
    )
    for tm, zm in zip(MEASURED_T, MEASURED_Z, strict=True):
        zs = float(np.interp(tm, t, z))
        print(f"T {tm:.2f}: Z measured {zm:.2f}, SPlisHSPlasH {zs:.2f} ({zs / zm:.3f})")


if __name__ == "__main__":
    main()
