"""Step time of a real pour run against the size of the fluid's cell table (dense, or z wrapped; see sphcloth.grid).

Runs the pour scene from the start for FRAMES output frames (the jet falling onto the sheet, the pool on it), then
times steps with the fluid's cell table at each LIMIT entries per particle (a limit above the box's cells per
particle keeps the table dense). Each limit restarts the run from the same start.

Usage: python benchmarks/cell_table.py [FRAMES] [LIMIT ...]     (defaults: 20 frames; limits 8 16 32)
"""

import statistics
import sys
import time

import numpy as np
import warp as wp

from sphcloth import Simulator, build_model_builder, load_scene
from sphcloth.bench import simulator_bytes


def advance(sim: Simulator, steps: int) -> None:
    for _ in range(steps):
        sim.step()
    wp.synchronize_device(sim.device)


def main(frames: int, limits: list[int]) -> None:
    wp.init()
    scene = load_scene("pour")
    model = build_model_builder(scene).finalize("cpu")
    substeps = int(round(1.0 / (scene.simulation.frame_rate * model.dt)))
    print(f"pour, {model.fluid_particle_capacity} particles capacity, {frames} frames of {substeps} steps, then 5 x 20")
    for limit in limits:
        sim = Simulator(model, cell_table_limit=limit)
        advance(sim, frames * substeps)
        times = []
        for _ in range(5):
            start = time.perf_counter()
            advance(sim, 20)
            times.append((time.perf_counter() - start) / 20 * 1e3)
        grid = sim.fluid_grid
        active = int(sim.state.fluid_active_count.numpy()[0])
        print(
            f"limit {limit:3d}/particle: cells {grid.dims}, periods {grid.period}, "
            f"{grid.key_count / grid.capacity:5.1f} keys/particle, {active} active, "
            f"{statistics.median(times):6.2f} ms/step (median of 5), "
            f"{simulator_bytes(sim) / model.fluid_particle_capacity:.0f} B/particle, max |x| "
            f"{np.abs(sim.state.fluid_x.numpy()[:active]).max():.2f} m"
        )
        sim.close()


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    main(args[0] if args else 20, args[1:] or [8, 16, 32])
