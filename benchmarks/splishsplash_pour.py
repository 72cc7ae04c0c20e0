"""SPlisHSPlasH's DFSPH on the fluid of ``pour-water`` without its sheet: the same nozzle, stream and box, so that
wall seconds per simulated second compare with ``python benchmarks/water_pour.py --scenes pour-water-no-sheet``.

    python3 -m venv --copies ENV && ENV/bin/pip install pysplishsplash==2.19.0   # not a dependency of sphcloth
    LD_PRELOAD=/usr/lib/x86_64-linux-gnu/libGLdispatch.so.0 python benchmarks/splishsplash_pour.py OUT \\
        [--particles 65536] [--time 1.0] [--boundary 2] [--viscosity 1e-6] [--repeats 1] [--paced FRAME_RATE]

pour-water's box is [-0.8, 0.8] x [-0.8, 0.8] x [0, 1] m (z up) with a nozzle of radius 5 cm at (0.05, 0, 0.9) pouring
down at 1.5 m/s, particles at a spacing of 6 mm (radius 3 mm), water's viscosity, at most PARTICLES of them. Here y is
up (SPlisHSPlasH's), so the box is [-0.8, 0.8] x [0, 1] x [-0.8, 0.8] and the nozzle at (0.05, 0.9, 0), its circle
emitter turned to pour along -y. Compare at pour-water's own 65,536: at another count sphcloth's spacing changes to fit
it (``--particles``), this one's does not. DFSPH with SPlisHSPlasH's dam-break solver settings but max_error 0.1 %,
sphcloth's cfl 0.4 step up to 2 ms (``splishsplash_common.configuration``), its "Standard" viscosity at water's 1e-6
m^2/s. Each run prints its wall time, the particles emitted by the end, the fastest one, seconds per simulated second,
its steps and iterations; then the median over the runs and a JSON line. The emitter's geometry is read from
``resources/`` beside the interpreter's real path, hence ``--copies``; the box's volume map is built once (minutes) and
kept in OUT/Cache, outside the timed runs. pysplishsplash segfaults when numpy is imported first, and without the
LD_PRELOAD where the system's libGLX clashes with the wheel's.

``--paced FRAME_RATE`` (``benchmarks/splishsplash_paired.py`` drives it): one run, frame by frame in turn with another
process. It prints ``ready`` once initialised, then waits for a line on stdin before each frame of 1 / FRAME_RATE
simulated seconds and prints that frame's wall seconds and particle count as a JSON line after it, so each process
has the machine to itself while it steps and a drift of the machine's speed slows both alike."""

import pysplishsplash  # noqa: F401, I001 (before numpy: see above)

import argparse
import json
import math
import statistics
import sys
import time

import numpy as np
from splishsplash_common import StepCounter, add_data_argument, box_walls, configuration, start

SPACING, NOZZLE_RADIUS, SPEED = 0.006, 0.05, 1.5


def scene(a) -> dict:
    return {
        "Configuration": configuration(SPACING / 2, a.boundary, a.time),
        "Materials": [
            {
                "id": "Fluid",
                "density0": 1000,
                "viscosityMethod": 1,
                "Standard viscosity": {"viscosity": a.viscosity},
                "maxEmitterParticles": a.particles,
            }
        ],
        "RigidBodies": [box_walls(a.data, [0.0, 0.5, 0.0], [1.6, 1.0, 1.6], [80, 50, 80])],
        # the emitter pours along its own x axis: turned by -90 degrees about z, that is -y; a circle emitter's width
        # is the circle's diameter in particle diameters (SPlisHSPlasH's Emitter: radius = width x diameter / 2)
        "Emitters": [
            {
                "type": 1,
                "width": round(2 * NOZZLE_RADIUS / SPACING),
                "translation": [0.05, 0.9, 0.0],
                "rotationAxis": [0, 0, 1],
                "rotationAngle": -math.pi / 2,
                "velocity": SPEED,
            }
        ],
    }


class Pacer:
    """Stops after each frame of ``frame_rate``: reports the frame's wall time on stdout, waits for a line on stdin
    (``--paced``); called after every step (``StepCounter``'s ``then``)."""

    def __init__(self, fm, clock, frame_rate: float):
        self.fm, self.clock, self.frame_rate = fm, clock, frame_rate
        self.frame = 0
        self.resumed = 0.0

    def wait(self):
        if not sys.stdin.readline():
            raise SystemExit(0)  # the driver is gone
        self.resumed = time.perf_counter()

    def __call__(self):
        # SPlisHSPlasH's time is a float sum of steps: a frame ends at the step that reaches its end to a microsecond
        if self.clock.getTime() < (self.frame + 1) / self.frame_rate - 1e-6:
            return
        wall = time.perf_counter() - self.resumed
        self.frame += 1
        report = {"frame": self.frame, "wall_s": wall, "time": self.clock.getTime()}
        print(json.dumps({**report, "particles": self.fm.numActiveParticles()}), flush=True)
        self.wait()


def run_once(a, out: str) -> dict:
    base, fm, clock = start(out, scene(a))
    pacer = Pacer(fm, clock, a.paced) if a.paced else None
    counter = StepCounter(base, then=pacer)
    if pacer:
        print("ready", flush=True)
        pacer.wait()
    started = time.time()
    base.runSimulation()
    wall = time.time() - started
    n = fm.numActiveParticles()
    v = np.array([np.array(fm.getVelocity(i)) for i in range(n)]) if n else np.zeros((1, 3))
    result = {
        "wall_s": wall,
        "simulated_s": clock.getTime(),
        "per_simulated_s": wall / max(clock.getTime(), 1e-9),
        "particles_end": n,
        "max_speed": float(np.linalg.norm(v, axis=1).max()),
        "mean_velocity_y": float(v[:, 1].mean()),
        **counter.summary(),
    }
    base.cleanup()
    return result


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--particles", type=int, default=65536, help="the emitter's budget (pour-water's count)")
    parser.add_argument("--time", type=float, default=1.0, help="simulated seconds")
    parser.add_argument("--boundary", type=int, default=2, help="0 Akinci 2012, 2 Bender 2019 volume maps")
    parser.add_argument("--viscosity", type=float, default=1e-6)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--paced", type=float, help="frame rate: one run, a frame at a time on stdin's cue")
    add_data_argument(parser)
    a = parser.parse_args()
    runs = []
    for _ in range(a.repeats):
        r = run_once(a, a.out)
        runs.append(r)
        print(
            f"SPlisHSPlasH pour: {r['wall_s']:.1f} s wall for {r['simulated_s']:.3f} s simulated, "
            f"{r['per_simulated_s']:.1f} s per simulated s, {r['particles_end']} particles at the end, max speed "
            f"{r['max_speed']:.2f} m/s (mean vertical velocity {r['mean_velocity_y']:.2f}), {r['steps']} steps, "
            f"iterations a step {r['divergence_iterations_per_step']:.2f} (divergence) and "
            f"{r['density_iterations_per_step']:.2f} (density)",
            flush=True,
        )
    median = statistics.median(r["per_simulated_s"] for r in runs)
    print(f"SPlisHSPlasH pour: median {median:.1f} wall s per simulated s over {a.repeats} runs")
    print(json.dumps({"particles": a.particles, "time": a.time, "median_per_simulated_s": median, "runs": runs}))


if __name__ == "__main__":
    main()
