"""Wall seconds per output frame of a shipped scene with cloth collision off and on (``[simulation] cloth_collision``
and every cloth's ``self_collision``).

    python benchmarks/self_collision_cost.py pour 4096          # frames 1-3
    python benchmarks/self_collision_cost.py pour 65536 20 4    # frames 20-23: the jet has landed, the sheet sags

The first frames (compilation, first contacts; SKIP of them, default 1) are not timed; the mean of the next FRAMES
(default 3) is printed for each setting.
"""

import sys
import time

from sphcloth import Run, load_scene
from sphcloth.runtime import init_warp


def main(name: str, particles: int, skip: int = 1, frames: int = 3):
    init_warp(verbose=False)
    for on in (False, True):
        scene = load_scene(name)
        simulation = scene.simulation.model_copy(update={"cloth_collision": on})
        cloth = [c.model_copy(update={"self_collision": on}) for c in scene.cloth]
        scene = scene.model_copy(update={"simulation": simulation, "cloth": cloth})
        run = Run(scene, device="cpu", particles=particles)
        try:
            for _ in range(skip):
                run.advance_frame()
            start = time.perf_counter()
            for _ in range(frames):
                run.advance_frame()
            per_frame = (time.perf_counter() - start) / frames
            print(
                f"{name} at {particles:,}, frames {skip}-{skip + frames - 1}: cloth collision {on}: "
                f"{per_frame:.2f} s/frame"
            )
        finally:
            run.close()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), *map(int, sys.argv[3:5]))
