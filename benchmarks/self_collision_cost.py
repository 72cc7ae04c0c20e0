"""Wall seconds per output frame of a shipped scene with its cloths' self-collision off and on.

    python benchmarks/self_collision_cost.py pour 4096

The first frame (compilation, first contacts) is not timed; the mean of the next three is printed for each setting.
"""

import sys
import time

from sphcloth import Run, load_scene
from sphcloth.runtime import init_warp


def main(name: str, particles: int, frames: int = 3):
    init_warp(verbose=False)
    for on in (False, True):
        scene = load_scene(name)
        scene = scene.model_copy(update={"cloth": [c.model_copy(update={"self_collision": on}) for c in scene.cloth]})
        run = Run(scene, device="cpu", particles=particles)
        try:
            run.advance_frame()
            start = time.perf_counter()
            for _ in range(frames):
                run.advance_frame()
            print(f"{name} at {particles:,}: self_collision {on}: {(time.perf_counter() - start) / frames:.2f} s/frame")
        finally:
            run.close()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
