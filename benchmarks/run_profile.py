"""Where a run's time goes on CPU: wall seconds per step phase (``Simulator.phase_hook``) and per kernel (the step
launcher's calls, synchronous on CPU) over FRAMES frames from the start, with the steps and the DFSPH solvers'
iterations a step. The scene names of ``benchmarks/water_pour.py`` (``NAME-no-sheet``: without its cloth).

Usage: python benchmarks/run_profile.py NAME [PARTICLES] [FRAMES] [--threads N]    (defaults: 65536 30)
"""

import argparse
import collections
import time

import warp as wp
from water_pour import scene_named

from sphcloth import Run


class Profile:
    """Accumulates the wall time of each phase and kernel of ``run``'s steps."""

    def __init__(self, run: Run):
        self.sim = run.sim
        self.phases, self.kernels, self.launches = collections.Counter(), collections.Counter(), collections.Counter()
        self.iterations = [0, 0]
        self.phase, self.started = None, 0.0
        self.sim.phase_hook = self.enter
        for method in ("launch_rows", "launch_whole"):
            setattr(self.sim.launcher, method, self.timed(getattr(self.sim.launcher, method)))
        step = self.sim.step

        def timed_step():
            step()
            self.enter(None)
            solver_iterations = getattr(self.sim.fluid_solver, "iterations", (0, 0))
            self.iterations = [a + b for a, b in zip(self.iterations, solver_iterations, strict=True)]

        self.sim.step = timed_step

    def enter(self, name):
        now = time.perf_counter()
        if self.phase is not None:
            self.phases[self.phase] += now - self.started
        self.phase, self.started = name, now

    def timed(self, launch):
        def call(kernel, *args, **kwargs):
            started = time.perf_counter()
            result = launch(kernel, *args, **kwargs)
            self.kernels[kernel.key] += time.perf_counter() - started
            self.launches[kernel.key] += 1
            return result

        return call


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("name")
    parser.add_argument("particles", type=int, nargs="?", default=65536)
    parser.add_argument("frames", type=int, nargs="?", default=30)
    parser.add_argument("--threads", type=int, default=None)
    a = parser.parse_args()
    wp.init()
    Run(scene_named(a.name), device="cpu", particles=a.particles, threads=a.threads).advance_frame()  # compile
    run = Run(scene_named(a.name), device="cpu", particles=a.particles, threads=a.threads)
    profile = Profile(run)
    started = time.perf_counter()
    for _ in range(a.frames):
        run.advance_frame()
    wall = time.perf_counter() - started
    steps = max(run.sim.step_count, 1)
    count = int(run.sim.state_0.fluid_active_count.numpy()[0])
    print(
        f"{a.name} at {a.particles}: {a.frames} frames in {wall:.1f} s wall, {steps} steps ({1e3 * wall / steps:.2f} "
        f"ms a step), iterations a step {profile.iterations[0] / steps:.2f} (divergence) and "
        f"{profile.iterations[1] / steps:.2f} (density), {count} particles at the end"
    )
    for name, seconds in profile.phases.most_common():
        if seconds >= 0.001 * wall:
            print(f"  phase  {name:32s} {seconds:8.2f} s {100 * seconds / wall:5.1f} %")
    for name, seconds in profile.kernels.most_common():
        if seconds >= 0.001 * wall:
            share = 100 * seconds / wall
            print(f"  kernel {name:32s} {seconds:8.2f} s {share:5.1f} %  {profile.launches[name]} launches")


if __name__ == "__main__":
    main()
