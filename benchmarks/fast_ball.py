"""A ball of fluid thrown at a sheet pinned on all four edges: leaks with each coupling method, counted two ways.

    .venv/bin/python benchmarks/fast_ball.py [particles] [speed m/s] [frames]     (default 16384 8 12)

Prints, per coupling, the leak count of the coupling's own counter (particles in contact on the wrong side, summed
over frames) and the most particles found below the sheet in any frame by an independent test (the vertical through
each particle against the sheet's triangles, ``tests/helpers.below_sheet``), the crossings the swept test stopped,
the fastest particle and the wall time.
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers import ball_scene, below_sheet  # noqa: E402

from sphcloth import Run, parse_scene  # noqa: E402


def main():
    particles = int(sys.argv[1]) if len(sys.argv) > 1 else 16384
    speed = float(sys.argv[2]) if len(sys.argv) > 2 else 8.0
    frames = int(sys.argv[3]) if len(sys.argv) > 3 else 12
    for coupling in ("harada2007", "exact"):
        run = Run(parse_scene(ball_scene(speed, coupling)), device="cpu", particles=particles)
        started, below = time.perf_counter(), 0
        for _ in range(frames):
            frame = run.advance_frame()
            below = max(below, below_sheet(frame["fluid_x"], frame["cloth_x"], 41, 41, (0.6, 0.6), 0.002))
        stats = run.stats["frames"]
        print(
            f"{coupling:10s} {run.model.fluid_particle_capacity} particles at {speed} m/s, {frames} frames: "
            f"leak count {sum(f['leak_count'] for f in stats)}, most below the sheet {below}, "
            f"crossings stopped {sum(f['crossings_stopped'] for f in stats)}, "
            f"max speed {max(f['max_speed'] for f in stats):.3g} m/s, {time.perf_counter() - started:.1f} s"
        )
        run.close()


if __name__ == "__main__":
    main()
